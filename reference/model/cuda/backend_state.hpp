// reference/model/cuda/backend_state.hpp — what one CudaBackend holds (CudaBackend::Impl), each part a job of its own:
//
//   stream       the backend's one stream on its device (made first, idle and destroyed last)
//   gemm         the GEMM dispatch (gemm.hpp: cuBLAS or the built-in kernel, the precision)
//   executor     the gate library's executor on the stream (all_finite, gated_update)
//   scratch      grow-only device buffers, one per use (scratch.hpp)
//   allocations  the activations allocate() handed out (allocations.hpp)
//   rope         the RoPE tables, by content (rope_tables.hpp)
//   weights      the device copies of weights, kept in the weights' PreparedForms (weight_cache.hpp)
//
// Lifetime (cuda_backend.cpp), the ops (ops.cu). Every call holds `mutex` with the backend's device current (enter()).
#pragma once

#include <cuda_runtime.h>

#include <memory>
#include <mutex>

#include "model/cuda/allocations.hpp"
#include "model/cuda/check.hpp"
#include "model/cuda/gemm.hpp"
#include "model/cuda/rope_tables.hpp"
#include "model/cuda/scratch.hpp"
#include "model/cuda/weight_cache.hpp"
#include "model/cuda_backend.hpp"

namespace afg {
class CudaExecutor;
}

namespace afg::ref {

/// A stream on `device` (ModelError when the device is not there), made current; destroyed once idle.
class CudaStream {
 public:
  explicit CudaStream(int device);
  ~CudaStream();
  CudaStream(const CudaStream&) = delete;
  CudaStream& operator=(const CudaStream&) = delete;
  cudaStream_t get() const { return stream_; }

 private:
  cudaStream_t stream_ = nullptr;
};

/// The library's executor on `stream` (ops.cu, where its kernels are).
std::shared_ptr<afg::CudaExecutor> make_gate_executor(cudaStream_t stream);

struct CudaBackend::Impl {
  Impl(int device_, CudaGemm choice, CudaPrecision precision)
      : device(device_),
        stream(device_),
        gemm(stream.get(), choice, precision),
        executor(make_gate_executor(stream.get())),
        scratch(stream.get()),
        allocations(stream.get()),
        rope(stream.get()),
        weights(device_, stream.get(), precision) {}
  ~Impl() { cudaStreamSynchronize(stream.get()); }  // then the parts, in reverse order: nothing queued reads them

  int device;
  CudaStream stream;
  CudaGemmEngine gemm;
  std::shared_ptr<afg::CudaExecutor> executor;
  CudaScratch scratch;
  CudaAllocations allocations;
  CudaRopeTables rope;
  CudaWeightCache weights;
  std::mutex mutex;

  /// The backend's mutex held and its device current: every call's first step (the ops do not wait for the GPU:
  /// an enqueued kernel's error surfaces at the next synchronising call).
  std::unique_lock<std::mutex> enter() {
    std::unique_lock<std::mutex> held(mutex);
    check_cuda(cudaSetDevice(device), "cudaSetDevice");
    return held;
  }
};

}  // namespace afg::ref
