// Test of afg/update/cuda.cuh: the CUDA executor against the CPU executor on the same inputs (within one
// rounding: nvcc contracts into FMA), strided views, g = 0 rows untouched bitwise, g = 1 rows equal to Ŝ bitwise,
// the returned norms against the CPU executor's (the same double sums in another order), all_finite on a clean and a
// poisoned pair, bad shapes reported (Status of the bare launch, ShapeError of the executor); the scalar path
// (d = 333, row stride 340) and the 16-byte vector path (d = 768, contiguous). Exits 77 (ctest: skipped) when no
// CUDA device is present.
#include <afg/update/cpu.hpp>
#include <afg/update/cuda.cuh>

#include <algorithm>
#include <cmath>
#include <limits>
#include <cstdio>
#include <vector>

namespace {
int failures = 0;
void check(bool ok, const char* what) {
  if (!ok) {
    std::printf("FAILED: %s\n", what);
    ++failures;
  }
}

template <class T>
void run(afg::Index N, afg::Index d, afg::Index stride) {
  std::vector<T> S(std::size_t(N * stride)), S_hat(std::size_t(N * d)), G(static_cast<std::size_t>(N));
  for (std::size_t i = 0; i < S.size(); ++i) S[i] = T(std::sin(0.37 * double(i)));
  for (std::size_t i = 0; i < S_hat.size(); ++i) S_hat[i] = T(std::cos(0.11 * double(i)));
  for (afg::Index j = 0; j < N; ++j) G[std::size_t(j)] = j % 7 == 0 ? T(0) : j % 5 == 0 ? T(1) : T(double(j % 11) / 11.0);
  std::vector<T> want = S;
  afg::CpuExecutor cpu;
  const afg::UpdateNorms want_norms =
      cpu(afg::host_matrix(want.data(), N, d, stride), afg::host_matrix<const T>(S_hat.data(), N, d), G.data());

  T *dS = nullptr, *dH = nullptr, *dG = nullptr;
  cudaMalloc(&dS, S.size() * sizeof(T));
  cudaMalloc(&dH, S_hat.size() * sizeof(T));
  cudaMalloc(&dG, G.size() * sizeof(T));
  cudaMemcpy(dS, S.data(), S.size() * sizeof(T), cudaMemcpyHostToDevice);
  cudaMemcpy(dH, S_hat.data(), S_hat.size() * sizeof(T), cudaMemcpyHostToDevice);
  cudaMemcpy(dG, G.data(), G.size() * sizeof(T), cudaMemcpyHostToDevice);
  const auto vS = afg::device_matrix(dS, N, d, stride);
  const auto vH = afg::device_matrix<const T>(dH, N, d);
  const auto vG = afg::device_vector<const T>(dG, N);
  afg::CudaExecutor cuda;
  check(cuda.all_finite(afg::MatrixView<const T, afg::Device>(vS), vH), "a finite pair is finite");
  const afg::UpdateNorms got_norms = cuda(vS, vH, G.data());
  const auto close = [](double a, double b) { return std::abs(a - b) <= 1e-12 * std::max(1.0, std::abs(b)); };
  check(close(got_norms.squared, want_norms.squared), "squared norm equals the CPU executor's");
  check(close(got_norms.per_token_sum, want_norms.per_token_sum), "per-token norm sum equals the CPU executor's");
  bool threw = false;
  try {
    (void)cuda(vS, afg::device_matrix<const T>(dH, N - 1, d), G.data());
  } catch (const afg::ShapeError&) {
    threw = true;
  }
  check(threw, "executor: shape mismatch throws ShapeError");
  check(afg::apply_gated_update(vS, afg::device_matrix<const T>(dH, N - 1, d), vG) == afg::Status::shape_mismatch,
        "shape mismatch reported");
  check(afg::apply_gated_update(vS, vH, afg::VectorView<const T, afg::Device>()) == afg::Status::empty_view,
        "empty view reported");
  check(cudaDeviceSynchronize() == cudaSuccess, "kernel ran");
  std::vector<T> got(S.size());
  cudaMemcpy(got.data(), dS, S.size() * sizeof(T), cudaMemcpyDeviceToHost);
  const T nan = std::numeric_limits<T>::quiet_NaN();
  cudaMemcpy(dH + std::size_t((N - 1) * d + d - 1), &nan, sizeof(T), cudaMemcpyHostToDevice);  // the last element
  check(!cuda.all_finite(afg::MatrixView<const T, afg::Device>(vS), vH), "a NaN in the last element of Ŝ is found");
  cudaFree(dS);
  cudaFree(dH);
  cudaFree(dG);
  for (afg::Index j = 0; j < N; ++j)
    for (afg::Index c = 0; c < stride; ++c) {
      const auto i = std::size_t(j * stride + c);
      if (c >= d || G[std::size_t(j)] == T(0) || G[std::size_t(j)] == T(1)) {
        if (got[i] != want[i]) {
          check(false, "skipped / copied / padding elements bitwise equal");
          return;
        }
      } else if (std::abs(double(got[i]) - double(want[i])) > 4 * double(std::numeric_limits<T>::epsilon())) {
        check(false, "blended elements within one rounding of the CPU");
        return;
      }
    }
}
}  // namespace

int main() {
  int devices = 0;
  if (cudaGetDeviceCount(&devices) != cudaSuccess || devices == 0) {
    std::printf("no CUDA device: skipped\n");
    return 77;
  }
  run<float>(300, 333, 340);
  run<double>(300, 333, 340);
  run<float>(300, 768, 768);
  run<double>(300, 768, 768);
  std::printf("%s\n", failures ? "cuda executor: FAILED" : "cuda executor: ok");
  return failures ? 1 : 0;
}
