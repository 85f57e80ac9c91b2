// CUT3R-512 dimensions (encoder 1024/24/16, decoder 768/12/12, state 768 x 768 with 16 heads, memory 256 x 1536,
// DPT 256/128/[96,192,384,768]), seeded random weights, one 512x384 frame at a time, float32.
// Reports seconds per frame (mean of the timed frames after one warm-up frame), frames per second, the
// per-component split, peak RSS, and the GEMM rate of the same backend in the same binary (how close the
// step is to its compute limit).
//   afg_bench_model        the CPU backend:  OMP_NUM_THREADS=2 ./afg_bench_model --benchmark_counters_tabular=true
//   afg_bench_model_cuda   (AFG_ENABLE_CUDA builds) the same on the CUDA backend, rules ttt3r and afg-pose, GEMMs in
//                          fp32 and fp16 (CudaPrecision; fp32 accumulation), plus the device memory each backend holds
//                          after its frames (weights + scratch + activations: device_GB, and its growth over the timed
//                          frames: device_growth_MB, 0 for constant memory); every benchmark reports an error and skips
//                          where no CUDA device is present.
//   BM_Sgemm (CPU binary)  every GEMM library of the build (model/cpu_gemm.hpp: oneDNN, OpenBLAS, BLIS, Eigen) on the
//                          model's shapes, 1 and 2 threads (threaded by the library, or
//                          split by columns into one-thread calls): GFLOP/s; bench/model/run-gemm-bench tabulates them.
//   BM_Gemm                the backend's linear at the model's shapes against its library's sgemm; bf16: the weights
//                          blocked as a cpu-bf16 model binds them, bf16_rowmajor: left row-major (model/cpu_bf16.hpp).
//   BM_Conv (CPU binary)   the CPU backend's conv2d at the DPT head's shapes, oneDNN's primitive against im2col + GEMM,
//                          fp32 and bf16.
//   BM_Bf16Frame, BM_Bf16TinyFrame (CPU binary)  BM_Frame/cut3r and BM_TinyFrame at bf16 (--device cpu-bf16; skipped
//                          with the reason on a CPU without AVX512_BF16); counter bf16 = 1 marks a bf16 run.
//   BM_TinyFrame           the `tiny` preset on 64x48 frames (ttt3r): a frame of a few hundred small ops, where what
//                          each op costs besides its arithmetic (checks, dispatch, OpenMP regions) shows.
#include <benchmark/benchmark.h>
#include <omp.h>

#include <chrono>
#include <cmath>
#include <fstream>
#include <iterator>
#include <memory>
#include <string>
#include <vector>

#include "model/cpu_backend.hpp"
#include "model/cpu_bf16.hpp"
#include "model/cpu_gemm.hpp"
#include "model/error.hpp"
#include "model/fp16.hpp"
#include "model/op_profiler.hpp"
#include "model/session.hpp"
#include "synthetic_frame.hpp"
#if AFG_BENCH_CUDA
#include "model/cuda_backend.hpp"
#endif

using namespace afg::ref;

namespace {

constexpr int kH = 384, kW = 512;

// The model a frame benchmark runs and the frame size it takes.
struct FrameModel {
  const char* preset;
  int height, width;
};
constexpr FrameModel kCut3r512{"cut3r-512", kH, kW}, kTiny{"tiny", 48, 64};

double vm_hwm_gb() {
  std::ifstream f("/proc/self/status");
  std::string line;
  while (std::getline(f, line))
    if (line.rfind("VmHWM:", 0) == 0) return std::stod(line.substr(6)) / (1024.0 * 1024.0);
  return -1;
}

#if AFG_BENCH_CUDA
using Precision = CudaPrecision;
const Backend& bench_backend(Precision p) { return cuda_backend(p); }
#else
// The CPU backend's precision: fp32, bf16 (--device cpu-bf16: weights bound as bf16, GEMMs, convolutions and
// attention's products bf16 x bf16 with fp32 sums), or bf16_fp32_attention (bf16 but attention's Q·Kᵀ and P·V fp32:
// CpuPrecision::bf16_fp32_attention, a measured alternative, no device of its own); both bf16 ones skipped with the
// reason on a CPU without AVX512_BF16.
enum class Precision { fp32, bf16, bf16_fp32_attention };
const Backend& bench_backend(Precision p) {
  if (p == Precision::bf16) return backend_named("cpu-bf16");
  if (p == Precision::bf16_fp32_attention) return cpu_backend(default_conv_method(), CpuPrecision::bf16_fp32_attention);
  return cpu_backend();
}
const char* to_string(Precision p) {
  return p == Precision::bf16 ? "bf16" : p == Precision::bf16_fp32_attention ? "bf16_fp32_attention" : "fp32";
}
#endif
std::string device_label(Precision p) {
#if AFG_BENCH_CUDA
  return std::string("cuda ") + to_string(p);
#else
  return std::string("cpu ") + to_string(p);
#endif
}

/// Skips the benchmark (with the reason) where the backend of precision p cannot run here (no device; a reduced
/// precision without cuBLAS or without AVX512_BF16); true when it can.
bool backend_usable(benchmark::State& state, Precision p) {
#if AFG_BENCH_CUDA
  if (!cuda_device_available()) {
    state.SkipWithError("no usable CUDA device on this machine (afg_bench_model_cuda needs one)");
    return false;
  }
#endif
  try {
    (void)bench_backend(p);
  } catch (const ModelError& e) {
    state.SkipWithError(e.what());
    return false;
  }
  return true;
}

/// Device bytes the backend holds (0 on the CPU backend).
double device_bytes(Precision p) {
#if AFG_BENCH_CUDA
  return double(static_cast<const CudaBackend&>(bench_backend(p)).device_bytes());
#else
  (void)p;
  return 0;
#endif
}

/// The preset's model on the backend of precision p (one per preset and precision: each backend caches its own
/// weights).
const std::shared_ptr<const Model>& model_of(const FrameModel& fm, Precision p) {
  static std::shared_ptr<const Model> m[2][4];
  auto& slot = m[&fm == &kTiny ? 1 : 0][static_cast<int>(p)];
  if (!slot) slot = Model::random(fm.preset, 2024, bench_backend(p));
  return slot;
}


void frame(benchmark::State& state, const FrameModel& fm, const char* rule, Precision precision) {
  if (!backend_usable(state, precision)) return;
  const auto& model = model_of(fm, precision);
  SessionOptions opt;
  opt.full_result = false;  // as afg run: outputs, poses and gates reach the host, S stays on a device
  Session s(model, rule, opt);
  std::vector<std::vector<float>> frames;
  for (int t = 0; t < 4; ++t) frames.push_back(afg::bench::synthetic_frame(t, fm.height, fm.width));
  s.step({frames[0].data(), fm.height, fm.width, true});  // warm-up: sizes every buffer
  const double bytes_after_warmup = device_bytes(precision);
  StageTimer stages(model->network().backend());  // Session::forward's stages, through the op hook
  const ScopedOpHook hook(stages);
  double wall = 0;
  int n = 0;
  for (auto _ : state) {
    const auto t0 = std::chrono::steady_clock::now();
    const FrameResult& r = s.step({frames[1 + n % 3].data(), fm.height, fm.width, true});
    wall += std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    benchmark::DoNotOptimize(r.out.pts3d_self.data());
    ++n;
  }
  for (const char* stage : {"encoder", "decoder", "pose_retriever", "heads", "gate"})
    state.counters[std::string(stage) + "_s"] = stages.seconds(stage) / n;
  state.counters["fps"] = n / wall;
  state.counters["peak_rss_GB"] = vm_hwm_gb();
#if AFG_BENCH_CUDA
  state.counters["device_GB"] = device_bytes(precision) / 1e9;
  state.counters["device_growth_MB"] = (device_bytes(precision) - bytes_after_warmup) / 1e6;
#else
  (void)bytes_after_warmup;
#endif
  state.SetLabel(device_label(precision));
  state.counters["params_M"] = model->weights().parameter_count() / 1e6;
  // the precision column's source: 0 fp32, 1 bf16, 2 bf16 with attention's products in fp32
  state.counters["bf16"] = model->weights().format != WeightFormat::bf16 ? 0 : precision == Precision::bf16 ? 1 : 2;
}

void BM_Frame(benchmark::State& state, const char* rule, Precision precision) { frame(state, kCut3r512, rule, precision); }
void BM_TinyFrame(benchmark::State& state, const char* rule, Precision precision) { frame(state, kTiny, rule, precision); }
#if !AFG_BENCH_CUDA
void BM_Bf16Frame(benchmark::State& state, const char* rule, Precision p) { frame(state, kCut3r512, rule, p); }
void BM_Bf16TinyFrame(benchmark::State& state, const char* rule, Precision p) { frame(state, kTiny, rule, p); }
void BM_Bf16Fp32AttentionFrame(benchmark::State& state, const char* rule, Precision p) { frame(state, kCut3r512, rule, p); }
#endif

// Operands for op(A) [m, k] · op(B) [k, n] (B stored [n, k] when bt) and C [m, n], deterministic values in [-0.5, 0.5].
struct GemmOperands {
  GemmOperands(int m, int n, int k, bool bt)
      : A(static_cast<std::size_t>(m) * k), B(static_cast<std::size_t>(k) * n), C(static_cast<std::size_t>(m) * n),
        ldb(bt ? k : n) {
    for (std::size_t i = 0; i < A.size(); ++i) A[i] = static_cast<float>(i % 97) * 0.01f - 0.5f;
    for (std::size_t i = 0; i < B.size(); ++i) B[i] = static_cast<float>(i % 89) * 0.01f - 0.4f;
  }
  std::vector<float> A, B, C;
  std::ptrdiff_t ldb;
};

#if !AFG_BENCH_CUDA
/// The library's own rate at a shape: kernel's GEMM on all threads of the process, threaded by the library.
GemmKernel library_kernel() {
  GemmKernel k;
  k.threads = omp_get_max_threads();
  k.threading = GemmThreading::library;
  return k;
}
#endif

// The backend's linear (Y = X Wᵀ + b) at decoder / encoder shapes: GFLOP/s of its GEMM on this machine (X and Y in the
// backend's memory, as inside the model; W the host weights the backend caches on first use). The CPU binary times the
// default library's own sgemm on the same product alternately (on all OpenMP threads, threaded by the library):
// vs_library = t(library) / t(linear).
void BM_Gemm(benchmark::State& state, Precision precision, bool bf16_rowmajor = false) {
  if (!backend_usable(state, precision)) return;
  const Backend& be = bench_backend(precision);
  const int n = static_cast<int>(state.range(0)), in = static_cast<int>(state.range(1)),
            out = static_cast<int>(state.range(2));
  const std::vector<float> x(static_cast<std::size_t>(n) * in, 0.5f), w(static_cast<std::size_t>(out) * in, 0.25f),
      b(out, 0.f);
  BackendBuffer bx, by;
  const BackendMatrix<float> X = bx.matrix(be, n, in);
  const BackendMatrix<float> Y = by.matrix(be, n, out);
  be.upload(X.data(), x.data(), x.size());
  LinearW lw{w.data(), b.data(), out, in};
  std::vector<std::uint16_t> w16;  // a bf16 backend's weights are bf16, rounded once as a model binds them
  if (be.weight_format() == WeightFormat::bf16) {
    w16.resize(w.size());
    floats_to_bf16(w.data(), w.size(), w16.data());
    lw.w = nullptr;
    lw.w_bf16 = w16.data();
#if !AFG_BENCH_CUDA
    if (!bf16_rowmajor && bf16_blockable(out, in)) {  // ... and blocked where they fit (model/cpu_bf16.hpp)
      std::vector<std::uint16_t> rows = w16;
      bf16_block_weights(rows.data(), out, in, w16.data());
      lw.w_bf16_blocked = true;
    }
#endif
  }
  std::vector<float> one(1);
  double t_linear = 0, t_library = 0;
  for (auto _ : state) {
    const auto t0 = std::chrono::steady_clock::now();
    be.linear(X, lw, Y);
    be.download(one.data(), Y.data(), 1);  // waits for the GEMM (a device backend enqueues it)
    benchmark::ClobberMemory();
    const auto t1 = std::chrono::steady_clock::now();
    t_linear += std::chrono::duration<double>(t1 - t0).count();
    state.SetIterationTime(std::chrono::duration<double>(t1 - t0).count());
#if !AFG_BENCH_CUDA
    // the CPU backend's memory is host memory: the library reads it in place
    sgemm(library_kernel(), {n, out, in}, backend_as_host(be, X.data()), in, false, w.data(), in, true, backend_as_host(be, Y.data()),
          out, false);
    benchmark::ClobberMemory();
    t_library += std::chrono::duration<double>(std::chrono::steady_clock::now() - t1).count();
#endif
  }
  const double flops = 2.0 * n * in * out * static_cast<double>(state.iterations());
  state.counters["GFLOP/s"] = flops / t_linear * 1e-9;
#if !AFG_BENCH_CUDA
  state.counters["library_GFLOP/s"] = flops / t_library * 1e-9;
  state.counters["vs_library"] = t_library / t_linear;
  state.SetLabel(std::string(device_label(precision)) + (lw.w_bf16_blocked ? " blocked" : "") + ", " +
                 sgemm_kernel_name());
#else
  (void)t_library;
  state.SetLabel(device_label(precision));
#endif
}

void gemm_shapes(benchmark::internal::Benchmark* b) {
  // n x in x out: the decoders' projections and MLP (768 wide), the encoder's qkv, MLP in and out (1024 wide), an odd n
  b->Args({768, 768, 768})->Args({768, 768, 3072})->Args({768, 3072, 768})->Args({768, 1024, 3072})
      ->Args({768, 1024, 4096})->Args({768, 4096, 1024})->Args({769, 768, 3072})
      ->Unit(benchmark::kMillisecond)->UseManualTime();
}

// model/cpu_gemm.hpp's sgemm through one library (lib: GemmLibrary in the order of kGemmLibraries) on op(A) [m, k] ·
// op(B) [k, n], with `threads` threads, threaded by the library (split 0) or split by columns into one-thread calls
// (split 1). Libraries absent from this build report an error and are skipped.
void BM_Sgemm(benchmark::State& state) {
  const int m = static_cast<int>(state.range(0)), n = static_cast<int>(state.range(1)), k = static_cast<int>(state.range(2));
  const bool bt = state.range(3) != 0;
  GemmKernel kernel;
  kernel.library = kGemmLibraries[state.range(4)];
  kernel.threads = static_cast<int>(state.range(5));
  kernel.threading = state.range(6) != 0 ? GemmThreading::split : GemmThreading::library;
  if (!gemm_library_available(kernel.library)) {
    state.SkipWithError((std::string(to_string(kernel.library)) + " is not in this build").c_str());
    return;
  }
  GemmOperands op(m, n, k, bt);
  for (auto _ : state) {
    sgemm(kernel, {m, n, k}, op.A.data(), k, false, op.B.data(), op.ldb, bt, op.C.data(), n, false);
    benchmark::ClobberMemory();
  }
  state.counters["GFLOP/s"] =
      benchmark::Counter(2.0 * m * n * k * static_cast<double>(state.iterations()) * 1e-9, benchmark::Counter::kIsRate);
  state.SetLabel(gemm_library_description(kernel.library));
}

void sgemm_shapes(benchmark::internal::Benchmark* b) {
  b->ArgNames({"m", "n", "k", "bt", "lib", "threads", "split"});
  const int whole_layer[][4] = {
      {768, 3072, 1024, 1},  // encoder qkv: X · Wᵀ
      {768, 4096, 1024, 1},  // encoder fc1
      {768, 1024, 4096, 1},  // encoder fc2
      {768, 768, 768, 1},    // decoder projections
      {768, 3072, 768, 1},   // decoder fc1
  };
  const int per_thread[][4] = {
      {256, 512, 2304, 0},  // DPT 3x3 conv tile: W · col (256 channels, 512 pixels), one per thread
      {140, 768, 64, 1},    // attention block: Q_h · K_hᵀ, one per thread
      {140, 64, 768, 0},    // attention block: P · V_h
  };
  for (int lib = 0; lib < int(std::size(kGemmLibraries)); ++lib) {
    for (const auto& s : whole_layer) {
      b->Args({s[0], s[1], s[2], s[3], lib, 1, 0});
      b->Args({s[0], s[1], s[2], s[3], lib, 2, 0});
      b->Args({s[0], s[1], s[2], s[3], lib, 2, 1});
    }
    for (const auto& s : per_thread) b->Args({s[0], s[1], s[2], s[3], lib, 1, 0});
  }
  b->Unit(benchmark::kMillisecond)->UseRealTime();
}

#if !AFG_BENCH_CUDA
// 2-D convolution at the DPT head's shapes of CUT3R-512 (512x384 input): oneDNN's primitive (method 0) against the
// CPU backend's im2col + GEMM (method 1; for a 1x1, one direct GEMM), on the OpenMP threads, in fp32 (bf16 0) or
// with bf16 weights as --device cpu-bf16 binds them (bf16 1; skipped with the reason on a CPU without AVX512_BF16).
// Which one the backend runs for a shape: onednn_takes (model/cpu_conv.hpp). A method absent from this build reports
// an error.
void BM_Conv(benchmark::State& state) {
  const int in = int(state.range(0)), out = int(state.range(1)), k = int(state.range(2)), h = int(state.range(3)),
            w = int(state.range(4)), stride = int(state.range(5));
  const ConvMethod method = state.range(6) == 0 ? ConvMethod::onednn : ConvMethod::gemm;
  const Precision precision = state.range(7) == 0 ? Precision::fp32 : Precision::bf16;
  if (!conv_method_available(method)) {
    state.SkipWithError((std::string(to_string(method)) + " is not in this build").c_str());
    return;
  }
  if (!backend_usable(state, precision)) return;
  const int pad = k / 2, ho = (h + 2 * pad - k) / stride + 1, wo = (w + 2 * pad - k) / stride + 1;
  std::vector<float> x(std::size_t(in) * h * w), wt(std::size_t(out) * in * k * k), b(static_cast<std::size_t>(out)),
      y(std::size_t(out) * ho * wo);
  for (std::size_t i = 0; i < x.size(); ++i) x[i] = std::sin(0.01f * float(i));
  for (std::size_t i = 0; i < wt.size(); ++i) wt[i] = 0.01f * std::cos(0.1f * float(i));
  ConvW c;
  c.w = wt.data();
  c.b = b.data();
  c.out = out, c.in = in, c.kh = c.kw = k;
  std::vector<std::uint16_t> w16;  // bf16: the weights rounded once, as a model binds them
  if (precision == Precision::bf16) {
    w16.resize(wt.size());
    floats_to_bf16(wt.data(), wt.size(), w16.data());
    c.w = nullptr;
    c.w_bf16 = w16.data();
  }
  const Backend& gemm =
      cpu_backend(ConvMethod::gemm, precision == Precision::bf16 ? CpuPrecision::bf16 : CpuPrecision::fp32);
  auto conv = [&] {
    if (method == ConvMethod::onednn) conv2d_onednn(x.data(), h, w, c, stride, pad, y.data());
    else
      gemm.conv2d(BackendMaps<const float>(host_as_backend(gemm, x.data()), in, h, w), c, stride, pad,
                  BackendMaps<float>(host_as_backend(gemm, y.data()), out, ho, wo));
  };
  conv();  // the primitive and the weights' layout made once
  for (auto _ : state) {
    conv();
    benchmark::ClobberMemory();
  }
  state.counters["GFLOP/s"] = benchmark::Counter(2.0 * out * in * k * k * double(ho) * wo * double(state.iterations()) * 1e-9,
                                                 benchmark::Counter::kIsRate);
  const bool b16 = precision == Precision::bf16;
  state.SetLabel(method == ConvMethod::onednn ? conv2d_onednn_kernel(in, out, k, h, w, stride, pad, true, b16)
                                              : b16 ? "im2col + gemm bf16" : "im2col + gemm");
}

void conv_shapes(benchmark::internal::Benchmark* b) {
  b->ArgNames({"in", "out", "k", "h", "w", "stride", "method", "bf16"});
  const int shapes[][6] = {
      {256, 256, 3, 96, 128, 1},   // refinenet residual units at 1/4 resolution
      {256, 256, 3, 24, 32, 1},    // ... at 1/16
      {768, 768, 3, 24, 32, 2},    // act_3 downsampling
      {256, 128, 3, 192, 256, 1},  // head conv at 1/2
      {128, 128, 3, 384, 512, 1},  // head conv at full resolution
      {256, 256, 1, 96, 128, 1},   // a 1x1 (refinenet out_conv)
      {128, 4, 1, 384, 512, 1},    // the 1x1 output conv (points + confidence)
  };
  for (const auto& s : shapes)
    for (int bf16 = 0; bf16 < 2; ++bf16)
      for (int method = 0; method < 2; ++method) b->Args({s[0], s[1], s[2], s[3], s[4], s[5], method, bf16});
  b->Unit(benchmark::kMillisecond)->UseRealTime();
}
#endif

}  // namespace

BENCHMARK(BM_Sgemm)->Apply(sgemm_shapes);
#if !AFG_BENCH_CUDA
BENCHMARK(BM_Conv)->Apply(conv_shapes);
#endif
BENCHMARK_CAPTURE(BM_Gemm, fp32, Precision::fp32)->Apply(gemm_shapes);
#if AFG_BENCH_CUDA
BENCHMARK_CAPTURE(BM_Gemm, fp16, Precision::fp16)->Apply(gemm_shapes);
BENCHMARK_CAPTURE(BM_Frame, ttt3r_fp32, "ttt3r", Precision::fp32)->Iterations(10)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK_CAPTURE(BM_Frame, afg_pose_fp32, "afg-pose", Precision::fp32)->Iterations(10)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK_CAPTURE(BM_Frame, ttt3r_fp16, "ttt3r", Precision::fp16)->Iterations(10)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK_CAPTURE(BM_Frame, afg_pose_fp16, "afg-pose", Precision::fp16)->Iterations(10)->Unit(benchmark::kMillisecond)->UseRealTime();
#else
BENCHMARK_CAPTURE(BM_Gemm, bf16, Precision::bf16)->Apply(gemm_shapes);
BENCHMARK_CAPTURE(BM_Gemm, bf16_rowmajor, Precision::bf16, true)->Apply(gemm_shapes);  // weights left row-major
BENCHMARK_CAPTURE(BM_Frame, cut3r, "cut3r", Precision::fp32)->Iterations(3)->Unit(benchmark::kSecond)->UseRealTime();
BENCHMARK_CAPTURE(BM_Frame, ttt3r, "ttt3r", Precision::fp32)->Iterations(3)->Unit(benchmark::kSecond)->UseRealTime();
BENCHMARK_CAPTURE(BM_TinyFrame, ttt3r, "ttt3r", Precision::fp32)->Iterations(500)->Unit(benchmark::kMillisecond)->UseRealTime();
// the bf16 twins (--device cpu-bf16), families of their own so that a filter picks one precision
BENCHMARK_CAPTURE(BM_Bf16Frame, cut3r, "cut3r", Precision::bf16)->Iterations(3)->Unit(benchmark::kSecond)->UseRealTime();
BENCHMARK_CAPTURE(BM_Bf16TinyFrame, ttt3r, "ttt3r", Precision::bf16)->Iterations(500)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK_CAPTURE(BM_Bf16Fp32AttentionFrame, cut3r, "cut3r", Precision::bf16_fp32_attention)->Iterations(3)->Unit(benchmark::kSecond)->UseRealTime();
#endif
#if AFG_BENCH_CUDA
BENCHMARK_CAPTURE(BM_TinyFrame, ttt3r, "ttt3r", Precision::fp32)->Iterations(500)->Unit(benchmark::kMillisecond)->UseRealTime();
#endif

BENCHMARK_MAIN();
