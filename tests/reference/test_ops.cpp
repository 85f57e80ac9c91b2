// Backend ops, DPT blocks and postprocess on small hand-checked values.
#include <doctest/doctest.h>

#include <cstdint>

#include <algorithm>
#include <cmath>
#include <utility>
#include <vector>

#include "cpu_memory.hpp"
#include "model/backend.hpp"
#include "model/cpu_backend.hpp"
#include "model/cpu_conv.hpp"
#include "model/fp16.hpp"
#include "model/dpt_head.hpp"
#include "model/network.hpp"
#include "model/vec_math.hpp"

using namespace afg::ref;

namespace {
const Backend& be() { return cpu_backend(); }
}  // namespace

TEST_CASE("rope2d: pairs (j, j+hd/4), y half then x half, negative positions") {
  // hd = 8: Q = 2, inv_freq = {1, 1/10}; y rotates dims (0,2), (1,3); x rotates (4,6), (5,7)
  std::vector<float> x = {1, 2, 3, 4, 5, 6, 7, 8};
  const std::int64_t pos[2] = {-1, 2};
  be().rope2d(cpu_matrix(x.data(), 1, 8), 1, pos, 100.0f, false);
  auto rot = [](double u, double v, double a, bool first) {
    return first ? u * std::cos(a) - v * std::sin(a) : v * std::cos(a) + u * std::sin(a);
  };
  CHECK(x[0] == doctest::Approx(rot(1, 3, -1.0, true)).epsilon(1e-6));
  CHECK(x[2] == doctest::Approx(rot(1, 3, -1.0, false)).epsilon(1e-6));
  CHECK(x[1] == doctest::Approx(rot(2, 4, -0.1, true)).epsilon(1e-6));
  CHECK(x[3] == doctest::Approx(rot(2, 4, -0.1, false)).epsilon(1e-6));
  CHECK(x[4] == doctest::Approx(rot(5, 7, 2.0, true)).epsilon(1e-6));
  CHECK(x[6] == doctest::Approx(rot(5, 7, 2.0, false)).epsilon(1e-6));
  CHECK(x[5] == doctest::Approx(rot(6, 8, 0.2, true)).epsilon(1e-6));
  CHECK(x[7] == doctest::Approx(rot(6, 8, 0.2, false)).epsilon(1e-6));
  // position (0, 0) is the identity; two heads rotate alike; rows use their own positions
  std::vector<float> y = {1, 2, 3, 4, 1, 2, 3, 4, 9, 9, 9, 9, 9, 9, 9, 9};
  const std::int64_t p2[4] = {0, 0, -1, -1};
  be().rope2d(cpu_matrix(y.data(), 2, 8), 2, p2, 100.0f, false);
  CHECK(y[0] == 1.0f);
  CHECK(y[3] == 4.0f);
  CHECK(y[8] == doctest::Approx(9 * std::cos(-1.0) - 9 * std::sin(-1.0)).epsilon(1e-6));
  CHECK(y[12] == y[8]);
}

TEST_CASE("rope2d fp16: inputs and outputs are binary16 values") {
  std::vector<float> x = {0.1f, 0.2f, 0.3f, 0.4f};
  const std::int64_t pos[2] = {3, -5};
  be().rope2d(cpu_matrix(x.data(), 1, 4), 1, pos, 100.0f, true);
  for (float v : x) CHECK(round_to_half(v) == v);  // binary16 values (head width 4: the one-by-one rounding)
  // the rotation uses the rounded inputs: u = fp16(0.1) = 0.0999755859375
  const double u = 0.0999755859375, v = 0.199951171875, a = 3.0;
  CHECK(x[0] == doctest::Approx(u * std::cos(a) - v * std::sin(a)).epsilon(1e-3));
}

TEST_CASE("rope2d fp16 at head width 32 (the vector path): binary16 values, the rotation of the rounded inputs") {
  const int heads = 2, hd = 32, q = hd / 4, n = 3;
  std::vector<float> x(std::size_t(n) * heads * hd);
  for (std::size_t i = 0; i < x.size(); ++i) x[i] = 0.9f * std::sin(0.37f * float(i) + 0.2f);
  const std::vector<float> x0 = x;
  const std::int64_t pos[2 * n] = {0, 3, -2, 5, 7, -1};
  be().rope2d(cpu_matrix(x.data(), n, heads * hd), heads, pos, 100.0f, true);
  for (int i = 0; i < n; ++i)
    for (int h = 0; h < heads; ++h)
      for (int half = 0; half < 2; ++half)
        for (int j = 0; j < q; ++j) {
          const std::size_t at = std::size_t(i) * heads * hd + std::size_t(h) * hd + std::size_t(half) * (hd / 2) + j;
          const double u = round_to_half(x0[at]), v = round_to_half(x0[at + q]);
          const double a = double(pos[2 * i + half]) / std::pow(100.0, double(j) / q);
          const double nu = u * std::cos(a) - v * std::sin(a), nv = v * std::cos(a) + u * std::sin(a);
          INFO("row " << i << " head " << h << " half " << half << " j " << j);
          CHECK(round_to_half(x[at]) == x[at]);  // a binary16 value
          CHECK(round_to_half(x[at + q]) == x[at + q]);
          CHECK(std::abs(x[at] - nu) <= std::ldexp(1.0, -10) * std::max(1.0, std::abs(nu)));  // within an fp16 step
          CHECK(std::abs(x[at + q] - nv) <= std::ldexp(1.0, -10) * std::max(1.0, std::abs(nv)));
        }
}

TEST_CASE("layernorm, gelu, linear") {
  const float x[4] = {1, 2, 3, 4};
  const float w[4] = {1, 2, 1, 1}, b[4] = {0, 0, 1, 0};
  float y[4];
  be().layernorm(cpu_matrix(x, 1, 4), NormW{w, b, 4}, 1e-6f, cpu_matrix(y, 1, 4));
  const double s = std::sqrt(1.25 + 1e-6);
  CHECK(y[0] == doctest::Approx(-1.5 / s).epsilon(1e-6));
  CHECK(y[1] == doctest::Approx(2 * -0.5 / s).epsilon(1e-6));
  CHECK(y[2] == doctest::Approx(0.5 / s + 1).epsilon(1e-6));
  float g[3] = {1, -1, 0};
  be().gelu(cpu_mem(g), 3);
  CHECK(g[0] == doctest::Approx(0.8413447460685429).epsilon(1e-6));
  CHECK(g[1] == doctest::Approx(-0.15865525393145707).epsilon(1e-6));
  CHECK(g[2] == 0.0f);
  const float W[6] = {1, 2, 3, 4, 5, 6}, B[2] = {0.5f, -1};  // [2, 3]
  const float X[6] = {1, 0, -1, 2, 1, 0};                     // [2, 3]
  float Y[4];
  be().linear(cpu_matrix(X, 2, 3), LinearW{W, B, 2, 3}, cpu_matrix(Y, 2, 2));
  CHECK(Y[0] == -1.5f);  // 1 - 3 + 0.5
  CHECK(Y[1] == -3.0f);  // 4 - 6 - 1
  CHECK(Y[2] == 4.5f);   // 2 + 2 + 0.5
  CHECK(Y[3] == 12.0f);  // 8 + 5 - 1
}

TEST_CASE("attention: softmax(q k^T / sqrt(hd)) v per head; one key gives v exactly") {
  const float q[2] = {1, 0};
  const float k[4] = {1, 0, 0, 1};
  const float v[4] = {10, 20, 30, 40};
  float o[2];
  be().attention(cpu_matrix(q, 1, 2), cpu_matrix(k, 2, 2), cpu_matrix(v, 2, 2), 1, cpu_matrix(o, 1, 2));
  const double s = 1 / std::sqrt(2.0), w0 = std::exp(s) / (std::exp(s) + 1), w1 = 1 - w0;
  CHECK(o[0] == doctest::Approx(10 * w0 + 30 * w1).epsilon(1e-6));
  CHECK(o[1] == doctest::Approx(20 * w0 + 40 * w1).epsilon(1e-6));
  float o1[2];
  be().attention(cpu_matrix(q, 1, 2), cpu_matrix(k, 1, 2), cpu_matrix(v, 1, 2), 1, cpu_matrix(o1, 1, 2));
  CHECK(o1[0] == 10.0f);
  CHECK(o1[1] == 20.0f);
  // many queries (more than one query block), two heads: each row sums its value rows with weights summing to one
  const int nq = 300, nk = 5, H = 2, hd = 4;
  std::vector<float> Q(nq * H * hd), K(nk * H * hd), V(nk * H * hd, 1.0f), O(nq * H * hd);
  for (std::size_t i = 0; i < Q.size(); ++i) Q[i] = std::sin(0.37f * i);
  for (std::size_t i = 0; i < K.size(); ++i) K[i] = std::cos(0.91f * i);
  be().attention(cpu_matrix(Q.data(), nq, H * hd), cpu_matrix(K.data(), nk, H * hd), cpu_matrix(V.data(), nk, H * hd), H,
                 cpu_matrix(O.data(), nq, H * hd));
  for (float e : O) CHECK(e == doctest::Approx(1.0f).epsilon(1e-6));
}

TEST_CASE("conv2d, conv_transpose2d (stride = kernel), bilinear x2 with align_corners") {
  const float ones[4] = {1, 1, 1, 1};
  const float k9[9] = {1, 1, 1, 1, 1, 1, 1, 1, 1};
  const float bias = 0.5f;
  float y[4];
  be().conv2d(cpu_maps(ones, 1, 2, 2), ConvW{k9, &bias, 1, 1, 3, 3}, 1, 1, cpu_maps(y, 1, 2, 2));
  for (float e : y) CHECK(e == 4.5f);
  const float img[9] = {1, 2, 3, 4, 5, 6, 7, 8, 9};
  float y4[4];  // stride 2, pad 1: 2x2 output, the first window centred on the top-left pixel
  be().conv2d(cpu_maps(img, 1, 3, 3), ConvW{k9, nullptr, 1, 1, 3, 3}, 2, 1, cpu_maps(y4, 1, 2, 2));
  CHECK(y4[0] == 1 + 2 + 4 + 5);
  CHECK(y4[3] == 5 + 6 + 8 + 9);
  const float x = 2;
  const float kt[4] = {1, 2, 3, 4};
  const float b1 = 1;
  float t[4];
  be().conv_transpose2d(cpu_maps(&x, 1, 1, 1), ConvW{kt, &b1, 1, 1, 2, 2}, cpu_maps(t, 1, 2, 2));
  CHECK(t[0] == 3);
  CHECK(t[1] == 5);
  CHECK(t[2] == 7);
  CHECK(t[3] == 9);
  const float m[4] = {0, 1, 2, 3};
  float u[16];
  be().upsample2x(cpu_maps(m, 1, 2, 2), cpu_maps(u, 1, 4, 4));
  CHECK(u[0] == 0.0f);
  CHECK(u[1] == doctest::Approx(1.0 / 3));
  CHECK(u[2] == doctest::Approx(2.0 / 3));
  CHECK(u[3] == 1.0f);
  CHECK(u[15] == 3.0f);
  CHECK(u[4] == doctest::Approx(2.0 / 3));  // row 1 = 1/3 of the way to row 2 (value 2)
}

TEST_CASE("DPT residual conv unit: x + conv2(relu(conv1(relu(x))))") {
  const float x[4] = {-1, 2, -3, 4};
  const float center[9] = {0, 0, 0, 0, 1, 0, 0, 0, 0};
  const float zero = 0;
  const ConvW id{center, &zero, 1, 1, 3, 3};
  float tmp[8], y[4];
  dpt_residual_conv_unit(be(), id, id, cpu_maps(x, 1, 2, 2), cpu_mem(tmp), cpu_maps(y, 1, 2, 2));
  CHECK(y[0] == -1);
  CHECK(y[1] == 4);
  CHECK(y[2] == -3);
  CHECK(y[3] == 8);
}

TEST_CASE("postprocess: exp depth with pos_z, exp conf, rgb, pose") {
  // one pixel, map [4, 1, 1]
  const float map[4] = {3, 0, -4, 0};
  float pts[3], conf[1];
  postprocess_pts_conf(map, 1, 1, true, 1.0f, INFINITY, pts, conf);
  const double e = std::expm1(5.0);
  CHECK(pts[0] == doctest::Approx(-0.6 * e).epsilon(1e-6));  // z < 0: xyz flipped first
  CHECK(pts[1] == 0.0f);
  CHECK(pts[2] == doctest::Approx(0.8 * e).epsilon(1e-6));
  CHECK(conf[0] == 2.0f);  // 1 + exp(0)
  postprocess_pts_conf(map, 1, 1, false, 1.0f, INFINITY, pts, conf);
  CHECK(pts[0] == doctest::Approx(0.6 * e).epsilon(1e-6));
  const float zmap[4] = {0, 0, 0, 1};
  postprocess_pts_conf(zmap, 1, 1, true, 1.0f, INFINITY, pts, conf);
  CHECK(pts[0] == 0.0f);  // d = 0 guarded by 1e-8
  CHECK(conf[0] == doctest::Approx(1 + std::exp(1.0)));
  const float rgbmap[3] = {0, 100, -100};
  float rgb[3];
  postprocess_rgb(rgbmap, 1, 1, rgb);
  CHECK(rgb[0] == 0.0f);
  CHECK(rgb[1] == doctest::Approx(1 - 2e-6).epsilon(1e-7));
  CHECK(rgb[2] == doctest::Approx(-1 + 2e-6).epsilon(1e-7));
  const float raw[7] = {1, 0, 0, -2, 0, 0, 0};
  float pose[7];
  postprocess_pose(raw, pose);
  CHECK(pose[0] == doctest::Approx(std::expm1(1.0)));
  CHECK(pose[3] == 1.0f);  // q normalised and negated (w < 0)
  const float raw0[7] = {0, 0, 0, 0, 0, 0, 3};
  postprocess_pose(raw0, pose);
  CHECK(pose[0] == 0.0f);
  CHECK(pose[6] == 1.0f);
}

TEST_CASE("vec_math: exp_f32 within 2 ulp of exp; softmax_row the same on any alignment") {
  double worst = 0;
  for (float x = -87.0f; x < 88.0f; x += 0.0137f) {
    const double e = std::exp(double(x));
    worst = std::max(worst, std::abs(double(exp_f32(x)) - e) / e);
  }
  CHECK(worst < 2.5 * 5.97e-8);
  CHECK(exp_f32(0.0f) == 1.0f);
  CHECK(std::isnan(exp_f32(NAN)));
  CHECK(exp_f32(-1000.0f) < 1.3e-38f);
  CHECK(exp_f32(-1000.0f) >= 0.0f);
  // one row at every offset mod 16 floats: bitwise the same result (no alignment peeling changes the sums)
  const int n = 77;
  std::vector<float> base(n);
  for (int j = 0; j < n; ++j) base[j] = 3.0f * std::sin(0.7f * float(j));
  std::vector<float> ref = base;
  softmax_row(ref.data(), n);
  double total = 0;
  for (float e : ref) total += e;
  CHECK(total == doctest::Approx(1.0).epsilon(1e-6));
  std::vector<float> buf(n + 16);
  for (int off = 1; off < 16; ++off) {
    std::copy(base.begin(), base.end(), buf.begin() + off);
    softmax_row(buf.data() + off, n);
    CHECK(std::equal(ref.begin(), ref.end(), buf.begin() + off));
  }
}

TEST_CASE("memory: allocate zero-fills, upload / download / copy round trip, BackendBuffer grows keeping contents") {
  CHECK(be().host_memory());
  float* p = backend_as_host(be(), be().allocate(5));  // the CPU backend's memory is host memory: read it here
  for (int i = 0; i < 5; ++i) CHECK(p[i] == 0.0f);
  for (std::size_t n : {std::size_t(1), std::size_t(5), std::size_t(1) << 20}) {  // 64-byte aligned, small and large
    float* a = backend_as_host(be(), be().allocate(n));
    CHECK(reinterpret_cast<std::uintptr_t>(a) % 64 == 0);
    CHECK(a[n - 1] == 0.0f);
    be().release(cpu_mem(a));
  }
  const float host[5] = {1, 2, 3, 4, 5};
  be().upload(cpu_mem(p), host, 5);
  float* q = backend_as_host(be(), be().allocate(5));
  be().copy(cpu_mem(q), cpu_mem(p), 4);
  float back[5] = {9, 9, 9, 9, 9};
  be().download(back, cpu_mem(q), 5);
  CHECK(back[0] == 1.0f);
  CHECK(back[3] == 4.0f);
  CHECK(back[4] == 0.0f);  // not copied: still the zero fill
  be().release(cpu_mem(p));
  be().release(cpu_mem(q));
  be().release(nullptr);
  BackendBuffer b;
  CHECK(b.data() == nullptr);
  float* d = backend_as_host(be(), b.ensure(be(), 3));
  d[0] = 7, d[1] = 8, d[2] = 9;
  CHECK(backend_as_host(be(), b.ensure(be(), 2)) == d);  // smaller: the same memory
  float* e = backend_as_host(be(), b.ensure(be(), 6));  // grows: the old values kept, the new ones zero
  CHECK(b.size() == 6);
  CHECK(e[0] == 7.0f);
  CHECK(e[2] == 9.0f);
  CHECK(e[3] == 0.0f);
  CHECK(e[5] == 0.0f);
  BackendBuffer moved(std::move(b));
  CHECK(b.data() == nullptr);
  CHECK(backend_as_host(be(), moved.data()) == e);
  std::vector<float> scratch;
  CHECK(host_view(be(), cpu_mem(e), 6, scratch) == e);  // host memory: no copy
  CHECK(scratch.empty());
}

TEST_CASE("element ops: add, add_row, column_mean, silu, modulate, relu") {
  float x[6] = {1, 2, 3, 4, 5, 6};
  const float y[6] = {10, 20, 30, 40, 50, 60};
  be().add(cpu_mem(x), cpu_mem(y), 5);
  CHECK(x[0] == 11.0f);
  CHECK(x[4] == 55.0f);
  CHECK(x[5] == 6.0f);  // past n: untouched
  float m[6] = {1, 2, 0, 3, 4, 0};  // [2 x 2], ld 3 (a pad column)
  const float v[2] = {10, -1};
  be().add_row(cpu_matrix(m, 2, 2, 3), cpu_mem(v));
  CHECK(m[0] == 11.0f);
  CHECK(m[1] == 1.0f);
  CHECK(m[2] == 0.0f);
  CHECK(m[3] == 13.0f);
  CHECK(m[4] == 3.0f);
  const float c[6] = {1, 2, 100, 4, 7, 100};  // [2 x 2], ld 3
  float mean[2];
  be().column_mean(cpu_matrix(c, 2, 2, 3), cpu_mem(mean));
  CHECK(mean[0] == 2.5f);
  CHECK(mean[1] == 4.5f);
  const float big[3] = {16777216.0f, 1.0f, 1.0f};  // float sums would lose the ones: the sum is in double
  float bm;
  be().column_mean(cpu_matrix(big, 3, 1), cpu_mem(&bm));
  CHECK(bm == static_cast<float>((16777216.0 + 2.0) / 3.0));
  const float s[3] = {0, 1, -2};
  float so[3];
  be().silu(cpu_mem(s), cpu_mem(so), 3);
  CHECK(so[0] == 0.0f);
  CHECK(so[1] == doctest::Approx(1.0 / (1.0 + std::exp(-1.0))).epsilon(1e-6));
  CHECK(so[2] == doctest::Approx(-2.0 / (1.0 + std::exp(2.0))).epsilon(1e-6));
  float t[6] = {1, 2, 9, 3, 4, 9};  // [2 x 2], ld 3
  const float shift[2] = {0.5f, -1}, scale[2] = {1, -0.5f};
  be().modulate(cpu_matrix(t, 2, 2, 3), cpu_mem(shift), cpu_mem(scale));
  CHECK(t[0] == 2.5f);   // 1 * 2 + 0.5
  CHECK(t[1] == 0.0f);   // 2 * 0.5 - 1
  CHECK(t[2] == 9.0f);   // pad column untouched
  CHECK(t[3] == 6.5f);   // 3 * 2 + 0.5
  CHECK(t[4] == 1.0f);   // 4 * 0.5 - 1
  float r[4] = {-1, 2, 0, -0.5f};
  float ro[4];
  be().relu(cpu_mem(r), cpu_mem(ro), 4);
  CHECK(ro[0] == 0.0f);
  CHECK(ro[1] == 2.0f);
  CHECK(ro[3] == 0.0f);
  be().relu(cpu_mem(r), cpu_mem(r), 4);  // in place
  CHECK(r[0] == 0.0f);
  CHECK(r[1] == 2.0f);
}

TEST_CASE("layout ops: transpose, crop, unpatchify") {
  const float x[8] = {1, 2, 3, 0, 4, 5, 6, 0};  // [2 x 3], ld 4
  float y[6];
  be().transpose(cpu_matrix(x, 2, 3, 4), cpu_matrix(y, 3, 2));
  const float want[6] = {1, 4, 2, 5, 3, 6};
  for (int i = 0; i < 6; ++i) CHECK(y[i] == want[i]);
  {  // larger than a tile, ragged edges, a leading dimension, enough elements for the threads
    const int rows = 301, cols = 177, ld = 180;
    std::vector<float> big(std::size_t(rows) * ld), t(std::size_t(cols) * rows, -1.0f);
    for (std::size_t i = 0; i < big.size(); ++i) big[i] = float(i);
    be().transpose(cpu_matrix(big.data(), rows, cols, ld), cpu_matrix(t.data(), cols, rows));
    bool same = true;
    for (int r = 0; r < rows; ++r)
      for (int c = 0; c < cols; ++c) same = same && t[std::size_t(c) * rows + r] == big[std::size_t(r) * ld + c];
    CHECK(same);
  }
  const float m[18] = {1, 2, 3, 4, 5, 6, 7, 8, 9, 11, 12, 13, 14, 15, 16, 17, 18, 19};  // [2, 3, 3]
  float c[8];
  be().crop(cpu_maps(m, 2, 3, 3), cpu_maps(c, 2, 2, 2));
  const float wc[8] = {1, 2, 4, 5, 11, 12, 14, 15};
  for (int i = 0; i < 8; ++i) CHECK(c[i] == wc[i]);
  // 1 x 2 grid of 2x2 patches, 2 channels: token k holds (ch, dy, dx) row-major
  const float tok[16] = {1, 2, 3, 4, 5, 6, 7, 8, 11, 12, 13, 14, 15, 16, 17, 18};
  float map[16];
  be().unpatchify(cpu_matrix(tok, 2, 8), 2, cpu_maps(map, 2, 2, 4));  // 1 x 2 patches -> [2, 2, 4]
  const float wm[16] = {1, 2, 11, 12, 3, 4, 13, 14, 5, 6, 15, 16, 7, 8, 17, 18};
  for (int i = 0; i < 16; ++i) CHECK(map[i] == wm[i]);
}

TEST_CASE("conv2d by each method equals a double-precision loop (shapes, strides, padding, bias)") {
  struct Shape {
    int in, out, k, h, w, stride, pad;
    bool bias;
  };
  const Shape shapes[] = {{3, 5, 3, 7, 9, 1, 1, true},   {17, 33, 3, 10, 6, 2, 1, false}, {16, 16, 1, 5, 5, 1, 0, true},
                          {8, 4, 3, 6, 5, 1, 0, true},   {40, 24, 3, 13, 11, 1, 1, true}, {64, 32, 3, 12, 16, 2, 1, true},
                          {24, 7, 1, 9, 4, 2, 0, false}, {1, 1, 3, 1, 1, 1, 1, true}};
  // band_rows: oneDNN in bands of that many output rows (model/cpu_conv.hpp; 0: the backend's own choice)
  for (const auto& [conv_method, rows_per_band] : {std::pair{ConvMethod::onednn, 0}, std::pair{ConvMethod::gemm, 0},
                                                   std::pair{ConvMethod::onednn, 1}, std::pair{ConvMethod::onednn, 3}}) {
    const ConvMethod method = conv_method;  // plain variables: a lambda below uses them (C++17 cannot capture bindings)
    const int band_rows = rows_per_band;
    if (!conv_method_available(method)) {
      MESSAGE("conv2d method " << to_string(method) << " is not in this build: not checked");
      continue;
    }
    const Backend& backend = cpu_backend(method);
    for (const Shape& s : shapes) {
      INFO(to_string(method), " bands of ", band_rows, " in ", s.in, " out ", s.out, " k ", s.k, " ", s.h, "x", s.w,
           " stride ", s.stride, " pad ", s.pad, s.bias ? " bias" : "");
      const int ho = (s.h + 2 * s.pad - s.k) / s.stride + 1, wo = (s.w + 2 * s.pad - s.k) / s.stride + 1;
      std::vector<float> x(std::size_t(s.in) * s.h * s.w), wt(std::size_t(s.out) * s.in * s.k * s.k), b(s.out);
      for (std::size_t i = 0; i < x.size(); ++i) x[i] = std::sin(0.7f * float(i) + 0.3f);
      for (std::size_t i = 0; i < wt.size(); ++i) wt[i] = std::cos(1.3f * float(i));
      for (int o = 0; o < s.out; ++o) b[std::size_t(o)] = 0.1f * float(o) - 1.0f;
      ConvW c;
      c.w = wt.data();
      c.b = s.bias ? b.data() : nullptr;
      c.out = s.out, c.in = s.in, c.kh = c.kw = s.k;
      auto conv = [&](std::vector<float>& out) {
        if (band_rows > 0) conv2d_onednn(x.data(), s.h, s.w, c, s.stride, s.pad, out.data(), band_rows);
        else backend.conv2d(cpu_maps(x.data(), s.in, s.h, s.w), c, s.stride, s.pad, cpu_maps(out.data(), s.out, ho, wo));
      };
      std::vector<float> y(std::size_t(s.out) * ho * wo, std::nanf(""));
      conv(y);
      std::vector<float> again(y.size(), std::nanf(""));  // the second call reuses the primitive and w's layout
      conv(again);
      for (int o = 0; o < s.out; ++o)
        for (int oy = 0; oy < ho; ++oy)
          for (int ox = 0; ox < wo; ++ox) {
            double sum = s.bias ? b[std::size_t(o)] : 0.0, magnitude = std::abs(sum);
            for (int ci = 0; ci < s.in; ++ci)
              for (int dy = 0; dy < s.k; ++dy)
                for (int dx = 0; dx < s.k; ++dx) {
                  const int iy = oy * s.stride - s.pad + dy, ix = ox * s.stride - s.pad + dx;
                  if (iy < 0 || iy >= s.h || ix < 0 || ix >= s.w) continue;
                  const double t = double(wt[((std::size_t(o) * s.in + ci) * s.k + dy) * s.k + dx]) *
                                   double(x[(std::size_t(ci) * s.h + iy) * s.w + ix]);
                  sum += t, magnitude += std::abs(t);
                }
            const std::size_t i = (std::size_t(o) * ho + oy) * wo + ox;
            // fp32 sums in any order: within a few ulps of the terms' magnitude per term
            REQUIRE(std::abs(double(y[i]) - sum) <= 1e-6 * magnitude + 1e-30);
            REQUIRE(again[i] == y[i]);
          }
    }
  }
}
