// The CUDA backend (model/cuda_backend.hpp) against the CPU backend:
//   memory: allocate zero-fills, upload / copy / download round trip exactly;
//   every op on device buffers (allocated and filled through the backend, results downloaded) against the CPU backend
//   on the same host inputs, seeded (strided rows, accumulate, fp16 RoPE, several query blocks, 1x1 / 3x3 / strided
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
#include <limits>
#include <new>
#include <cstdlib>
#include <algorithm>
#include <fstream>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "../afg/common.hpp"
#include "golden.hpp"
#include "cpu_memory.hpp"
#include "model/cuda_backend.hpp"
#include "model/error.hpp"
#include "model/trace.hpp"

using namespace afg::ref;

namespace {
/// Set by a case that could not run its check (no cuBLAS): the binary then exits 77 (ctest: skipped).
bool g_skipped = false;

const Backend& cpu() { return cpu_backend(); }
// The ops' tensors (model/backend_tensor.hpp): token matrices [rows, cols] with a row stride, channel maps [c, h, w].
using Mat = BackendMatrix<float>;
using CMat = BackendMatrix<const float>;
using Maps = BackendMaps<float>;
using CMaps = BackendMaps<const float>;
/// The op tests run on each GEMM this build has: cuBLAS (AFG_CUDA_CUBLAS) and the built-in kernel.
std::vector<const CudaBackend*> engines() {
  static const CudaBackend automatic(0, CudaGemm::automatic), builtin(0, CudaGemm::builtin);
  if (std::string(automatic.gemm_name()) == "builtin") return {&automatic};
  return {&automatic, &builtin};
}
std::string tag(const CudaBackend* g, const std::string& what) { return what + " [" + g->gemm_name() + "]"; }

/// A device copy of a host vector, through the backend's memory (allocate + upload).
BackendPtr<float> on_device(const CudaBackend* g, BackendBuffer& b, const std::vector<float>& host) {
  BackendPtr<float> d = b.ensure(*g, host.size());
  g->upload(d, host.data(), host.size());
  return d;
}
/// n floats of device memory back on the host.
std::vector<float> on_host(const CudaBackend* g, BackendPtr<const float> d, std::size_t n) {
  std::vector<float> h(n);
  g->download(h.data(), d, n);
  return h;
}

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

TEST_CASE("memory: device buffers, zero fill, upload / copy / download exact") {
  for (const CudaBackend* g : engines()) {
    CHECK_FALSE(g->host_memory());
    const auto x = seeded(1000, 30);
    BackendBuffer a, b;
    BackendPtr<float> da = on_device(g, a, x);
    BackendPtr<float> db = b.ensure(*g, 1200);
    CHECK(on_host(g, db, 1200) == std::vector<float>(1200, 0.0f));
    g->copy(db + 100, da, 1000);
    const auto back = on_host(g, db, 1200);
    CHECK(std::equal(x.begin(), x.end(), back.begin() + 100));
    CHECK(back[99] == 0.0f);
    CHECK(back[1100] == 0.0f);
    BackendPtr<float> grown = a.ensure(*g, 3000);  // grows keeping the contents, zero past them
    const auto gb = on_host(g, grown, 3000);
    CHECK(std::equal(x.begin(), x.end(), gb.begin()));
    CHECK(gb[2999] == 0.0f);
    std::vector<float> scratch;
    const float* view = host_view(*g, grown, 1000, scratch);
    CHECK(view == scratch.data());
    CHECK(std::equal(x.begin(), x.end(), scratch.begin()));
  }
}

TEST_CASE("linear: strided rows, bias, accumulate") {
  for (const CudaBackend* g : engines()) {
    const int n = 77, in = 96, out = 130, ldx = 100, ldy = 140;
    const auto w = seeded(std::size_t(out) * in, 1, 0.1f), b = seeded(out, 2);
    LinearW lw{w.data(), b.data(), out, in};
    const auto x = seeded(std::size_t(n) * ldx, 3);
    BackendBuffer dx, dy;
    BackendPtr<const float> X = on_device(g, dx, x);
    for (bool acc : {false, true}) {
      auto y0 = seeded(std::size_t(n) * ldy, 4);
      BackendPtr<float> Y = on_device(g, dy, y0);
      cpu().linear(CMat(cpu_mem(x.data()), n, in, ldx), lw, Mat(cpu_mem(y0.data()), n, out, ldy), acc);
      g->linear(CMat(X, n, in, ldx), lw, Mat(Y, n, out, ldy), acc);
      expect_close(on_host(g, Y, y0.size()), y0, tag(g, acc ? "linear accumulate" : "linear"));  // padding included
    }
  }
}

TEST_CASE("layernorm, gelu") {
  for (const CudaBackend* g : engines()) {
    const int n = 33, d = 200, ld = 210;
    const auto w = seeded(d, 5), b = seeded(d, 6);
    NormW nw{w.data(), b.data(), d};
    auto x = seeded(std::size_t(n) * ld, 7, 3.0f);
    for (std::size_t i = 0; i < x.size(); ++i) x[i] += 2.0f;  // a mean to subtract
    std::vector<float> y0(std::size_t(n) * ld, 0.0f);
    BackendBuffer dx, dy, dg;
    BackendPtr<const float> X = on_device(g, dx, x);
    BackendPtr<float> Y = on_device(g, dy, y0);
    cpu().layernorm(CMat(cpu_mem(x.data()), n, d, ld), nw, 1e-6f, Mat(cpu_mem(y0.data()), n, d, ld));
    g->layernorm(CMat(X, n, d, ld), nw, 1e-6f, Mat(Y, n, d, ld));
    expect_close(on_host(g, Y, y0.size()), y0, tag(g, "layernorm"));
    auto g0 = seeded(10007, 8, 4.0f);
    BackendPtr<float> G = on_device(g, dg, g0);
    cpu().gelu(cpu_mem(g0.data()), g0.size());
    g->gelu(G, g0.size());
    expect_close(on_host(g, G, g0.size()), g0, tag(g, "gelu"));
  }
}

TEST_CASE("rope2d fp32 and fp16") {
  for (const CudaBackend* g : engines()) {
    const int n = 50, heads = 3, hd = 16, ld = heads * hd + 5;
    std::vector<std::int64_t> pos(std::size_t(2 * n));
    for (int i = 0; i < 2 * n; ++i) pos[std::size_t(i)] = (i * 7) % 23 - 4;
    for (bool fp16 : {false, true}) {
      auto x0 = seeded(std::size_t(n) * ld, 9);
      BackendBuffer dx;
      BackendPtr<float> X = on_device(g, dx, x0);
      cpu().rope2d(Mat(cpu_mem(x0.data()), n, heads * hd, ld), heads, pos.data(), 100.0f, fp16);
      g->rope2d(Mat(X, n, heads * hd, ld), heads, pos.data(), 100.0f, fp16);  // positions: a host array
      expect_close(on_host(g, X, x0.size()), x0, tag(g, fp16 ? "rope2d fp16" : "rope2d"));
    }
    // the device keeps RoPE tables by content: the same positions again (a cached table), then new values in the same
    // host array (a new table), then more distinct arrays than it keeps (eviction) — each call the CPU's
    for (int round = 0; round < 12; ++round) {
      if (round > 0) pos[std::size_t(round % 2 == 0 ? 0 : 2 * n - 1)] += round;  // rounds 1..11: new content
      auto x0 = seeded(std::size_t(n) * ld, 20 + round);
      BackendBuffer dx;
      BackendPtr<float> X = on_device(g, dx, x0);
      for (int again = 0; again < 2; ++again) {  // the second call reuses the table the first uploaded
        cpu().rope2d(Mat(cpu_mem(x0.data()), n, heads * hd, ld), heads, pos.data(), 100.0f, false);
        g->rope2d(Mat(X, n, heads * hd, ld), heads, pos.data(), 100.0f, false);
        expect_close(on_host(g, X, x0.size()), x0, tag(g, "rope2d, tables by content"));
      }
    }
  }
}

TEST_CASE("attention: heads, strided q/k/v/out, nq not a multiple of the block") {
  for (const CudaBackend* g : engines()) {
    const int nq = 300, nk = 41, heads = 4, hd = 8, C = heads * hd, ld = 3 * C;
    const auto qkv = seeded(std::size_t(nq) * ld, 10, 2.0f), kv = seeded(std::size_t(nk) * ld, 11, 2.0f);
    std::vector<float> o0(std::size_t(nq) * (C + 3), 0.5f);
    BackendBuffer dq, dkv, dout;
    BackendPtr<const float> Q = on_device(g, dq, qkv);
    BackendPtr<const float> KV = on_device(g, dkv, kv);
    BackendPtr<float> O = on_device(g, dout, o0);
    const CMat cq(cpu_mem(qkv.data()), nq, C, ld), ckv(cpu_mem(kv.data()), nk, 3 * C, ld);
    cpu().attention(cq, ckv.middle_cols(C, C), ckv.middle_cols(2 * C, C), heads, Mat(cpu_mem(o0.data()), nq, C, C + 3));
    const CMat dkv_m(KV, nk, 3 * C, ld);
    g->attention(CMat(Q, nq, C, ld), dkv_m.middle_cols(C, C), dkv_m.middle_cols(2 * C, C), heads, Mat(O, nq, C, C + 3));
    expect_close(on_host(g, O, o0.size()), o0, tag(g, "attention"));
  }
}

TEST_CASE("conv2d (3x3 pad 1, 1x1, 4x4 stride 4 without bias), conv_transpose2d, upsample2x") {
  for (const CudaBackend* g : engines()) {
    const int in = 6, out = 10, h = 19, w = 23;
    const auto x = seeded(std::size_t(in) * h * w, 12);
    BackendBuffer dx, dy;
    BackendPtr<const float> X = on_device(g, dx, x);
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
      std::vector<float> y0(std::size_t(out) * ho * wo);
      BackendPtr<float> Y = dy.ensure(*g, y0.size());
      cpu().conv2d(CMaps(cpu_mem(x.data()), in, h, w), cw, c.stride, c.pad, Maps(cpu_mem(y0.data()), out, ho, wo));
      g->conv2d(CMaps(X, in, h, w), cw, c.stride, c.pad, Maps(Y, out, ho, wo));
      expect_close(on_host(g, Y, y0.size()), y0, tag(g, c.name));
    }
    for (int k : {2, 4}) {
      const auto wt = seeded(std::size_t(in) * out * k * k, 15, 0.3f), b = seeded(out, 16);
      ConvW cw{wt.data(), b.data(), out, in, k, k};
      std::vector<float> y0(std::size_t(out) * h * k * w * k);
      BackendPtr<float> Y = dy.ensure(*g, y0.size());
      cpu().conv_transpose2d(CMaps(cpu_mem(x.data()), in, h, w), cw, Maps(cpu_mem(y0.data()), out, h * k, w * k));
      g->conv_transpose2d(CMaps(X, in, h, w), cw, Maps(Y, out, h * k, w * k));
      expect_close(on_host(g, Y, y0.size()), y0, tag(g, k == 2 ? "conv_transpose2d k=2" : "conv_transpose2d k=4"));
    }
    std::vector<float> u0(std::size_t(in) * 4 * h * w);
    BackendPtr<float> U = dy.ensure(*g, u0.size());
    cpu().upsample2x(CMaps(cpu_mem(x.data()), in, h, w), Maps(cpu_mem(u0.data()), in, 2 * h, 2 * w));
    g->upsample2x(CMaps(X, in, h, w), Maps(U, in, 2 * h, 2 * w));
    expect_close(on_host(g, U, u0.size()), u0, tag(g, "upsample2x"));
  }
}

/// Checks NMSE <= bound (a reduced-precision GEMM against the fp32 CPU), and prints it.
void expect_nmse(const std::vector<float>& got, const std::vector<float>& want, double bound, const std::string& what);

/// The CUDA backends this build and machine have for the weight cache's cases: each GEMM at fp32, and cuBLAS at
/// fp16 / bf16 (whose GEMM weights are 16-bit copies), each a backend of its own.
struct CacheCase {
  CudaGemm gemm;
  CudaPrecision precision;
  double bound;  // NMSE against the fp32 CPU
};
std::vector<CacheCase> cache_cases() {
  std::vector<CacheCase> c{{CudaGemm::automatic, CudaPrecision::fp32, 1e-7}};
  if (engines().size() > 1) {
    c.push_back({CudaGemm::builtin, CudaPrecision::fp32, 1e-7});
    c.push_back({CudaGemm::automatic, CudaPrecision::fp16, 2e-6});
    c.push_back({CudaGemm::automatic, CudaPrecision::bf16, 1e-4});
  }
  return c;
}

TEST_CASE("weight cache: a weight freed and another placed in its storage gets fresh device copies") {
  // The same storage refilled, equal to the old values at the first, the last and every seventh of the way between
  // (where a cache keyed by address with a staleness probe would look), and a new view placed at the old view's
  // address: the second results must be the second weights', for a Linear, a LayerNorm and a Conv.
  for (const CacheCase& cc : cache_cases()) {
    const CudaBackend g(0, cc.gemm, cc.precision);
    const std::string p = std::string(to_string(cc.precision)) + " [" + g.gemm_name() + "]";
    const int n = 40, in = 64, out = 48, c_in = 4, c_out = 6, h = 9, w = 11;
    std::vector<float> wl = seeded(std::size_t(out) * in, 70, 0.1f), bl = seeded(out, 71);
    std::vector<float> wn = seeded(in, 72), bn = seeded(in, 73);
    std::vector<float> wc = seeded(std::size_t(c_out) * c_in * 9, 74, 0.3f), bc = seeded(c_out, 75);
    const auto x = seeded(std::size_t(n) * in, 76), xc = seeded(std::size_t(c_in) * h * w, 77);
    BackendBuffer dx, dy, dxc, dyc;
    BackendPtr<const float> X = on_device(&g, dx, x), XC = on_device(&g, dxc, xc);
    alignas(LinearW) unsigned char lin_view[sizeof(LinearW)];
    alignas(NormW) unsigned char norm_view[sizeof(NormW)];
    alignas(ConvW) unsigned char conv_view[sizeof(ConvW)];
    const auto refill = [](std::vector<float>& v) {
      const std::size_t count = v.size();
      for (std::size_t i = 0; i < count; ++i) {
        bool probed = false;
        for (std::size_t k = 0; k < 8; ++k) probed = probed || i == (count - 1) * k / 7;
        if (!probed) v[i] = -0.5f * v[i] + 0.01f;
      }
    };
    const std::size_t weights_before = g.weight_bytes();
    for (int round = 0; round < 2; ++round) {
      if (round == 1)
        for (auto* v : {&wl, &bl, &wn, &bn, &wc, &bc}) refill(*v);
      auto* lw = new (lin_view) LinearW{wl.data(), bl.data(), out, in};
      auto* nw = new (norm_view) NormW{wn.data(), bn.data(), in};
      auto* cw = new (conv_view) ConvW{wc.data(), bc.data(), c_out, c_in, 3, 3};
      std::vector<float> yl(std::size_t(n) * out), yn(std::size_t(n) * in), yc(std::size_t(c_out) * h * w);
      cpu().linear(CMat(cpu_mem(x.data()), n, in), *lw, Mat(cpu_mem(yl.data()), n, out));
      cpu().layernorm(CMat(cpu_mem(x.data()), n, in), *nw, 1e-6f, Mat(cpu_mem(yn.data()), n, in));
      cpu().conv2d(CMaps(cpu_mem(xc.data()), c_in, h, w), *cw, 1, 1, Maps(cpu_mem(yc.data()), c_out, h, w));
      for (int again = 0; again < 2; ++again) {  // the second call: the copies made by the first
        BackendPtr<float> Y = dy.ensure(g, yl.size());
        g.linear(CMat(X, n, in), *lw, Mat(Y, n, out));
        expect_nmse(on_host(&g, Y, yl.size()), yl, cc.bound, "linear, round " + std::to_string(round) + " " + p);
        Y = dy.ensure(g, yn.size());
        g.layernorm(CMat(X, n, in), *nw, 1e-6f, Mat(Y, n, in));
        expect_close(on_host(&g, Y, yn.size()), yn, "layernorm, round " + std::to_string(round) + " " + p);
        BackendPtr<float> YC = dyc.ensure(g, yc.size());
        g.conv2d(CMaps(XC, c_in, h, w), *cw, 1, 1, Maps(YC, c_out, h, w));
        expect_nmse(on_host(&g, YC, yc.size()), yc, cc.bound, "conv2d, round " + std::to_string(round) + " " + p);
      }
      // one copy per array: the GEMM weights in 4 or 2 bytes a value, biases and norms in 4
      const std::size_t gemm_bytes = cc.precision == CudaPrecision::fp16 || cc.precision == CudaPrecision::bf16 ? 2 : 4;
      CHECK(g.weight_bytes() - weights_before ==
            (wl.size() + wc.size()) * gemm_bytes + (bl.size() + wn.size() + bn.size() + bc.size()) * 4);
      lw->~LinearW();
      nw->~NormW();
      cw->~ConvW();
      CHECK(g.weight_bytes() == weights_before);  // the views gone: their device copies with them
    }
  }
}

TEST_CASE("weight cache: the backend dies before its weights, and a backend at its address uploads afresh") {
  const int n = 8, in = 32, out = 16;
  std::vector<float> w = seeded(std::size_t(out) * in, 80, 0.1f), b = seeded(out, 81);
  const auto x = seeded(std::size_t(n) * in, 82);
  const LinearW lw{w.data(), b.data(), out, in};  // outlives both backends
  std::vector<float> want(std::size_t(n) * out);
  cpu().linear(CMat(cpu_mem(x.data()), n, in), lw, Mat(cpu_mem(want.data()), n, out));
  alignas(CudaBackend) unsigned char storage[sizeof(CudaBackend)];
  for (int round = 0; round < 2; ++round) {
    auto* g = new (storage) CudaBackend(0);  // round 1: at the first one's address
    {
      BackendBuffer dx, dy;
      BackendPtr<float> Y = dy.ensure(*g, want.size());
      g->linear(CMat(on_device(g, dx, x), n, in), lw, Mat(Y, n, out));
      expect_close(on_host(g, Y, want.size()), want, "linear, backend " + std::to_string(round));
      CHECK(g->weight_bytes() == (w.size() + b.size()) * sizeof(float));
    }
    g->~CudaBackend();  // its device copies freed now; the weight keeps their husks and frees nothing later
    if (round == 0) {
      for (float& v : w) v = -v;  // the weight as the second backend must see it (the first one is gone)
      cpu().linear(CMat(cpu_mem(x.data()), n, in), lw, Mat(cpu_mem(want.data()), n, out));
    }
  }
}

void expect_nmse(const std::vector<float>& got, const std::vector<float>& want, double bound, const std::string& what) {
  REQUIRE(got.size() == want.size());
  const Err e = errors(got.data(), want.data(), got.size());
  std::printf("  %-40s max_abs=%.3e nmse=%.3e (bound %.0e)\n", what.c_str(), e.max_abs, e.nmse, bound);
  CHECK_MESSAGE(e.nmse <= bound, what << ": NMSE " << e.nmse << " > " << bound);
}

TEST_CASE("reduced precisions (tf32, fp16, bf16): linear, attention, conv2d, conv_transpose2d against the CPU") {
  // the built-in GEMM is fp32 only: asking it for another precision is an error, not a silent fp32 run
  CHECK_THROWS_AS(CudaBackend(0, CudaGemm::builtin, CudaPrecision::fp16), ModelError);
  if (std::string(engines().front()->gemm_name()) != "cublas") {
    MESSAGE("no cuBLAS in this build / on this machine: the reduced precisions are not run");
    g_skipped = true;
    return;
  }
  // 16-bit operands, fp32 accumulation: relative rounding 2^-11 (tf32, fp16) or 2^-8 (bf16) per operand
  const struct {
    CudaPrecision p;
    double bound;
  } kCases[] = {{CudaPrecision::tf32, 2e-6}, {CudaPrecision::fp16, 2e-6}, {CudaPrecision::bf16, 1e-4}};
  // (sized, unmeasured, from the operand rounding: NMSE ≈ 2u²/3 per GEMM, u = 2^-11 (tf32, fp16: 1.6e-7) or
  // 2^-8 (bf16: 1e-5); about 10x that)
  for (const auto& c : kCases) {
    const CudaBackend g(0, CudaGemm::automatic, c.p);
    CHECK(g.precision() == c.p);
    const std::string p = to_string(c.p);
    {  // linear, strided, accumulate
      const int n = 77, in = 96, out = 130, ldx = 100, ldy = 140;
      const auto w = seeded(std::size_t(out) * in, 1, 0.1f), b = seeded(out, 2), x = seeded(std::size_t(n) * ldx, 3);
      const LinearW lw{w.data(), b.data(), out, in};
      BackendBuffer dx, dy;
      for (bool acc : {false, true}) {
        auto y0 = seeded(std::size_t(n) * ldy, 4);
        BackendPtr<float> Y = on_device(&g, dy, y0);
        cpu().linear(CMat(cpu_mem(x.data()), n, in, ldx), lw, Mat(cpu_mem(y0.data()), n, out, ldy), acc);
        g.linear(CMat(on_device(&g, dx, x), n, in, ldx), lw, Mat(Y, n, out, ldy), acc);
        expect_nmse(on_host(&g, Y, y0.size()), y0, c.bound, "linear " + p + (acc ? " accumulate" : ""));
      }
    }
    {  // attention: batched GEMMs with a column offset per head
      const int nq = 300, nk = 41, heads = 4, hd = 8, C = heads * hd, ld = 3 * C;
      const auto qkv = seeded(std::size_t(nq) * ld, 10, 2.0f), kv = seeded(std::size_t(nk) * ld, 11, 2.0f);
      std::vector<float> o0(std::size_t(nq) * C);
      BackendBuffer dq, dkv, dout;
      BackendPtr<const float> KV = on_device(&g, dkv, kv);
      BackendPtr<float> O = dout.ensure(g, o0.size());
      const CMat ckv(cpu_mem(kv.data()), nk, 3 * C, ld), dkv_m(KV, nk, 3 * C, ld);
      cpu().attention(CMat(cpu_mem(qkv.data()), nq, C, ld), ckv.middle_cols(C, C), ckv.middle_cols(2 * C, C), heads,
                      Mat(cpu_mem(o0.data()), nq, C));
      g.attention(CMat(on_device(&g, dq, qkv), nq, C, ld), dkv_m.middle_cols(C, C), dkv_m.middle_cols(2 * C, C), heads,
                  Mat(O, nq, C));
      expect_nmse(on_host(&g, O, o0.size()), o0, c.bound, "attention " + p);
    }
    {  // conv2d 3x3 (im2col) and conv_transpose2d: the weight as the A operand (transposed for the latter)
      const int in = 6, out = 10, h = 19, w = 23;
      const auto x = seeded(std::size_t(in) * h * w, 12);
      const auto wt = seeded(std::size_t(out) * in * 9, 13, 0.3f), b = seeded(out, 14);
      const ConvW cw{wt.data(), b.data(), out, in, 3, 3};
      std::vector<float> y0(std::size_t(out) * h * w);
      BackendBuffer dx, dy;
      BackendPtr<const float> X = on_device(&g, dx, x);
      BackendPtr<float> Y = dy.ensure(g, y0.size());
      cpu().conv2d(CMaps(cpu_mem(x.data()), in, h, w), cw, 1, 1, Maps(cpu_mem(y0.data()), out, h, w));
      g.conv2d(CMaps(X, in, h, w), cw, 1, 1, Maps(Y, out, h, w));
      expect_nmse(on_host(&g, Y, y0.size()), y0, c.bound, "conv2d 3x3 " + p);
      const auto wtt = seeded(std::size_t(in) * out * 16, 15, 0.3f);
      const ConvW ct{wtt.data(), b.data(), out, in, 4, 4};
      std::vector<float> t0(std::size_t(out) * h * 4 * w * 4);
      BackendPtr<float> T = dy.ensure(g, t0.size());
      cpu().conv_transpose2d(CMaps(cpu_mem(x.data()), in, h, w), ct, Maps(cpu_mem(t0.data()), out, h * 4, w * 4));
      g.conv_transpose2d(CMaps(X, in, h, w), ct, Maps(T, out, h * 4, w * 4));
      expect_nmse(on_host(&g, T, t0.size()), t0, c.bound, "conv_transpose2d 4x4 " + p);
    }
  }
}

TEST_CASE("all_finite and gated_update (S in device memory) against the CPU backend") {
  const CudaBackend* g = engines().front();
  const int rows = 77, cols = 96;
  const auto S = seeded(std::size_t(rows) * cols, 60), S_hat = seeded(std::size_t(rows) * cols, 61);
  std::vector<float> G(rows);
  for (int j = 0; j < rows; ++j) G[j] = j % 7 == 0 ? 0.0f : j % 5 == 0 ? 1.0f : 0.1f + 0.8f * float(j) / rows;
  BackendBuffer bs, bh;
  BackendPtr<float> dS = on_device(g, bs, S);
  BackendPtr<const float> dH = on_device(g, bh, S_hat);
  CHECK(g->all_finite(Mat(dS, rows, cols), CMat(dH, rows, cols)));
  auto bad = S_hat;
  bad[1234] = std::numeric_limits<float>::quiet_NaN();
  BackendBuffer bb;
  CHECK_FALSE(g->all_finite(Mat(dS, rows, cols), Mat(on_device(g, bb, bad), rows, cols)));
  bad[1234] = -std::numeric_limits<float>::infinity();
  CHECK_FALSE(g->all_finite(Mat(on_device(g, bb, bad), rows, cols), CMat(dH, rows, cols)));
  auto want = S;
  const afg::UpdateNorms cn =
      cpu().gated_update(Mat(cpu_mem(want.data()), rows, cols), CMat(cpu_mem(S_hat.data()), rows, cols), G.data());
  const afg::UpdateNorms dn =
      g->gated_update(Mat(dS, rows, cols), CMat(dH, rows, cols), G.data());  // G: host memory, as the rule forms it
  expect_close(on_host(g, dS, want.size()), want, "gated_update");
  CHECK(dn.squared == doctest::Approx(cn.squared).epsilon(1e-6));
  CHECK(dn.per_token_sum == doctest::Approx(cn.per_token_sum).epsilon(1e-6));
  const auto after = on_host(g, dS, want.size());
  for (int c = 0; c < cols; ++c) CHECK(after[std::size_t(7) * cols + c] == S[std::size_t(7) * cols + c]);  // G = 0
  for (int c = 0; c < cols; ++c) CHECK(after[std::size_t(5) * cols + c] == S_hat[std::size_t(5) * cols + c]);  // G = 1
}

TEST_CASE("attention_mean: the mean-key β sums of two layers, strided q / k, against the CPU backend") {
  const CudaBackend* g = engines().front();
  const int n = 37, m = 29, heads = 4, hd = 12, cols = heads * hd, ldq = 53, ldk = 50;
  std::vector<double> want(n), got(n);
  BackendBuffer bq, bk, bx;
  BackendPtr<double> X = backend_doubles(bx, *g, n);
  for (int layer = 0; layer < 2; ++layer) {
    const auto q = seeded(std::size_t(n) * ldq, 40 + layer), k = seeded(std::size_t(m) * ldk, 50 + layer);
    cpu().attention_mean(CMat(cpu_mem(q.data()), n, cols, ldq), CMat(cpu_mem(k.data()), m, cols, ldk), hd,
                         cpu_mem(want.data()), layer > 0);
    g->attention_mean(CMat(on_device(g, bq, q), n, cols, ldq), CMat(on_device(g, bk, k), m, cols, ldk), hd, X,
                      layer > 0);
  }
  download_doubles(*g, got.data(), X, std::size_t(n));
  // the device sums in double, the CPU multiplies in float lanes: equal to float rounding
  double worst = 0;
  for (int j = 0; j < n; ++j) {
    CHECK(got[j] == doctest::Approx(want[j]).epsilon(1e-6).scale(1.0));
    worst = std::max(worst, std::abs(got[j] - want[j]));
  }
  std::printf("  %-40s max_abs=%.3e\n", "attention_mean (2 layers)", worst);
}

TEST_CASE("element ops: add, add_row, column_mean (bitwise), silu, modulate, relu, transpose, crop, unpatchify") {
  const CudaBackend* g = engines().front();  // no GEMM in these ops
  const int rows = 37, cols = 50, ld = 53;
  const auto x = seeded(std::size_t(rows) * ld, 20, 2.0f), y = seeded(std::size_t(rows) * ld, 21, 2.0f);
  const auto v = seeded(cols, 22), v2 = seeded(cols, 23);
  BackendBuffer bx, by, bv, bv2, bo;
  {
    auto want = x;
    BackendPtr<float> X = on_device(g, bx, x);
    cpu().add(cpu_mem(want.data()), cpu_mem(y.data()), want.size());
    g->add(X, on_device(g, by, y), want.size());
    CHECK(on_host(g, X, want.size()) == want);  // one float addition per element: exact
  }
  {
    auto want = x;
    BackendPtr<float> X = on_device(g, bx, x);
    cpu().add_row(Mat(cpu_mem(want.data()), rows, cols, ld), cpu_mem(v.data()));
    g->add_row(Mat(X, rows, cols, ld), on_device(g, bv, v));
    CHECK(on_host(g, X, want.size()) == want);
  }
  {
    std::vector<float> want(cols);
    cpu().column_mean(CMat(cpu_mem(x.data()), rows, cols, ld), cpu_mem(want.data()));
    BackendPtr<float> M = bo.ensure(*g, cols);
    g->column_mean(CMat(on_device(g, bx, x), rows, cols, ld), M);
    CHECK(on_host(g, M, cols) == want);  // the same double sum in the same order
  }
  {
    std::vector<float> want(x.size());
    cpu().silu(cpu_mem(x.data()), cpu_mem(want.data()), x.size());
    BackendPtr<float> S = bo.ensure(*g, x.size());
    g->silu(on_device(g, bx, x), S, x.size());
    expect_close(on_host(g, S, x.size()), want, "silu");
  }
  {
    auto want = x;
    BackendPtr<float> X = on_device(g, bx, x);
    cpu().modulate(Mat(cpu_mem(want.data()), rows, cols, ld), cpu_mem(v.data()), cpu_mem(v2.data()));
    g->modulate(Mat(X, rows, cols, ld), on_device(g, bv, v), on_device(g, bv2, v2));
    CHECK(on_host(g, X, want.size()) == want);  // unfused multiply and add, as the CPU
  }
  {
    std::vector<float> want(x.size());
    cpu().relu(cpu_mem(x.data()), cpu_mem(want.data()), x.size());
    BackendPtr<float> R = bo.ensure(*g, x.size());
    g->relu(on_device(g, bx, x), R, x.size());
    CHECK(on_host(g, R, x.size()) == want);
  }
  {
    std::vector<float> want(std::size_t(rows) * cols);
    cpu().transpose(CMat(cpu_mem(x.data()), rows, cols, ld), Mat(cpu_mem(want.data()), cols, rows));
    BackendPtr<float> T = bo.ensure(*g, want.size());
    g->transpose(CMat(on_device(g, bx, x), rows, cols, ld), Mat(T, cols, rows));
    CHECK(on_host(g, T, want.size()) == want);
  }
  {
    const int c = 3, h = 11, w = 13, ho = 7, wo = 12;
    const auto m = seeded(std::size_t(c) * h * w, 24);
    std::vector<float> want(std::size_t(c) * ho * wo);
    cpu().crop(CMaps(cpu_mem(m.data()), c, h, w), Maps(cpu_mem(want.data()), c, ho, wo));
    BackendPtr<float> C = bo.ensure(*g, want.size());
    g->crop(CMaps(on_device(g, bx, m), c, h, w), Maps(C, c, ho, wo));
    CHECK(on_host(g, C, want.size()) == want);
  }
  {
    const int gh = 3, gw = 5, c = 4, p = 4;
    const auto t = seeded(std::size_t(gh) * gw * c * p * p, 25);
    std::vector<float> want(t.size());
    cpu().unpatchify(CMat(cpu_mem(t.data()), gh * gw, c * p * p), p, Maps(cpu_mem(want.data()), c, gh * p, gw * p));
    BackendPtr<float> U = bo.ensure(*g, want.size());
    g->unpatchify(CMat(on_device(g, bx, t), gh * gw, c * p * p), p, Maps(U, c, gh * p, gw * p));
    CHECK(on_host(g, U, want.size()) == want);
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

/// Every rule's trace with the GEMMs in `precision` (a backend of its own) against the fp32 CPU trace: NMSE per
/// tensor <= bound; prints the worst.
void golden_set_reduced(const std::string& set, CudaPrecision precision, double bound) {
  if (std::string(engines().front()->gemm_name()) != "cublas") {
    MESSAGE("no cuBLAS: " << to_string(precision) << " not run");
    g_skipped = true;
    return;
  }
  const std::string dir = golden_dir(set);
  const CudaBackend g(0, CudaGemm::automatic, precision);
  const auto on_cpu = Model::load(dir, cpu_backend());
  const auto on_gpu = Model::load(dir, g);
  const SafeTensors inputs = SafeTensors::open(dir + "/inputs.safetensors");
  std::ifstream f(dir + "/rules.json");
  REQUIRE(f.good());
  const auto rules = nlohmann::json::parse(f);
  double worst = 0;
  std::string worst_name;
  for (auto it = rules.begin(); it != rules.end(); ++it) {
    TraceOptions opt;
    opt.rule = it.value().get<std::string>();
    const auto a = SafeTensors::from_bytes(run_trace(on_gpu, inputs, opt).to_bytes(), "cuda trace");
    const auto b = SafeTensors::from_bytes(run_trace(on_cpu, inputs, opt).to_bytes(), "cpu trace");
    for (const auto& name : b.names()) {
      if (b.info(name).dtype == DType::I64) continue;
      INFO(set << " " << to_string(precision) << " rule " << opt.rule << " tensor " << name);
      REQUIRE(a.contains(name));
      const auto x = a.f32(name), y = b.f32(name);
      REQUIRE(x.numel() == y.numel());
      const Err e = errors(x.data, y.data, static_cast<std::size_t>(y.numel()));
      CHECK_MESSAGE(e.nmse <= bound, name << ": NMSE (cuda " << to_string(precision) << " vs cpu fp32) " << e.nmse);
      if (e.nmse > worst) worst = e.nmse, worst_name = opt.rule + " " + name;
    }
  }
  std::printf("  %-14s %s: worst NMSE vs the fp32 CPU %.3e (%s), bound %.0e\n", set.c_str(), to_string(precision),
              worst, worst_name.c_str(), bound);
}
}  // namespace

TEST_CASE("golden sets with fp16 GEMMs: every traced tensor near the fp32 CPU trace") {
  // 1e-4: below the NMSE of a constant β (7.3e-4 on golden_linear) and of a frame-mean gate (6.3e-4), so either
  // fails; fp16 operand rounding alone is ~1e-7 per GEMM (unmeasured on a GPU: size to 3x the worst once run)
  golden_set_reduced("golden_linear", CudaPrecision::fp16, 1e-4);
  golden_set_reduced("golden_dpt", CudaPrecision::fp16, 1e-4);
}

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
  const int rc = ctx.run();
  if (rc == 0 && g_skipped) {
    std::printf("the reduced-precision cases need cuBLAS: skipped (every other case passed)\n");
    return 77;
  }
  return rc;
}
