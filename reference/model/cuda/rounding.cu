#include "model/cuda/rounding.hpp"

#include <cuda_bf16.h>
#include <cuda_fp16.h>

#include "model/cuda/launch.cuh"

namespace afg::ref {

namespace {

__device__ inline __half to_16bit(float v, __half*) { return __float2half_rn(v); }
__device__ inline __nv_bfloat16 to_16bit(float v, __nv_bfloat16*) { return __float2bfloat16_rn(v); }

template <class H>
__global__ void to_16bit_kernel(const float* x, std::size_t n, H* y) {
  AFG_GRID_STRIDE(i, n) y[i] = to_16bit(x[i], static_cast<H*>(nullptr));
}

}  // namespace

void round_to_16bit(const float* x, std::size_t n, void* y, CudaPrecision type, cudaStream_t stream) {
  if (type == CudaPrecision::fp16)
    to_16bit_kernel<<<blocks_for(n, kThreads), kThreads, 0, stream>>>(x, n, static_cast<__half*>(y));
  else if (type == CudaPrecision::bf16)
    to_16bit_kernel<<<blocks_for(n, kThreads), kThreads, 0, stream>>>(x, n, static_cast<__nv_bfloat16*>(y));
  else
    throw ModelError(std::string("cuda backend: rounding to 16 bits asked for precision ") + to_string(type));
  check_launch("round to 16 bits");
}

}  // namespace afg::ref
