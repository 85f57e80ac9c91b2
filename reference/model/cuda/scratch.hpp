// reference/model/cuda/scratch.hpp — a CUDA backend's scratch: grow-only device buffers, one per use. get(slot, n)
// returns at least n floats; a buffer that must grow is freed and reallocated once the stream is idle (queued kernels
// may still read the old one), so a frame of one size allocates on its first run only.
#pragma once

#include <cuda_runtime.h>

#include <cstddef>

namespace afg::ref {

class CudaScratch {
 public:
  enum Slot : int {
    kConvColumns,      // conv2d: the im2col tile; conv_transpose2d: T = Wᵀ · X
    kAttentionScores,  // attention: one block of queries' scores
    kMeanKeys,         // attention_mean: k̄ in double
    kWeightStaging,    // a GEMM weight in fp32 on its way to its 16-bit copy
    kOperandA16,       // the 16-bit copies of the GEMM operands A / B that are not cached weights
    kOperandB16,
    kSlots
  };
  explicit CudaScratch(cudaStream_t stream) : stream_(stream) {}
  ~CudaScratch();
  CudaScratch(const CudaScratch&) = delete;
  CudaScratch& operator=(const CudaScratch&) = delete;

  float* get(Slot slot, std::size_t count);
  /// Device bytes held.
  std::size_t bytes() const;

 private:
  struct Buffer {
    float* ptr = nullptr;
    std::size_t count = 0;
  };
  cudaStream_t stream_;
  Buffer buffers_[kSlots];
};

}  // namespace afg::ref
