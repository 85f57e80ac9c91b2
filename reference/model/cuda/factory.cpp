// The CUDA backend's names and process-wide instances (cuda_backend.hpp).
#include <cuda_runtime.h>

#include <memory>
#include <mutex>

#include "model/cuda_backend.hpp"

namespace afg::ref {

const char* to_string(CudaPrecision p) noexcept {
  switch (p) {
    case CudaPrecision::fp32: return "fp32";
    case CudaPrecision::tf32: return "tf32";
    case CudaPrecision::fp16: return "fp16";
    case CudaPrecision::bf16: return "bf16";
  }
  return "?";
}

bool cuda_device_available() noexcept {
  int n = 0;
  return cudaGetDeviceCount(&n) == cudaSuccess && n > 0;
}

const Backend& cuda_backend(CudaPrecision precision) {
  static std::mutex m;
  static std::unique_ptr<const CudaBackend> backends[4];
  std::lock_guard<std::mutex> lock(m);
  auto& b = backends[static_cast<int>(precision)];
  if (!b) b = std::make_unique<const CudaBackend>(0, CudaGemm::automatic, precision);
  return *b;
}

}  // namespace afg::ref
