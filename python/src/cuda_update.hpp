// python/src/cuda_update.hpp — the extension's CUDA part (built with AFG_ENABLE_CUDA: AFG_PYTHON_HAS_CUDA): the
// library's afg::CudaExecutor (afg/update/cuda.cuh) on the caller's device memory, behind plain declarations so that
// the pybind11 sources stay host C++ and cuda_update.cu stays free of Python.
//
//   S, S_hat: rows x cols, C-contiguous, on CUDA device `device`; G: the rule's N gate values on the host.
//   Work is queued on `stream` (a cudaStream_t; null: the legacy default stream) and each call synchronises it.
//   One executor per thread, remade when the device or the stream changes. Device errors throw afg::Error.
#pragma once

#include <afg/tensor/view.hpp>
#include <afg/update/element.hpp>

namespace afg::python::cuda {

template <class T>
bool all_finite(const T* S, const T* S_hat, Index rows, Index cols, int device, void* stream);

template <class T>
UpdateNorms apply(T* S, const T* S_hat, const T* G, Index rows, Index cols, int device, void* stream);

}  // namespace afg::python::cuda
