// reference/model/cuda/launch.cuh — the grid-stride launch geometry, and the error checks (check.hpp).
// Private to the CUDA backend's .cu files (each keeps its kernels in its anonymous namespace).
#pragma once

#include <cuda_runtime.h>

#include <algorithm>
#include <cstddef>
#include <string>

#include "model/cuda/check.hpp"

namespace afg::ref {
namespace {

/// Blocks of a grid-stride launch over n elements: at least 1 (a 0-block launch is an error), at most 2^20.
inline unsigned blocks_for(std::size_t n, unsigned threads) {
  const std::size_t b = (n + threads - 1) / threads;
  return static_cast<unsigned>(std::clamp<std::size_t>(b, 1, 1u << 20));
}

constexpr unsigned kThreads = 256;  // threads per block of a grid-stride launch

}  // namespace
}  // namespace afg::ref

// for (e = this thread's first element; e < total; e += all threads of the grid)
#define AFG_GRID_STRIDE(e, total) \
  for (std::size_t e = blockIdx.x * std::size_t(blockDim.x) + threadIdx.x; e < (total); e += std::size_t(gridDim.x) * blockDim.x)
