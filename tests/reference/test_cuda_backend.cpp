// The CUDA backend (model/cuda_backend.hpp) against the CPU backend:
//   every op on seeded inputs (strided rows, accumulate, fp16 RoPE, several query blocks, 1x1 / 3x3 / strided
//   convolutions, with and without bias), max |error| and NMSE = Σ(cuda − cpu)² / Σ cpu² <= 1e-7 per tensor;
//   the golden tiny models (golden_linear, golden_dpt), every rule of rules.json: each tensor of the CUDA trace
//   against the CPU trace (NMSE <= 1e-7) and each core tensor against the golden trace with the CPU parity tolerance
//   max |a − b| <= 1e-4 · max(1, max |b|).
// Exits 77 (ctest: skipped) with a message when no CUDA device is present.
#define DOCTEST_CONFIG_IMPLEMENT
#include <doctest/doctest.h>

#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "../afg/common.hpp"
#include "golden.hpp"
#include "model/cuda_backend.hpp"
#include "model/trace.hpp"

using namespace afg::ref;

namespace {

const Backend& cpu() { return cpu_backend(); }
/// The op tests run on each GEMM this build has: cuBLAS (AFG_CUDA_CUBLAS) and the built-in kernel.
std::vector<const CudaBackend*> engines() {
  static const CudaBackend automatic(0, CudaGemm::automatic), builtin(0, CudaGemm::builtin);
  if (std::string(automatic.gemm_name()) == "builtin") return {&automatic};
  return {&automatic, &builtin};
}
std::string tag(const CudaBackend* g, const std::string& what) { return what + " [" + g->gemm_name() + "]"; }

std::vector<float> seeded(std::size_t n, std::uint64_t seed, float scale = 1.0f) {
  return afg_test::noise_as<float>(n, seed, scale);
}

struct Err {
  double max_abs = 0, nmse = 0, max_ref = 0;
};
Err errors(const float* got, const float* want, std::size_t n) {
  double se = 0, sr = 0;
  Err e;
  for (std::size_t i = 0; i < n; ++i) {
    const double d = static_cast<double>(got[i]) - static_cast<double>(want[i]);
    e.max_abs = std::max(e.max_abs, std::isnan(d) ? INFINITY : std::fabs(d));
    e.max_ref = std::max(e.max_ref, std::fabs(static_cast<double>(want[i])));
    se += d * d;
    sr += static_cast<double>(want[i]) * want[i];
  }
  e.nmse = sr > 0 ? se / sr : se;
  return e;
}
/// Checks NMSE <= 1e-7 and max |error| <= 1e-4 · max(1, max |want|), and prints both.
void expect_close(const std::vector<float>& got, const std::vector<float>& want, const std::string& what) {
  REQUIRE(got.size() == want.size());
  const Err e = errors(got.data(), want.data(), got.size());
  std::printf("  %-40s max_abs=%.3e nmse=%.3e\n", what.c_str(), e.max_abs, e.nmse);
  CHECK_MESSAGE(e.nmse <= 1e-7, what << ": NMSE " << e.nmse << " > 1e-7");
  CHECK_MESSAGE(e.max_abs <= 1e-4 * std::max(1.0, e.max_ref), what << ": max |error| " << e.max_abs);
}

}  // namespace

TEST_CASE("linear: strided rows, bias, accumulate") {
  for (const CudaBackend* g : engines()) {
    g->clear_weight_cache();  // the previous case's weights are freed: their addresses may come back
    const int n = 77, in = 96, out = 130, ldx = 100, ldy = 140;
    const auto w = seeded(std::size_t(out) * in, 1, 0.1f), b = seeded(out, 2);
    LinearW lw{w.data(), b.data(), out, in};
    const auto x = seeded(std::size_t(n) * ldx, 3);
    for (bool acc : {false, true}) {
      auto y0 = seeded(std::size_t(n) * ldy, 4), y1 = y0;
      cpu().linear(x.data(), n, ldx, lw, y0.data(), ldy, acc);
      g->linear(x.data(), n, ldx, lw, y1.data(), ldy, acc);
      expect_close(y1, y0, tag(g, acc ? "linear accumulate" : "linear"));  // padding columns included: must stay equal
    }
  }
}

TEST_CASE("layernorm, gelu") {
  for (const CudaBackend* g : engines()) {
    g->clear_weight_cache();  // the previous case's weights are freed: their addresses may come back
    const int n = 33, d = 200, ld = 210;
    const auto w = seeded(d, 5), b = seeded(d, 6);
    NormW nw{w.data(), b.data(), d};
    auto x = seeded(std::size_t(n) * ld, 7, 3.0f);
    for (std::size_t i = 0; i < x.size(); ++i) x[i] += 2.0f;  // a mean to subtract
    std::vector<float> y0(std::size_t(n) * ld, 0.0f), y1 = y0;
    cpu().layernorm(x.data(), n, ld, nw, 1e-6f, y0.data(), ld);
    g->layernorm(x.data(), n, ld, nw, 1e-6f, y1.data(), ld);
    expect_close(y1, y0, tag(g, "layernorm"));
    auto g0 = seeded(10007, 8, 4.0f), g1 = g0;
    cpu().gelu(g0.data(), g0.size());
    g->gelu(g1.data(), g1.size());
    expect_close(g1, g0, tag(g, "gelu"));
  }
}

TEST_CASE("rope2d fp32 and fp16") {
  for (const CudaBackend* g : engines()) {
    g->clear_weight_cache();  // the previous case's weights are freed: their addresses may come back
    const int n = 50, heads = 3, hd = 16, ld = heads * hd + 5;
    std::vector<std::int64_t> pos(std::size_t(2 * n));
    for (int i = 0; i < 2 * n; ++i) pos[std::size_t(i)] = (i * 7) % 23 - 4;
    for (bool fp16 : {false, true}) {
      auto x0 = seeded(std::size_t(n) * ld, 9), x1 = x0;
      cpu().rope2d(x0.data(), n, ld, heads, hd, pos.data(), 100.0f, fp16);
      g->rope2d(x1.data(), n, ld, heads, hd, pos.data(), 100.0f, fp16);
      expect_close(x1, x0, tag(g, fp16 ? "rope2d fp16" : "rope2d"));
    }
  }
}

TEST_CASE("attention: heads, strided q/k/v/out, nq not a multiple of the block") {
  for (const CudaBackend* g : engines()) {
    g->clear_weight_cache();  // the previous case's weights are freed: their addresses may come back
    const int nq = 300, nk = 41, heads = 4, hd = 8, C = heads * hd, ld = 3 * C;
    const auto qkv = seeded(std::size_t(nq) * ld, 10, 2.0f), kv = seeded(std::size_t(nk) * ld, 11, 2.0f);
    std::vector<float> o0(std::size_t(nq) * (C + 3), 0.5f), o1 = o0;
    cpu().attention(qkv.data(), ld, kv.data() + C, ld, kv.data() + 2 * C, ld, nq, nk, heads, hd, o0.data(), C + 3);
    g->attention(qkv.data(), ld, kv.data() + C, ld, kv.data() + 2 * C, ld, nq, nk, heads, hd, o1.data(), C + 3);
    expect_close(o1, o0, tag(g, "attention"));
  }
}

TEST_CASE("conv2d (3x3 pad 1, 1x1, 4x4 stride 4 without bias), conv_transpose2d, upsample2x") {
  for (const CudaBackend* g : engines()) {
    g->clear_weight_cache();  // the previous case's weights are freed: their addresses may come back
    const int in = 6, out = 10, h = 19, w = 23;
    const auto x = seeded(std::size_t(in) * h * w, 12);
    struct Case {
      int k, stride, pad;
      bool bias;
      const char* name;
    };
    for (const Case& c : {Case{3, 1, 1, true, "conv2d 3x3"}, Case{1, 1, 0, true, "conv2d 1x1"},
                          Case{4, 4, 0, false, "conv2d 4x4/4 no bias"}, Case{3, 2, 1, true, "conv2d 3x3/2"}}) {
      const auto wt = seeded(std::size_t(out) * in * c.k * c.k, 13, 0.3f), b = seeded(out, 14);
      ConvW cw{wt.data(), c.bias ? b.data() : nullptr, out, in, c.k, c.k};
      const int ho = (h + 2 * c.pad - c.k) / c.stride + 1, wo = (w + 2 * c.pad - c.k) / c.stride + 1;
      std::vector<float> y0(std::size_t(out) * ho * wo), y1(y0.size());
      cpu().conv2d(x.data(), h, w, cw, c.stride, c.pad, y0.data());
      g->conv2d(x.data(), h, w, cw, c.stride, c.pad, y1.data());
      expect_close(y1, y0, tag(g, c.name));
    }
    for (int k : {2, 4}) {
      const auto wt = seeded(std::size_t(in) * out * k * k, 15, 0.3f), b = seeded(out, 16);
      ConvW cw{wt.data(), b.data(), out, in, k, k};
      std::vector<float> y0(std::size_t(out) * h * k * w * k), y1(y0.size());
      cpu().conv_transpose2d(x.data(), h, w, cw, y0.data());
      g->conv_transpose2d(x.data(), h, w, cw, y1.data());
      expect_close(y1, y0, tag(g, k == 2 ? "conv_transpose2d k=2" : "conv_transpose2d k=4"));
    }
    std::vector<float> u0(std::size_t(in) * 4 * h * w), u1(u0.size());
    cpu().upsample2x(x.data(), in, h, w, u0.data());
    g->upsample2x(x.data(), in, h, w, u1.data());
    expect_close(u1, u0, tag(g, "upsample2x"));
  }
}

namespace {
bool is_core(const std::string& name) {  // as test_parity.cpp
  if (name.rfind("init.", 0) == 0) return true;
  const auto dot = name.find('.');
  if (name.rfind("frame", 0) != 0 || dot == std::string::npos) return false;
  const std::string t = name.substr(dot + 1);
  for (const char* c : {"feat", "pos", "g", "pose_in", "pose_out", "state_new", "beta", "gate", "state_after",
                        "mem_after", "pose_raw", "alpha"})
    if (t == c) return true;
  return t.rfind("out.", 0) == 0;
}

/// The golden set's folder: $AFG_TEST_DATA_DIR/<set> when set (a build run elsewhere, e.g. by scripts/gpu-check),
/// else the source tree's tests/data.
std::string golden_dir(const std::string& set) {
  const char* env = std::getenv("AFG_TEST_DATA_DIR");
  return env && *env ? std::string(env) + "/" + set : afg::test::golden_dir(set);
}

void golden_set(const std::string& set) {
  const std::string dir = golden_dir(set);
  const auto on_cpu = Model::load(dir, cpu_backend());
  static_cast<const CudaBackend&>(cuda_backend()).clear_weight_cache();  // the other set's weights are freed
  const auto on_gpu = Model::load(dir, cuda_backend());
  const SafeTensors inputs = SafeTensors::open(dir + "/inputs.safetensors");
  std::ifstream f(dir + "/rules.json");
  REQUIRE(f.good());
  const auto rules = nlohmann::json::parse(f);
  double worst_nmse = 0, worst_gold = 0;
  int tensors = 0;
  for (auto it = rules.begin(); it != rules.end(); ++it) {
    TraceOptions opt;
    opt.rule = it.value().get<std::string>();
    const auto a = SafeTensors::from_bytes(run_trace(on_gpu, inputs, opt).to_bytes(), "cuda trace");
    const auto b = SafeTensors::from_bytes(run_trace(on_cpu, inputs, opt).to_bytes(), "cpu trace");
    const SafeTensors gold = SafeTensors::open(dir + "/trace_" + it.key() + ".safetensors");
    for (const auto& name : b.names()) {
      INFO(set << " rule " << opt.rule << " tensor " << name);
      REQUIRE(a.contains(name));
      if (b.info(name).dtype == DType::I64) {
        CHECK(a.i64(name) == b.i64(name));
        continue;
      }
      const auto x = a.f32(name), y = b.f32(name);
      REQUIRE(x.numel() == y.numel());
      const Err e = errors(x.data, y.data, static_cast<std::size_t>(y.numel()));
      CHECK_MESSAGE(e.nmse <= 1e-7, name << ": NMSE (cuda vs cpu) " << e.nmse);
      worst_nmse = std::max(worst_nmse, e.nmse);
      ++tensors;
      if (is_core(name) && gold.contains(name) && gold.info(name).dtype != DType::I64) {
        const auto g = gold.f32(name);
        const auto d = afg::test::compare(x.data, g.data, static_cast<std::size_t>(g.numel()));
        CHECK_MESSAGE(d.ok(1e-4), name << ": max |cuda - golden| " << d.max_abs << " > " << d.bound(1e-4));
        worst_gold = std::max(worst_gold, d.max_abs / std::max(1.0, d.max_ref));
      }
    }
  }
  CHECK(tensors > 0);
  std::printf("  %-14s %d tensors: worst NMSE cuda vs cpu %.3e, worst max|cuda-golden|/max(1,max|golden|) %.3e\n",
              set.c_str(), tensors, worst_nmse, worst_gold);
}
}  // namespace

TEST_CASE("golden_linear through the CUDA backend") { golden_set("golden_linear"); }
TEST_CASE("golden_dpt through the CUDA backend") { golden_set("golden_dpt"); }

int main(int argc, char** argv) {
  if (!cuda_device_available()) {
    std::printf("no CUDA device (or a driver older than the CUDA runtime): skipped\n");
    return 77;
  }
  std::printf("CUDA backend, golden sets on GEMM: %s\n", static_cast<const CudaBackend&>(cuda_backend()).gemm_name());
  doctest::Context ctx;
  ctx.applyCommandLine(argc, argv);
  return ctx.run();
}
