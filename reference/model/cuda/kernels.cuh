// reference/model/cuda/kernels.cuh — the network's and the gate's element kernels (backend.hpp's ops), one thread per element or one block per row.
// Private to the CUDA backend: included by cuda/ops.cu only (the op launches' translation unit, the kernels in its
// anonymous namespace).
#pragma once

#include <cuda_fp16.h>
#include <cuda_runtime.h>

#include <cstddef>

#include "afg/gate/cuda.cuh"
#include "afg/update/cuda.cuh"
#include "model/cuda/launch.cuh"

namespace afg::ref {
namespace {

// ---- element kernels --------------------------------------------------------------------------------------------
__global__ void add_row_bias(float* y, int n, int out, long long ldy, const float* b) {
  const std::size_t total = std::size_t(n) * out;
  for (std::size_t e = blockIdx.x * std::size_t(blockDim.x) + threadIdx.x; e < total; e += std::size_t(gridDim.x) * blockDim.x) {
    const std::size_t i = e / out, j = e % out;
    y[i * ldy + j] += b[j];
  }
}

// y[o, p] += b[o] for an [out x hw] matrix
__global__ void add_channel_bias(float* y, int out, std::size_t hw, const float* b) {
  const std::size_t total = std::size_t(out) * hw;
  for (std::size_t e = blockIdx.x * std::size_t(blockDim.x) + threadIdx.x; e < total; e += std::size_t(gridDim.x) * blockDim.x)
    y[e] += b[e / hw];
}

constexpr int kNormThreads = afg::cuda_detail::kReduceThreads;  // one block per row, block_sum's width
using afg::cuda_detail::block_sum;

__global__ void layernorm_kernel(const float* x, long long ldx, int d, const float* w, const float* b, float eps, float* y,
                                 long long ldy) {
  __shared__ double sh[kNormThreads];
  const float* xi = x + std::size_t(blockIdx.x) * ldx;
  float* yi = y + std::size_t(blockIdx.x) * ldy;
  double s = 0;
  for (int j = threadIdx.x; j < d; j += kNormThreads) s += xi[j];
  const double mean = block_sum(s, sh) / d;
  double v = 0;
  for (int j = threadIdx.x; j < d; j += kNormThreads) {
    const double c = xi[j] - mean;
    v += c * c;
  }
  v = block_sum(v, sh);
  const float m = float(mean), var = float(v / d);
  const float rstd = 1.0f / sqrtf(__fadd_rn(var, eps));
  const float bias = -rstd * m;
  for (int j = threadIdx.x; j < d; j += kNormThreads)  // the CPU's epilogue, no contraction into FMA
    yi[j] = __fadd_rn(__fmul_rn(__fadd_rn(__fmul_rn(xi[j], rstd), bias), w[j]), b[j]);
}

__global__ void gelu_kernel(float* x, std::size_t count) {
  for (std::size_t e = blockIdx.x * std::size_t(blockDim.x) + threadIdx.x; e < count; e += std::size_t(gridDim.x) * blockDim.x) {
    const float a = x[e];
    x[e] = 0.5f * a * (1.0f + erff(a * 0.70710678118654752440f));
  }
}

__device__ inline float half_round(float f) { return __half2float(__float2half_rn(f)); }

// one thread per (row, half, j < Q, head); x is [n x heads·hd], row stride ld
__global__ void rope2d_kernel(float* x, int n, long long ld, int heads, int hd, const long long* pos, const float* inv,
                              bool fp16) {
  const int q = hd / 4;
  const std::size_t total = std::size_t(n) * 2 * q * heads;
  for (std::size_t e = blockIdx.x * std::size_t(blockDim.x) + threadIdx.x; e < total; e += std::size_t(gridDim.x) * blockDim.x) {
    const int h = int(e % heads);
    const int j = int((e / heads) % q);
    const int half = int((e / (std::size_t(heads) * q)) % 2);
    const std::size_t i = e / (std::size_t(heads) * q * 2);
    const float f = __fmul_rn(float(pos[2 * i + half]), inv[j]);
    const float c = cosf(f), s = sinf(f);
    float* t = x + i * std::size_t(ld) + std::size_t(h) * hd + half * (hd / 2);
    float u = t[j], v = t[j + q];
    if (fp16) {
      u = half_round(u);
      v = half_round(v);
    }
    float nu = __fsub_rn(__fmul_rn(u, c), __fmul_rn(v, s)), nv = __fadd_rn(__fmul_rn(v, c), __fmul_rn(u, s));
    if (fp16) {
      nu = half_round(nu);
      nv = half_round(nv);
    }
    t[j] = nu;
    t[j + q] = nv;
  }
}

// one block per row of S [rows x nk]: r *= scale, softmax (max-subtracted exp, normalised by 1/sum)
__global__ void softmax_rows(float* s, int nk, float scale) {
  __shared__ float red[256];
  float* r = s + std::size_t(blockIdx.x) * nk;
  float m = -INFINITY;
  for (int j = threadIdx.x; j < nk; j += 256) {
    const float v = r[j] * scale;
    r[j] = v;
    m = fmaxf(m, v);
  }
  red[threadIdx.x] = m;
  __syncthreads();
  for (int w = 128; w > 0; w /= 2) {
    if (int(threadIdx.x) < w) red[threadIdx.x] = fmaxf(red[threadIdx.x], red[threadIdx.x + w]);
    __syncthreads();
  }
  m = red[0];
  __syncthreads();
  float sum = 0;
  for (int j = threadIdx.x; j < nk; j += 256) {
    const float e = expf(r[j] - m);
    r[j] = e;
    sum += e;
  }
  red[threadIdx.x] = sum;
  __syncthreads();
  for (int w = 128; w > 0; w /= 2) {
    if (int(threadIdx.x) < w) red[threadIdx.x] += red[threadIdx.x + w];
    __syncthreads();
  }
  const float inv = 1.0f / red[0];
  for (int j = threadIdx.x; j < nk; j += 256) r[j] *= inv;
}

// col [kk x (nr·wo)] for output rows r0 .. r0 + nr of a k x k, stride, pad convolution of x [in, h, w]
__global__ void im2col_kernel(const float* x, int h, int w, int k, int stride, int pad, int wo, int r0, int nr, int kk,
                              float* col) {
  const std::size_t cols = std::size_t(nr) * wo, total = std::size_t(kk) * cols;
  for (std::size_t e = blockIdx.x * std::size_t(blockDim.x) + threadIdx.x; e < total; e += std::size_t(gridDim.x) * blockDim.x) {
    const int r = int(e / cols);
    const int oy = int((e % cols) / wo), ox = int(e % wo);
    const int ci = r / (k * k), dy = (r / k) % k, dx = r % k;
    const int iy = (r0 + oy) * stride - pad + dy, ix = ox * stride - pad + dx;
    col[e] = (iy >= 0 && iy < h && ix >= 0 && ix < w) ? x[(std::size_t(ci) * h + iy) * w + ix] : 0.0f;
  }
}

// y[o, iy·k + dy, ix·k + dx] = t[(o·kk + dy·k + dx), iy·w + ix] + b[o]
__global__ void convt_scatter(const float* t, int out, int h, int w, int k, const float* b, float* y) {
  const int kk = k * k, wo = w * k;
  const std::size_t hw = std::size_t(h) * w, total = std::size_t(out) * kk * hw;
  for (std::size_t e = blockIdx.x * std::size_t(blockDim.x) + threadIdx.x; e < total; e += std::size_t(gridDim.x) * blockDim.x) {
    const std::size_t row = e / hw, p = e % hw;
    const int o = int(row / kk), dy = int(row % kk) / k, dx = int(row % kk) % k;
    const int iy = int(p / w), ix = int(p % w);
    y[(std::size_t(o) * h * k + std::size_t(iy) * k + dy) * wo + std::size_t(ix) * k + dx] = t[e] + (b ? b[o] : 0.0f);
  }
}

__global__ void upsample2x_kernel(const float* x, int c, int h, int w, float sh, float sw, float* y) {
  const int ho = 2 * h, wo = 2 * w;
  const std::size_t total = std::size_t(c) * ho * wo;
  for (std::size_t e = blockIdx.x * std::size_t(blockDim.x) + threadIdx.x; e < total; e += std::size_t(gridDim.x) * blockDim.x) {
    const int ch = int(e / (std::size_t(ho) * wo)), oy = int((e / wo) % ho), ox = int(e % wo);
    const float* src = x + std::size_t(ch) * h * w;
    const float fy = __fmul_rn(sh, float(oy));
    const int y0 = int(fy), y1 = y0 + (y0 < h - 1 ? 1 : 0);
    const float ly1 = __fsub_rn(fy, float(y0)), ly0 = __fsub_rn(1.0f, ly1);
    const float fx = __fmul_rn(sw, float(ox));
    const int x0 = int(fx), x1 = x0 + (x0 < w - 1 ? 1 : 0);
    const float lx1 = __fsub_rn(fx, float(x0)), lx0 = __fsub_rn(1.0f, lx1);
    const float top = __fadd_rn(__fmul_rn(lx0, src[y0 * w + x0]), __fmul_rn(lx1, src[y0 * w + x1]));
    const float bot = __fadd_rn(__fmul_rn(lx0, src[y1 * w + x0]), __fmul_rn(lx1, src[y1 * w + x1]));
    y[e] = __fadd_rn(__fmul_rn(ly0, top), __fmul_rn(ly1, bot));
  }
}

// ---- the network's element ops (backend.hpp), grid-stride ----------------------------------------------------------

__global__ void add_kernel(float* x, const float* y, std::size_t n) {
  AFG_GRID_STRIDE(e, n) x[e] = __fadd_rn(x[e], y[e]);
}

__global__ void add_row_kernel(float* x, int rows, long long ld, const float* v, int n) {
  AFG_GRID_STRIDE(e, std::size_t(rows) * n) {
    const std::size_t r = e / n, j = e % n;
    x[r * ld + j] = __fadd_rn(x[r * ld + j], v[j]);
  }
}

// one thread per column, rows summed in order in double: the CPU backend's arithmetic exactly
__global__ void column_mean_kernel(const float* x, int rows, int cols, long long ld, float* mean) {
  AFG_GRID_STRIDE(j, std::size_t(cols)) {
    double s = 0.0;
    for (int r = 0; r < rows; ++r) s += x[std::size_t(r) * ld + j];
    mean[j] = float(s / rows);
  }
}

__global__ void silu_kernel(const float* x, float* y, std::size_t n) {
  AFG_GRID_STRIDE(e, n) y[e] = __fmul_rn(x[e], 1.0f / (1.0f + expf(-x[e])));
}

__global__ void modulate_kernel(float* x, int rows, int cols, long long ld, const float* shift, const float* scale) {
  AFG_GRID_STRIDE(e, std::size_t(rows) * cols) {
    const std::size_t r = e / cols, j = e % cols;
    float& v = x[r * ld + j];
    v = __fadd_rn(__fmul_rn(v, __fadd_rn(1.0f, scale[j])), shift[j]);
  }
}

__global__ void relu_kernel(const float* x, float* y, std::size_t n) {
  AFG_GRID_STRIDE(e, n) y[e] = x[e] > 0.0f ? x[e] : 0.0f;
}

// y[c·rows + r] = x[r·ld + c]
__global__ void transpose_kernel(const float* x, int rows, int cols, long long ld, float* y) {
  AFG_GRID_STRIDE(e, std::size_t(rows) * cols) {
    const std::size_t c = e / rows, r = e % rows;
    y[e] = x[r * ld + c];
  }
}

__global__ void crop_kernel(const float* x, int c, int h, int w, int ho, int wo, float* y) {
  AFG_GRID_STRIDE(e, std::size_t(c) * ho * wo) {
    const std::size_t ch = e / (std::size_t(ho) * wo), i = (e / wo) % ho, j = e % wo;
    y[e] = x[(ch * h + i) * w + j];
  }
}

// y [c, gh·p, gw·p] from x [gh·gw, c·p²]; one thread per output pixel
__global__ void unpatchify_kernel(const float* x, int gh, int gw, int c, int p, float* y) {
  const int height = gh * p, width = gw * p;
  AFG_GRID_STRIDE(e, std::size_t(c) * height * width) {
    const int cc = int(e / (std::size_t(height) * width)), yy = int((e / width) % height), xx = int(e % width);
    const int gy = yy / p, dy = yy % p, gx = xx / p, dx = xx % p;
    y[e] = x[std::size_t(gy * gw + gx) * c * p * p + std::size_t(cc) * p * p + dy * p + dx];
  }
}

}  // namespace
}  // namespace afg::ref
