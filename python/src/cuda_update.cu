// python/src/cuda_update.cu — cuda_update.hpp: one afg::CudaExecutor per thread on the caller's device and stream.
#include "cuda_update.hpp"

#include <cuda_runtime.h>

#include <memory>
#include <string>

#include <afg/update/cuda.cuh>

namespace afg::python::cuda {

namespace {

/// Makes `device` current for the scope (the caller's current device restored after).
class DeviceScope {
 public:
  explicit DeviceScope(int device) {
    if (cudaGetDevice(&previous_) != cudaSuccess) previous_ = -1;
    const cudaError_t e = cudaSetDevice(device);
    if (e != cudaSuccess)
      throw Error("afg: CUDA device " + std::to_string(device) + ": " + cudaGetErrorString(e));
  }
  ~DeviceScope() {
    if (previous_ >= 0) cudaSetDevice(previous_);
  }
  DeviceScope(const DeviceScope&) = delete;
  DeviceScope& operator=(const DeviceScope&) = delete;

 private:
  int previous_ = -1;
};

/// This thread's executor for (device, stream); the current device must be `device`.
const CudaExecutor& executor(int device, void* stream) {
  struct Slot {
    int device = -1;
    void* stream = nullptr;
    std::unique_ptr<CudaExecutor> executor;
  };
  thread_local Slot slot;
  if (!slot.executor || slot.device != device || slot.stream != stream) {
    if (slot.executor) {
      const DeviceScope old(slot.device);  // its scratch belongs to the old device
      slot.executor.reset();
    }
    slot.executor = std::make_unique<CudaExecutor>(static_cast<cudaStream_t>(stream));
    slot.device = device;
    slot.stream = stream;
  }
  return *slot.executor;
}

}  // namespace

template <class T>
bool all_finite(const T* S, const T* S_hat, Index rows, Index cols, int device, void* stream) {
  const DeviceScope scope(device);
  return executor(device, stream).all_finite(device_matrix(S, rows, cols), device_matrix(S_hat, rows, cols));
}

template <class T>
UpdateNorms apply(T* S, const T* S_hat, const T* G, Index rows, Index cols, int device, void* stream) {
  const DeviceScope scope(device);
  return executor(device, stream)(device_matrix(S, rows, cols), device_matrix(S_hat, rows, cols), G);
}

template bool all_finite<float>(const float*, const float*, Index, Index, int, void*);
template bool all_finite<double>(const double*, const double*, Index, Index, int, void*);
template UpdateNorms apply<float>(float*, const float*, const float*, Index, Index, int, void*);
template UpdateNorms apply<double>(double*, const double*, const double*, Index, Index, int, void*);

}  // namespace afg::python::cuda
