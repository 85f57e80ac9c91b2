#include "model/cuda/scratch.hpp"

#include <algorithm>

#include "model/cuda/check.hpp"

namespace afg::ref {

CudaScratch::~CudaScratch() {
  for (Buffer& b : buffers_)
    if (b.ptr) cudaFree(b.ptr);
}

float* CudaScratch::get(Slot slot, std::size_t count) {
  Buffer& b = buffers_[slot];
  if (b.count < count) {
    check_cuda(cudaStreamSynchronize(stream_), "synchronise before a scratch reallocation");
    if (b.ptr) cudaFree(b.ptr);
    b.ptr = nullptr;
    b.count = 0;
    check_cuda(cudaMalloc(&b.ptr, std::max<std::size_t>(count, 1) * sizeof(float)), "cudaMalloc (scratch)");
    b.count = count;
  }
  return b.ptr;
}

std::size_t CudaScratch::bytes() const {
  std::size_t n = 0;
  for (const Buffer& b : buffers_) n += b.count * sizeof(float);
  return n;
}

}  // namespace afg::ref
