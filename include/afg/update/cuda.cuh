// afg/update/cuda.cuh — the CUDA executor of S ← S + G ⊙ (Ŝ − S) on device views (compiled by nvcc only;
// the build enables it with AFG_ENABLE_CUDA). Same element code as the CPU executor (afg/update/element.hpp):
// a row with g = 0 is skipped, g = 1 writes ŝ exactly, otherwise blend(). nvcc contracts s + g·(ŝ − s) into
// an FMA (--fmad=true), so results may differ from the CPU by one rounding.
//
//   CudaExecutor ex(stream);  UpdateNorms n = ex(S, S_hat, G);  bool ok = ex.all_finite(S, S_hat);
//     the CPU executor's call (afg/update/cpu.hpp) with device views: G is the host's N values, the norms of the
//     applied update come back (per-row ‖ŝ − s‖² in double, summed in row order on the device; one synchronisation).
//     Device errors throw afg::Error (host code). The executor keeps its device scratch: one per stream and thread.
//   apply_gated_update(S, S_hat, G_device, stream) -> Status: the bare asynchronous launch, no norms, never throws.
//
// Views must be device memory: the Device tag makes a host view a compile error here.
// Rows whose start and stride are 16-byte aligned (d and the row stride multiples of 16 / sizeof(T)) take the
// vector path: 16-byte loads and stores, one warp per 32 vectors of a row; others the scalar path.
#pragma once

#include <cuda_runtime.h>

#include <cstddef>
#include <cstdint>
#include <string>
#include <type_traits>
#include <utility>

#include "afg/config.hpp"
#include "afg/tensor/view.hpp"
#include "afg/update/element.hpp"

namespace afg {
namespace detail {

/// grid.y strides over rows, grid.x x block.x over the columns of a row (coalesced along the row).
template <class T>
__global__ void gated_update_kernel(MatrixView<T, Device> S, MatrixView<const T, Device> S_hat,
                                    VectorView<const T, Device> G) {
  for (Index j = blockIdx.y; j < S.rows(); j += gridDim.y) {
    const T g = G[j];
    if (g == T(0)) continue;
    T* s = S.row(j);
    const T* sh = S_hat.row(j);
    for (Index c = Index(blockIdx.x) * blockDim.x + threadIdx.x; c < S.cols(); c += Index(gridDim.x) * blockDim.x)
      s[c] = gated_update(s[c], sh[c], g);
  }
}

template <class T>
struct Vec16;  // 16 bytes of T
template <>
struct Vec16<float> {
  using type = float4;
  static constexpr int lanes = 4;
};
template <>
struct Vec16<double> {
  using type = double2;
  static constexpr int lanes = 2;
};

template <class V, class T>
__device__ inline V gated_update_lanes(V s, V sh, T g) {
  s.x = gated_update(s.x, sh.x, g);
  s.y = gated_update(s.y, sh.y, g);
  if constexpr (sizeof(V) / sizeof(T) == 4) {
    s.z = gated_update(s.z, sh.z, g);
    s.w = gated_update(s.w, sh.w, g);
  }
  return s;
}

/// The vector path: block (32, 8) = one warp per row segment of 32 vectors; grid.x over segments, grid.y over rows.
template <class T>
__global__ void gated_update_vec_kernel(MatrixView<T, Device> S, MatrixView<const T, Device> S_hat,
                                        VectorView<const T, Device> G) {
  using V = typename Vec16<T>::type;
  constexpr int lanes = Vec16<T>::lanes;
  const Index vcols = S.cols() / lanes;
  for (Index j = Index(blockIdx.y) * blockDim.y + threadIdx.y; j < S.rows(); j += Index(gridDim.y) * blockDim.y) {
    const T g = G[j];
    if (g == T(0)) continue;
    V* s = reinterpret_cast<V*>(S.row(j));
    const V* sh = reinterpret_cast<const V*>(S_hat.row(j));
    for (Index c = Index(blockIdx.x) * 32 + threadIdx.x; c < vcols; c += Index(gridDim.x) * 32)
      s[c] = gated_update_lanes(s[c], sh[c], g);
  }
}

template <class T>
bool vector_aligned(const T* p, Index cols, Index stride, Index rows) noexcept {
  constexpr Index lanes = Index(16 / sizeof(T));
  return reinterpret_cast<std::uintptr_t>(p) % 16 == 0 && cols % lanes == 0 && (rows <= 1 || stride % lanes == 0);
}

constexpr int kRowThreads = 256;

/// One block per row j (grid-stride over rows): r[j] = Σ_c (ŝ − s)² in double, a fixed tree order.
template <class T>
__global__ void row_squares_kernel(MatrixView<const T, Device> S, MatrixView<const T, Device> S_hat, double* r) {
  __shared__ double part[kRowThreads];
  for (Index j = blockIdx.x; j < S.rows(); j += gridDim.x) {
    const T* s = S.row(j);
    const T* sh = S_hat.row(j);
    double acc = 0;
    for (Index c = threadIdx.x; c < S.cols(); c += kRowThreads) {
      const double e = double(sh[c]) - double(s[c]);
      acc += e * e;
    }
    part[threadIdx.x] = acc;
    __syncthreads();
    for (int w = kRowThreads / 2; w > 0; w /= 2) {
      if (int(threadIdx.x) < w) part[threadIdx.x] += part[threadIdx.x + w];
      __syncthreads();
    }
    if (threadIdx.x == 0) r[j] = part[0];
    __syncthreads();
  }
}

/// One thread: out = {Σ_j g_j² r_j, Σ_j g_j √r_j} in row order over the rows with g_j ≠ 0 (CpuExecutor's sums).
template <class T>
__global__ void update_norms_kernel(const double* r, VectorView<const T, Device> G, double* out) {
  double squared = 0, per_token = 0;
  for (Index j = 0; j < G.size(); ++j) {
    const double g = double(G[j]);
    if (g == 0) continue;
    squared += g * g * r[j];
    per_token += g * sqrt(r[j]);
  }
  out[0] = squared;
  out[1] = per_token;
}

/// flag = 1 when a or b (same rows and columns) holds a NaN or an Inf.
template <class T>
__global__ void non_finite_kernel(MatrixView<const T, Device> a, MatrixView<const T, Device> b, int* flag) {
  bool bad = false;
  for (Index j = blockIdx.y; j < a.rows(); j += gridDim.y)
    for (Index c = Index(blockIdx.x) * blockDim.x + threadIdx.x; c < a.cols(); c += Index(gridDim.x) * blockDim.x)
      bad = bad || !isfinite(a.row(j)[c]) || !isfinite(b.row(j)[c]);
  if (bad) atomicOr(flag, 1);
}

inline void check_cuda(cudaError_t e, const char* what) {
  if (e != cudaSuccess) throw Error(std::string("afg: CudaExecutor: ") + what + ": " + cudaGetErrorString(e));
}

}  // namespace detail

/// Checks the views and launches the update on `stream`. Returns Status::ok, shape_mismatch, empty_view or
/// device_error (the launch failed; cudaGetLastError() was consumed).
template <class T>
Status apply_gated_update(MatrixView<T, Device> S, MatrixView<const T, Device> S_hat, VectorView<const T, Device> G,
                          cudaStream_t stream = nullptr) noexcept {
  if (S.empty() || S_hat.empty() || G.empty()) return Status::empty_view;
  if (S_hat.rows() != S.rows() || S_hat.cols() != S.cols() || G.size() != S.rows()) return Status::shape_mismatch;
  if constexpr (std::is_same_v<T, float> || std::is_same_v<T, double>) {
    if (detail::vector_aligned(S.data(), S.cols(), S.row_stride(), S.rows()) &&
        detail::vector_aligned(S_hat.data(), S_hat.cols(), S_hat.row_stride(), S_hat.rows())) {
      const Index segments = (S.cols() / Index(16 / sizeof(T)) + 31) / 32, row_blocks = (S.rows() + 7) / 8;
      const dim3 grid(unsigned(segments < 64 ? segments : 64), unsigned(row_blocks < 65535 ? row_blocks : 65535));
      detail::gated_update_vec_kernel<T><<<grid, dim3(32, 8), 0, stream>>>(S, S_hat, G);
      return cudaGetLastError() == cudaSuccess ? Status::ok : Status::device_error;
    }
  }
  constexpr int kThreads = 256;
  const Index col_blocks = (S.cols() + kThreads - 1) / kThreads;
  const dim3 grid(unsigned(col_blocks < 64 ? col_blocks : 64), unsigned(S.rows() < 65535 ? S.rows() : 65535));
  detail::gated_update_kernel<T><<<grid, kThreads, 0, stream>>>(S, S_hat, G);
  return cudaGetLastError() == cudaSuccess ? Status::ok : Status::device_error;
}

/// The CPU executor's call on device views: operator() applies the update and returns its norms, all_finite checks
/// S and Ŝ; G comes from the host (N values, copied to the device first). Each call synchronises `stream` once (the
/// answer reaches the host). The device scratch (G, row sums) grows with N and lives with the executor: use one
/// executor per stream, from one thread at a time. Throws ShapeError for views that do not match, Error when the
/// device reports one.
class CudaExecutor {
 public:
  explicit CudaExecutor(cudaStream_t stream = nullptr) noexcept : stream_(stream) {}
  ~CudaExecutor() {
    if (scratch_ != nullptr) cudaFree(scratch_);
  }
  CudaExecutor(const CudaExecutor&) = delete;
  CudaExecutor& operator=(const CudaExecutor&) = delete;
  CudaExecutor(CudaExecutor&& o) noexcept
      : stream_(o.stream_), scratch_(std::exchange(o.scratch_, nullptr)), bytes_(std::exchange(o.bytes_, 0)) {}

  cudaStream_t stream() const noexcept { return stream_; }

  template <class T>
  UpdateNorms operator()(MatrixView<T, Device> S, MatrixView<const T, Device> S_hat, const T* G) const {
    check_views(MatrixView<const T, Device>(S), S_hat);
    const Index N = S.rows();
    if (N == 0 || S.cols() == 0) return {};
    // scratch: r [N] and the two norms (double), then G [N]
    char* base = static_cast<char*>(scratch(sizeof(double) * std::size_t(N + 2) + sizeof(T) * std::size_t(N)));
    double* r = reinterpret_cast<double*>(base);
    T* dG = reinterpret_cast<T*>(base + sizeof(double) * std::size_t(N + 2));
    const VectorView<const T, Device> g(dG, N);
    detail::check_cuda(cudaMemcpyAsync(dG, G, sizeof(T) * std::size_t(N), cudaMemcpyHostToDevice, stream_), "copy G");
    detail::row_squares_kernel<T><<<unsigned(N < 65535 ? N : 65535), detail::kRowThreads, 0, stream_>>>(
        MatrixView<const T, Device>(S), S_hat, r);
    detail::check_cuda(cudaGetLastError(), "row norms");
    detail::update_norms_kernel<T><<<1, 1, 0, stream_>>>(r, g, r + N);
    detail::check_cuda(cudaGetLastError(), "norms");
    const Status st = apply_gated_update(S, S_hat, g, stream_);
    if (st != Status::ok) throw Error(std::string("afg: CudaExecutor: update: ") + to_string(st));
    double norms[2] = {0, 0};
    detail::check_cuda(cudaMemcpyAsync(norms, r + N, sizeof norms, cudaMemcpyDeviceToHost, stream_), "read the norms");
    detail::check_cuda(cudaStreamSynchronize(stream_), "synchronise");
    return {norms[0], norms[1]};
  }

  /// True when a and b (the same rows and columns: S and Ŝ) hold no NaN/Inf.
  template <class T>
  bool all_finite(MatrixView<const T, Device> a, MatrixView<const T, Device> b) const {
    check_views(a, b);
    if (a.rows() == 0 || a.cols() == 0) return true;
    int* flag = static_cast<int*>(scratch(sizeof(int)));
    detail::check_cuda(cudaMemsetAsync(flag, 0, sizeof(int), stream_), "clear the flag");
    constexpr int kThreads = 256;
    const Index col_blocks = (a.cols() + kThreads - 1) / kThreads;
    const dim3 grid(unsigned(col_blocks < 64 ? col_blocks : 64), unsigned(a.rows() < 65535 ? a.rows() : 65535));
    detail::non_finite_kernel<T><<<grid, kThreads, 0, stream_>>>(a, b, flag);
    detail::check_cuda(cudaGetLastError(), "finite check");
    int h = 0;
    detail::check_cuda(cudaMemcpyAsync(&h, flag, sizeof(int), cudaMemcpyDeviceToHost, stream_), "read the flag");
    detail::check_cuda(cudaStreamSynchronize(stream_), "synchronise");
    return h == 0;
  }

 private:
  template <class T>
  static void check_views(MatrixView<const T, Device> S, MatrixView<const T, Device> S_hat) {
    if (S_hat.rows() != S.rows() || S_hat.cols() != S.cols())
      throw ShapeError("CudaExecutor: candidate state Ŝ",
                       std::to_string(S.rows()) + " x " + std::to_string(S.cols()) + " (the shape of S)",
                       std::to_string(S_hat.rows()) + " x " + std::to_string(S_hat.cols()));
  }
  void* scratch(std::size_t bytes) const {
    if (bytes > bytes_) {
      if (scratch_ != nullptr) detail::check_cuda(cudaFree(scratch_), "free scratch");
      scratch_ = nullptr;
      bytes_ = 0;
      detail::check_cuda(cudaMalloc(&scratch_, bytes), "allocate scratch");
      bytes_ = bytes;
    }
    return scratch_;
  }

  cudaStream_t stream_;
  mutable void* scratch_ = nullptr;
  mutable std::size_t bytes_ = 0;
};

}  // namespace afg
