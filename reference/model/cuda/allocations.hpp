// reference/model/cuda/allocations.hpp — the device memory a CUDA backend hands out through allocate() (activations):
// zero-filled on the stream, tracked by pointer so that release() refuses memory it did not hand out and the
// backend's end frees what outlived it; bytes() counts what is held.
#pragma once

#include <cuda_runtime.h>

#include <cstddef>
#include <unordered_map>

namespace afg::ref {

class CudaAllocations {
 public:
  explicit CudaAllocations(cudaStream_t stream) : stream_(stream) {}
  ~CudaAllocations();  // frees the buffers that outlive the backend
  CudaAllocations(const CudaAllocations&) = delete;
  CudaAllocations& operator=(const CudaAllocations&) = delete;

  /// count floats, zero-filled (enqueued on the stream).
  float* allocate(std::size_t count);
  /// Frees p once the stream is idle (queued ops may still use it); ModelError for memory not from allocate().
  void release(float* p);
  std::size_t bytes() const { return bytes_; }

 private:
  cudaStream_t stream_;
  std::unordered_map<const float*, std::size_t> counts_;
  std::size_t bytes_ = 0;
};

}  // namespace afg::ref
