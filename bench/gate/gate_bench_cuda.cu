// Google Benchmark of the gate library's device paths (afg/update/cuda.cuh, afg/gate/cuda.cuh), timed with CUDA
// events around a CUDA graph of kReps launches (so host launch latency is not what is measured):
//   update:  S ← S + G ⊙ (Ŝ − S), N x d fp32, every g in (0, 1) (3·N·d·4 bytes: read S, Ŝ, write S), against
//            cudaMemcpyDeviceToDevice of one N x d matrix (2·N·d·4 bytes) measured in the same run:
//            counter ratio = update GB/s / copy GB/s (target >= 0.8 at N = d = 768);
//   beta:    the mean-key β of one frame, layer form, L x (column means of k [K x H·dh], row dots of q [N x H·dh]),
//            then β = σ(x / (L·H)) (CUT3R: L = 12, H = 16, N = 768, K = 577, dh = 48);
//   novelty: n = ‖f − p‖₂ of two E-vectors (one block).
// Device numbers only mean something on a real GPU: without one every benchmark reports an error and skips.
#include <afg/gate/cuda.cuh>
#include <afg/update/cuda.cuh>
#include <benchmark/benchmark.h>

#include <cuda_runtime.h>

#include <cstdio>
#include <string>
#include <vector>

namespace {
using afg::Index;
constexpr int kReps = 20;  // launches per graph

bool have_device() {
  int n = 0;
  return cudaGetDeviceCount(&n) == cudaSuccess && n > 0;
}

/// cudaMalloc'd, filled with `value`, freed at scope exit.
struct DeviceArray {
  float* ptr = nullptr;
  explicit DeviceArray(std::size_t n, float value = 0.5f) {
    if (cudaMalloc(&ptr, n * sizeof(float)) != cudaSuccess) {
      ptr = nullptr;
      return;
    }
    std::vector<float> h(n, value);
    cudaMemcpy(ptr, h.data(), n * sizeof(float), cudaMemcpyHostToDevice);
  }
  DeviceArray(const DeviceArray&) = delete;
  DeviceArray& operator=(const DeviceArray&) = delete;
  ~DeviceArray() {
    if (ptr) cudaFree(ptr);
  }
};

/// A CUDA graph of kReps calls of `body(stream)`, timed with events: seconds per call.
class RepeatedGraph {
 public:
  template <class Body>
  explicit RepeatedGraph(Body body) {
    ok_ = cudaStreamCreateWithFlags(&stream_, cudaStreamNonBlocking) == cudaSuccess &&
          cudaEventCreate(&start_) == cudaSuccess && cudaEventCreate(&stop_) == cudaSuccess &&
          cudaStreamBeginCapture(stream_, cudaStreamCaptureModeThreadLocal) == cudaSuccess;
    if (!ok_) return;
    bool body_ok = true;
    for (int r = 0; r < kReps; ++r) body_ok = body(stream_) && body_ok;
    cudaGraph_t graph = nullptr;
    ok_ = cudaStreamEndCapture(stream_, &graph) == cudaSuccess && body_ok &&
          cudaGraphInstantiate(&exec_, graph, 0) == cudaSuccess;
    if (graph) cudaGraphDestroy(graph);
    if (ok_) ok_ = run() > 0;  // warm-up
  }
  RepeatedGraph(const RepeatedGraph&) = delete;
  RepeatedGraph& operator=(const RepeatedGraph&) = delete;
  ~RepeatedGraph() {
    if (exec_) cudaGraphExecDestroy(exec_);
    if (start_) cudaEventDestroy(start_);
    if (stop_) cudaEventDestroy(stop_);
    if (stream_) cudaStreamDestroy(stream_);
  }
  bool ok() const { return ok_; }
  /// Seconds per call (negative on a device error).
  double run() {
    float ms = -1;
    if (cudaEventRecord(start_, stream_) != cudaSuccess || cudaGraphLaunch(exec_, stream_) != cudaSuccess ||
        cudaEventRecord(stop_, stream_) != cudaSuccess || cudaEventSynchronize(stop_) != cudaSuccess ||
        cudaEventElapsedTime(&ms, start_, stop_) != cudaSuccess)
      return -1;
    return double(ms) * 1e-3 / kReps;
  }

 private:
  cudaStream_t stream_ = nullptr;
  cudaEvent_t start_ = nullptr, stop_ = nullptr;
  cudaGraphExec_t exec_ = nullptr;
  bool ok_ = false;
};

/// Median-free best-of-n seconds per call of a graph (for the in-run copy baseline).
double best_of(RepeatedGraph& g, int n) {
  double best = 1e30;
  for (int i = 0; i < n; ++i) {
    const double t = g.run();
    if (t > 0 && t < best) best = t;
  }
  return best;
}

/// Runs `g` as the benchmark loop (manual time); false (and an error on `state`) on a device error.
bool time_loop(benchmark::State& state, RepeatedGraph& g) {
  for (auto _ : state) {
    const double t = g.run();
    if (t <= 0) {
      state.SkipWithError("CUDA error while timing");
      return false;
    }
    state.SetIterationTime(t);
  }
  return true;
}

void BM_cuda_update(benchmark::State& state) {
  if (!have_device()) return state.SkipWithError("no CUDA device");
  const Index N = state.range(0), d = state.range(1);
  const std::size_t n = std::size_t(N * d);
  DeviceArray S(n, 1.0f), S_hat(n, 2.0f), G(static_cast<std::size_t>(N), 0.5f), copy_dst(n);
  if (!S.ptr || !S_hat.ptr || !G.ptr || !copy_dst.ptr) return state.SkipWithError("cudaMalloc failed");
  const auto vS = afg::device_matrix(S.ptr, N, d);
  const auto vH = afg::device_matrix<const float>(S_hat.ptr, N, d);
  const auto vG = afg::device_vector<const float>(G.ptr, N);
  RepeatedGraph copy([&](cudaStream_t s) {
    return cudaMemcpyAsync(copy_dst.ptr, S_hat.ptr, n * sizeof(float), cudaMemcpyDeviceToDevice, s) == cudaSuccess;
  });
  RepeatedGraph update([&](cudaStream_t s) { return afg::apply_gated_update(vS, vH, vG, s) == afg::Status::ok; });
  if (!copy.ok() || !update.ok()) return state.SkipWithError("graph capture failed");
  const double copy_s = best_of(copy, 50);
  if (!time_loop(state, update)) return;
  const double update_s = best_of(update, 50);
  const double copy_gbps = 2.0 * double(n) * sizeof(float) / copy_s * 1e-9;
  const double update_gbps = 3.0 * double(n) * sizeof(float) / update_s * 1e-9;
  state.counters["update_GBps"] = update_gbps;
  state.counters["copy_GBps"] = copy_gbps;
  state.counters["ratio"] = update_gbps / copy_gbps;
  state.SetBytesProcessed(int64_t(state.iterations()) * int64_t(3 * n * sizeof(float)));
}
BENCHMARK(BM_cuda_update)
    ->ArgNames({"N", "d"})
    ->Args({768, 768})
    ->Args({768, 1024})
    ->Args({4096, 768})
    ->Args({16384, 1024})
    ->UseManualTime()
    ->Unit(benchmark::kMicrosecond);

void BM_cuda_beta_layer(benchmark::State& state) {
  if (!have_device()) return state.SkipWithError("no CUDA device");
  const Index L = state.range(0), H = state.range(1), N = state.range(2), K = state.range(3), dh = state.range(4);
  const Index C = H * dh;
  DeviceArray q(std::size_t(L * N * C), 0.01f), k(std::size_t(L * K * C), 0.02f), beta(static_cast<std::size_t>(N));
  if (!q.ptr || !k.ptr || !beta.ptr) return state.SkipWithError("cudaMalloc failed");
  afg::DeviceBetaAccumulator<float> acc;
  if (acc.allocate(N, C) != afg::Status::ok) return state.SkipWithError("accumulator allocation failed");
  const auto vbeta = afg::device_vector(beta.ptr, N);
  RepeatedGraph frame([&](cudaStream_t s) {
    bool ok = acc.begin_frame(s) == afg::Status::ok;
    for (Index l = 0; l < L; ++l)
      ok = ok && acc.observe_layer(afg::device_matrix<const float>(q.ptr + l * N * C, N, C),
                                   afg::device_matrix<const float>(k.ptr + l * K * C, K, C), dh, s) == afg::Status::ok;
    return ok && acc.finalize(vbeta, s) == afg::Status::ok;
  });
  if (!frame.ok()) return state.SkipWithError("graph capture failed");
  if (!time_loop(state, frame)) return;
  const double bytes = double(L) * double(N + K) * double(C) * sizeof(float);
  state.SetBytesProcessed(int64_t(state.iterations()) * int64_t(bytes));
  state.counters["layers"] = double(L);
}
BENCHMARK(BM_cuda_beta_layer)
    ->ArgNames({"L", "H", "N", "K", "dh"})
    ->Args({12, 16, 768, 577, 48})
    ->Args({1, 16, 768, 577, 48})
    ->UseManualTime()
    ->Unit(benchmark::kMicrosecond);

void BM_cuda_novelty(benchmark::State& state) {
  if (!have_device()) return state.SkipWithError("no CUDA device");
  const Index E = state.range(0);
  DeviceArray f(std::size_t(E), 0.3f), p(std::size_t(E), 0.1f), n(static_cast<std::size_t>(1));
  if (!f.ptr || !p.ptr || !n.ptr) return state.SkipWithError("cudaMalloc failed");
  const auto vf = afg::device_vector<const float>(f.ptr, E), vp = afg::device_vector<const float>(p.ptr, E);
  RepeatedGraph g([&](cudaStream_t s) {
    return afg::novelty_distance(vf, vp, afg::NoveltyNorm::raw, n.ptr, s) == afg::Status::ok;
  });
  if (!g.ok()) return state.SkipWithError("graph capture failed");
  time_loop(state, g);
}
BENCHMARK(BM_cuda_novelty)->ArgNames({"E"})->Arg(768)->Arg(1024)->UseManualTime()->Unit(benchmark::kMicrosecond);

}  // namespace

int main(int argc, char** argv) {
  cudaDeviceProp prop{};
  if (have_device() && cudaGetDeviceProperties(&prop, 0) == cudaSuccess)
    benchmark::AddCustomContext("cuda_device", prop.name);
  else
    benchmark::AddCustomContext("cuda_device", "none");
  benchmark::Initialize(&argc, argv);
  if (benchmark::ReportUnrecognizedArguments(argc, argv)) return 1;
  benchmark::RunSpecifiedBenchmarks();
  benchmark::Shutdown();
  return 0;
}
