#include "model/cuda/weight_cache.hpp"

#include <cstdio>
#include <string>

#include "model/cuda/check.hpp"
#include "model/cuda/rounding.hpp"

namespace afg::ref {

namespace {

bool sixteen_bit(CudaPrecision p) { return p == CudaPrecision::fp16 || p == CudaPrecision::bf16; }

/// The copy's name within its weight: its precision, host array and count (a part-view's copy is its own).
std::string copy_name(const char* precision, const float* host, std::size_t count) {
  char key[80];
  std::snprintf(key, sizeof key, "%s %p %zu", precision, static_cast<const void*>(host), count);
  return key;
}

}  // namespace

// The device memory of a copy: allocated on this backend's device (a weight's op runs there), freed on it from
// whichever thread drops the weight, once the stream has finished the kernels that may still read it.
CudaWeightCache::CudaWeightCache(int device, cudaStream_t stream, CudaPrecision precision)
    : stream_(stream),
      precision_(precision),
      forms_(
          [](std::size_t bytes) {
            void* p = nullptr;
            check_cuda(cudaMalloc(&p, bytes), "cudaMalloc (weights)");
            return p;
          },
          [device, stream](void* p) {
            int current = 0;
            const bool known = cudaGetDevice(&current) == cudaSuccess;
            cudaSetDevice(device);
            cudaStreamSynchronize(stream);
            cudaFree(p);
            if (known) cudaSetDevice(current);
          }) {}

const float* CudaWeightCache::fp32(PreparedForms& forms, const float* host, std::size_t count) {
  if (host == nullptr || count == 0) return nullptr;
  return static_cast<const float*>(forms_.get(forms, copy_name("fp32", host, count), count * sizeof(float), [&](void* p) {
    check_cuda(cudaMemcpyAsync(p, host, count * sizeof(float), cudaMemcpyHostToDevice, stream_), "weight upload");
  }));
}

void CudaWeightCache::gemm_operand(PreparedForms& forms, const float* host, std::size_t count, CudaScratch& scratch,
                                   const float** w32, const void** w16) {
  if (!sixteen_bit(precision_)) {
    *w32 = fp32(forms, host, count);
    return;
  }
  if (host == nullptr || count == 0) return;
  *w16 = forms_.get(forms, copy_name(to_string(precision_), host, count), count * 2, [&](void* p) {
    float* staging = scratch.get(CudaScratch::kWeightStaging, count);
    check_cuda(cudaMemcpyAsync(staging, host, count * sizeof(float), cudaMemcpyHostToDevice, stream_), "weight upload");
    round_to_16bit(staging, count, p, precision_, stream_);
  });
}

}  // namespace afg::ref
