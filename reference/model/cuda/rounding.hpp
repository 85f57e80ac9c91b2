// reference/model/cuda/rounding.hpp — the CUDA backend's 16-bit rounding: y[i] = x[i] rounded to nearest even to
// binary16 (CudaPrecision::fp16) or bfloat16 (bf16), i < n, device memory, enqueued on `stream`. The GEMM weights'
// 16-bit copies (weight_cache.hpp) and the 16-bit GEMM's activation operands (gemm.hpp) are made by it.
#pragma once

#include <cuda_runtime.h>

#include <cstddef>

#include "model/cuda_backend.hpp"

namespace afg::ref {

/// ModelError for a precision that is not 16 bits.
void round_to_16bit(const float* x, std::size_t n, void* y, CudaPrecision type, cudaStream_t stream);

}  // namespace afg::ref
