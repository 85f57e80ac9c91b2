#include "model/cuda/allocations.hpp"

#include <algorithm>
#include <string>

#include "model/cuda/check.hpp"

namespace afg::ref {

CudaAllocations::~CudaAllocations() {
  for (auto& a : counts_) cudaFree(const_cast<float*>(a.first));
}

float* CudaAllocations::allocate(std::size_t count) {
  float* p = nullptr;
  const std::size_t bytes = std::max<std::size_t>(count, 1) * sizeof(float);
  check_cuda(cudaMalloc(&p, bytes), ("cudaMalloc of " + std::to_string(count) + " floats (activations)").c_str());
  const cudaError_t e = cudaMemsetAsync(p, 0, bytes, stream_);
  if (e != cudaSuccess) cudaFree(p);
  check_cuda(e, "cudaMemset (allocate)");
  counts_[p] = count;
  bytes_ += count * sizeof(float);
  return p;
}

void CudaAllocations::release(float* p) {
  const auto it = counts_.find(p);
  if (it == counts_.end()) throw ModelError("cuda backend: release of a pointer this backend did not allocate");
  bytes_ -= it->second * sizeof(float);
  counts_.erase(it);
  check_cuda(cudaStreamSynchronize(stream_), "synchronise before a release");
  check_cuda(cudaFree(p), "cudaFree");
}

}  // namespace afg::ref
