// afg/update/cuda.cuh — the CUDA executor of S ← S + G ⊙ (Ŝ − S) on device views (compiled by nvcc only;
// the build enables it with AFG_ENABLE_CUDA). Same element code as the CPU executor (afg/update/element.hpp):
// a row with g = 0 is skipped, g = 1 writes ŝ exactly, otherwise blend(). nvcc contracts s + g·(ŝ − s) into
// an FMA (--fmad=true), so results may differ from the CPU by one rounding.
//
// Entry points take a stream and return afg::Status (device code never throws). Views must be device memory:
// the Device tag makes a host view a compile error here. The launch is asynchronous on `stream`.
#pragma once

#include <cuda_runtime.h>

#include "afg/tensor/view.hpp"
#include "afg/update/element.hpp"

namespace afg {
namespace detail {

/// grid.y strides over rows, grid.x x block.x over the columns of a row (coalesced along the row).
template <class T>
__global__ void gated_update_kernel(MatrixView<T, Device> S, MatrixView<const T, Device> S_hat,
                                    VectorView<const T, Device> G) {
  for (Index j = blockIdx.y; j < S.rows(); j += gridDim.y) {
    const T g = G[j];
    if (g == T(0)) continue;
    T* s = S.row(j);
    const T* sh = S_hat.row(j);
    for (Index c = Index(blockIdx.x) * blockDim.x + threadIdx.x; c < S.cols(); c += Index(gridDim.x) * blockDim.x)
      s[c] = gated_update(s[c], sh[c], g);
  }
}

}  // namespace detail

/// Checks the views and launches the update on `stream`. Returns Status::ok, shape_mismatch, empty_view or
/// device_error (the launch failed; cudaGetLastError() was consumed).
template <class T>
Status apply_gated_update(MatrixView<T, Device> S, MatrixView<const T, Device> S_hat, VectorView<const T, Device> G,
                          cudaStream_t stream = nullptr) noexcept {
  if (S.empty() || S_hat.empty() || G.empty()) return Status::empty_view;
  if (S_hat.rows() != S.rows() || S_hat.cols() != S.cols() || G.size() != S.rows()) return Status::shape_mismatch;
  constexpr int kThreads = 256;
  const Index col_blocks = (S.cols() + kThreads - 1) / kThreads;
  const dim3 grid(unsigned(col_blocks < 64 ? col_blocks : 64), unsigned(S.rows() < 65535 ? S.rows() : 65535));
  detail::gated_update_kernel<T><<<grid, kThreads, 0, stream>>>(S, S_hat, G);
  return cudaGetLastError() == cudaSuccess ? Status::ok : Status::device_error;
}

/// The executor object, for symmetry with CpuExecutor.
struct CudaExecutor {
  cudaStream_t stream = nullptr;
  template <class T>
  Status operator()(MatrixView<T, Device> S, MatrixView<const T, Device> S_hat, VectorView<const T, Device> G) const
      noexcept {
    return apply_gated_update(S, S_hat, G, stream);
  }
};

}  // namespace afg
