// reference/model/cuda/gemm.cuh — the GEMM's kernel and library: the built-in tiled kernel and the run-time cuBLAS loader.
// Private to the CUDA backend: included by gemm.cu only (its kernel in that file's anonymous namespace).
#pragma once

#include <cuda_runtime.h>
#if AFG_CUDA_CUBLAS
#include <cublas_v2.h>
#include <dlfcn.h>
#endif

#include <cstddef>
#include <string>

#include "model/cuda/gemm.hpp"
#include "model/cuda/launch.cuh"

namespace afg::ref {
namespace {

// ---- the built-in GEMM kernel (GemmArgs: gemm.hpp) ---------------------------------------------------------------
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

}  // namespace
}  // namespace afg::ref
