// reference/model/cuda/check.hpp — a CUDA runtime error as a ModelError naming the operation (the CUDA backend's files).
#pragma once

#include <cuda_runtime.h>

#include <string>

#include "model/error.hpp"

namespace afg::ref {

inline void check_cuda(cudaError_t e, const char* what) {
  if (e != cudaSuccess) throw ModelError(std::string("cuda backend: ") + what + ": " + cudaGetErrorString(e));
}
/// After a kernel launch: a launch error (an enqueued kernel's own error surfaces at the next synchronising call).
inline void check_launch(const char* what) { check_cuda(cudaGetLastError(), what); }

}  // namespace afg::ref
