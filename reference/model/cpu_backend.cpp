// The CPU backend: GEMMs through model/cpu_gemm.hpp (a GEMM library, or Eigen) and OpenMP loops; its memory is host
// memory (allocate: 64-byte aligned, zero-filled). The element ops are the network's former host loops, arithmetic unchanged.
// bf16 (CpuPrecision, model/cpu_backend.hpp): a Linear, Conv or ConvTranspose with bf16 weights (or any weights on the bf16
// backend) rounds its input to bfloat16 and runs model/cpu_bf16.hpp's GEMM (or oneDNN's bf16 convolution), the sums
// and the output fp32; bias, every element op, layernorm, softmax and RoPE are the fp32 code. Attention's two
// activation products (Q·Kᵀ, P·V) are bf16 x bf16 with fp32 sums too, except at bf16_fp32_attention.
#include <omp.h>

#include <Eigen/Dense>
#include <unsupported/Eigen/SpecialFunctions>
#include <algorithm>
#include <cmath>
#include <cstring>
#include <new>
#include <vector>

#include "afg/gate/attention_mean.hpp"
#include "afg/update/cpu.hpp"
#include "model/cpu_backend.hpp"
#include "model/cpu_bf16.hpp"
#include "model/cpu_gemm.hpp"
#include "model/error.hpp"
#include "model/fp16.hpp"
#include "model/vec_math.hpp"

namespace afg::ref {

namespace {

using RowMat = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using MMap = Eigen::Map<RowMat, 0, Eigen::OuterStride<>>;
using CVec = Eigen::Map<const Eigen::RowVectorXf>;

constexpr std::size_t kParallelElems = 1 << 15;  // below this, one thread wins (OpenMP region ~3-5 us)
constexpr int kQueryBlock = 140;  // attention: queries per block (the block's scores, 140 x nk floats, stay in L2)
constexpr Eigen::Index kConvTile = 512;         // conv2d: output pixels per tile (im2col columns of one GEMM)

constexpr std::size_t kParallelElementOps = std::size_t(1) << 16;  // element ops: one thread up to this many

constexpr double kParallelMacs = double(1 << 21);  // below ~2M multiply-adds a GEMM runs on one thread
// a large GEMM on two or more threads: split into one-thread library calls, as the conv2d tiles and attention blocks run
// (oneDNN's own threading was slower at most of the model's linear shapes, bench/model BM_Sgemm 2 library vs 2 split)
constexpr GemmThreading kGemmThreading = GemmThreading::split;

// C (= or +=) op(A) · op(B) (model/cpu_gemm.hpp) on all OpenMP threads for large products (inside a parallel region,
// or below ~2M multiply-adds, one thread).
void gemm(GemmShape s, const float* A, std::ptrdiff_t lda, bool at, const float* B, std::ptrdiff_t ldb, bool bt, float* C,
          std::ptrdiff_t ldc, bool accumulate) {
  const double macs = double(s.m) * double(s.k) * double(s.n);
  GemmKernel kernel;
  kernel.threads = omp_in_parallel() || macs < kParallelMacs ? 1 : omp_get_max_threads();
  kernel.threading = kGemmThreading;
  sgemm(kernel, s, A, lda, at, B, ldb, bt, C, ldc, accumulate);
}

std::vector<float>& scratch(int slot) {
  thread_local std::vector<float> buffers[2];
  return buffers[slot];
}

float* scratch_floats(int slot, std::size_t n) {
  auto& v = scratch(slot);
  if (v.size() < n) v.resize(n);
  return v.data();
}

// The im2col columns of output pixels [p0, p0 + n) (row-major over the output, width wo): col [in·k·k, n], row
// (ci, dy, dx) holds x[ci, oy·stride − pad + dy, ox·stride − pad + dx], zero outside the image.
void im2col_tile(const float* x, int h, int w, int in, int k, int stride, int pad, int wo, Eigen::Index p0,
                 Eigen::Index n, float* col) {
  const int kk = in * k * k;
  for (int r = 0; r < kk; ++r) {
    const int ci = r / (k * k), dy = (r / k) % k, dx = r % k;
    const float* src = x + static_cast<std::size_t>(ci) * h * w;
    float* dst = col + static_cast<std::size_t>(r) * n;
    for (Eigen::Index p = p0; p < p0 + n;) {  // one output-row segment at a time
      const int oy = static_cast<int>(p / wo), ox0 = static_cast<int>(p % wo);
      const int ox1 = static_cast<int>(std::min<Eigen::Index>(wo, ox0 + (p0 + n - p)));
      float* d = dst + (p - p0);  // d[ox - ox0] for ox in [ox0, ox1)
      const int iy = oy * stride - pad + dy;
      if (iy < 0 || iy >= h) {
        std::fill(d, d + (ox1 - ox0), 0.0f);
      } else if (stride == 1) {  // a zero margin and one contiguous run of the input row
        const int lo = std::clamp(pad - dx, ox0, ox1), hi = std::clamp(w + pad - dx, lo, ox1);
        std::fill(d, d + (lo - ox0), 0.0f);
        if (hi > lo) {  // input columns lo + dx − pad .. hi + dx − pad
          const float* s = src + static_cast<std::size_t>(iy) * w + (lo + dx - pad);
          std::copy(s, s + (hi - lo), d + (lo - ox0));
        }
        std::fill(d + (hi - ox0), d + (ox1 - ox0), 0.0f);
      } else {
        for (int ox = ox0; ox < ox1; ++ox) {
          const int ix = ox * stride - pad + dx;
          d[ox - ox0] = (ix >= 0 && ix < w) ? src[static_cast<std::size_t>(iy) * w + ix] : 0.0f;
        }
      }
      p += ox1 - ox0;
    }
  }
}

// bf16 operands (thread scratch): 0 a Linear's input, attention's P; 1 conv columns; 2 weights; 3 attention's Q, K, V
std::uint16_t* scratch_bf16(int slot, std::size_t n) {
  thread_local std::vector<std::uint16_t> buffers[4];
  auto& v = buffers[slot];
  if (v.size() < n) v.resize(n);
  return v.data();
}

// y [rows, cols] (contiguous) = bf16(x [rows, cols], row stride ld); rows over the threads when large
void matrix_to_bf16(const float* x, int rows, int cols, std::ptrdiff_t ld, std::uint16_t* y) {
#pragma omp parallel for schedule(static) if (static_cast<std::size_t>(rows) * cols > kParallelElementOps)
  for (int r = 0; r < rows; ++r)
    floats_to_bf16(x + r * ld, static_cast<std::size_t>(cols), y + static_cast<std::ptrdiff_t>(r) * cols);
}

// A weight's bf16 bits: its bf16 copy, or its floats rounded into scratch slot 2 (fp32 weights on the bf16 backend)
const std::uint16_t* weight_bf16(const std::uint16_t* w16, const float* w, std::size_t n) {
  if (w16 != nullptr) return w16;
  std::uint16_t* r = scratch_bf16(2, n);
  floats_to_bf16(w, n, r);
  return r;
}

void copy_floats(float* dst, const float* src, std::size_t n) {
  if (n != 0 && dst != src) std::memcpy(dst, src, sizeof(float) * n);
}

class CpuBackend final : public Backend {
 public:
  CpuBackend(ConvMethod conv, CpuPrecision precision) : conv_(conv), precision_(precision) {}
  const char* name() const override { return precision_ == CpuPrecision::fp32 ? "cpu" : "cpu-bf16"; }
  WeightFormat weight_format() const override {
    return precision_ == CpuPrecision::fp32 ? WeightFormat::fp32 : WeightFormat::bf16;
  }
  bool host_memory() const override { return true; }

 protected:
  // 64-byte aligned: a 512-bit access never spans two cache lines (the update step ran ~15% slower on the 16-byte
  // alignment of a large new[] / std::vector, bench/gate BM_Update offset:4)
  BackendPtr<float> do_allocate(std::size_t count) const override {
    auto* p = static_cast<float*>(::operator new[](std::max<std::size_t>(count, 1) * sizeof(float), std::align_val_t(64)));
    std::fill(p, p + count, 0.0f);
    return BackendPtr<float>::adopt(p);
  }
  void do_release(BackendPtr<float> p_mem) const override {
    float* p = p_mem.get();
    if (p != nullptr) ::operator delete[](p, std::align_val_t(64));
  }
  void do_upload(BackendPtr<float> dst, const float* host, std::size_t n) const override {
    copy_floats(dst.get(), host, n);
  }
  void do_download(float* host, BackendPtr<const float> src, std::size_t n) const override {
    copy_floats(host, src.get(), n);
  }
  void do_copy(BackendPtr<float> dst, BackendPtr<const float> src, std::size_t n) const override {
    copy_floats(dst.get(), src.get(), n);
  }

  void do_linear(BackendMatrix<const float> x_mat, const LinearW& w, BackendMatrix<float> y_mat,
                 bool accumulate) const override {
    const float* x = x_mat.data().get();
    float* y = y_mat.data().get();
    const int n = x_mat.rows(), ldx = x_mat.ld(), ldy = y_mat.ld();
    if (n == 0) return;
    if (bf16(w.w_bf16)) {  // Y (+)= bf16(X) · bf16(W)ᵀ + b
      std::uint16_t* X = scratch_bf16(0, static_cast<std::size_t>(n) * w.in);
      matrix_to_bf16(x, n, w.in, ldx, X);
      if (w.w_bf16_blocked) {
        gemm_bf16_blocked(n, X, w.in, w.w_bf16, w.out, w.in, w.b, y, ldy, accumulate);
        return;
      }
      const std::uint16_t* W = weight_bf16(w.w_bf16, w.w, static_cast<std::size_t>(w.out) * w.in);
      gemm_bf16({n, w.out, w.in}, X, w.in, false, W, w.in, true, w.b, y, ldy, accumulate);
      return;
    }
    gemm({n, w.out, w.in}, x, ldx, false, w.w, w.in, true, y, ldy, accumulate);  // Y = X · Wᵀ
    if (w.b == nullptr) return;
    MMap Y(y, n, w.out, Eigen::OuterStride<>(ldy));
    const CVec b(w.b, w.out);
#pragma omp parallel for schedule(static) if (static_cast<std::size_t>(n) * w.out > kParallelElems)
    for (int i = 0; i < n; ++i) Y.row(i) += b;
  }

  void do_layernorm(BackendMatrix<const float> x_mat, const NormW& w, float eps,
                    BackendMatrix<float> y_mat) const override {
    const float* x = x_mat.data().get();
    float* y = y_mat.data().get();
    const int n = x_mat.rows(), ldx = x_mat.ld(), ldy = y_mat.ld(), d = w.dim;
#pragma omp parallel for schedule(static) if (static_cast<std::size_t>(n) * d > kParallelElems)
    for (int i = 0; i < n; ++i) {
      const float* xi = x + static_cast<std::size_t>(i) * ldx;
      float* yi = y + static_cast<std::size_t>(i) * ldy;
      // moments in double, then PyTorch's float epilogue: y = (x * rstd + (-rstd * mean)) * w + b
      double mean = 0.0, v = 0.0;
      row_moments(xi, d, mean, v);  // vec_math.hpp
      const float m = static_cast<float>(mean);
      const float var = static_cast<float>(v);
      const float rstd = 1.0f / std::sqrt(var + eps);
      const float bias = -rstd * m;
      for (int j = 0; j < d; ++j) {
        const float xs = xi[j] * rstd;
        const float xb = xs + bias;
        const float xw = xb * w.w[j];
        yi[j] = xw + w.b[j];
      }
    }
  }

  void do_gelu(BackendPtr<float> x_mem, std::size_t count) const override {
    float* x = x_mem.get();
    // x * 0.5 * (1 + erf(x / sqrt 2)); Eigen's vectorised float erf (rational approximation, a few ulp)
    constexpr std::size_t kChunk = 1 << 14;
    const auto chunks = static_cast<std::ptrdiff_t>((count + kChunk - 1) / kChunk);
#pragma omp parallel for schedule(static) if (count > kParallelElems)
    for (std::ptrdiff_t c = 0; c < chunks; ++c) {
      const std::size_t b = static_cast<std::size_t>(c) * kChunk, n = std::min(kChunk, count - b);
      Eigen::Map<Eigen::ArrayXf> a(x + b, static_cast<Eigen::Index>(n));
      a = 0.5f * a * (1.0f + (a * 0.70710678118654752440f).erf());
    }
  }

  void do_rope2d(BackendMatrix<float> x_mat, int heads, const std::int64_t* pos, float base, bool fp16) const override {
    float* x = x_mat.data().get();
    const int n = x_mat.rows(), ld = x_mat.ld(), hd = x_mat.cols() / heads, q = hd / 4;
    float inv_freq[256];
    std::vector<float> big;
    float* inv = inv_freq;
    if (q > 256) {
      big.resize(q);
      inv = big.data();
    }
    for (int j = 0; j < q; ++j) inv[j] = 1.0f / std::pow(base, static_cast<float>(j) / static_cast<float>(q));
    // per row and half: the q angles' cos and sin, then each head's u = t[0, q) and v = t[q, 2q) as vectors
#pragma omp parallel for schedule(static) if (static_cast<std::size_t>(n) * heads * hd > kParallelElems)
    for (int i = 0; i < n; ++i) {
      float* row = x + static_cast<std::size_t>(i) * ld;
      float* cs = scratch_floats(0, 4 * static_cast<std::size_t>(q));  // cos [q], sin [q], nu [q], nv [q]
      float *c = cs, *s = cs + q, *nu = cs + 2 * q, *nv = cs + 3 * q;
      for (int half = 0; half < 2; ++half) {
        const float p = static_cast<float>(pos[2 * i + half]);
        for (int j = 0; j < q; ++j) {
          const float f = p * inv[j];
          c[j] = std::cos(f);
          s[j] = std::sin(f);
        }
        for (int h = 0; h < heads; ++h) {
          float* t = row + h * hd + half * (hd / 2);
          if (fp16) round_to_half(t, 2 * q);
          for (int j = 0; j < q; ++j) {
            const float u = t[j], v = t[j + q];
            nu[j] = u * c[j] - v * s[j];
            nv[j] = v * c[j] + u * s[j];
          }
          std::copy(nu, nu + q, t);
          std::copy(nv, nv + q, t + q);
          if (fp16) round_to_half(t, 2 * q);
        }
      }
    }
  }

  // Per (head, query block) task: S = Q_h·K_hᵀ, row softmax of S·hd^-½, O_h = P·V_h. bf16: Q, K and V rounded to
  // bf16 once for every head and block, P rounded as softmax writes it.
  void do_attention(BackendMatrix<const float> q, BackendMatrix<const float> k, BackendMatrix<const float> v, int heads,
                    BackendMatrix<float> out) const override {
    const int nq = q.rows(), nk = k.rows(), C = q.cols(), hd = C / heads;
    const float scale = 1.0f / std::sqrt(static_cast<float>(hd));
    const int blocks = (nq + kQueryBlock - 1) / kQueryBlock;
    const int tasks = heads * blocks;
    const bool par = static_cast<std::size_t>(nq) * nk * heads > kParallelElems;
    const bool b16 = precision_ == CpuPrecision::bf16;
    std::uint16_t *Qb = nullptr, *Kb = nullptr, *Vb = nullptr;  // [n, C] each, contiguous
    if (b16) {
      Qb = scratch_bf16(3, (static_cast<std::size_t>(nq) + 2 * static_cast<std::size_t>(nk)) * C);
      Kb = Qb + static_cast<std::size_t>(nq) * C;
      Vb = Kb + static_cast<std::size_t>(nk) * C;
      matrix_to_bf16(q.data().get(), nq, C, q.ld(), Qb);
      matrix_to_bf16(k.data().get(), nk, C, k.ld(), Kb);
      matrix_to_bf16(v.data().get(), nk, C, v.ld(), Vb);
    }
#pragma omp parallel for schedule(dynamic) if (par)
    for (int t = 0; t < tasks; ++t) {
      const int h = t / blocks, b = t % blocks;
      const int q0 = b * kQueryBlock, bn = std::min(kQueryBlock, nq - q0);
      // head h of query rows [q0, q0 + bn): columns h·hd .. h·hd + hd of each matrix (the op checked the shapes)
      float* sbuf = scratch_floats(0, static_cast<std::size_t>(bn) * nk);
      float* O = out.row(q0).get() + h * hd;
      if (b16) {
        gemm_bf16({bn, nk, hd}, Qb + static_cast<std::size_t>(q0) * C + h * hd, C, false, Kb + h * hd, C, true, nullptr,
                  sbuf, nk, false);
      } else {
        sgemm({bn, nk, hd}, q.row(q0).get() + h * hd, q.ld(), false, k.data().get() + h * hd, k.ld(), true, sbuf, nk,
              false);  // S = Q_h · K_hᵀ
      }
      // softmax per row, vectorised (vec_math.hpp: the scalar std::exp cost more than the two GEMMs around it)
      std::uint16_t* Pb = b16 ? scratch_bf16(0, static_cast<std::size_t>(bn) * nk) : nullptr;
      for (int i = 0; i < bn; ++i) {
        float* r = sbuf + static_cast<std::size_t>(i) * nk;
        for (int j = 0; j < nk; ++j) r[j] *= scale;
        softmax_row(r, nk);
        if (b16) floats_to_bf16(r, static_cast<std::size_t>(nk), Pb + static_cast<std::size_t>(i) * nk);
      }
      if (b16) {
        gemm_bf16({bn, hd, nk}, Pb, nk, false, Vb + h * hd, C, false, nullptr, O, out.ld(), false);
      } else {
        sgemm({bn, hd, nk}, sbuf, nk, false, v.data().get() + h * hd, v.ld(), false, O, out.ld(), false);  // O_h = P · V_h
      }
    }
  }

  // Tiles of at most kConvTile output pixels, the tiles spread over the OpenMP threads; each thread gathers its
  // tile's im2col columns (k = 1: none) and runs a one-thread GEMM on them. Narrow, cache-sized GEMMs ran 1.5x
  // faster here than one wide GEMM split by columns, and the tiling does not depend on the thread count.
  void do_conv2d(BackendMaps<const float> x_maps, const ConvW& c, int stride, int pad,
                 BackendMaps<float> y_maps) const override {
    const float* x = x_maps.data().get();
    float* y = y_maps.data().get();
    const int h = x_maps.height(), w = x_maps.width();
    const int k = c.kh;
    const bool direct = k == 1 && stride == 1 && pad == 0;  // a 1x1 conv reads x as it is: one GEMM, no im2col
    // oneDNN's convolution in the weights' precision (model/cpu_conv.hpp); fp32 weights on the bf16 backend: im2col
    if (conv_ == ConvMethod::onednn && onednn_takes(k, stride, pad) &&
        (c.w_bf16 != nullptr || precision_ == CpuPrecision::fp32)) {
      conv2d_onednn(x, h, w, c, stride, pad, y);
      return;
    }
    const int ho = (h + 2 * pad - k) / stride + 1, wo = (w + 2 * pad - k) / stride + 1;
    const int kk = c.in * k * k;
    const Eigen::Index P = static_cast<Eigen::Index>(ho) * wo, HW = static_cast<Eigen::Index>(h) * w;
    const bool b16 = bf16(c.w_bf16);
    std::vector<std::uint16_t> rounded;  // fp32 weights on the bf16 backend
    if (b16 && c.w_bf16 == nullptr) {
      rounded.resize(static_cast<std::size_t>(c.out) * kk);
      floats_to_bf16(c.w, rounded.size(), rounded.data());
    }
    const std::uint16_t* W16 = c.w_bf16 != nullptr ? c.w_bf16 : rounded.data();
    const Eigen::Index tiles = (P + kConvTile - 1) / kConvTile, tile = (P + tiles - 1) / tiles;
    const bool par = static_cast<double>(c.out) * kk * P > kParallelMacs && tiles > 1;
#pragma omp parallel for schedule(static) if (par)
    for (Eigen::Index t = 0; t < tiles; ++t) {
      const Eigen::Index p0 = t * tile, n = std::min(tile, P - p0);
      MMap Y(y + p0, c.out, n, Eigen::OuterStride<>(P));
      if (b16) {  // Y = bf16(W) · bf16(col)
        std::uint16_t* col16 = scratch_bf16(1, static_cast<std::size_t>(kk) * n);
        if (direct) {
          matrix_to_bf16(x + p0, kk, int(n), HW, col16);
        } else {
          float* col = scratch_floats(1, static_cast<std::size_t>(kk) * n);
          im2col_tile(x, h, w, c.in, k, stride, pad, wo, p0, n, col);
          floats_to_bf16(col, static_cast<std::size_t>(kk) * n, col16);
        }
        gemm_bf16({c.out, int(n), kk}, W16, kk, false, col16, n, false, nullptr, y + p0, P, false);
      } else if (direct) {
        sgemm({c.out, int(n), kk}, c.w, kk, false, x + p0, HW, false, y + p0, P, false);  // Y = W · X
      } else {
        float* col = scratch_floats(1, static_cast<std::size_t>(kk) * n);
        im2col_tile(x, h, w, c.in, k, stride, pad, wo, p0, n, col);
        sgemm({c.out, int(n), kk}, c.w, kk, false, col, n, false, y + p0, P, false);  // Y = W · col
      }
      if (c.b != nullptr) Y.colwise() += Eigen::Map<const Eigen::VectorXf>(c.b, c.out);
    }
  }

  void do_conv_transpose2d(BackendMaps<const float> x_maps, const ConvW& c, BackendMaps<float> y_maps) const override {
    const float* x = x_maps.data().get();
    float* y = y_maps.data().get();
    const int h = x_maps.height(), w = x_maps.width();
    const int k = c.kh, kk = k * k;
    const Eigen::Index hw = static_cast<Eigen::Index>(h) * w;
    float* t = scratch_floats(1, static_cast<std::size_t>(c.out) * kk * hw);
    const int rows = c.out * kk;  // T [out·k·k, hw] = Wᵀ · X, W [in, out·k·k], X [in, hw]
    if (bf16(c.w_bf16)) {
      const std::uint16_t* W = weight_bf16(c.w_bf16, c.w, static_cast<std::size_t>(c.in) * rows);
      std::uint16_t* X = scratch_bf16(0, static_cast<std::size_t>(c.in) * hw);
      matrix_to_bf16(x, c.in, static_cast<int>(hw), hw, X);
      gemm_bf16({rows, static_cast<int>(hw), c.in}, W, rows, true, X, hw, false, nullptr, t, hw, false);
    } else {
      gemm({rows, static_cast<int>(hw), c.in}, c.w, rows, true, x, hw, false, t, hw, false);
    }
    const int wo = w * k;
#pragma omp parallel for schedule(static) if (static_cast<std::size_t>(c.out) * kk * hw > kParallelElems)
    for (int o = 0; o < c.out; ++o) {
      const float b = c.b != nullptr ? c.b[o] : 0.0f;
      for (int dy = 0; dy < k; ++dy)
        for (int dx = 0; dx < k; ++dx) {
          const float* src = t + (static_cast<std::size_t>(o) * kk + dy * k + dx) * hw;
          for (int iy = 0; iy < h; ++iy)
            for (int ix = 0; ix < w; ++ix)
              y[(static_cast<std::size_t>(o) * h * k + iy * k + dy) * wo + ix * k + dx] = src[iy * w + ix] + b;
        }
    }
  }

  // Bilinear, align_corners: y = ly0·(lx0·a + lx1·b) + ly1·(lx0·c + lx1·d). Each channel's source rows are blended
  // along x once (the bracketed terms, one per source row and output column), then each output row blends two of them.
  void do_upsample2x(BackendMaps<const float> x_maps, BackendMaps<float> y_maps) const override {
    const float* x = x_maps.data().get();
    float* y = y_maps.data().get();
    const int c = x_maps.channels(), h = x_maps.height(), w = x_maps.width();
    const int ho = 2 * h, wo = 2 * w;
    const float sh = ho > 1 ? static_cast<float>(h - 1) / static_cast<float>(ho - 1) : 0.0f;
    const float sw = wo > 1 ? static_cast<float>(w - 1) / static_cast<float>(wo - 1) : 0.0f;
    std::vector<int> x0(wo), x1(wo);
    std::vector<float> lx0(wo), lx1(wo);
    for (int ox = 0; ox < wo; ++ox) {
      const float fx = sw * static_cast<float>(ox);
      x0[ox] = static_cast<int>(fx);
      x1[ox] = x0[ox] + (x0[ox] < w - 1 ? 1 : 0);
      lx1[ox] = fx - static_cast<float>(x0[ox]);
      lx0[ox] = 1.0f - lx1[ox];
    }
#pragma omp parallel for schedule(static) if (static_cast<std::size_t>(c) * ho * wo > kParallelElems)
    for (int ch = 0; ch < c; ++ch) {
      const float* src = x + static_cast<std::size_t>(ch) * h * w;
      float* dst = y + static_cast<std::size_t>(ch) * ho * wo;
      float* blended = scratch_floats(1, static_cast<std::size_t>(h) * wo);  // [h, wo]: source rows blended along x
      for (int sy = 0; sy < h; ++sy) {
        const float* row = src + static_cast<std::size_t>(sy) * w;
        float* b = blended + static_cast<std::size_t>(sy) * wo;
        for (int ox = 0; ox < wo; ++ox) b[ox] = lx0[ox] * row[x0[ox]] + lx1[ox] * row[x1[ox]];
      }
      for (int oy = 0; oy < ho; ++oy) {
        const float fy = sh * static_cast<float>(oy);
        const int y0 = static_cast<int>(fy);
        const int y1 = y0 + (y0 < h - 1 ? 1 : 0);
        const float ly1 = fy - static_cast<float>(y0), ly0 = 1.0f - ly1;
        const float* b0 = blended + static_cast<std::size_t>(y0) * wo;
        const float* b1 = blended + static_cast<std::size_t>(y1) * wo;
        float* out = dst + static_cast<std::size_t>(oy) * wo;
        for (int ox = 0; ox < wo; ++ox) out[ox] = ly0 * b0[ox] + ly1 * b1[ox];
      }
    }
  }

  void do_add(BackendPtr<float> x_mem, BackendPtr<const float> y_mem, std::size_t n) const override {
    float* x = x_mem.get();
    const float* y = y_mem.get();
    const auto m = static_cast<std::ptrdiff_t>(n);
#pragma omp parallel for schedule(static) if (n > kParallelElementOps)
    for (std::ptrdiff_t i = 0; i < m; ++i) x[i] += y[i];
  }

  void do_add_row(BackendMatrix<float> x_mat, BackendPtr<const float> v_mem) const override {
    float* x = x_mat.data().get();
    const float* v = v_mem.get();
    const int rows = x_mat.rows(), ld = x_mat.ld(), n = x_mat.cols();
    for (int r = 0; r < rows; ++r) {
      float* xr = x + static_cast<std::size_t>(r) * ld;
      for (int j = 0; j < n; ++j) xr[j] += v[j];
    }
  }

  void do_column_mean(BackendMatrix<const float> x_mat, BackendPtr<float> mean_mem) const override {
    const float* x = x_mat.data().get();
    float* mean = mean_mem.get();
    const int rows = x_mat.rows(), cols = x_mat.cols(), ld = x_mat.ld();
    // row by row (contiguous reads); each column still sums r = 0..rows-1 in order, so the result is unchanged
    std::vector<double> s(static_cast<std::size_t>(cols), 0.0);
    for (int r = 0; r < rows; ++r) {
      const float* xr = x + static_cast<std::size_t>(r) * ld;
      for (int j = 0; j < cols; ++j) s[static_cast<std::size_t>(j)] += xr[j];
    }
    for (int j = 0; j < cols; ++j) mean[j] = static_cast<float>(s[static_cast<std::size_t>(j)] / rows);
  }

  void do_silu(BackendPtr<const float> x_mem, BackendPtr<float> y_mem, std::size_t n) const override {
    const float* x = x_mem.get();
    float* y = y_mem.get();
    for (std::size_t i = 0; i < n; ++i) y[i] = x[i] * (1.0f / (1.0f + std::exp(-x[i])));
  }

  void do_modulate(BackendMatrix<float> x_mat, BackendPtr<const float> shift_mem,
                   BackendPtr<const float> scale_mem) const override {
    float* x = x_mat.data().get();
    const int rows = x_mat.rows(), cols = x_mat.cols(), ld = x_mat.ld();
    const float* shift = shift_mem.get();
    const float* scale = scale_mem.get();
    for (int r = 0; r < rows; ++r)
      for (int j = 0; j < cols; ++j) {
        float& e = x[static_cast<std::size_t>(r) * ld + j];
        e = e * (1.0f + scale[j]) + shift[j];
      }
  }

  void do_relu(BackendPtr<const float> x_mem, BackendPtr<float> y_mem, std::size_t n) const override {
    const float* x = x_mem.get();
    float* y = y_mem.get();
    const auto m = static_cast<std::ptrdiff_t>(n);
#pragma omp parallel for schedule(static) if (n > kParallelElementOps)
    for (std::ptrdiff_t i = 0; i < m; ++i) y[i] = x[i] > 0.0f ? x[i] : 0.0f;
  }

  void do_transpose(BackendMatrix<const float> x_mat, BackendMatrix<float> y_mat) const override {
    const float* x = x_mat.data().get();
    float* y = y_mat.data().get();
    const int rows = x_mat.rows(), cols = x_mat.cols(), ld = x_mat.ld(), ldy = y_mat.ld();
    // in 32 x 32 tiles, so that the rows read and the rows written of a tile stay in cache; tiles of columns over the
    // threads (a DPT head's token maps: 768 x 1024 floats, 2 ms a call when written column by column)
    constexpr int kTile = 32;
    const int col_tiles = (cols + kTile - 1) / kTile;
#pragma omp parallel for schedule(static) if (static_cast<std::size_t>(rows) * cols > kParallelElems)
    for (int ct = 0; ct < col_tiles; ++ct) {
      const int c0 = ct * kTile, c1 = std::min(cols, c0 + kTile);
      for (int r0 = 0; r0 < rows; r0 += kTile) {
        const int r1 = std::min(rows, r0 + kTile);
        for (int c = c0; c < c1; ++c)
          for (int r = r0; r < r1; ++r) y[static_cast<std::size_t>(c) * ldy + r] = x[static_cast<std::size_t>(r) * ld + c];
      }
    }
  }

  void do_crop(BackendMaps<const float> x_maps, BackendMaps<float> y_maps) const override {
    const float* x = x_maps.data().get();
    float* y = y_maps.data().get();
    const int c = x_maps.channels(), h = x_maps.height(), w = x_maps.width(), ho = y_maps.height(), wo = y_maps.width();
    for (int ch = 0; ch < c; ++ch)
      for (int i = 0; i < ho; ++i)
        std::memcpy(y + (static_cast<std::size_t>(ch) * ho + i) * wo, x + (static_cast<std::size_t>(ch) * h + i) * w,
                    sizeof(float) * wo);
  }

  void do_unpatchify(BackendMatrix<const float> x_mat, int p, BackendMaps<float> y_maps) const override {
    const float* x = x_mat.data().get();
    float* y = y_maps.data().get();
    const int c = y_maps.channels(), height = y_maps.height(), width = y_maps.width(), gh = height / p, gw = width / p;
    const int pp = p * p, ldx = x_mat.ld();
    for (int gy = 0; gy < gh; ++gy)
      for (int gx = 0; gx < gw; ++gx) {
        const float* src = x + static_cast<std::size_t>(gy * gw + gx) * ldx;
        for (int cc = 0; cc < c; ++cc)
          for (int dy = 0; dy < p; ++dy)
            for (int dx = 0; dx < p; ++dx)
              y[(static_cast<std::size_t>(cc) * height + gy * p + dy) * width + gx * p + dx] = src[cc * pp + dy * p + dx];
      }
  }

  // the library's layer form, as the host rule runs it (the result does not depend on the thread count)
  void do_attention_mean(BackendMatrix<const float> q, BackendMatrix<const float> k, int head_dim,
                         BackendPtr<double> x_mem, bool accumulate) const override {
    double* x = x_mem.get();
    const int n = q.rows(), cols = q.cols();
    thread_local std::vector<double> kbar, contrib;
    thread_local std::vector<float> kbar_t;
    kbar.resize(static_cast<std::size_t>(cols));
    kbar_t.resize(static_cast<std::size_t>(cols));
    contrib.resize(static_cast<std::size_t>(n));
    const int threads = static_cast<afg::Index>(n) * cols >= afg::CpuExecutor::kDefaultParallelThreshold
                            ? omp_get_max_threads() : 1;
    // a non-finite value stays in x: the rule's observe_attention_sums rejects it
    (void)afg::detail::layer_contribution_nothrow(library_view<afg::Host>(q), library_view<afg::Host>(k), head_dim,
                                                  kbar.data(), kbar_t.data(), contrib.data(), threads);
    for (int j = 0; j < n; ++j) x[j] = accumulate ? x[j] + contrib[static_cast<std::size_t>(j)] : contrib[static_cast<std::size_t>(j)];
  }
  bool do_all_finite(BackendMatrix<const float> a, BackendMatrix<const float> b) const override {
    return afg::CpuExecutor{}.all_finite(library_view<afg::Host>(a), library_view<afg::Host>(b));
  }
  afg::UpdateNorms do_gated_update(BackendMatrix<float> S, BackendMatrix<const float> S_hat,
                                   const float* G) const override {
    return afg::CpuExecutor{}(library_view<afg::Host>(S), library_view<afg::Host>(S_hat), G);
  }

 private:
  // a GEMM weight runs in bf16 where it is bf16 (w16 set) or this backend is
  bool bf16(const std::uint16_t* w16) const { return w16 != nullptr || precision_ != CpuPrecision::fp32; }
  ConvMethod conv_;  // conv2d: oneDNN's primitive or im2col + GEMM (model/cpu_conv.hpp)
  CpuPrecision precision_;
};

}  // namespace

const char* to_string(CpuPrecision p) {
  switch (p) {
    case CpuPrecision::fp32: return "fp32";
    case CpuPrecision::bf16: return "bf16";
    case CpuPrecision::bf16_fp32_attention: return "bf16_fp32_attention";
  }
  return "?";
}

const Backend& cpu_backend(ConvMethod conv, CpuPrecision precision) {
  static const CpuBackend backends[2][3] = {
      {{ConvMethod::onednn, CpuPrecision::fp32}, {ConvMethod::onednn, CpuPrecision::bf16},
       {ConvMethod::onednn, CpuPrecision::bf16_fp32_attention}},
      {{ConvMethod::gemm, CpuPrecision::fp32}, {ConvMethod::gemm, CpuPrecision::bf16},
       {ConvMethod::gemm, CpuPrecision::bf16_fp32_attention}}};
  if (!conv_method_available(conv)) throw ModelError(std::string("cpu backend: this build has no ") + to_string(conv) + " convolution");
  if (precision != CpuPrecision::fp32) {
    const std::string missing = cpu_bf16_missing();
    if (!missing.empty()) throw ModelError(std::string("cpu backend ") + to_string(precision) + ": " + missing);
  }
  return backends[conv == ConvMethod::onednn ? 0 : 1][static_cast<int>(precision)];
}

const Backend& cpu_backend(ConvMethod conv) { return cpu_backend(conv, CpuPrecision::fp32); }

const Backend& cpu_backend() {
  static const Backend& backend = cpu_backend(default_conv_method());
  return backend;
}

const Backend& cpu_bf16_backend() { return cpu_backend(default_conv_method(), CpuPrecision::bf16); }

}  // namespace afg::ref
