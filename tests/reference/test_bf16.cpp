// The bf16 CPU mode (--device cpu-bf16, model/cpu_bf16.hpp): its ops against double sums of the bf16-rounded operands,
// its weights (rounded once, no fp32 copy), and its per-tensor error against the fp32 run of both golden models
// (bounds ~3x the worst measured, bench/results/<cpu>/bf16_accuracy.md). Exit 77 (ctest SKIP) on a CPU or build
// without bf16 arithmetic. With AFG_EXPECT_NO_BF16=1 (ctest runs it so under ONEDNN_MAX_CPU_ISA=AVX2) it checks the
// refusal instead: one line naming AVX512_BF16.
#define DOCTEST_CONFIG_IMPLEMENT
#include <doctest/doctest.h>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <map>
#include <string>
#include <utility>
#include <vector>

#include "cpu_memory.hpp"
#include "golden.hpp"
#include "model/cpu_backend.hpp"
#include "model/cpu_bf16.hpp"
#include "model/error.hpp"
#include "model/fp16.hpp"
#include "model/frame_diff.hpp"
#include "model/trace.hpp"

using namespace afg::ref;

namespace {

bool expect_refusal() {
  const char* e = std::getenv("AFG_EXPECT_NO_BF16");
  return e != nullptr && std::string(e) == "1";
}

float r16(float x) { return bf16_bits_to_float(float_to_bf16_bits(x)); }

// |y - Σ bf16(a)·bf16(b)| within fp32 summation error, and the unrounded sum measurably elsewhere (bf16 was used)
struct SumCheck {
  double worst_rounded = 0, worst_exact = 0;
  void add(float y, double rounded_sum, double exact_sum, double magnitude) {
    worst_rounded = std::max(worst_rounded, std::abs(double(y) - rounded_sum) / (magnitude + 1e-30));
    worst_exact = std::max(worst_exact, std::abs(double(y) - exact_sum) / (magnitude + 1e-30));
  }
  void check() const {
    CHECK(worst_rounded <= 1e-6);  // fp32 sums of exact bf16 products
    CHECK(worst_exact >= 1e-4);    // bf16 rounding (2^-9 relative) shows against the fp32 operands
  }
};

}  // namespace

TEST_CASE("bf16: round to nearest even, as torch's .to(bfloat16)") {
  CHECK(float_to_bf16_bits(1.0f) == 0x3f80);
  CHECK(float_to_bf16_bits(1.0f + 1.0f / 256) == 0x3f80);    // a tie: to even (down)
  CHECK(float_to_bf16_bits(1.0f + 3.0f / 256) == 0x3f82);    // a tie: to even (up)
  CHECK(float_to_bf16_bits(1.0f + 1.5f / 256) == 0x3f81);    // above the tie: up
  CHECK(float_to_bf16_bits(-2.0f) == 0xc000);
  CHECK(std::isnan(bf16_bits_to_float(float_to_bf16_bits(std::nanf("")))));
  CHECK(std::isinf(bf16_bits_to_float(float_to_bf16_bits(3.4e38f))));  // rounds past the largest bf16
}

TEST_CASE("bf16: linear is fp32 sums of bf16 products, with the bias and accumulate") {
  const Backend& be = cpu_bf16_backend();
  const int n = 37, in = 300, out = 29;
  std::vector<float> x(std::size_t(n) * in), w(std::size_t(out) * in), b(out), y(std::size_t(n) * out, 0.5f);
  for (std::size_t i = 0; i < x.size(); ++i) x[i] = std::sin(0.37f * float(i) + 0.1f);
  for (std::size_t i = 0; i < w.size(); ++i) w[i] = std::cos(0.91f * float(i));
  for (int o = 0; o < out; ++o) b[std::size_t(o)] = 0.01f * float(o);
  for (bool accumulate : {false, true}) {
    std::vector<float> yy = y;
    be.linear(cpu_matrix(x.data(), n, in), LinearW{w.data(), b.data(), out, in}, cpu_matrix(yy.data(), n, out), accumulate);
    SumCheck c;
    for (int i = 0; i < n; ++i)
      for (int o = 0; o < out; ++o) {
        double rs = b[std::size_t(o)] + (accumulate ? 0.5 : 0.0), es = rs, mag = std::abs(rs);
        for (int k = 0; k < in; ++k) {
          const float xv = x[std::size_t(i) * in + k], wv = w[std::size_t(o) * in + k];
          rs += double(r16(xv)) * double(r16(wv));
          es += double(xv) * double(wv);
          mag += std::abs(double(xv) * double(wv));
        }
        c.add(yy[std::size_t(i) * out + o], rs, es, mag);
      }
    INFO("accumulate " << accumulate);
    c.check();
  }
}

TEST_CASE("bf16: attention's products are bf16 x bf16 with fp32 sums; bf16_fp32_attention keeps them fp32") {
  const int nq = 9, nk = 13, heads = 2, C = 64, hd = C / heads;
  std::vector<float> q(std::size_t(nq) * C), k(std::size_t(nk) * C), v(std::size_t(nk) * C);
  for (std::size_t i = 0; i < q.size(); ++i) q[i] = std::sin(0.41f * float(i) + 0.2f);
  for (std::size_t i = 0; i < k.size(); ++i) k[i] = std::cos(0.53f * float(i));
  for (std::size_t i = 0; i < v.size(); ++i) v[i] = std::sin(0.23f * float(i) + 1.0f);
  // reference: softmax of the double sums of (rounded or exact) products, then P·V with (rounded or exact) P and V
  auto reference = [&](bool rounded) {
    auto r = [&](float x) { return rounded ? double(r16(x)) : double(x); };
    std::vector<double> o(std::size_t(nq) * C);
    for (int h = 0; h < heads; ++h)
      for (int i = 0; i < nq; ++i) {
        std::vector<double> p(nk);
        double m = -1e300, sum = 0;
        for (int j = 0; j < nk; ++j) {
          double s = 0;
          for (int d = 0; d < hd; ++d) s += r(q[std::size_t(i) * C + h * hd + d]) * r(k[std::size_t(j) * C + h * hd + d]);
          p[j] = s / std::sqrt(double(hd));
          m = std::max(m, p[j]);
        }
        for (int j = 0; j < nk; ++j) sum += (p[j] = std::exp(p[j] - m));
        for (int j = 0; j < nk; ++j) p[j] = r(float(p[j] / sum));
        for (int d = 0; d < hd; ++d) {
          double acc = 0;
          for (int j = 0; j < nk; ++j) acc += p[j] * r(v[std::size_t(j) * C + h * hd + d]);
          o[std::size_t(i) * C + h * hd + d] = acc;
        }
      }
    return o;
  };
  const std::vector<double> rounded = reference(true), exact = reference(false);
  for (CpuPrecision precision : {CpuPrecision::bf16, CpuPrecision::bf16_fp32_attention}) {
    INFO(std::string(to_string(precision)));
    std::vector<float> out(std::size_t(nq) * C, std::nanf(""));
    cpu_backend(default_conv_method(), precision)
        .attention(cpu_matrix(q.data(), nq, C), cpu_matrix(k.data(), nk, C), cpu_matrix(v.data(), nk, C), heads,
                   cpu_matrix(out.data(), nq, C));
    double to_rounded = 0, to_exact = 0;
    for (std::size_t i = 0; i < out.size(); ++i) {
      to_rounded = std::max(to_rounded, std::abs(double(out[i]) - rounded[i]));
      to_exact = std::max(to_exact, std::abs(double(out[i]) - exact[i]));
    }
    MESSAGE(std::string(to_string(precision)) << ": max |out - rounded| " << to_rounded << ", max |out - exact| " << to_exact);
    if (precision == CpuPrecision::bf16) {
      // measured 2e-8 and 1.7e-3 (Zen 5); P's rounding to bf16 may fall the other way where the fp32 and the double
      // softmax straddle a bf16 step: one such p moves an output by about 2^-9 · p · v, a few 1e-4
      CHECK(to_rounded <= 5e-4);
      CHECK(to_exact >= 5e-4);  // bf16 rounding (2^-9 relative) shows against the fp32 operands
    } else {
      CHECK(to_exact <= 1e-5);
    }
  }
}

TEST_CASE("bf16: a Linear with blocked weights gives the row-major weights' result, also for a block of its rows") {
  const Backend& be = cpu_bf16_backend();
  const int n = 21, in = 96, out = 192;
  std::vector<float> x(std::size_t(n) * in), w(std::size_t(out) * in), b(out);
  for (std::size_t i = 0; i < x.size(); ++i) x[i] = std::sin(0.29f * float(i) + 0.3f);
  for (std::size_t i = 0; i < w.size(); ++i) w[i] = std::cos(0.77f * float(i));
  for (int o = 0; o < out; ++o) b[std::size_t(o)] = 0.02f * float(o);
  std::vector<std::uint16_t> w16(w.size()), blocked(w.size());
  floats_to_bf16(w.data(), w.size(), w16.data());
  REQUIRE(bf16_blockable(out, in));
  bf16_block_weights(w16.data(), out, in, blocked.data());
  CHECK(blocked != w16);  // a different layout of the same values
  std::vector<std::uint16_t> back(w.size());
  bf16_unblock_weights(blocked.data(), out, in, back.data());
  CHECK(back == w16);
  LinearW rowmajor{nullptr, b.data(), out, in, w16.data()}, blockw{nullptr, b.data(), out, in, blocked.data()};
  blockw.w_bf16_blocked = true;
  for (const auto& rows : {std::pair{0, out}, std::pair{64, 64}, std::pair{128, 64}}) {
    const int first = rows.first, count = rows.second;  // plain variables: INFO captures them
    for (bool accumulate : {false, true}) {
      INFO("rows " << first << " + " << count << ", accumulate " << accumulate);
      std::vector<float> y1(std::size_t(n) * count, 0.25f), y2 = y1;
      be.linear(cpu_matrix(x.data(), n, in), rowmajor.rows(first, count), cpu_matrix(y1.data(), n, count), accumulate);
      be.linear(cpu_matrix(x.data(), n, in), blockw.rows(first, count), cpu_matrix(y2.data(), n, count), accumulate);
      SumCheck c;
      for (int i = 0; i < n; ++i)
        for (int o = 0; o < count; ++o) {
          double rs = b[std::size_t(first + o)] + (accumulate ? 0.25 : 0.0), es = rs, mag = std::abs(rs);
          for (int k = 0; k < in; ++k) {
            const float xv = x[std::size_t(i) * in + k], wv = w[std::size_t(first + o) * in + k];
            rs += double(r16(xv)) * double(r16(wv));
            es += double(xv) * double(wv);
            mag += std::abs(double(xv) * double(wv));
          }
          c.add(y2[std::size_t(i) * count + o], rs, es, mag);
        }
      c.check();
      double worst = 0;
      for (std::size_t i = 0; i < y1.size(); ++i) worst = std::max(worst, double(std::abs(y1[i] - y2[i])));
      CHECK(worst <= 1e-5);
    }
  }
  // a strided output (a Linear into some columns of a wider matrix): the same values, through oneDNN's fast kernel
  std::vector<float> wide(std::size_t(n) * (out + 8), 0.5f), dense(std::size_t(n) * out, 0.5f);
  be.linear(cpu_matrix(x.data(), n, in), blockw, cpu_matrix(dense.data(), n, out), true);
  be.linear(cpu_matrix(x.data(), n, in), blockw, cpu_matrix(wide.data(), n, out, out + 8), true);
  bool same = true;
  for (int i = 0; i < n; ++i)
    for (int o = 0; o < out + 8; ++o)
      same = same && wide[std::size_t(i) * (out + 8) + o] == (o < out ? dense[std::size_t(i) * out + o] : 0.5f);
  CHECK(same);
  CHECK(gemm_bf16_blocked_kernel(n, out, in).rfind("brg", 0) == 0);  // not oneDNN's reference kernel
  CHECK_THROWS_AS(blockw.rows(32, 64), std::invalid_argument);  // not at a block of 64 outputs
  CHECK_THROWS_AS(bf16_block_weights(w16.data(), 96, 192, blocked.data()), std::invalid_argument);  // out 96
}

TEST_CASE("bf16: conv2d (oneDNN's bf16 convolution and im2col) and conv_transpose2d") {
  struct Shape {
    int in, out, k, h, w, stride, pad;
  };
  // 3x3 (oneDNN's primitive), 1x1 (one GEMM), 3x3 stride 2
  const Shape shapes[] = {{16, 8, 3, 9, 11, 1, 1}, {24, 4, 1, 7, 6, 1, 0}, {8, 16, 3, 12, 10, 2, 1}};
  for (ConvMethod method : {ConvMethod::onednn, ConvMethod::gemm}) {
    if (!conv_method_available(method)) continue;
    const Backend& be = cpu_backend(method, CpuPrecision::bf16);
    for (const Shape& s : shapes) {
      INFO(to_string(method) << " in " << s.in << " out " << s.out << " k " << s.k << " stride " << s.stride);
      const int ho = (s.h + 2 * s.pad - s.k) / s.stride + 1, wo = (s.w + 2 * s.pad - s.k) / s.stride + 1;
      std::vector<float> x(std::size_t(s.in) * s.h * s.w), wt(std::size_t(s.out) * s.in * s.k * s.k), b(s.out);
      for (std::size_t i = 0; i < x.size(); ++i) x[i] = std::sin(0.7f * float(i) + 0.3f);
      for (std::size_t i = 0; i < wt.size(); ++i) wt[i] = std::cos(1.3f * float(i));
      for (int o = 0; o < s.out; ++o) b[std::size_t(o)] = 0.1f * float(o) - 1.0f;
      std::vector<std::uint16_t> w16(wt.size());
      floats_to_bf16(wt.data(), wt.size(), w16.data());
      ConvW c;  // bf16 weights, as a cpu-bf16 model binds them
      c.w_bf16 = w16.data();
      c.b = b.data();
      c.out = s.out, c.in = s.in, c.kh = c.kw = s.k;
      std::vector<float> y(std::size_t(s.out) * ho * wo, std::nanf(""));
      be.conv2d(cpu_maps(x.data(), s.in, s.h, s.w), c, s.stride, s.pad, cpu_maps(y.data(), s.out, ho, wo));
      SumCheck chk;
      for (int o = 0; o < s.out; ++o)
        for (int oy = 0; oy < ho; ++oy)
          for (int ox = 0; ox < wo; ++ox) {
            double rs = b[std::size_t(o)], es = rs, mag = std::abs(rs);
            for (int ci = 0; ci < s.in; ++ci)
              for (int dy = 0; dy < s.k; ++dy)
                for (int dx = 0; dx < s.k; ++dx) {
                  const int iy = oy * s.stride - s.pad + dy, ix = ox * s.stride - s.pad + dx;
                  if (iy < 0 || iy >= s.h || ix < 0 || ix >= s.w) continue;
                  const float wv = wt[((std::size_t(o) * s.in + ci) * s.k + dy) * s.k + dx];
                  const float xv = x[(std::size_t(ci) * s.h + iy) * s.w + ix];
                  rs += double(r16(wv)) * double(r16(xv));
                  es += double(wv) * double(xv);
                  mag += std::abs(double(wv) * double(xv));
                }
            chk.add(y[(std::size_t(o) * ho + oy) * wo + ox], rs, es, mag);
          }
      chk.check();
    }
  }
  // ConvTranspose2d, stride == kernel: y[o, iy·k + dy, ix·k + dx] = b[o] + Σ_ci w[ci, o, dy, dx] · x[ci, iy, ix]
  const int in = 12, out = 5, k = 2, h = 3, w = 4;
  std::vector<float> x(std::size_t(in) * h * w), wt(std::size_t(in) * out * k * k), b(out, 0.25f);
  for (std::size_t i = 0; i < x.size(); ++i) x[i] = std::sin(0.5f * float(i));
  for (std::size_t i = 0; i < wt.size(); ++i) wt[i] = std::cos(0.8f * float(i) + 0.2f);
  std::vector<std::uint16_t> w16(wt.size());
  floats_to_bf16(wt.data(), wt.size(), w16.data());
  ConvW c;
  c.w_bf16 = w16.data();
  c.b = b.data();
  c.in = in, c.out = out, c.kh = c.kw = k;
  std::vector<float> y(std::size_t(out) * h * k * w * k, std::nanf(""));
  cpu_bf16_backend().conv_transpose2d(cpu_maps(x.data(), in, h, w), c, cpu_maps(y.data(), out, h * k, w * k));
  SumCheck chk;
  for (int o = 0; o < out; ++o)
    for (int iy = 0; iy < h; ++iy)
      for (int ix = 0; ix < w; ++ix)
        for (int dy = 0; dy < k; ++dy)
          for (int dx = 0; dx < k; ++dx) {
            double rs = 0.25, es = 0.25, mag = 0.25;
            for (int ci = 0; ci < in; ++ci) {
              const float wv = wt[((std::size_t(ci) * out + o) * k + dy) * k + dx], xv = x[(std::size_t(ci) * h + iy) * w + ix];
              rs += double(r16(wv)) * double(r16(xv));
              es += double(wv) * double(xv);
              mag += std::abs(double(wv) * double(xv));
            }
            chk.add(y[(std::size_t(o) * h * k + iy * k + dy) * (w * k) + ix * k + dx], rs, es, mag);
          }
  chk.check();
}

TEST_CASE("bf16: a cpu-bf16 model holds its GEMM weights as the rounded fp32 weights, with no fp32 copy") {
  const std::string dir = afg::test::golden_dir("golden_dpt");
  const auto fp32 = Model::load(dir, cpu_backend());
  const auto bf16 = Model::load(dir, cpu_bf16_backend());
  CHECK(bf16->weights().format == WeightFormat::bf16);
  auto same = [](const LinearW& a, const LinearW& b16) {
    REQUIRE(b16.w == nullptr);
    REQUIRE(b16.w_bf16 != nullptr);
    for (int o = 0; o < a.out; ++o)
      if (b16.b[o] != a.b[o]) return false;  // biases stay fp32
    const std::size_t n = std::size_t(a.out) * a.in;
    std::vector<std::uint16_t> rows(b16.w_bf16, b16.w_bf16 + n);  // row-major, or unblocked by oneDNN's reorder
    if (b16.w_bf16_blocked) bf16_unblock_weights(b16.w_bf16, b16.out, b16.in, rows.data());
    for (std::size_t i = 0; i < n; ++i)
      if (rows[i] != float_to_bf16_bits(a.w[i])) return false;
    return true;
  };
  const Weights &a = fp32->weights(), &b = bf16->weights();
  CHECK(same(a.enc_blocks[0].attn.qkv, b.enc_blocks[0].attn.qkv));
  CHECK(same(a.dec_blocks_state.back().mlp.fc2, b.dec_blocks_state.back().mlp.fc2));
  // a Linear whose shape fits the blocked layout (out 128 = 2 x 64, in 32) takes it; the others stay row-major
  CHECK(b.enc_blocks[0].mlp.fc1.w_bf16_blocked);
  CHECK_FALSE(b.enc_blocks[0].attn.qkv.w_bf16_blocked);  // out 96
  CHECK(same(a.enc_blocks[0].mlp.fc1, b.enc_blocks[0].mlp.fc1));
  CHECK(same(a.patch_embed.as_linear(), b.patch_embed.as_linear()));
  CHECK(same(a.dpt_self.head0.as_linear(), b.dpt_self.head0.as_linear()));
  CHECK(a.enc_blocks[0].norm1.w[0] == b.enc_blocks[0].norm1.w[0]);  // norms stay fp32
  // a bf16 model on the fp32 backend is refused, not run on null fp32 weights
  CHECK_THROWS_AS(Model(Weights::random(ModelConfig::preset("tiny"), 1, WeightFormat::bf16), cpu_backend()), ModelError);
}

// max|a − b| / max(1, max|b|) against the fp32 run per tensor, rule afg-pose over both golden streams: 3x the worst
// measured (AMD EPYC Zen 5, oneDNN 2.6.3 brg:avx512_core_bf16; bench/results/zen5/bf16_accuracy.md, the bf16 rows).
const std::map<std::string, double> kBound = {
    {"feat", 0.025},        // 0.0082
    {"state_new", 0.024},   // 0.008
    {"state_after", 0.017}, // 0.0056
    {"camera_pose", 0.048}, // 0.016
    {"pts3d_self", 2.85},   // 0.95: golden_linear's self-view points, where exp depth magnifies (rel_l2 0.098)
    {"pts3d_other", 0.027}, // 0.009
    {"conf_self", 0.0087},  // 0.0029
    {"conf", 0.0084},       // 0.0028
    {"alpha", 0.0042},      // 0.0014
    {"beta", 0.0011},       // 0.00035
};

TEST_CASE("bf16: per-tensor error against fp32 on both golden models") {
  for (const char* set : {"golden_linear", "golden_dpt"}) {
    const std::string dir = afg::test::golden_dir(set);
    const SafeTensors inputs = SafeTensors::open(dir + "/inputs.safetensors");
    std::vector<FrameInput> in;
    for (const auto& name : input_frames(inputs)) {
      const auto img = inputs.f32(name);
      in.push_back({img.data, static_cast<int>(img.shape[1]), static_cast<int>(img.shape[2]), true});
    }
    const auto worst =
        stream_diff(Model::load(dir, cpu_bf16_backend()), Model::load(dir, cpu_backend()), "afg-pose", in);
    REQUIRE(worst.size() == kBound.size());
    for (const TensorDiff& d : worst) {
      INFO(std::string(set) << " " << d.name << ": rel_max " << d.rel_max << " (rel_l2 " << d.rel_l2 << ")");
      MESSAGE(std::string(set) << " " << d.name << ": rel_max " << d.rel_max << " rel_l2 " << d.rel_l2);
      CHECK(d.rel_max <= kBound.at(d.name));
      CHECK(d.rel_max > 0);  // bf16 did change the arithmetic
    }
  }
}

int main(int argc, char** argv) {
  const std::string missing = cpu_bf16_missing();
  if (expect_refusal()) {
    if (missing.empty()) {
      std::printf("AFG_EXPECT_NO_BF16=1 but bf16 is available (ONEDNN_MAX_CPU_ISA not honoured?)\n");
      return 1;
    }
    try {
      (void)backend_named("cpu-bf16");
      std::printf("FAIL: --device cpu-bf16 was not refused\n");
      return 1;
    } catch (const ModelError& e) {
      const std::string m = e.what();
      std::printf("refused: %s\n", m.c_str());
      const bool ok = m.find("AVX512_BF16") != std::string::npos && m.find('\n') == std::string::npos &&
                      m.rfind("--device cpu-bf16: ", 0) == 0;
      std::printf("%s\n", ok ? "1 passed, 0 failed" : "0 passed, 1 failed");
      return ok ? 0 : 1;
    }
  }
  if (!missing.empty()) {
    std::printf("skipped: %s\n", missing.c_str());
    return 77;
  }
  doctest::Context ctx(argc, argv);
  return ctx.run();
}
