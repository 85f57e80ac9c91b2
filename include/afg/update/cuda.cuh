// afg/update/cuda.cuh — the CUDA executor of S ← S + G ⊙ (Ŝ − S) on device views (compiled by nvcc only;
// the build enables it with AFG_ENABLE_CUDA). Same element code as the CPU executor (afg/update/element.hpp):
// a row with g = 0 is skipped, g = 1 writes ŝ exactly, otherwise blend(). nvcc contracts s + g·(ŝ − s) into
// an FMA (--fmad=true), so results may differ from the CPU by one rounding.
//
// Entry points take a stream and return afg::Status (device code never throws). Views must be device memory:
// the Device tag makes a host view a compile error here. The launch is asynchronous on `stream`.
// Rows whose start and stride are 16-byte aligned (d and the row stride multiples of 16 / sizeof(T)) take the
// vector path: 16-byte loads and stores, one warp per 32 vectors of a row; others the scalar path.
#pragma once

#include <cuda_runtime.h>

#include <cstdint>
#include <type_traits>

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

template <class T>
struct Vec16;  // 16 bytes of T
template <>
struct Vec16<float> {
  using type = float4;
  static constexpr int lanes = 4;
};
template <>
struct Vec16<double> {
  using type = double2;
  static constexpr int lanes = 2;
};

template <class V, class T>
__device__ inline V gated_update_lanes(V s, V sh, T g) {
  s.x = gated_update(s.x, sh.x, g);
  s.y = gated_update(s.y, sh.y, g);
  if constexpr (sizeof(V) / sizeof(T) == 4) {
    s.z = gated_update(s.z, sh.z, g);
    s.w = gated_update(s.w, sh.w, g);
  }
  return s;
}

/// The vector path: block (32, 8) = one warp per row segment of 32 vectors; grid.x over segments, grid.y over rows.
template <class T>
__global__ void gated_update_vec_kernel(MatrixView<T, Device> S, MatrixView<const T, Device> S_hat,
                                        VectorView<const T, Device> G) {
  using V = typename Vec16<T>::type;
  constexpr int lanes = Vec16<T>::lanes;
  const Index vcols = S.cols() / lanes;
  for (Index j = Index(blockIdx.y) * blockDim.y + threadIdx.y; j < S.rows(); j += Index(gridDim.y) * blockDim.y) {
    const T g = G[j];
    if (g == T(0)) continue;
    V* s = reinterpret_cast<V*>(S.row(j));
    const V* sh = reinterpret_cast<const V*>(S_hat.row(j));
    for (Index c = Index(blockIdx.x) * 32 + threadIdx.x; c < vcols; c += Index(gridDim.x) * 32)
      s[c] = gated_update_lanes(s[c], sh[c], g);
  }
}

template <class T>
bool vector_aligned(const T* p, Index cols, Index stride, Index rows) noexcept {
  constexpr Index lanes = Index(16 / sizeof(T));
  return reinterpret_cast<std::uintptr_t>(p) % 16 == 0 && cols % lanes == 0 && (rows <= 1 || stride % lanes == 0);
}

}  // namespace detail

/// Checks the views and launches the update on `stream`. Returns Status::ok, shape_mismatch, empty_view or
/// device_error (the launch failed; cudaGetLastError() was consumed).
template <class T>
Status apply_gated_update(MatrixView<T, Device> S, MatrixView<const T, Device> S_hat, VectorView<const T, Device> G,
                          cudaStream_t stream = nullptr) noexcept {
  if (S.empty() || S_hat.empty() || G.empty()) return Status::empty_view;
  if (S_hat.rows() != S.rows() || S_hat.cols() != S.cols() || G.size() != S.rows()) return Status::shape_mismatch;
  if constexpr (std::is_same_v<T, float> || std::is_same_v<T, double>) {
    if (detail::vector_aligned(S.data(), S.cols(), S.row_stride(), S.rows()) &&
        detail::vector_aligned(S_hat.data(), S_hat.cols(), S_hat.row_stride(), S_hat.rows())) {
      const Index segments = (S.cols() / Index(16 / sizeof(T)) + 31) / 32, row_blocks = (S.rows() + 7) / 8;
      const dim3 grid(unsigned(segments < 64 ? segments : 64), unsigned(row_blocks < 65535 ? row_blocks : 65535));
      detail::gated_update_vec_kernel<T><<<grid, dim3(32, 8), 0, stream>>>(S, S_hat, G);
      return cudaGetLastError() == cudaSuccess ? Status::ok : Status::device_error;
    }
  }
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
