// The CUDA backend's lifetime and memory (cuda_backend.hpp for the contract): the parts it holds are listed in
// cuda/backend_state.hpp, the ops in cuda/ops.cu, the process-wide instances in cuda/factory.cpp.
#include "model/cuda_backend.hpp"

#include <cuda_runtime.h>

#include <string>

#include "model/cuda/backend_state.hpp"

namespace afg::ref {

CudaStream::CudaStream(int device) {
  int count = 0;
  const cudaError_t e = cudaGetDeviceCount(&count);
  if (e != cudaSuccess || count <= device || device < 0)
    throw ModelError("cuda backend: expected CUDA device " + std::to_string(device) + ", got " +
                     (e != cudaSuccess ? std::string(cudaGetErrorString(e)) : std::to_string(count) + " device(s)"));
  check_cuda(cudaSetDevice(device), "cudaSetDevice");
  check_cuda(cudaStreamCreateWithFlags(&stream_, cudaStreamNonBlocking), "cudaStreamCreate");
}

CudaStream::~CudaStream() {
  cudaStreamSynchronize(stream_);
  cudaStreamDestroy(stream_);
}

CudaBackend::CudaBackend(int device, CudaGemm gemm, CudaPrecision precision)
    : impl_(std::make_unique<Impl>(device, gemm, precision)) {}

CudaBackend::~CudaBackend() = default;

CudaPrecision CudaBackend::precision() const { return impl_->gemm.precision(); }

const char* CudaBackend::gemm_name() const { return impl_->gemm.name(); }

std::size_t CudaBackend::weight_bytes() const {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  return impl_->weights.bytes() + impl_->rope.bytes();
}

std::size_t CudaBackend::device_bytes() const {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  return impl_->weights.bytes() + impl_->rope.bytes() + impl_->scratch.bytes() + impl_->allocations.bytes();
}

BackendPtr<float> CudaBackend::do_allocate(std::size_t count) const {
  const auto held = impl_->enter();
  return BackendPtr<float>::adopt(impl_->allocations.allocate(count));
}

void CudaBackend::do_release(BackendPtr<float> p) const {
  if (!p) return;
  const auto held = impl_->enter();
  impl_->allocations.release(p.get());
}

namespace {
// A host <-> device copy that returns when it is complete (download: the host data is ready; upload: the host array
// may change after return).
void transfer(CudaBackend::Impl& d, void* dst, const void* src, std::size_t n, cudaMemcpyKind kind, const char* what) {
  if (n == 0) return;
  const auto held = d.enter();
  check_cuda(cudaMemcpyAsync(dst, src, n * sizeof(float), kind, d.stream.get()), what);
  check_cuda(cudaStreamSynchronize(d.stream.get()), what);
}
}  // namespace

void CudaBackend::do_upload(BackendPtr<float> dst, const float* host, std::size_t n) const {
  transfer(*impl_, dst.get(), host, n, cudaMemcpyHostToDevice, "upload");
}

void CudaBackend::do_download(float* host, BackendPtr<const float> src, std::size_t n) const {
  transfer(*impl_, host, src.get(), n, cudaMemcpyDeviceToHost, "download");
}

void CudaBackend::do_copy(BackendPtr<float> dst, BackendPtr<const float> src, std::size_t n) const {
  if (n == 0 || dst.get() == src.get()) return;
  const auto held = impl_->enter();
  check_cuda(cudaMemcpyAsync(dst.get(), src.get(), n * sizeof(float), cudaMemcpyDeviceToDevice, impl_->stream.get()),
             "copy");
}

void CudaBackend::synchronize() const {
  const auto held = impl_->enter();
  check_cuda(cudaStreamSynchronize(impl_->stream.get()), "synchronise");
}

}  // namespace afg::ref
