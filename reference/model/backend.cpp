#include "model/backend.hpp"

#include "model/error.hpp"

#if AFG_REFERENCE_HAS_CUDA
#include "model/cuda_backend.hpp"
#endif

namespace afg::ref {

const Backend& backend_named(const std::string& name) {
  if (name == "cpu") return cpu_backend();
  if (name == "cuda") {
#if AFG_REFERENCE_HAS_CUDA
    if (!cuda_device_available()) throw ModelError("--device cuda: no usable CUDA device on this machine");
    return cuda_backend();
#else
    throw ModelError("--device cuda: this build has no CUDA backend (configure with -DAFG_ENABLE_CUDA=ON where nvcc is)");
#endif
  }
  throw ModelError("unknown device '" + name + "' (expected cpu or cuda)");
}

}  // namespace afg::ref
