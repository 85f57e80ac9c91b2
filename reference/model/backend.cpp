#include "model/backend.hpp"

#include <cstring>

#include "model/error.hpp"

#if AFG_REFERENCE_HAS_CUDA
#include "model/cuda_backend.hpp"
#endif

namespace afg::ref {

BackendBuffer& BackendBuffer::operator=(BackendBuffer&& o) noexcept {
  if (this != &o) {
    reset();
    be_ = o.be_, p_ = o.p_, n_ = o.n_;
    o.be_ = nullptr, o.p_ = nullptr, o.n_ = 0;
  }
  return *this;
}

void BackendBuffer::reset() noexcept {
  if (be_ != nullptr && p_) {
    try {
      be_->release(p_);
    } catch (...) {  // a destructor must not throw; the memory is the backend's to reclaim
    }
  }
  be_ = nullptr;
  p_ = nullptr;
  n_ = 0;
}

BackendPtr<float> BackendBuffer::ensure(const BackendMemory& be, std::size_t n) {
  if (be_ != &be) reset();
  if (p_ && n_ >= n) return p_;
  BackendPtr<float> q = be.allocate(n);
  if (p_ && n_ > 0) {
    try {
      be.copy(q, p_, n_);
    } catch (...) {
      be.release(q);
      throw;
    }
  }
  reset();
  be_ = &be;
  p_ = q;
  n_ = n;
  return p_;
}

BackendPtr<float> MirroredTensor::on_backend() {
  if (shared()) return host_as_backend(*be_, host_.data());
  BackendPtr<float> d = device_.ensure(*be_, host_.size());
  if (!backend_current_) {
    be_->upload(d, host_.data(), host_.size());
    backend_current_ = true;
  }
  return d;
}

std::vector<float>& MirroredTensor::on_host() {
  if (!host_current_) {
    be_->download(host_.data(), device_.data(), host_.size());
    host_current_ = true;
  }
  return host_;
}

void MirroredTensor::copy_current(float* host) const {
  if (host_current_) std::memcpy(host, host_.data(), sizeof(float) * host_.size());
  else be_->download(host, device_.data(), host_.size());
}

void MirroredTensor::assign(const std::vector<float>& values) {
  host_ = values;
  host_current_ = true;
  backend_current_ = shared();
}

void MirroredTensor::wrote_backend() {
  backend_current_ = true;
  host_current_ = shared();
}

void MirroredTensor::wrote_host() {
  host_current_ = true;
  backend_current_ = shared();
}

BackendPtr<double> backend_doubles(BackendBuffer& b, const BackendMemory& be, std::size_t n) {
  static_assert(sizeof(double) == 2 * sizeof(float), "backend_doubles: a double is two floats");
  return BackendPtr<double>::adopt(reinterpret_cast<double*>(b.ensure(be, 2 * n).get()));
}

void download_doubles(const BackendMemory& be, double* host, BackendPtr<const double> src, std::size_t n) {
  be.download(reinterpret_cast<float*>(host), BackendPtr<const float>::adopt(reinterpret_cast<const float*>(src.get())),
              2 * n);
}

const float* host_view(const BackendMemory& be, BackendPtr<const float> p, std::size_t n, std::vector<float>& scratch) {
  if (be.host_memory()) return backend_as_host(be, p);
  if (scratch.size() < n) scratch.resize(n);
  be.download(scratch.data(), p, n);
  return scratch.data();
}

void require_host_memory(const BackendMemory& be) {
  if (!be.host_memory())
    throw ModelError(std::string("host memory passed as backend memory of the ") + be.name() +
                     " backend, whose memory is the device's (upload it instead)");
}

// "cuda" (fp32) or "cuda-tf32" / "cuda-fp16" / "cuda-bf16": the GEMM precision of the CUDA backend (model/cuda_backend.hpp).
const Backend& backend_named(const std::string& name) {
  if (name == "cpu") return cpu_backend();
  static const char* const kCuda[] = {"cuda", "cuda-tf32", "cuda-fp16", "cuda-bf16"};
  for (int p = 0; p < 4; ++p)
    if (name == kCuda[p]) {
#if AFG_REFERENCE_HAS_CUDA
      if (!cuda_device_available()) throw ModelError("--device " + name + ": no usable CUDA device on this machine");
      return cuda_backend(static_cast<CudaPrecision>(p));
#else
      throw ModelError("--device " + name +
                       ": this build has no CUDA backend (configure with -DAFG_ENABLE_CUDA=ON where nvcc is)");
#endif
    }
  throw ModelError("unknown device '" + name + "' (expected cpu, cuda, cuda-tf32, cuda-fp16 or cuda-bf16)");
}

}  // namespace afg::ref
