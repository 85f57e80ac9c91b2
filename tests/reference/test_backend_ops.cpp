// Every op of the Backend interface (model/backend.hpp) on every backend this build and machine have, against one
// plain double-precision loop per op written here from the interface's contract (not from any backend's code): one
// table of ops, one loop over backends x table (the pattern of ggml's test-backend-ops). Inputs enter and outputs
// leave through the backend's own upload / download, so a device backend runs the same table.
//   backends: cpu (oneDNN convolutions where built), cpu (im2col + GEMM convolutions), the profiling wrapper of the
//             CPU backend, and cuda (fp32) when a device is present
//   bound:    max |got − want| <= tol · max(1, max |want|) per output, tol per op (float arithmetic: 1e-5; the exact
//             ops — layout, copies, relu, add — 0); outputs include the untouched padding of strided rows
// Adding a backend op: a row in ops() with its reference loop; a backend: a line in backends().
#include <doctest/doctest.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <deque>
#include <functional>
#include <limits>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "../afg/common.hpp"
#include "model/backend.hpp"
#include "model/cpu_backend.hpp"
#include "model/error.hpp"
#include "model/op_profiler.hpp"

using namespace afg::ref;

namespace {

using Floats = std::vector<float>;
using Doubles = std::vector<double>;
using M = BackendMatrix<float>;    // the ops' token matrices and channel maps (model/backend_tensor.hpp)
using Maps = BackendMaps<float>;

/// Seeded values in [-scale, scale). A row's weights live as long as its run: the next row's may come at the same
/// addresses, as any weights may (a backend keeps what it makes of a weight in the weight's PreparedForms).
Floats seeded(std::size_t n, std::uint64_t seed, double scale = 1.0) { return afg_test::noise_as<float>(n, seed, scale); }
Doubles widen(const Floats& v) { return Doubles(v.begin(), v.end()); }

/// Host vectors into and out of one backend's memory (BackendBuffers released at the end of the op's run).
class OnBackend {
 public:
  explicit OnBackend(const Backend& be) : be_(be) {}
  BackendPtr<float> put(const Floats& host) {
    BackendPtr<float> d = buffers_.emplace_back().ensure(be_, std::max<std::size_t>(host.size(), 1));
    be_.upload(d, host.data(), host.size());
    return d;
  }
  BackendPtr<double> doubles(std::size_t n) { return backend_doubles(buffers_.emplace_back(), be_, n); }
  Floats get(BackendPtr<const float> d, std::size_t n) const {
    Floats h(n);
    be_.download(h.data(), d, n);
    return h;
  }
  Doubles get_doubles(BackendPtr<const double> d, std::size_t n) const {
    Doubles h(n);
    download_doubles(be_, h.data(), d, n);
    return h;
  }
  const Backend& be() const { return be_; }

 private:
  const Backend& be_;
  std::deque<BackendBuffer> buffers_;
};

/// One op's run on a backend: what it produced and what the reference loop says.
struct Outcome {
  Doubles got, want;
};
struct OpRow {
  std::string name;
  double tol;
  std::function<Outcome(OnBackend&)> run;
};

Outcome outcome(const Floats& got, Doubles want) { return {widen(got), std::move(want)}; }

double gelu_ref(double x) { return 0.5 * x * (1.0 + std::erf(x / std::sqrt(2.0))); }

// ---- the reference loops ----------------------------------------------------------------------------------------

Doubles linear_ref(const Floats& x, int n, int ldx, const LinearW& w, Floats y, int ldy, bool accumulate) {
  Doubles out = widen(y);
  for (int i = 0; i < n; ++i)
    for (int o = 0; o < w.out; ++o) {
      double s = w.b[o];
      for (int k = 0; k < w.in; ++k) s += double(x[std::size_t(i) * ldx + k]) * w.w[std::size_t(o) * w.in + k];
      double& dst = out[std::size_t(i) * ldy + o];
      dst = accumulate ? dst + s : s;
    }
  return out;
}

Doubles conv2d_ref(const Floats& x, int h, int w, const ConvW& c, int stride, int pad) {
  const int ho = (h + 2 * pad - c.kh) / stride + 1, wo = (w + 2 * pad - c.kw) / stride + 1;
  Doubles y(std::size_t(c.out) * ho * wo);
  for (int o = 0; o < c.out; ++o)
    for (int i = 0; i < ho; ++i)
      for (int j = 0; j < wo; ++j) {
        double s = c.b ? c.b[o] : 0.0;
        for (int ci = 0; ci < c.in; ++ci)
          for (int a = 0; a < c.kh; ++a)
            for (int b = 0; b < c.kw; ++b) {
              const int yy = i * stride - pad + a, xx = j * stride - pad + b;
              if (yy < 0 || yy >= h || xx < 0 || xx >= w) continue;
              s += double(x[(std::size_t(ci) * h + yy) * w + xx]) *
                   c.w[((std::size_t(o) * c.in + ci) * c.kh + a) * c.kw + b];
            }
        y[(std::size_t(o) * ho + i) * wo + j] = s;
      }
  return y;
}

std::vector<std::int64_t> positions(int n, std::uint64_t seed) {
  const auto v = afg_test::noise(std::size_t(2 * n), seed);
  std::vector<std::int64_t> p(v.size());
  for (std::size_t i = 0; i < v.size(); ++i) p[i] = std::int64_t(std::lround(v[i] * 20));  // negative ones included
  return p;
}

// ---- the table ---------------------------------------------------------------------------------------------------

std::vector<OpRow> ops() {
  std::vector<OpRow> t;
  struct LinearCase {
    const char* name;
    int n, in, out, ldx, ldy;
    bool accumulate;
  };
  for (const LinearCase lc : {LinearCase{"linear (strided rows, bias)", 37, 50, 29, 53, 31, false},
                              LinearCase{"linear accumulate", 9, 64, 40, 64, 48, true}}) {
    t.push_back({lc.name, 1e-5, [lc](OnBackend& b) {
                   const std::uint64_t s = std::uint64_t(lc.n * 1000 + lc.in);
                   const Floats wv = seeded(std::size_t(lc.out) * lc.in, s, 0.2), bv = seeded(lc.out, s + 1);
                   const LinearW w{wv.data(), bv.data(), lc.out, lc.in};
                   const Floats& x = seeded(std::size_t(lc.n) * lc.ldx, s + 2);
                   const Floats& y0 = seeded(std::size_t(lc.n) * lc.ldy, s + 3);
                   BackendPtr<float> Y = b.put(y0);
                   b.be().linear(M(b.put(x), lc.n, lc.in, lc.ldx), w, M(Y, lc.n, lc.out, lc.ldy), lc.accumulate);
                   return outcome(b.get(Y, y0.size()), linear_ref(x, lc.n, lc.ldx, w, y0, lc.ldy, lc.accumulate));
                 }});
  }
  // A weight freed and a new one placed in its storage: the same addresses, other values, everywhere but at the first,
  // the last and every seventh of the way between (where a cache keyed by address with a staleness probe would look):
  // the second product must be the second weight's.
  t.push_back({"linear, then a new weight in the old one's storage", 1e-5, [](OnBackend& b) {
                 const int n = 5, in = 16, out = 12;
                 const std::size_t count = std::size_t(out) * in;
                 Floats wv = seeded(count, 60, 0.2);
                 const Floats bv = seeded(out, 61), x = seeded(std::size_t(n) * in, 62);
                 const auto probed = [count](std::size_t i) {
                   for (std::size_t k = 0; k < 8; ++k)
                     if (i == (count - 1) * k / 7) return true;
                   return false;
                 };
                 Outcome r;
                 for (int round = 0; round < 2; ++round) {
                   if (round == 1)
                     for (std::size_t i = 0; i < count; ++i)
                       if (!probed(i)) wv[i] = -wv[i];
                   const LinearW w{wv.data(), bv.data(), out, in};  // round 1: a new view at the old one's addresses
                   BackendPtr<float> Y = b.put(Floats(std::size_t(n) * out, 0.0f));
                   b.be().linear(M(b.put(x), n, in), w, M(Y, n, out));
                   const Doubles got = widen(b.get(Y, std::size_t(n) * out));
                   const Doubles want = linear_ref(x, n, in, w, Floats(std::size_t(n) * out, 0.0f), out, false);
                   r.got.insert(r.got.end(), got.begin(), got.end());
                   r.want.insert(r.want.end(), want.begin(), want.end());
                 }
                 return r;
               }});
  t.push_back({"layernorm (biased variance, eps)", 1e-5, [](OnBackend& b) {
                 const int n = 11, d = 70, ldx = 75, ldy = 72;
                 const float eps = 1e-6f;
                 const Floats wv = seeded(d, 9), bv = seeded(d, 10);
                 const NormW w{wv.data(), bv.data(), d};
                 Floats x = seeded(std::size_t(n) * ldx, 11, 3.0);
                 for (float& v : x) v += 2.0f;  // a mean to subtract
                 const Floats& y0 = seeded(std::size_t(n) * ldy, 12);
                 BackendPtr<float> Y = b.put(y0);
                 b.be().layernorm(M(b.put(x), n, d, ldx), w, eps, M(Y, n, d, ldy));
                 Doubles want = widen(y0);
                 for (int i = 0; i < n; ++i) {
                   double m = 0, v = 0;
                   for (int c = 0; c < d; ++c) m += x[std::size_t(i) * ldx + c];
                   m /= d;
                   for (int c = 0; c < d; ++c) v += (x[std::size_t(i) * ldx + c] - m) * (x[std::size_t(i) * ldx + c] - m);
                   v /= d;
                   for (int c = 0; c < d; ++c)
                     want[std::size_t(i) * ldy + c] = (x[std::size_t(i) * ldx + c] - m) / std::sqrt(v + eps) * w.w[c] + w.b[c];
                 }
                 return outcome(b.get(Y, y0.size()), want);
               }});
  t.push_back({"gelu (exact, erf)", 1e-5, [](OnBackend& b) {
                 const Floats& x = seeded(1000, 13, 4.0);
                 BackendPtr<float> X = b.put(x);
                 b.be().gelu(X, x.size());
                 Doubles want(x.size());
                 for (std::size_t i = 0; i < x.size(); ++i) want[i] = gelu_ref(x[i]);
                 return outcome(b.get(X, x.size()), want);
               }});
  t.push_back({"rope2d (y half, x half, negative positions)", 1e-5, [](OnBackend& b) {
                 const int n = 6, heads = 2, hd = 8, ld = 20;  // columns 16..19 padding
                 const float base = 100.0f;
                 const Floats& x = seeded(std::size_t(n) * ld, 14);
                 const auto pos = positions(n, 15);
                 BackendPtr<float> X = b.put(x);
                 b.be().rope2d(M(X, n, heads * hd, ld), heads, pos.data(), base, false);
                 Doubles want = widen(x);
                 const int q = hd / 4;
                 for (int i = 0; i < n; ++i)
                   for (int h = 0; h < heads; ++h)
                     for (int half = 0; half < 2; ++half) {  // 0: rows by pos_y, 1: by pos_x
                       const double p = double(pos[std::size_t(2 * i + half)]);
                       for (int j = 0; j < q; ++j) {
                         const double f = 1.0 / std::pow(double(base), double(j) / q);
                         const std::size_t u = std::size_t(i) * ld + h * hd + half * (hd / 2) + j, v = u + q;
                         const double cu = x[u], cv = x[v], c = std::cos(p * f), s = std::sin(p * f);
                         want[u] = cu * c - cv * s;
                         want[v] = cv * c + cu * s;
                       }
                     }
                 return outcome(b.get(X, x.size()), want);
               }});
  t.push_back({"attention (heads, strides, softmax scale)", 1e-5, [](OnBackend& b) {
                 const int nq = 7, nk = 9, heads = 2, hd = 4, C = heads * hd, ldq = 10, ldk = 11, ldv = 12, ldo = 9;
                 const Floats& q = seeded(std::size_t(nq) * ldq, 16, 2.0);
                 const Floats& k = seeded(std::size_t(nk) * ldk, 17, 2.0);
                 const Floats& v = seeded(std::size_t(nk) * ldv, 18);
                 const Floats& o0 = seeded(std::size_t(nq) * ldo, 19);
                 BackendPtr<float> O = b.put(o0);
                 b.be().attention(M(b.put(q), nq, C, ldq), M(b.put(k), nk, C, ldk), M(b.put(v), nk, C, ldv), heads,
                                  M(O, nq, C, ldo));
                 Doubles want = widen(o0);
                 for (int h = 0; h < heads; ++h)
                   for (int i = 0; i < nq; ++i) {
                     Doubles s(nk);
                     double mx = -INFINITY, z = 0;
                     for (int j = 0; j < nk; ++j) {
                       double dot = 0;
                       for (int c = 0; c < hd; ++c) dot += double(q[std::size_t(i) * ldq + h * hd + c]) * k[std::size_t(j) * ldk + h * hd + c];
                       s[j] = dot / std::sqrt(double(hd));
                       mx = std::max(mx, s[j]);
                     }
                     for (double& e : s) z += (e = std::exp(e - mx));
                     for (int c = 0; c < hd; ++c) {
                       double acc = 0;
                       for (int j = 0; j < nk; ++j) acc += s[j] / z * v[std::size_t(j) * ldv + h * hd + c];
                       want[std::size_t(i) * ldo + h * hd + c] = acc;
                     }
                   }
                 return outcome(b.get(O, o0.size()), want);
               }});
  struct ConvCase {
    const char* name;
    int in, out, h, w, k, stride, pad;
    bool bias;
  };
  for (const ConvCase cc : {ConvCase{"conv2d 3x3 stride 1 pad 1, bias", 3, 5, 7, 6, 3, 1, 1, true},
                            ConvCase{"conv2d 3x3 stride 2 pad 1, no bias", 4, 3, 9, 8, 3, 2, 1, false},
                            ConvCase{"conv2d 1x1, bias", 6, 4, 5, 5, 1, 1, 0, true},
                            ConvCase{"conv2d 4x4 stride 4 (patch embedding)", 3, 8, 8, 12, 4, 4, 0, true}}) {
    t.push_back({cc.name, 1e-5, [cc](OnBackend& b) {
                   const std::uint64_t s = std::uint64_t(cc.in * 100 + cc.k * 10 + cc.stride);
                   const Floats wv = seeded(std::size_t(cc.out) * cc.in * cc.k * cc.k, s, 0.3), bv = seeded(cc.out, s + 1);
                   ConvW c;
                   c.w = wv.data();
                   c.b = cc.bias ? bv.data() : nullptr;
                   c.out = cc.out, c.in = cc.in, c.kh = c.kw = cc.k;
                   const Floats& x = seeded(std::size_t(cc.in) * cc.h * cc.w, s + 2);
                   const Doubles want = conv2d_ref(x, cc.h, cc.w, c, cc.stride, cc.pad);
                   BackendPtr<float> Y = b.put(Floats(want.size(), 0.0f));
                   const int ho = (cc.h + 2 * cc.pad - cc.k) / cc.stride + 1, wo = (cc.w + 2 * cc.pad - cc.k) / cc.stride + 1;
                   b.be().conv2d(Maps(b.put(x), cc.in, cc.h, cc.w), c, cc.stride, cc.pad, Maps(Y, cc.out, ho, wo));
                   return outcome(b.get(Y, want.size()), want);
                 }});
  }
  t.push_back({"conv_transpose2d (stride = kernel)", 1e-5, [](OnBackend& b) {
                 const int in = 3, out = 2, k = 2, h = 3, w = 4;
                 const Floats wv = seeded(std::size_t(in) * out * k * k, 30), bv = seeded(out, 31);  // w [in, out, k, k]
                 ConvW c;
                 c.w = wv.data();
                 c.b = bv.data();
                 c.out = out, c.in = in, c.kh = c.kw = k;
                 const Floats& x = seeded(std::size_t(in) * h * w, 32);
                 Doubles want(std::size_t(out) * h * k * w * k);
                 for (int o = 0; o < out; ++o)
                   for (int i = 0; i < h * k; ++i)
                     for (int j = 0; j < w * k; ++j) {
                       double s = c.b[o];
                       for (int ci = 0; ci < in; ++ci)
                         s += double(x[(std::size_t(ci) * h + i / k) * w + j / k]) *
                              c.w[((std::size_t(ci) * out + o) * k + i % k) * k + j % k];
                       want[(std::size_t(o) * h * k + i) * w * k + j] = s;
                     }
                 BackendPtr<float> Y = b.put(Floats(want.size(), 0.0f));
                 b.be().conv_transpose2d(Maps(b.put(x), in, h, w), c, Maps(Y, out, h * k, w * k));
                 return outcome(b.get(Y, want.size()), want);
               }});
  t.push_back({"upsample2x (bilinear, align_corners)", 1e-6, [](OnBackend& b) {
                 const int c = 2, h = 3, w = 5;
                 const Floats& x = seeded(std::size_t(c) * h * w, 33);
                 Doubles want(std::size_t(c) * 4 * h * w);
                 for (int ch = 0; ch < c; ++ch)
                   for (int i = 0; i < 2 * h; ++i)
                     for (int j = 0; j < 2 * w; ++j) {
                       const double sy = double(i) * (h - 1) / (2 * h - 1), sx = double(j) * (w - 1) / (2 * w - 1);
                       const int y0 = int(std::floor(sy)), x0 = int(std::floor(sx));
                       const int y1 = std::min(y0 + 1, h - 1), x1 = std::min(x0 + 1, w - 1);
                       const double fy = sy - y0, fx = sx - x0;
                       auto at = [&](int yy, int xx) { return double(x[(std::size_t(ch) * h + yy) * w + xx]); };
                       want[(std::size_t(ch) * 2 * h + i) * 2 * w + j] =
                           (1 - fy) * ((1 - fx) * at(y0, x0) + fx * at(y0, x1)) + fy * ((1 - fx) * at(y1, x0) + fx * at(y1, x1));
                     }
                 BackendPtr<float> Y = b.put(Floats(want.size(), 0.0f));
                 b.be().upsample2x(Maps(b.put(x), c, h, w), Maps(Y, c, 2 * h, 2 * w));
                 return outcome(b.get(Y, want.size()), want);
               }});
  t.push_back({"add (first n only)", 0, [](OnBackend& b) {
                 const Floats &x = seeded(50, 34), &y = seeded(50, 35);
                 BackendPtr<float> X = b.put(x);
                 b.be().add(X, b.put(y), 45);
                 Doubles want = widen(x);
                 for (int i = 0; i < 45; ++i) want[i] = double(x[i] + y[i]);  // one float addition
                 return outcome(b.get(X, x.size()), want);
               }});
  t.push_back({"add_row (strided rows)", 0, [](OnBackend& b) {
                 const int rows = 4, n = 6, ld = 8;
                 const Floats &x = seeded(std::size_t(rows) * ld, 36), &v = seeded(n, 37);
                 BackendPtr<float> X = b.put(x);
                 b.be().add_row(M(X, rows, n, ld), b.put(v));
                 Doubles want = widen(x);
                 for (int r = 0; r < rows; ++r)
                   for (int j = 0; j < n; ++j) want[std::size_t(r) * ld + j] = double(x[std::size_t(r) * ld + j] + v[j]);
                 return outcome(b.get(X, x.size()), want);
               }});
  t.push_back({"column_mean (double sum)", 1e-7, [](OnBackend& b) {
                 const int rows = 33, cols = 7, ld = 9;
                 Floats x = seeded(std::size_t(rows) * ld, 38);
                 x[0] = 16777216.0f;  // a float sum would lose the small values beside it
                 BackendPtr<float> Mean = b.put(Floats(cols, 0.0f));
                 b.be().column_mean(M(b.put(x), rows, cols, ld), Mean);
                 Doubles want(cols, 0.0);
                 for (int j = 0; j < cols; ++j) {
                   for (int r = 0; r < rows; ++r) want[j] += x[std::size_t(r) * ld + j];
                   want[j] = double(float(want[j] / rows));
                 }
                 return outcome(b.get(Mean, cols), want);
               }});
  t.push_back({"silu", 1e-6, [](OnBackend& b) {
                 const Floats& x = seeded(300, 39, 8.0);
                 BackendPtr<float> Y = b.put(Floats(x.size(), 0.0f));
                 b.be().silu(b.put(x), Y, x.size());
                 Doubles want(x.size());
                 for (std::size_t i = 0; i < x.size(); ++i) want[i] = x[i] / (1.0 + std::exp(-double(x[i])));
                 return outcome(b.get(Y, x.size()), want);
               }});
  t.push_back({"modulate (adaLN, strided rows)", 1e-6, [](OnBackend& b) {
                 const int rows = 5, cols = 6, ld = 7;
                 const Floats &x = seeded(std::size_t(rows) * ld, 40), &shift = seeded(cols, 41), &scale = seeded(cols, 42);
                 BackendPtr<float> X = b.put(x);
                 b.be().modulate(M(X, rows, cols, ld), b.put(shift), b.put(scale));
                 Doubles want = widen(x);
                 for (int r = 0; r < rows; ++r)
                   for (int j = 0; j < cols; ++j)
                     want[std::size_t(r) * ld + j] = double(x[std::size_t(r) * ld + j]) * (1.0 + scale[j]) + shift[j];
                 return outcome(b.get(X, x.size()), want);
               }});
  t.push_back({"relu", 0, [](OnBackend& b) {
                 const Floats& x = seeded(101, 43);
                 BackendPtr<float> Y = b.put(Floats(x.size(), 0.0f));
                 b.be().relu(b.put(x), Y, x.size());
                 Doubles want(x.size());
                 for (std::size_t i = 0; i < x.size(); ++i) want[i] = x[i] > 0 ? x[i] : 0.0;
                 return outcome(b.get(Y, x.size()), want);
               }});
  t.push_back({"transpose (tokens -> channel maps)", 0, [](OnBackend& b) {
                 const int rows = 5, cols = 3, ld = 4;
                 const Floats& x = seeded(std::size_t(rows) * ld, 44);
                 BackendPtr<float> Y = b.put(Floats(std::size_t(rows) * cols, 0.0f));
                 b.be().transpose(M(b.put(x), rows, cols, ld), M(Y, cols, rows));
                 Doubles want(std::size_t(rows) * cols);
                 for (int r = 0; r < rows; ++r)
                   for (int c = 0; c < cols; ++c) want[std::size_t(c) * rows + r] = x[std::size_t(r) * ld + c];
                 return outcome(b.get(Y, want.size()), want);
               }});
  t.push_back({"crop", 0, [](OnBackend& b) {
                 const int c = 2, h = 5, w = 6, ho = 3, wo = 4;
                 const Floats& x = seeded(std::size_t(c) * h * w, 45);
                 BackendPtr<float> Y = b.put(Floats(std::size_t(c) * ho * wo, 0.0f));
                 b.be().crop(Maps(b.put(x), c, h, w), Maps(Y, c, ho, wo));
                 Doubles want(std::size_t(c) * ho * wo);
                 for (int ch = 0; ch < c; ++ch)
                   for (int i = 0; i < ho; ++i)
                     for (int j = 0; j < wo; ++j) want[(std::size_t(ch) * ho + i) * wo + j] = x[(std::size_t(ch) * h + i) * w + j];
                 return outcome(b.get(Y, want.size()), want);
               }});
  t.push_back({"unpatchify", 0, [](OnBackend& b) {
                 const int gh = 2, gw = 3, c = 2, p = 2;
                 const Floats& x = seeded(std::size_t(gh) * gw * c * p * p, 46);
                 Doubles want(std::size_t(c) * gh * p * gw * p);
                 for (int gy = 0; gy < gh; ++gy)
                   for (int gx = 0; gx < gw; ++gx)
                     for (int ch = 0; ch < c; ++ch)
                       for (int dy = 0; dy < p; ++dy)
                         for (int dx = 0; dx < p; ++dx)
                           want[(std::size_t(ch) * gh * p + gy * p + dy) * gw * p + gx * p + dx] =
                               x[std::size_t(gy * gw + gx) * c * p * p + std::size_t(ch) * p * p + dy * p + dx];
                 BackendPtr<float> Y = b.put(Floats(want.size(), 0.0f));
                 b.be().unpatchify(M(b.put(x), gh * gw, c * p * p), p, Maps(Y, c, gh * p, gw * p));
                 return outcome(b.get(Y, want.size()), want);
               }});
  // k̄ rounded to float and the row products in float lanes (afg/gate/attention_mean.hpp): float rounding
  t.push_back({"attention_mean (write, then accumulate)", 1e-6, [](OnBackend& b) {
                 const int n = 13, m = 6, heads = 2, hd = 4, cols = heads * hd, ldq = 10, ldk = 9;
                 const Floats &q = seeded(std::size_t(n) * ldq, 47), &k = seeded(std::size_t(m) * ldk, 48);
                 BackendPtr<double> X = b.doubles(std::size_t(n));
                 const BackendMatrix<const float> Q(b.put(q), n, cols, ldq), K(b.put(k), m, cols, ldk);
                 b.be().attention_mean(Q, K, hd, X, false);
                 b.be().attention_mean(Q, K, hd, X, true);  // twice the one layer
                 Doubles kbar(cols, 0.0), want(n, 0.0);
                 for (int c = 0; c < cols; ++c) {
                   for (int r = 0; r < m; ++r) kbar[c] += k[std::size_t(r) * ldk + c];
                   kbar[c] /= m;
                 }
                 for (int j = 0; j < n; ++j) {
                   for (int c = 0; c < cols; ++c) want[j] += double(q[std::size_t(j) * ldq + c]) * kbar[c];
                   want[j] = 2 * want[j] / std::sqrt(double(hd));
                 }
                 return Outcome{b.get_doubles(X, std::size_t(n)), want};
               }});
  t.push_back({"all_finite (clean, NaN last, Inf first)", 0, [](OnBackend& b) {
                 const int rows = 7, cols = 9;
                 Floats a = seeded(std::size_t(rows) * cols, 49), c = seeded(std::size_t(rows) * cols, 50);
                 const bool clean = b.be().all_finite(M(b.put(a), rows, cols), M(b.put(c), rows, cols));
                 c.back() = std::numeric_limits<float>::quiet_NaN();
                 const bool nan_found = !b.be().all_finite(M(b.put(a), rows, cols), M(b.put(c), rows, cols));
                 c.back() = 0;
                 a.front() = std::numeric_limits<float>::infinity();
                 const bool inf_found = !b.be().all_finite(M(b.put(a), rows, cols), M(b.put(c), rows, cols));
                 return Outcome{{double(clean), double(nan_found), double(inf_found)}, {1, 1, 1}};
               }});
  t.push_back({"gated_update (G on the host; g = 0 rows, g = 1 rows, norms)", 1e-6, [](OnBackend& b) {
                 const int rows = 12, cols = 10;
                 const Floats &S = seeded(std::size_t(rows) * cols, 51), &S_hat = seeded(std::size_t(rows) * cols, 52);
                 Floats G(rows);
                 for (int j = 0; j < rows; ++j) G[j] = j % 4 == 0 ? 0.0f : j % 4 == 1 ? 1.0f : float(j) / rows;
                 BackendPtr<float> dS = b.put(S);
                 const afg::UpdateNorms n = b.be().gated_update(M(dS, rows, cols), M(b.put(S_hat), rows, cols), G.data());
                 Doubles want = widen(S);
                 double squared = 0, per_token = 0;
                 for (int j = 0; j < rows; ++j) {
                   double r = 0;
                   for (int c = 0; c < cols; ++c) {
                     const std::size_t i = std::size_t(j) * cols + c;
                     r += (double(S_hat[i]) - S[i]) * (double(S_hat[i]) - S[i]);
                     want[i] = S[i] + double(G[j]) * (double(S_hat[i]) - S[i]);
                   }
                   squared += double(G[j]) * G[j] * r;
                   per_token += G[j] * std::sqrt(r);
                 }
                 Doubles got = widen(b.get(dS, S.size()));
                 got.push_back(n.squared), want.push_back(squared);
                 got.push_back(n.per_token_sum), want.push_back(per_token);
                 return Outcome{got, want};
               }});
  return t;
}

struct Named {
  std::string name;
  const Backend* backend;
  bool profiled = false;  // run under an OpProfiler (model/op_profiler.hpp)
};

/// The backends of this build and machine.
std::vector<Named> backends() {
  std::vector<Named> all;
  for (ConvMethod m : {ConvMethod::onednn, ConvMethod::gemm})
    if (conv_method_available(m)) all.push_back({std::string("cpu (") + to_string(m) + " convolutions)", &cpu_backend(m)});
  all.push_back({"cpu under the op profiler", &cpu_backend(), true});
  try {
    all.push_back({"cuda", &backend_named("cuda")});
  } catch (const ModelError& e) {
    MESSAGE("cuda: not run (" << std::string(e.what()) << ")");
  }
  return all;
}

}  // namespace

TEST_CASE("every backend op on every backend equals its plain double-precision loop") {
  const std::vector<OpRow> table = ops();
  const std::vector<Named> bes = backends();
  REQUIRE(bes.size() >= 2);
  for (const Named& be : bes)
    for (const OpRow& op : table) {
      CAPTURE(be.name);
      CAPTURE(op.name);
      OnBackend on(*be.backend);
      OpProfiler profiler(*be.backend);
      std::optional<ScopedOpHook> hook;
      if (be.profiled) hook.emplace(profiler);
      const Outcome r = op.run(on);
      hook.reset();
      if (be.profiled) {  // the op the row is named for was seen (its name is the row's first word)
        const std::string first = op.name.substr(0, op.name.find_first_of(" ,"));
        const auto p = profiler.profile();
        CHECK_MESSAGE(std::any_of(p.begin(), p.end(), [&](const OpProfile& e) { return e.op == first && e.calls > 0; }),
                      "the profiler did not see " << first);
      }
      REQUIRE(r.got.size() == r.want.size());
      double max_err = 0, max_want = 0;
      for (std::size_t i = 0; i < r.got.size(); ++i) {
        const double e = std::fabs(r.got[i] - r.want[i]);
        max_err = std::isnan(e) ? INFINITY : std::max(max_err, e);
        max_want = std::max(max_want, std::fabs(r.want[i]));
      }
      CHECK_MESSAGE(max_err <= op.tol * std::max(1.0, max_want), "max |got - want| " << max_err << " over "
                                                                                   << r.got.size() << " values");
    }
}

// ---- the shape contracts: every op refuses tensors that do not fit, before the backend runs it --------------------

namespace {

struct MisfitRow {
  const char* op;                           // the op the message must name
  std::function<void(OnBackend&)> call;     // one call whose tensors do not fit
};

BackendPtr<float> mem(OnBackend& o) { return o.put(Floats(4096, 0.0f)); }  // room for any tensor below
/// A weight view that fits but has lost its prepared forms (as a moved-from view has).
template <class View>
View without_forms(View w) {
  w.prepared.reset();
  return w;
}

std::vector<MisfitRow> misfits() {
  static const Floats w(64 * 64, 0.1f), b(64, 0.0f);
  const LinearW lw{w.data(), b.data(), 6, 8};  // in 8, out 6
  const NormW nw{w.data(), b.data(), 8};
  ConvW cw;  // 3x3, in 2, out 4
  cw.w = w.data(), cw.b = b.data(), cw.in = 2, cw.out = 4, cw.kh = cw.kw = 3;
  ConvW ct = cw;  // conv_transpose2d k 2
  ct.kh = ct.kw = 2;
  const std::vector<std::int64_t> pos(64, 0);
  return {
      {"linear", [=](OnBackend& o) { o.be().linear(M(mem(o), 3, 7), lw, M(mem(o), 3, 6)); }},  // x has 7 columns, not 8
      {"linear", [=](OnBackend& o) { o.be().linear(M(mem(o), 3, 8), lw, M(mem(o), 4, 6)); }},  // y has 4 rows, not 3
      {"linear", [=](OnBackend& o) { o.be().linear(M(mem(o), 3, 8), without_forms(lw), M(mem(o), 3, 6)); }},
      {"layernorm", [=](OnBackend& o) { o.be().layernorm(M(mem(o), 3, 8), nw, 1e-6f, M(mem(o), 3, 9)); }},
      {"layernorm", [=](OnBackend& o) { o.be().layernorm(M(mem(o), 3, 8), without_forms(nw), 1e-6f, M(mem(o), 3, 8)); }},
      {"rope2d", [=](OnBackend& o) { o.be().rope2d(M(mem(o), 3, 12), 2, pos.data(), 100.0f, false); }},  // hd 6
      {"attention",
       [=](OnBackend& o) { o.be().attention(M(mem(o), 3, 8), M(mem(o), 5, 8), M(mem(o), 4, 8), 2, M(mem(o), 3, 8)); }},
      {"conv2d", [=](OnBackend& o) { o.be().conv2d(Maps(mem(o), 2, 5, 5), cw, 1, 1, Maps(mem(o), 4, 4, 5)); }},
      {"conv2d", [=](OnBackend& o) { o.be().conv2d(Maps(mem(o), 3, 5, 5), cw, 1, 1, Maps(mem(o), 4, 5, 5)); }},
      {"conv2d", [=](OnBackend& o) { o.be().conv2d(Maps(mem(o), 2, 5, 5), without_forms(cw), 1, 1, Maps(mem(o), 4, 5, 5)); }},
      {"conv_transpose2d",
       [=](OnBackend& o) { o.be().conv_transpose2d(Maps(mem(o), 2, 3, 3), ct, Maps(mem(o), 4, 6, 7)); }},
      {"conv_transpose2d",
       [=](OnBackend& o) { o.be().conv_transpose2d(Maps(mem(o), 2, 3, 3), without_forms(ct), Maps(mem(o), 4, 6, 6)); }},
      {"upsample2x", [](OnBackend& o) { o.be().upsample2x(Maps(mem(o), 2, 3, 3), Maps(mem(o), 2, 6, 5)); }},
      {"add_row", [](OnBackend& o) { o.be().add_row(M(mem(o), 3, 8), nullptr); }},
      {"upload", [](OnBackend& o) { o.be().upload(mem(o), nullptr, 4); }},  // no host array to read
      {"download", [](OnBackend& o) { o.be().download(nullptr, mem(o), 4); }},
      {"copy", [](OnBackend& o) { o.be().copy(nullptr, mem(o), 4); }},
      {"column_mean", [](OnBackend& o) { o.be().column_mean(M(mem(o), 0, 8), mem(o)); }},
      {"modulate", [](OnBackend& o) { o.be().modulate(M(mem(o), 3, 8), mem(o), nullptr); }},
      {"transpose", [](OnBackend& o) { o.be().transpose(M(mem(o), 3, 8), M(mem(o), 3, 8)); }},
      {"transpose", [](OnBackend& o) { o.be().transpose(M(mem(o), 3, 8), M(mem(o), 8, 3, 4)); }},  // y strided
      {"crop", [](OnBackend& o) { o.be().crop(Maps(mem(o), 2, 4, 4), Maps(mem(o), 2, 5, 4)); }},
      {"unpatchify", [](OnBackend& o) { o.be().unpatchify(M(mem(o), 5, 8), 2, Maps(mem(o), 2, 4, 6)); }},  // 6 patches
      {"attention_mean",
       [](OnBackend& o) { o.be().attention_mean(M(mem(o), 3, 8), M(mem(o), 4, 8), 3, o.doubles(3), false); }},
      {"attention_mean",
       [](OnBackend& o) { o.be().attention_mean(M(mem(o), 3, 8), M(mem(o), 0, 8), 4, o.doubles(3), false); }},
      {"all_finite", [](OnBackend& o) { (void)o.be().all_finite(M(mem(o), 3, 8), M(mem(o), 3, 7)); }},
      {"gated_update",
       [](OnBackend& o) {
         const Floats G(3, 1.0f);
         (void)o.be().gated_update(M(mem(o), 3, 8), M(mem(o), 4, 8), G.data());
       }},
      {"gated_update", [](OnBackend& o) { (void)o.be().gated_update(M(mem(o), 3, 8), M(mem(o), 3, 8), nullptr); }},
  };
}

}  // namespace

TEST_CASE("every backend op refuses tensors that do not fit, naming the op, what it expected and what came") {
  for (const Named& be : backends())
    for (const MisfitRow& row : misfits()) {
      CAPTURE(be.name);
      CAPTURE(row.op);
      OnBackend on(*be.backend);
      std::string message;
      try {
        row.call(on);
      } catch (const ModelError& e) {
        message = e.what();
      }
      CHECK_MESSAGE(message.rfind(std::string(row.op) + ": expected ", 0) == 0, "message: '" << message << "'");
      CHECK(message.find(", got ") != std::string::npos);
    }
}

TEST_CASE("a backend tensor refuses an impossible shape and a range outside it") {
  static Floats host(64, 0.0f);
  const BackendPtr<float> p = host_as_backend(cpu_backend(), host.data());
  CHECK_THROWS_WITH_AS(M(p, 4, 8, 6), "backend tensor: expected ld >= cols, got [4, 8] with ld 6", ModelError);
  CHECK_THROWS_AS(M(p, 4, 8, 7), ModelError);  // one short
  CHECK_NOTHROW(M(p, 4, 8, 8));
  CHECK_THROWS_AS(M(p, -1, 8), ModelError);
  CHECK_THROWS_WITH_AS(M(nullptr, 2, 3), "backend tensor: expected memory for a non-empty matrix, got a null pointer for [2, 3]",
                       ModelError);
  CHECK_NOTHROW(M(nullptr, 0, 3));
  CHECK_THROWS_AS(Maps(nullptr, 1, 2, 2), ModelError);
  CHECK_THROWS_AS(Maps(p, 1, -2, 2), ModelError);
  const M m(p, 4, 8, 10);
  CHECK_THROWS_WITH_AS(m.middle_cols(6, 3), "backend tensor: expected a column range inside the matrix, got [6, 9) of 8",
                       ModelError);
  CHECK_THROWS_AS(m.middle_rows(2, 3), ModelError);
  const M k = m.middle_cols(2, 4).middle_rows(1, 2);
  CHECK(k.data() == p + 12);
  CHECK(k.rows() == 2);
  CHECK(k.cols() == 4);
  CHECK(k.ld() == 10);
  CHECK_FALSE(k.contiguous());
  CHECK(k.span() == 14u);
}
