// reference/model/cuda/weight_cache.hpp — the device copies of the weights a CUDA backend computes with: fp32, or,
// for the GEMM weights of a 16-bit backend (fp16 / bf16), 16-bit values rounded on the device (no fp32 copy kept).
// Each copy is a form in its weight's PreparedForms (model/backend_forms.hpp), made on the weight's first use by this
// backend and named within the weight by precision, host array and count (the views of a part of a weight share its
// PreparedForms): it is freed when the weight's views are gone or when the backend is, whichever comes first, so a
// new weight at a freed one's address is uploaded afresh. Nothing is keyed by address alone, nothing probed.
#pragma once

#include <cuda_runtime.h>

#include <cstddef>

#include "model/backend_forms.hpp"
#include "model/cuda/scratch.hpp"
#include "model/cuda_backend.hpp"

namespace afg::ref {

class CudaWeightCache {
 public:
  CudaWeightCache(int device, cudaStream_t stream, CudaPrecision precision);
  CudaWeightCache(const CudaWeightCache&) = delete;
  CudaWeightCache& operator=(const CudaWeightCache&) = delete;

  /// The fp32 device copy of host[0, count) of the weight whose views hold `forms` (null for a null host or count 0).
  const float* fp32(PreparedForms& forms, const float* host, std::size_t count);
  /// A GEMM weight for GemmArgs' operand slot: its fp32 copy (*w32) or, on a 16-bit backend, its 16-bit one (*w16),
  /// rounded through scratch's staging buffer.
  void gemm_operand(PreparedForms& forms, const float* host, std::size_t count, CudaScratch& scratch,
                    const float** w32, const void** w16);
  /// Device bytes of the copies alive.
  std::size_t bytes() const { return forms_.bytes(); }
  /// Frees every copy (the backend's end, while its stream is still there).
  void close() noexcept { forms_.close(); }

 private:
  cudaStream_t stream_;
  CudaPrecision precision_;
  BackendForms forms_;
};

}  // namespace afg::ref
