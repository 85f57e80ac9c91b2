// afg/gate/cuda.cuh — the gate's reductions on device vectors (nvcc only; the build enables it with AFG_ENABLE_CUDA).
//
//   α (novelty gates, afg/gate/novelty.hpp), f = f_t, p = f_{t-1}, sums in double, n rounded to T once:
//     n = ‖f − p‖₂ (raw)  |  ‖f − p‖₂ / ‖p‖₂ (relative)  |  ‖f/‖f‖ − p/‖p‖‖₂, ‖·‖ rounded to T (l2)
//     α = clamp(σ((n − τ)/T), α_min, 1)                        (detail::novelty_alpha, the CPU's formula)
//   β (attention mean, afg/gate/attention_mean.hpp), one layer with all heads fused, q [N x H·dh], k [K x H·dh]:
//     k̄_c = (1/K) Σ_k k_{k,c}   (double),   x_j += ⟨q_j, k̄⟩ / sqrt(dh)   (double),   β_j = T(σ(x_j / #observed))
//   since Σ_h ⟨q_{h,j}, k̄_h⟩ = ⟨q_j, k̄⟩ over the H·dh columns; one (layer, head) is the case H = 1.
//
// Contract: entry points take a cudaStream_t, launch asynchronously on it and return afg::Status (ok,
// shape_mismatch, empty_view, invalid_argument, device_error; never throw). Views are device views (the Device tag
// keeps host pointers out). Nothing synchronises except the *_to_host calls, which copy one value (n, or the
// non-finite flag) to the host and wait for the stream: the only places where a value must reach the host.
// The device sums in double throughout. The CPU code sums k in blocks of eight in T and its layer form multiplies
// q by k̄ in T lanes, so for float the two agree to T rounding (~1e-7 relative), for double to ~1e-16.
// NaN/Inf: a non-finite n is returned as is (novelty_to_host reports Status::non_finite); the β accumulator raises
// a device flag when k̄ or a row dot is not finite (read with DeviceBetaAccumulator::non_finite_to_host).
#pragma once

#include <cuda_runtime.h>

#include <cmath>
#include <utility>

#include "afg/gate/attention_mean.hpp"
#include "afg/gate/novelty.hpp"
#include "afg/tensor/view.hpp"

namespace afg {
namespace cuda_detail {

constexpr int kReduceThreads = 256;

inline Status launched() noexcept { return cudaGetLastError() == cudaSuccess ? Status::ok : Status::device_error; }

/// Sum of v over the block (kReduceThreads threads, fixed tree order); the result is valid in every thread.
__device__ inline double block_sum(double v, double* shared) {
  shared[threadIdx.x] = v;
  __syncthreads();
  for (int w = kReduceThreads / 2; w > 0; w /= 2) {
    if (int(threadIdx.x) < w) shared[threadIdx.x] += shared[threadIdx.x + w];
    __syncthreads();
  }
  const double s = shared[0];
  __syncthreads();
  return s;
}

/// One block: *n = novelty of f against p (see the header), rounded to T.
template <class T>
__global__ void novelty_kernel(VectorView<const T, Device> f, VectorView<const T, Device> p, NoveltyNorm norm,
                               T* n) {
  __shared__ double shared[kReduceThreads];
  const Index size = f.size();
  double diff = 0, pp = 0, ff = 0;
  for (Index i = threadIdx.x; i < size; i += kReduceThreads) {
    const double a = double(f[i]), b = double(p[i]);
    diff += (a - b) * (a - b);
    pp += b * b;
    ff += a * a;
  }
  if (norm == NoveltyNorm::raw) {
    const double s = block_sum(diff, shared);
    if (threadIdx.x == 0) *n = T(sqrt(s));
  } else if (norm == NoveltyNorm::relative) {
    const double s = block_sum(diff, shared), q = block_sum(pp, shared);
    if (threadIdx.x == 0) *n = T(sqrt(s) / sqrt(q));
  } else {
    const T nf = T(sqrt(block_sum(ff, shared))), np = T(sqrt(block_sum(pp, shared)));
    double u = 0;
    for (Index i = threadIdx.x; i < size; i += kReduceThreads) u += detail::unit_difference_squared(f[i], nf, p[i], np);
    const double s = block_sum(u, shared);
    if (threadIdx.x == 0) *n = T(sqrt(s));
  }
}

template <class T>
__global__ void novelty_alpha_kernel(const T* n, T tau, T temperature, T floor, T* alpha) {
  *alpha = detail::novelty_alpha(*n, tau, temperature, floor);
}

/// Column means of k in double: block (32 columns x 32 row groups), each thread sums rows r ≡ ty (mod 32) of its
/// column, then one thread per column adds the 32 partial sums in order. Raises *flag (when not null) on a
/// non-finite mean.
template <class T>
__global__ void column_mean_kernel(MatrixView<const T, Device> k, double inv_rows, double* kbar, int* flag) {
  __shared__ double part[32][33];
  const Index c = Index(blockIdx.x) * 32 + threadIdx.x;
  double s = 0;
  if (c < k.cols())
    for (Index r = threadIdx.y; r < k.rows(); r += 32) s += double(k(r, c));
  part[threadIdx.y][threadIdx.x] = s;
  __syncthreads();
  if (threadIdx.y == 0 && c < k.cols()) {
    double t = 0;
    for (int y = 0; y < 32; ++y) t += part[y][threadIdx.x];
    t *= inv_rows;
    kbar[c] = t;
    if (flag != nullptr && !isfinite(t)) atomicOr(flag, 1);
  }
}

/// One warp per row j: sum[j] (+)= scale · ⟨q_j, k̄⟩ in double (k̄ staged in shared memory when `staged`, C
/// doubles; read from global memory otherwise). Raises *flag (when not null) on a non-finite contribution.
template <class T>
__global__ void row_dot_kernel(MatrixView<const T, Device> q, const double* kbar, double scale, double* sum, int* flag,
                               bool staged, bool accumulate) {
  extern __shared__ double kbar_s[];
  const Index C = q.cols();
  if (staged)
    for (Index c = threadIdx.x; c < C; c += blockDim.x) kbar_s[c] = kbar[c];
  __syncthreads();
  const double* kb = staged ? kbar_s : kbar;
  const int lane = int(threadIdx.x) & 31, warps = int(blockDim.x) / 32;
  for (Index j = Index(blockIdx.x) * warps + (threadIdx.x >> 5); j < q.rows(); j += Index(gridDim.x) * warps) {
    const T* qj = q.row(j);
    double acc = 0;
    for (Index c = lane; c < C; c += 32) acc += double(qj[c]) * kb[c];
    for (int off = 16; off > 0; off /= 2) acc += __shfl_down_sync(0xffffffffu, acc, off);
    if (lane == 0) {
      const double v = acc * scale;
      if (flag != nullptr && !isfinite(v)) atomicOr(flag, 1);
      sum[j] = accumulate ? sum[j] + v : v;
    }
  }
}

template <class T>
__global__ void finalize_beta_kernel(const double* sum, Index tokens, double inv_observed, VectorView<T, Device> beta) {
  for (Index j = Index(blockIdx.x) * blockDim.x + threadIdx.x; j < tokens; j += Index(gridDim.x) * blockDim.x)
    beta[j] = T(detail::sigmoid(sum[j] * inv_observed));
}

}  // namespace cuda_detail

/// Launches n = novelty(f, p) (one block; n_out is one T of device memory). Returns shape_mismatch when f and p
/// differ in size, empty_view when either is empty or n_out is null.
template <class T>
Status novelty_distance(VectorView<const T, Device> f, VectorView<const T, Device> p, NoveltyNorm norm, T* n_out,
                        cudaStream_t stream = nullptr) noexcept {
  if (f.empty() || p.empty() || n_out == nullptr) return Status::empty_view;
  if (f.size() != p.size()) return Status::shape_mismatch;
  cuda_detail::novelty_kernel<T><<<1, cuda_detail::kReduceThreads, 0, stream>>>(f, p, norm, n_out);
  return cuda_detail::launched();
}

/// n = novelty(f, p) on the host: launches, copies the one value and waits for `stream`. Returns non_finite when n
/// is NaN/Inf (a non-finite input, or a zero vector under norm=l2 / relative), as NoveltyGate::check would throw.
/// `scratch` is one T of device memory.
template <class T>
Status novelty_to_host(VectorView<const T, Device> f, VectorView<const T, Device> p, NoveltyNorm norm, T* scratch,
                       T& n, cudaStream_t stream = nullptr) noexcept {
  const Status s = novelty_distance(f, p, norm, scratch, stream);
  if (s != Status::ok) return s;
  if (cudaMemcpyAsync(&n, scratch, sizeof(T), cudaMemcpyDeviceToHost, stream) != cudaSuccess ||
      cudaStreamSynchronize(stream) != cudaSuccess)
    return Status::device_error;
  return std::isfinite(n) ? Status::ok : Status::non_finite;
}

/// α = clamp(σ((n − τ)/T), α_min, 1) from a device n into device memory (the frame's G stays on the device). The
/// first-frame / after-reset α = 1 is the caller's (it knows whether f_{t-1} exists).
template <class T>
Status novelty_alpha(const T* n, const NoveltyParams& params, T* alpha_out, cudaStream_t stream = nullptr) noexcept {
  if (n == nullptr || alpha_out == nullptr) return Status::empty_view;
  if (!(params.temperature > 0) || !std::isfinite(params.tau)) return Status::invalid_argument;
  cuda_detail::novelty_alpha_kernel<T>
      <<<1, 1, 0, stream>>>(n, T(params.tau), T(params.temperature), T(params.floor), alpha_out);
  return cuda_detail::launched();
}

/// One layer's mean-key β contribution, all heads fused, q [N x H·dh], k [K x H·dh]:
///   x_j (+)= ⟨q_j, k̄⟩ / sqrt(dh) in double,   k̄ = the column means of k, into `kbar` (H·dh doubles of device memory)
/// (accumulate = false writes x). `flag` (one device int, may be null) is raised on a non-finite k̄ or dot.
/// Returns empty_view / shape_mismatch / invalid_argument (dh < 1 or not dividing H·dh) before launching anything.
template <class T>
Status attention_mean_layer(MatrixView<const T, Device> q, MatrixView<const T, Device> k, Index head_dim, double* kbar,
                            double* x, bool accumulate, int* flag, cudaStream_t stream = nullptr) noexcept {
  if (q.empty() || k.empty() || kbar == nullptr || x == nullptr) return Status::empty_view;
  const Index C = q.cols(), N = q.rows();
  if (k.cols() != C) return Status::shape_mismatch;
  if (head_dim < 1 || C % head_dim != 0) return Status::invalid_argument;
  const unsigned col_blocks = unsigned((C + 31) / 32);
  cuda_detail::column_mean_kernel<T><<<col_blocks, dim3(32, 32), 0, stream>>>(k, 1.0 / double(k.rows()), kbar, flag);
  if (cuda_detail::launched() != Status::ok) return Status::device_error;
  constexpr int kThreads = 256, kRowsPerBlock = kThreads / 32;
  const Index blocks = (N + kRowsPerBlock - 1) / kRowsPerBlock;
  const bool staged = sizeof(double) * std::size_t(C) <= 48 * 1024;  // the default shared-memory limit
  cuda_detail::row_dot_kernel<T><<<unsigned(blocks < 65535 ? blocks : 65535), kThreads,
                                   staged ? sizeof(double) * std::size_t(C) : 0, stream>>>(
      q, kbar, 1.0 / std::sqrt(double(head_dim)), x, flag, staged, accumulate);
  return cuda_detail::launched();
}

/// The β accumulation of one stream on the device: x [N] and k̄ [C] in double, a non-finite flag. Owns its device
/// buffers (move-only). Per frame: begin_frame, observe_layer (or observe_head) for every layer, finalize.
template <class T>
class DeviceBetaAccumulator {
 public:
  DeviceBetaAccumulator() = default;
  DeviceBetaAccumulator(const DeviceBetaAccumulator&) = delete;
  DeviceBetaAccumulator& operator=(const DeviceBetaAccumulator&) = delete;
  DeviceBetaAccumulator(DeviceBetaAccumulator&& o) noexcept { swap(o); }
  DeviceBetaAccumulator& operator=(DeviceBetaAccumulator&& o) noexcept {
    swap(o);
    return *this;
  }
  ~DeviceBetaAccumulator() { release(); }

  /// Allocates for N tokens and up to `max_columns` = H·dh columns. Returns invalid_argument for sizes < 1.
  Status allocate(Index tokens, Index max_columns) noexcept {
    release();
    if (tokens < 1 || max_columns < 1) return Status::invalid_argument;
    if (cudaMalloc(&sum_, sizeof(double) * std::size_t(tokens)) != cudaSuccess ||
        cudaMalloc(&kbar_, sizeof(double) * std::size_t(max_columns)) != cudaSuccess ||
        cudaMalloc(&flag_, sizeof(int)) != cudaSuccess) {
      release();
      return Status::device_error;
    }
    tokens_ = tokens;
    max_columns_ = max_columns;
    return Status::ok;
  }

  /// Clears x and the flag (asynchronous).
  Status begin_frame(cudaStream_t stream = nullptr) noexcept {
    if (sum_ == nullptr) return Status::empty_view;
    observed_ = 0;
    if (cudaMemsetAsync(sum_, 0, sizeof(double) * std::size_t(tokens_), stream) != cudaSuccess ||
        cudaMemsetAsync(flag_, 0, sizeof(int), stream) != cudaSuccess)
      return Status::device_error;
    return Status::ok;
  }

  /// One layer, all heads fused: q [N x H·dh], k [K x H·dh], head_dim = dh. Counts H observations.
  Status observe_layer(MatrixView<const T, Device> q, MatrixView<const T, Device> k, Index head_dim,
                       cudaStream_t stream = nullptr) noexcept {
    if (sum_ == nullptr || q.empty() || k.empty()) return Status::empty_view;
    const Index C = q.cols();
    if (q.rows() != tokens_ || k.cols() != C || C > max_columns_) return Status::shape_mismatch;
    const Status s = attention_mean_layer(q, k, head_dim, kbar_, sum_, true, flag_, stream);
    if (s == Status::ok) observed_ += C / head_dim;
    return s;
  }

  /// One (layer, head): q [N x dh], k [K x dh].
  Status observe_head(MatrixView<const T, Device> q, MatrixView<const T, Device> k,
                      cudaStream_t stream = nullptr) noexcept {
    return observe_layer(q, k, q.cols(), stream);
  }

  /// β_j = T(σ(x_j / #observed)) into a device vector of N. Returns invalid_argument without observations.
  Status finalize(VectorView<T, Device> beta, cudaStream_t stream = nullptr) const noexcept {
    if (sum_ == nullptr || beta.empty()) return Status::empty_view;
    if (beta.size() != tokens_) return Status::shape_mismatch;
    if (observed_ == 0) return Status::invalid_argument;
    const Index blocks = (tokens_ + 255) / 256;
    cuda_detail::finalize_beta_kernel<T>
        <<<unsigned(blocks < 65535 ? blocks : 65535), 256, 0, stream>>>(sum_, tokens_, 1.0 / double(observed_), beta);
    return cuda_detail::launched();
  }

  /// Copies the non-finite flag to the host and waits for `stream` (call once per frame, at most).
  Status non_finite_to_host(bool& non_finite, cudaStream_t stream = nullptr) const noexcept {
    if (flag_ == nullptr) return Status::empty_view;
    int h = 0;
    if (cudaMemcpyAsync(&h, flag_, sizeof(int), cudaMemcpyDeviceToHost, stream) != cudaSuccess ||
        cudaStreamSynchronize(stream) != cudaSuccess)
      return Status::device_error;
    non_finite = h != 0;
    return Status::ok;
  }

  Index tokens() const noexcept { return tokens_; }
  Index observed() const noexcept { return observed_; }  ///< (layer, head) pairs observed this frame
  const double* logit_mean_sum() const noexcept { return sum_; }  ///< device x [N]
  const double* key_mean() const noexcept { return kbar_; }       ///< device k̄ of the last layer [C]

 private:
  void release() noexcept {
    if (sum_) cudaFree(sum_);
    if (kbar_) cudaFree(kbar_);
    if (flag_) cudaFree(flag_);
    sum_ = kbar_ = nullptr;
    flag_ = nullptr;
    tokens_ = max_columns_ = observed_ = 0;
  }
  void swap(DeviceBetaAccumulator& o) noexcept {
    std::swap(sum_, o.sum_);
    std::swap(kbar_, o.kbar_);
    std::swap(flag_, o.flag_);
    std::swap(tokens_, o.tokens_);
    std::swap(max_columns_, o.max_columns_);
    std::swap(observed_, o.observed_);
  }

  double* sum_ = nullptr;
  double* kbar_ = nullptr;
  int* flag_ = nullptr;
  Index tokens_ = 0, max_columns_ = 0, observed_ = 0;
};

}  // namespace afg
