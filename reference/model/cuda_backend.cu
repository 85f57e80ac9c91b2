// The CUDA backend (see cuda_backend.hpp for the contract and its limitations): activations are device memory the
// backend allocates, weights cached on the device, every op enqueued on one stream without waiting (upload / download
// synchronise), GEMMs through Impl::gemm (row-major, batched, cuBLAS or the built-in kernel).
#include "model/cuda_backend.hpp"

#include <cuda_bf16.h>
#include <cuda_fp16.h>
#include <cuda_runtime.h>
#if AFG_CUDA_CUBLAS
#include <cublas_v2.h>
#include <dlfcn.h>
#endif

#include <algorithm>
#include <cmath>
#include <cstring>
#include <mutex>
#include <string>
#include <unordered_map>
#include <vector>

#include "afg/gate/cuda.cuh"
#include "afg/update/cuda.cuh"
#include "model/error.hpp"

namespace afg::ref {

namespace {

void check_cuda(cudaError_t e, const char* what) {
  if (e != cudaSuccess) throw ModelError(std::string("cuda backend: ") + what + ": " + cudaGetErrorString(e));
}
void check_launch(const char* what) { check_cuda(cudaGetLastError(), what); }

/// Blocks of a grid-stride launch over n elements: at least 1 (a 0-block launch is an error), at most 2^20.
unsigned blocks_for(std::size_t n, unsigned threads) {
  const std::size_t b = (n + threads - 1) / threads;
  return static_cast<unsigned>(std::clamp<std::size_t>(b, 1, 1u << 20));
}

// ---- GEMM -------------------------------------------------------------------------------------------------------
// Row-major C[m x n] (ldc) = op(A)[m x k] · op(B)[k x n] (+ C when accumulate), batched over z with element strides:
// A(i, p) = ta ? a[p·lda + i] : a[i·lda + p], B(p, j) = tb ? b[j·ldb + p] : b[p·ldb + j].
// a16 / b16: the operand already in 16 bits (cached weights; reduced precisions only, a / b then unused).
struct GemmArgs {
  bool ta = false, tb = false;
  int m = 0, n = 0, k = 0;
  const float* a = nullptr;
  const void* a16 = nullptr;
  long long lda = 0, sa = 0;
  const float* b = nullptr;
  const void* b16 = nullptr;
  long long ldb = 0, sb = 0;
  float* c = nullptr;
  long long ldc = 0, sc = 0;
  int batch = 1;
  bool accumulate = false;
};

constexpr int kTile = 64, kTileK = 16;  // built-in kernel: 64 x 64 tile of C per block, 256 threads x (4 x 4)

template <bool TA, bool TB>
__global__ void gemm_kernel(GemmArgs g) {
  __shared__ float As[kTileK][kTile + 1];
  __shared__ float Bs[kTileK][kTile + 1];
  const float* a = g.a + g.sa * blockIdx.z;
  const float* b = g.b + g.sb * blockIdx.z;
  float* c = g.c + g.sc * blockIdx.z;
  const int row0 = blockIdx.y * kTile, col0 = blockIdx.x * kTile;
  const int tx = threadIdx.x % 16, ty = threadIdx.x / 16;  // 16 x 16 threads, each 4 x 4 outputs
  float acc[4][4] = {};
  for (int p0 = 0; p0 < g.k; p0 += kTileK) {
    for (int e = threadIdx.x; e < kTile * kTileK; e += 256) {
      // A tile: rows row0.., depth p0..;  B tile: depth p0.., cols col0..
      const int r = TA ? e % kTile : e / kTileK, p = TA ? e / kTile : e % kTileK;
      const int i = row0 + r, pa = p0 + p;
      As[p][r] = (i < g.m && pa < g.k) ? (TA ? a[pa * g.lda + i] : a[i * g.lda + pa]) : 0.0f;
      const int cb = TB ? e / kTileK : e % kTile, pb = TB ? e % kTileK : e / kTile;
      const int j = col0 + cb, pp = p0 + pb;
      Bs[pb][cb] = (j < g.n && pp < g.k) ? (TB ? b[j * g.ldb + pp] : b[pp * g.ldb + j]) : 0.0f;
    }
    __syncthreads();
#pragma unroll
    for (int p = 0; p < kTileK; ++p) {
      float av[4], bv[4];
#pragma unroll
      for (int u = 0; u < 4; ++u) {
        av[u] = As[p][ty + 16 * u];
        bv[u] = Bs[p][tx + 16 * u];
      }
#pragma unroll
      for (int u = 0; u < 4; ++u)
#pragma unroll
        for (int v = 0; v < 4; ++v) acc[u][v] += av[u] * bv[v];
    }
    __syncthreads();
  }
#pragma unroll
  for (int u = 0; u < 4; ++u)
#pragma unroll
    for (int v = 0; v < 4; ++v) {
      const int i = row0 + ty + 16 * u, j = col0 + tx + 16 * v;
      if (i < g.m && j < g.n) {
        float* dst = c + i * g.ldc + j;
        *dst = g.accumulate ? *dst + acc[u][v] : acc[u][v];
      }
    }
}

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
#define AFG_GRID_STRIDE(e, total) \
  for (std::size_t e = blockIdx.x * std::size_t(blockDim.x) + threadIdx.x; e < (total); e += std::size_t(gridDim.x) * blockDim.x)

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
// *flag = 1 when a[i] or b[i] is NaN/Inf, i < n
__global__ void non_finite_kernel(const float* a, const float* b, std::size_t n, int* flag) {
  bool bad = false;
  AFG_GRID_STRIDE(i, n) bad = bad || !isfinite(a[i]) || !isfinite(b[i]);
  if (bad) atomicOr(flag, 1);
}

constexpr int kRowThreads = 256;
// one block per row j (grid-stride over rows): r[j] = Σ_c (ŝ − s)² in double (fixed tree order)
__global__ void row_square_kernel(const float* S, const float* S_hat, int rows, int cols, double* r) {
  __shared__ double part[kRowThreads];
  for (int j = blockIdx.x; j < rows; j += gridDim.x) {
    const float* s = S + std::size_t(j) * cols;
    const float* sh = S_hat + std::size_t(j) * cols;
    double acc = 0;
    for (int c = threadIdx.x; c < cols; c += kRowThreads) {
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
// one thread: out = {Σ_j G_j² r_j, Σ_j G_j sqrt(r_j)} over rows with G_j != 0, in row order (the CPU executor's sums)
__global__ void update_norms_kernel(const double* r, const float* G, int rows, double* out) {
  double sq = 0, pt = 0;
  for (int j = 0; j < rows; ++j) {
    const double g = double(G[j]);
    if (g == 0) continue;
    sq += g * g * r[j];
    pt += g * sqrt(r[j]);
  }
  out[0] = sq;
  out[1] = pt;
}

__device__ inline __half to_16bit(float v, __half*) { return __float2half_rn(v); }
__device__ inline __nv_bfloat16 to_16bit(float v, __nv_bfloat16*) { return __float2bfloat16_rn(v); }
// y[i] = x[i] rounded to 16 bits (round to nearest even), i < n
template <class H>
__global__ void to_16bit_kernel(const float* x, std::size_t n, H* y) {
  AFG_GRID_STRIDE(i, n) y[i] = to_16bit(x[i], static_cast<H*>(nullptr));
}
#undef AFG_GRID_STRIDE

#if AFG_CUDA_CUBLAS
// cuBLAS is loaded at run time (dlopen), not linked: a build with it runs where libcublas is absent (a GPU machine
// with only the driver) and then uses the built-in GEMM.
struct Cublas {
  decltype(&cublasCreate_v2) create = nullptr;
  decltype(&cublasDestroy_v2) destroy = nullptr;
  decltype(&cublasSetStream_v2) set_stream = nullptr;
  decltype(&cublasSetMathMode) set_math_mode = nullptr;
  decltype(&cublasSgemmStridedBatched) sgemm_strided_batched = nullptr;
  // the reduced precisions (spelled out: the header overloads the name with a cudaDataType compute type)
  using GemmStridedBatchedEx = cublasStatus_t (*)(cublasHandle_t, cublasOperation_t, cublasOperation_t, int, int, int,
                                                  const void*, const void*, cudaDataType, int, long long, const void*,
                                                  cudaDataType, int, long long, const void*, void*, cudaDataType, int,
                                                  long long, int, cublasComputeType_t, cublasGemmAlgo_t);
  GemmStridedBatchedEx gemm_strided_batched_ex = nullptr;
  bool ok() const { return create && destroy && set_stream && set_math_mode && sgemm_strided_batched; }
};

const Cublas& cublas() {
  static const Cublas api = [] {
    Cublas a;
    const std::string major = "libcublas.so." + std::to_string(CUBLAS_VER_MAJOR);
    void* lib = dlopen(major.c_str(), RTLD_NOW | RTLD_LOCAL);
    if (lib == nullptr) return a;  // kept open for the process: handles may live until exit
    a.create = reinterpret_cast<decltype(a.create)>(dlsym(lib, "cublasCreate_v2"));
    a.destroy = reinterpret_cast<decltype(a.destroy)>(dlsym(lib, "cublasDestroy_v2"));
    a.set_stream = reinterpret_cast<decltype(a.set_stream)>(dlsym(lib, "cublasSetStream_v2"));
    a.set_math_mode = reinterpret_cast<decltype(a.set_math_mode)>(dlsym(lib, "cublasSetMathMode"));
    a.sgemm_strided_batched = reinterpret_cast<decltype(a.sgemm_strided_batched)>(dlsym(lib, "cublasSgemmStridedBatched"));
    a.gemm_strided_batched_ex =
        reinterpret_cast<Cublas::GemmStridedBatchedEx>(dlsym(lib, "cublasGemmStridedBatchedEx"));
    return a;
  }();
  return api;
}
#endif

constexpr unsigned kThreads = 256;
constexpr std::size_t kAttentionScoreFloats = std::size_t(1) << 24;  // S <= 64 MiB
constexpr std::size_t kConvColumnFloats = std::size_t(1) << 24;      // im2col tile <= 64 MiB

}  // namespace

// ---- the backend state ------------------------------------------------------------------------------------------
struct CudaBackend::Impl {
  int device = 0;
  cudaStream_t stream = nullptr;
  CudaPrecision precision = CudaPrecision::fp32;
  bool sixteen_bit() const { return precision == CudaPrecision::fp16 || precision == CudaPrecision::bf16; }
#if AFG_CUDA_CUBLAS
  cublasHandle_t blas = nullptr;
#endif
  std::mutex mutex;
  struct Cached {
    float* ptr = nullptr;
    std::size_t count = 0;
    float probe[8] = {};  // host values at 8 fixed offsets: a reused address with other weights re-uploads
  };
  static void take_probe(const float* host, std::size_t count, float* probe) {
    for (int i = 0; i < 8; ++i) probe[i] = host[(count - 1) * std::size_t(i) / 7];
  }
  static bool same_probe(const float* host, std::size_t count, const float* probe) {
    float now[8];
    take_probe(host, count, now);
    return std::memcmp(now, probe, sizeof now) == 0;
  }
  std::unordered_map<const float*, Cached> weights;
  std::unordered_map<const float*, Cached> weights16;  // GEMM weights in 16 bits (fp16 / bf16): ptr holds 16-bit values
  std::size_t weight_bytes = 0;
  struct Scratch {
    float* ptr = nullptr;
    std::size_t count = 0;
  };
  // slots: 2 im2col / conv_transpose, 3 unused, 4 attention scores, 5 attention_mean k̄ and the 16-bit weight
  // staging, 6 / 7 the 16-bit copies of GEMM operands A / B
  Scratch scratch[8];

  /// The device copy of `count` host weights in `cache` (`bytes` per value): the cached one while its size and probe
  /// still match, else a new allocation (a stale entry freed first) that the caller fills; `fresh` says which.
  float* cache_entry(std::unordered_map<const float*, Cached>& cache, const float* host, std::size_t count,
                     std::size_t bytes, bool& fresh) {
    fresh = false;
    auto it = cache.find(host);
    if (it != cache.end() && it->second.count == count && same_probe(host, count, it->second.probe))
      return it->second.ptr;
    if (it != cache.end()) {
      weight_bytes -= it->second.count * bytes;
      cudaFree(it->second.ptr);
      cache.erase(it);
    }
    Cached c;
    check_cuda(cudaMalloc(&c.ptr, count * bytes), "cudaMalloc (weights)");
    c.count = count;
    take_probe(host, count, c.probe);
    cache[host] = c;
    weight_bytes += count * bytes;
    fresh = true;
    return c.ptr;
  }
  /// The device copy of `count` floats of host weights (uploaded on first use).
  const float* weight(const float* host, std::size_t count) {
    if (host == nullptr || count == 0) return nullptr;
    bool fresh = false;
    float* p = cache_entry(weights, host, count, sizeof(float), fresh);
    if (fresh)
      check_cuda(cudaMemcpyAsync(p, host, count * sizeof(float), cudaMemcpyHostToDevice, stream), "weight upload");
    return p;
  }
  /// The 16-bit device copy of `count` floats of host GEMM weights (fp16 / bf16; uploaded through a staging buffer and
  /// rounded on the device on first use; no fp32 copy is kept).
  const void* weight16(const float* host, std::size_t count) {
    if (host == nullptr || count == 0) return nullptr;
    bool fresh = false;
    float* p = cache_entry(weights16, host, count, 2, fresh);
    if (fresh) {
      float* staging = buffer(5, count);
      check_cuda(cudaMemcpyAsync(staging, host, count * sizeof(float), cudaMemcpyHostToDevice, stream), "weight upload");
      round_to_16bit(staging, count, p);
    }
    return p;
  }
  /// y[0, n) = x[0, n) rounded to this backend's 16-bit type (device memory, on the stream).
  void round_to_16bit(const float* x, std::size_t n, void* y) {
    if (precision == CudaPrecision::fp16)
      to_16bit_kernel<<<blocks_for(n, kThreads), kThreads, 0, stream>>>(x, n, static_cast<__half*>(y));
    else
      to_16bit_kernel<<<blocks_for(n, kThreads), kThreads, 0, stream>>>(x, n, static_cast<__nv_bfloat16*>(y));
    check_launch("round to 16 bits");
  }
  /// A GEMM weight for the operand slot of GemmArgs: fp32 (`*w32`) or, for fp16 / bf16, 16 bits (`*w16`).
  void gemm_weight(const float* host, std::size_t count, const float** w32, const void** w16) {
    if (sixteen_bit()) *w16 = weight16(host, count);
    else *w32 = weight(host, count);
  }

  /// RoPE tables on the device, keyed by content: the frequencies 1 / base^(j/q) and one host position array. A
  /// sequence uses a few position arrays (the encoder's patches, the decoder's tokens), the same every frame: each is
  /// uploaded once, and a rope2d call costs a host compare of its positions instead of two host-to-device copies.
  struct RopeTable {
    std::vector<std::int64_t> pos;
    float base = 0;
    int q = 0;
    float* inv = nullptr;
    long long* P = nullptr;
  };
  static constexpr std::size_t kRopeTables = 8;
  std::vector<RopeTable> rope_tables;  // at most kRopeTables, the most recently used last
  const RopeTable& rope_table(const std::int64_t* pos, int n, float base, int q) {
    const std::size_t count = std::size_t(n) * 2;
    for (std::size_t i = 0; i < rope_tables.size(); ++i) {
      const RopeTable& t = rope_tables[i];
      if (t.base == base && t.q == q && t.pos.size() == count &&
          std::memcmp(t.pos.data(), pos, count * sizeof(std::int64_t)) == 0) {
        std::rotate(rope_tables.begin() + std::ptrdiff_t(i), rope_tables.begin() + std::ptrdiff_t(i) + 1, rope_tables.end());
        return rope_tables.back();
      }
    }
    if (rope_tables.size() == kRopeTables) {  // evict the least recently used; queued kernels may still read it
      check_cuda(cudaStreamSynchronize(stream), "synchronise before a RoPE table is replaced");
      free_rope_table(rope_tables.front());
      rope_tables.erase(rope_tables.begin());
    }
    RopeTable t;
    t.pos.assign(pos, pos + count);
    t.base = base;
    t.q = q;
    std::vector<float> inv(std::size_t(std::max(q, 1)));
    for (int j = 0; j < q; ++j) inv[j] = 1.0f / std::pow(base, static_cast<float>(j) / static_cast<float>(q));
    static_assert(sizeof(long long) == sizeof(std::int64_t), "int64 positions");
    check_cuda(cudaMalloc(&t.inv, inv.size() * sizeof(float)), "cudaMalloc (RoPE frequencies)");
    check_cuda(cudaMalloc(&t.P, std::max<std::size_t>(count, 1) * sizeof(long long)), "cudaMalloc (RoPE positions)");
    rope_tables.push_back(t);  // owned from here: freed by release() whatever fails next
    weight_bytes += inv.size() * sizeof(float) + count * sizeof(long long);
    // synchronous copies: the host arrays are gone when this returns (once per table, not per call)
    check_cuda(cudaMemcpy(t.inv, inv.data(), inv.size() * sizeof(float), cudaMemcpyHostToDevice), "upload (RoPE)");
    check_cuda(cudaMemcpy(t.P, pos, count * sizeof(long long), cudaMemcpyHostToDevice), "upload (RoPE)");
    return rope_tables.back();
  }
  void free_rope_table(RopeTable& t) {
    weight_bytes -= std::max(t.q, 1) * sizeof(float) + t.pos.size() * sizeof(long long);
    if (t.inv) cudaFree(t.inv);
    if (t.P) cudaFree(t.P);
    t.inv = nullptr;
    t.P = nullptr;
  }

  /// Grow-only device scratch slot of at least `count` floats.
  float* buffer(int slot, std::size_t count) {
    Scratch& s = scratch[slot];
    if (s.count < count) {
      // the stream may still read the old buffer
      check_cuda(cudaStreamSynchronize(stream), "synchronise before a scratch reallocation");
      if (s.ptr) cudaFree(s.ptr);
      s.ptr = nullptr;
      s.count = 0;
      check_cuda(cudaMalloc(&s.ptr, std::max<std::size_t>(count, 1) * sizeof(float)), "cudaMalloc (scratch)");
      s.count = count;
    }
    return s.ptr;
  }
  /// Device memory handed out by allocate() (activations), by pointer.
  std::unordered_map<const float*, std::size_t> allocations;
  std::size_t allocated_bytes = 0;
  /// Every call runs on this backend's device (the ops do not wait for the GPU: an enqueued kernel's error surfaces
  /// at the next synchronising call).
  void lock_device() { check_cuda(cudaSetDevice(device), "cudaSetDevice"); }
  void transfer(void* dst, const void* src, std::size_t n, cudaMemcpyKind kind, const char* what);
  /// Launches `kernel` over `total` elements on the stream, under the mutex (nothing when total is 0).
  template <class Kernel, class... Args>
  void launch(const char* what, std::size_t total, Kernel kernel, Args... args) {
    if (total == 0) return;
    std::lock_guard<std::mutex> lock(mutex);
    lock_device();
    kernel<<<blocks_for(total, kThreads), kThreads, 0, stream>>>(args...);
    check_launch(what);
  }

  void gemm(const GemmArgs& g) {
    if (g.m == 0 || g.n == 0 || g.batch == 0) return;
#if AFG_CUDA_CUBLAS
    if (blas != nullptr && sixteen_bit()) {
      gemm16(g);
      return;
    }
    if (blas != nullptr) {
      // row-major C = op(A) op(B)  <=>  column-major Cᵀ = op(B)ᵀ op(A)ᵀ: swap the operands, keep the flags
      const float one = 1.0f, beta = g.accumulate ? 1.0f : 0.0f;
      const cublasStatus_t s = cublas().sgemm_strided_batched(
          blas, g.tb ? CUBLAS_OP_T : CUBLAS_OP_N, g.ta ? CUBLAS_OP_T : CUBLAS_OP_N, g.n, g.m, g.k, &one, g.b,
          int(g.ldb), g.sb, g.a, int(g.lda), g.sa, &beta, g.c, int(g.ldc), g.sc, g.batch);
      if (s != CUBLAS_STATUS_SUCCESS)
        throw ModelError("cuda backend: cublasSgemmStridedBatched failed (status " + std::to_string(int(s)) + ")");
      return;
    }
#endif
    const dim3 grid(unsigned((g.n + kTile - 1) / kTile), unsigned((g.m + kTile - 1) / kTile), unsigned(g.batch));
    if (g.ta && g.tb) gemm_kernel<true, true><<<grid, 256, 0, stream>>>(g);
    else if (g.ta) gemm_kernel<true, false><<<grid, 256, 0, stream>>>(g);
    else if (g.tb) gemm_kernel<false, true><<<grid, 256, 0, stream>>>(g);
    else gemm_kernel<false, false><<<grid, 256, 0, stream>>>(g);
    check_launch("gemm kernel");
  }

#if AFG_CUDA_CUBLAS
  /// Elements an operand spans: rows x cols at row stride ld, `batch` times at element stride `stride`.
  static std::size_t span(int rows, int cols, long long ld, long long stride, int batch) {
    return std::size_t(batch - 1) * std::size_t(stride) + std::size_t(rows - 1) * std::size_t(ld) + std::size_t(cols);
  }
  /// A GEMM operand in 16 bits: `cached` (a weight) as is, else x rounded into scratch `slot` over the span it occupies
  /// (strides kept).
  const void* operand16(const void* cached, const float* x, int rows, int cols, long long ld, long long stride,
                        int batch, int slot) {
    if (cached != nullptr) return cached;
    const std::size_t n = span(rows, cols, ld, stride, batch);
    void* y = buffer(slot, (n + 1) / 2);
    round_to_16bit(x, n, y);
    return y;
  }
  /// The fp16 / bf16 GEMM: operands rounded to 16 bits (a cached weight as is, an activation into slot 6 / 7 over the
  /// span it occupies, strides kept), fp32 accumulation and output.
  void gemm16(const GemmArgs& g) {
    if (cublas().gemm_strided_batched_ex == nullptr)
      throw ModelError("cuda backend: this libcublas has no cublasGemmStridedBatchedEx (needed by fp16 / bf16)");
    // op(A) [m x k] is stored [k x m] when ta, op(B) [k x n] stored [n x k] when tb
    const void* A = operand16(g.a16, g.a, g.ta ? g.k : g.m, g.ta ? g.m : g.k, g.lda, g.sa, g.batch, 6);
    const void* B = operand16(g.b16, g.b, g.tb ? g.n : g.k, g.tb ? g.k : g.n, g.ldb, g.sb, g.batch, 7);
    const cudaDataType t = precision == CudaPrecision::fp16 ? CUDA_R_16F : CUDA_R_16BF;
    const float one = 1.0f, beta = g.accumulate ? 1.0f : 0.0f;
    // row-major C = op(A) op(B)  <=>  column-major Cᵀ = op(B)ᵀ op(A)ᵀ (as the fp32 path)
    const cublasStatus_t s = cublas().gemm_strided_batched_ex(
        blas, g.tb ? CUBLAS_OP_T : CUBLAS_OP_N, g.ta ? CUBLAS_OP_T : CUBLAS_OP_N, g.n, g.m, g.k, &one, B, t, int(g.ldb),
        g.sb, A, t, int(g.lda), g.sa, &beta, g.c, CUDA_R_32F, int(g.ldc), g.sc, g.batch, CUBLAS_COMPUTE_32F,
        CUBLAS_GEMM_DEFAULT);
    if (s != CUBLAS_STATUS_SUCCESS)
      throw ModelError("cuda backend: cublasGemmStridedBatchedEx (" + std::string(to_string(precision)) +
                       ") failed (status " + std::to_string(int(s)) + ")");
  }
#endif

  void release() {
    for (auto& kv : weights) cudaFree(kv.second.ptr);
    for (auto& kv : weights16) cudaFree(kv.second.ptr);
    for (auto& t : rope_tables) free_rope_table(t);
    weights.clear();
    weights16.clear();
    rope_tables.clear();
    weight_bytes = 0;
  }
};

const char* to_string(CudaPrecision p) noexcept {
  switch (p) {
    case CudaPrecision::fp32: return "fp32";
    case CudaPrecision::tf32: return "tf32";
    case CudaPrecision::fp16: return "fp16";
    case CudaPrecision::bf16: return "bf16";
  }
  return "?";
}

CudaBackend::CudaBackend(int device, CudaGemm gemm, CudaPrecision precision) : impl_(std::make_unique<Impl>()) {
  int count = 0;
  const cudaError_t e = cudaGetDeviceCount(&count);
  if (e != cudaSuccess || count <= device || device < 0)
    throw ModelError("cuda backend: expected CUDA device " + std::to_string(device) + ", got " +
                     (e != cudaSuccess ? std::string(cudaGetErrorString(e)) : std::to_string(count) + " device(s)"));
  impl_->device = device;
  impl_->precision = precision;
  check_cuda(cudaSetDevice(device), "cudaSetDevice");
  check_cuda(cudaStreamCreateWithFlags(&impl_->stream, cudaStreamNonBlocking), "cudaStreamCreate");
#if AFG_CUDA_CUBLAS
  if (gemm == CudaGemm::automatic && cublas().ok()) {  // else the built-in GEMM
    if (cublas().create(&impl_->blas) != CUBLAS_STATUS_SUCCESS) throw ModelError("cuda backend: cublasCreate failed");
    cublas().set_stream(impl_->blas, impl_->stream);
    // full fp32 unless TF32 was asked for (fp16 / bf16 name their compute type per call: CUBLAS_COMPUTE_32F)
    cublas().set_math_mode(impl_->blas,
                           precision == CudaPrecision::tf32 ? CUBLAS_TF32_TENSOR_OP_MATH : CUBLAS_DEFAULT_MATH);
  }
#else
  (void)gemm;
#endif
  if (precision != CudaPrecision::fp32 && std::string(gemm_name()) != "cublas") {
    const std::string why = std::string("cuda backend: precision ") + to_string(precision) +
                            " needs cuBLAS, this backend runs the built-in fp32 GEMM";
    cudaStreamDestroy(impl_->stream);
    impl_->stream = nullptr;
    throw ModelError(why);
  }
}

CudaPrecision CudaBackend::precision() const { return impl_->precision; }

const char* CudaBackend::gemm_name() const {
#if AFG_CUDA_CUBLAS
  if (impl_->blas != nullptr) return "cublas";
#endif
  return "builtin";
}

CudaBackend::~CudaBackend() {
  if (!impl_) return;
  cudaStreamSynchronize(impl_->stream);
  impl_->release();
  for (auto& s : impl_->scratch)
    if (s.ptr) cudaFree(s.ptr);
  for (auto& a : impl_->allocations) cudaFree(const_cast<float*>(a.first));  // buffers outliving the backend
#if AFG_CUDA_CUBLAS
  if (impl_->blas) cublas().destroy(impl_->blas);
#endif
  if (impl_->stream) cudaStreamDestroy(impl_->stream);
}

void CudaBackend::clear_weight_cache() const {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  check_cuda(cudaStreamSynchronize(impl_->stream), "synchronise");
  impl_->release();
}

std::size_t CudaBackend::device_bytes() const {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  std::size_t b = impl_->weight_bytes + impl_->allocated_bytes;
  for (const auto& s : impl_->scratch) b += s.count * sizeof(float);
  return b;
}

// ---- memory -----------------------------------------------------------------------------------------------------
float* CudaBackend::allocate(std::size_t count) const {
  Impl& d = *impl_;
  std::lock_guard<std::mutex> lock(d.mutex);
  d.lock_device();
  float* p = nullptr;
  check_cuda(cudaMalloc(&p, std::max<std::size_t>(count, 1) * sizeof(float)),
             ("cudaMalloc of " + std::to_string(count) + " floats (activations)").c_str());
  check_cuda(cudaMemsetAsync(p, 0, std::max<std::size_t>(count, 1) * sizeof(float), d.stream), "cudaMemset (allocate)");
  d.allocations[p] = count;
  d.allocated_bytes += count * sizeof(float);
  return p;
}

void CudaBackend::release(float* p) const {
  if (p == nullptr) return;
  Impl& d = *impl_;
  std::lock_guard<std::mutex> lock(d.mutex);
  d.lock_device();
  const auto it = d.allocations.find(p);
  if (it == d.allocations.end()) throw ModelError("cuda backend: release of a pointer this backend did not allocate");
  d.allocated_bytes -= it->second * sizeof(float);
  d.allocations.erase(it);
  check_cuda(cudaStreamSynchronize(d.stream), "synchronise before a release");  // queued ops may still use it
  check_cuda(cudaFree(p), "cudaFree");
}

// A host <-> device copy that returns when it is complete (download: the host data is ready; upload: the host array
// may change after return).
void CudaBackend::Impl::transfer(void* dst, const void* src, std::size_t n, cudaMemcpyKind kind, const char* what) {
  if (n == 0) return;
  std::lock_guard<std::mutex> lock(mutex);
  lock_device();
  check_cuda(cudaMemcpyAsync(dst, src, n * sizeof(float), kind, stream), what);
  check_cuda(cudaStreamSynchronize(stream), what);
}

void CudaBackend::upload(float* dst, const float* host, std::size_t n) const {
  impl_->transfer(dst, host, n, cudaMemcpyHostToDevice, "upload");
}

void CudaBackend::download(float* host, const float* src, std::size_t n) const {
  impl_->transfer(host, src, n, cudaMemcpyDeviceToHost, "download");
}

void CudaBackend::copy(float* dst, const float* src, std::size_t n) const {
  if (n == 0 || dst == src) return;
  Impl& d = *impl_;
  std::lock_guard<std::mutex> lock(d.mutex);
  d.lock_device();
  check_cuda(cudaMemcpyAsync(dst, src, n * sizeof(float), cudaMemcpyDeviceToDevice, d.stream), "copy");
}

// ---- the network's ops (device pointers in and out; nothing waits) -------------------------------------------------
void CudaBackend::linear(const float* x, int n, int ldx, const LinearW& w, float* y, int ldy, bool accumulate) const {
  if (n == 0) return;
  Impl& d = *impl_;
  std::lock_guard<std::mutex> lock(d.mutex);
  d.lock_device();
  const float* b = d.weight(w.b, std::size_t(w.out));
  GemmArgs g;  // Y [n x out] = X [n x in] · Wᵀ (W [out x in])
  g.tb = true;
  g.m = n, g.n = w.out, g.k = w.in;
  g.a = x, g.lda = ldx;
  d.gemm_weight(w.w, std::size_t(w.out) * w.in, &g.b, &g.b16);
  g.ldb = w.in;
  g.c = y, g.ldc = ldy;
  g.accumulate = accumulate;
  d.gemm(g);
  if (b) {
    add_row_bias<<<blocks_for(std::size_t(n) * w.out, kThreads), kThreads, 0, d.stream>>>(y, n, w.out, ldy, b);
    check_launch("linear bias");
  }
}

void CudaBackend::layernorm(const float* x, int n, int ldx, const NormW& w, float eps, float* y, int ldy) const {
  if (n == 0) return;
  Impl& d = *impl_;
  std::lock_guard<std::mutex> lock(d.mutex);
  d.lock_device();
  const float* W = d.weight(w.w, std::size_t(w.dim));
  const float* B = d.weight(w.b, std::size_t(w.dim));
  layernorm_kernel<<<unsigned(n), kNormThreads, 0, d.stream>>>(x, ldx, w.dim, W, B, eps, y, ldy);
  check_launch("layernorm");
}

void CudaBackend::gelu(float* x, std::size_t count) const {
  if (count == 0) return;
  Impl& d = *impl_;
  std::lock_guard<std::mutex> lock(d.mutex);
  d.lock_device();
  gelu_kernel<<<blocks_for(count, kThreads), kThreads, 0, d.stream>>>(x, count);
  check_launch("gelu");
}

void CudaBackend::rope2d(float* x, int n, int ld, int heads, int hd, const std::int64_t* pos, float base,
                         bool fp16) const {
  if (n == 0) return;
  Impl& d = *impl_;
  std::lock_guard<std::mutex> lock(d.mutex);
  d.lock_device();
  const int q = hd / 4;
  const Impl::RopeTable& t = d.rope_table(pos, n, base, q);  // the frequencies and positions, uploaded once
  rope2d_kernel<<<blocks_for(std::size_t(n) * 2 * q * heads, kThreads), kThreads, 0, d.stream>>>(x, n, ld, heads, hd, t.P,
                                                                                                 t.inv, fp16);
  check_launch("rope2d");
}

void CudaBackend::attention(const float* q, int ldq, const float* k, int ldk, const float* v, int ldv, int nq, int nk,
                            int heads, int hd, float* out, int ldo) const {
  if (nq == 0) return;
  Impl& d = *impl_;
  std::lock_guard<std::mutex> lock(d.mutex);
  d.lock_device();
  const float scale = 1.0f / std::sqrt(static_cast<float>(hd));
  const std::size_t per_query = std::size_t(heads) * std::max(nk, 1);
  const int block = static_cast<int>(std::max<std::size_t>(1, std::min<std::size_t>(nq, kAttentionScoreFloats / per_query)));
  float* S = d.buffer(4, std::size_t(block) * per_query);
  for (int q0 = 0; q0 < nq; q0 += block) {
    const int bn = std::min(block, nq - q0);
    GemmArgs s;  // S_h [bn x nk] = Q_h [bn x hd] · K_hᵀ, heads batched (column offset h·hd)
    s.tb = true;
    s.m = bn, s.n = nk, s.k = hd;
    s.a = q + std::size_t(q0) * ldq, s.lda = ldq, s.sa = hd;
    s.b = k, s.ldb = ldk, s.sb = hd;
    s.c = S, s.ldc = nk, s.sc = (long long)bn * nk;
    s.batch = heads;
    d.gemm(s);
    softmax_rows<<<unsigned(bn) * unsigned(heads), 256, 0, d.stream>>>(S, nk, scale);
    check_launch("softmax");
    GemmArgs o;  // O_h [bn x hd] = P_h [bn x nk] · V_h [nk x hd]
    o.m = bn, o.n = hd, o.k = nk;
    o.a = S, o.lda = nk, o.sa = (long long)bn * nk;
    o.b = v, o.ldb = ldv, o.sb = hd;
    o.c = out + std::size_t(q0) * ldo, o.ldc = ldo, o.sc = hd;
    o.batch = heads;
    d.gemm(o);
  }
}

void CudaBackend::conv2d(const float* x, int h, int w, const ConvW& c, int stride, int pad, float* y) const {
  Impl& d = *impl_;
  std::lock_guard<std::mutex> lock(d.mutex);
  d.lock_device();
  const int k = c.kh;
  const int ho = (h + 2 * pad - k) / stride + 1, wo = (w + 2 * pad - k) / stride + 1;
  const int kk = c.in * k * k;
  const std::size_t hw_out = std::size_t(ho) * wo;
  const float* B = d.weight(c.b, std::size_t(c.out));
  GemmArgs g;  // Y [out x cols] = W [out x kk] · Col [kk x cols]
  g.m = c.out, g.k = kk;
  d.gemm_weight(c.w, std::size_t(c.out) * kk, &g.a, &g.a16);
  g.lda = kk;
  g.ldc = (long long)hw_out;
  if (k == 1 && stride == 1 && pad == 0) {
    g.n = int(hw_out), g.b = x, g.ldb = (long long)hw_out, g.c = y;
    d.gemm(g);
  } else {
    const int rows_per_tile = std::max<int>(1, static_cast<int>(kConvColumnFloats / (std::size_t(kk) * wo)));
    for (int r0 = 0; r0 < ho; r0 += rows_per_tile) {
      const int nr = std::min(rows_per_tile, ho - r0);
      const std::size_t cols = std::size_t(nr) * wo;
      float* col = d.buffer(2, std::size_t(kk) * cols);
      im2col_kernel<<<blocks_for(std::size_t(kk) * cols, kThreads), kThreads, 0, d.stream>>>(x, h, w, k, stride, pad, wo,
                                                                                            r0, nr, kk, col);
      check_launch("im2col");
      g.n = int(cols), g.b = col, g.ldb = (long long)cols, g.c = y + std::size_t(r0) * wo;
      d.gemm(g);
    }
  }
  if (B) {
    add_channel_bias<<<blocks_for(std::size_t(c.out) * hw_out, kThreads), kThreads, 0, d.stream>>>(y, c.out, hw_out, B);
    check_launch("conv2d bias");
  }
}

void CudaBackend::conv_transpose2d(const float* x, int h, int w, const ConvW& c, float* y) const {
  Impl& d = *impl_;
  std::lock_guard<std::mutex> lock(d.mutex);
  d.lock_device();
  const int k = c.kh, kk = k * k;
  const std::size_t hw = std::size_t(h) * w;
  const float* B = d.weight(c.b, std::size_t(c.out));
  float* T = d.buffer(2, std::size_t(c.out) * kk * hw);
  GemmArgs g;  // T [out·kk x hw] = Wᵀ (W [in x out·kk]) · X [in x hw]
  g.ta = true;
  g.m = c.out * kk, g.n = int(hw), g.k = c.in;
  d.gemm_weight(c.w, std::size_t(c.in) * c.out * kk, &g.a, &g.a16);
  g.lda = (long long)c.out * kk;
  g.b = x, g.ldb = (long long)hw;
  g.c = T, g.ldc = (long long)hw;
  d.gemm(g);
  convt_scatter<<<blocks_for(std::size_t(c.out) * kk * hw, kThreads), kThreads, 0, d.stream>>>(T, c.out, h, w, k, B, y);
  check_launch("conv_transpose2d scatter");
}

void CudaBackend::upsample2x(const float* x, int c, int h, int w, float* y) const {
  Impl& d = *impl_;
  std::lock_guard<std::mutex> lock(d.mutex);
  d.lock_device();
  const int ho = 2 * h, wo = 2 * w;
  const float sh = ho > 1 ? static_cast<float>(h - 1) / static_cast<float>(ho - 1) : 0.0f;
  const float sw = wo > 1 ? static_cast<float>(w - 1) / static_cast<float>(wo - 1) : 0.0f;
  const std::size_t total = std::size_t(c) * ho * wo;
  upsample2x_kernel<<<blocks_for(total, kThreads), kThreads, 0, d.stream>>>(x, c, h, w, sh, sw, y);
  check_launch("upsample2x");
}

// ---- element ops ------------------------------------------------------------------------------------------------
void CudaBackend::add(float* x, const float* y, std::size_t n) const {
  impl_->launch("add", n, add_kernel, x, y, n);
}
void CudaBackend::add_row(float* x, int rows, int ld, const float* v, int n) const {
  impl_->launch("add_row", std::size_t(rows) * n, add_row_kernel, x, rows, (long long)ld, v, n);
}
void CudaBackend::column_mean(const float* x, int rows, int cols, int ld, float* mean) const {
  impl_->launch("column_mean", std::size_t(cols), column_mean_kernel, x, rows, cols, (long long)ld, mean);
}
void CudaBackend::silu(const float* x, float* y, std::size_t n) const {
  impl_->launch("silu", n, silu_kernel, x, y, n);
}
void CudaBackend::modulate(float* x, int rows, int cols, int ld, const float* shift, const float* scale) const {
  impl_->launch("modulate", std::size_t(rows) * cols, modulate_kernel, x, rows, cols, (long long)ld, shift,
                  scale);
}
void CudaBackend::relu(const float* x, float* y, std::size_t n) const {
  impl_->launch("relu", n, relu_kernel, x, y, n);
}
void CudaBackend::transpose(const float* x, int rows, int cols, int ld, float* y) const {
  impl_->launch("transpose", std::size_t(rows) * cols, transpose_kernel, x, rows, cols, (long long)ld, y);
}
void CudaBackend::crop(const float* x, int c, int h, int w, int ho, int wo, float* y) const {
  impl_->launch("crop", std::size_t(c) * ho * wo, crop_kernel, x, c, h, w, ho, wo, y);
}
void CudaBackend::unpatchify(const float* x, int gh, int gw, int c, int p, float* y) const {
  impl_->launch("unpatchify", std::size_t(c) * gh * p * gw * p, unpatchify_kernel, x, gh, gw, c, p, y);
}

void CudaBackend::attention_mean(const float* q, int ldq, int n, const float* k, int ldk, int m, int cols,
                                 int head_dim, double* x, bool accumulate) const {
  Impl& d = *impl_;
  std::lock_guard<std::mutex> lock(d.mutex);
  d.lock_device();
  double* kbar = reinterpret_cast<double*>(d.buffer(5, 2 * std::size_t(cols)));  // cols doubles
  // no flag: a non-finite value stays in x, and the rule's observe_attention_sums rejects it on the host
  const afg::Status s = afg::attention_mean_layer(afg::device_matrix(q, n, cols, ldq), afg::device_matrix(k, m, cols, ldk),
                                                  head_dim, kbar, x, accumulate, nullptr, d.stream);
  if (s != afg::Status::ok)
    throw ModelError(std::string("CUDA attention_mean: ") + afg::to_string(s) + " (n " + std::to_string(n) + ", m " +
                     std::to_string(m) + ", cols " + std::to_string(cols) + ", head_dim " + std::to_string(head_dim) + ")");
}

bool CudaBackend::all_finite(const float* a, const float* b, int rows, int cols) const {
  const std::size_t n = std::size_t(rows) * cols;
  if (n == 0) return true;
  Impl& d = *impl_;
  std::lock_guard<std::mutex> lock(d.mutex);
  d.lock_device();
  int* flag = reinterpret_cast<int*>(d.buffer(5, 1));
  check_cuda(cudaMemsetAsync(flag, 0, sizeof(int), d.stream), "all_finite (clear)");
  non_finite_kernel<<<blocks_for(n, kThreads), kThreads, 0, d.stream>>>(a, b, n, flag);
  check_launch("all_finite");
  int h = 0;
  check_cuda(cudaMemcpyAsync(&h, flag, sizeof(int), cudaMemcpyDeviceToHost, d.stream), "all_finite (read back)");
  check_cuda(cudaStreamSynchronize(d.stream), "all_finite (read back)");
  return h == 0;
}

afg::UpdateNorms CudaBackend::gated_update(float* S, const float* S_hat, const float* G, int rows, int cols) const {
  if (rows == 0 || cols == 0) return {};
  Impl& d = *impl_;
  std::lock_guard<std::mutex> lock(d.mutex);
  d.lock_device();
  double* r = reinterpret_cast<double*>(d.buffer(5, 2 * std::size_t(rows) + 4));  // r [rows], then the two norms
  double* norms = r + rows;
  row_square_kernel<<<unsigned(std::min(rows, 65535)), kRowThreads, 0, d.stream>>>(S, S_hat, rows, cols, r);
  check_launch("gated_update (row norms)");
  update_norms_kernel<<<1, 1, 0, d.stream>>>(r, G, rows, norms);
  check_launch("gated_update (norms)");
  const afg::Status st = afg::apply_gated_update(afg::device_matrix(S, rows, cols), afg::device_matrix(S_hat, rows, cols),
                                                 afg::VectorView<const float, afg::Device>(G, rows), d.stream);
  if (st != afg::Status::ok) throw ModelError(std::string("cuda backend: gated_update: ") + afg::to_string(st));
  double h[2] = {0, 0};
  check_cuda(cudaMemcpyAsync(h, norms, sizeof h, cudaMemcpyDeviceToHost, d.stream), "gated_update (read back)");
  check_cuda(cudaStreamSynchronize(d.stream), "gated_update (read back)");
  return {h[0], h[1]};
}

void CudaBackend::synchronize() const {
  Impl& d = *impl_;
  std::lock_guard<std::mutex> lock(d.mutex);
  d.lock_device();
  check_cuda(cudaStreamSynchronize(d.stream), "synchronise");
}

bool cuda_device_available() noexcept {
  int n = 0;
  return cudaGetDeviceCount(&n) == cudaSuccess && n > 0;
}

const Backend& cuda_backend(CudaPrecision precision) {
  static std::mutex m;
  static std::unique_ptr<const CudaBackend> backends[4];
  std::lock_guard<std::mutex> lock(m);
  auto& b = backends[static_cast<int>(precision)];
  if (!b) b = std::make_unique<const CudaBackend>(0, CudaGemm::automatic, precision);
  return *b;
}

}  // namespace afg::ref
