// The small set of operations the network is written against; the CPU backend (Eigen + OpenMP) implements it, a CUDA
// backend can implement it again. All tensors are float32, row-major; "tokens" matrices are [n, C] with a row stride ld.
//
//   linear      Y = X Wᵀ + b                       (accumulate: Y += X Wᵀ + b)
//   layernorm   Y = (X − mean) / sqrt(var + eps) · w + b per row (biased variance)
//   gelu        x · ½ (1 + erf(x / √2)) in place (exact GELU)
//   rope2d      per head of width hd, Q = hd/4, inv_freq_i = 1 / base^(i/Q): dims [0, hd/2) rotate by pos_y·inv_freq,
//               [hd/2, hd) by pos_x·inv_freq, pairs (j, j+Q): u' = u cos − v sin, v' = v cos + u sin; any integer pos.
//               fp16: the input is rounded to binary16 first and the result rounded to binary16 (CUT3R's encoder cast).
//   attention   O_h = softmax(Q_h K_hᵀ · hd^-½) V_h per head h (columns h·hd .. h·hd+hd), memory bounded by query blocks
//   conv2d      NCHW cross-correlation, square kernel, stride, zero padding; optional bias
//   conv_transpose2d with stride == kernel (non-overlapping), w [in, out, k, k]
//   upsample2x  bilinear ×2, align_corners = True
#pragma once

#include <cstddef>
#include <cstdint>
#include <string>

#include "model/weights.hpp"

namespace afg::ref {

class Backend {
 public:
  virtual ~Backend() = default;
  virtual const char* name() const = 0;

  virtual void linear(const float* x, int n, int ldx, const LinearW& w, float* y, int ldy, bool accumulate = false) const = 0;
  virtual void layernorm(const float* x, int n, int ldx, const NormW& w, float eps, float* y, int ldy) const = 0;
  virtual void gelu(float* x, std::size_t count) const = 0;
  virtual void rope2d(float* x, int n, int ld, int heads, int head_dim, const std::int64_t* pos, float base,
                      bool fp16) const = 0;
  virtual void attention(const float* q, int ldq, const float* k, int ldk, const float* v, int ldv, int nq, int nk,
                         int heads, int head_dim, float* out, int ldo) const = 0;
  // x [in, h, w] -> y [out, ho, wo], ho = (h + 2 pad − k) / stride + 1
  virtual void conv2d(const float* x, int h, int w, const ConvW& c, int stride, int pad, float* y) const = 0;
  // x [in, h, w] -> y [out, h·k, w·k]
  virtual void conv_transpose2d(const float* x, int h, int w, const ConvW& c, float* y) const = 0;
  // x [c, h, w] -> y [c, 2h, 2w]
  virtual void upsample2x(const float* x, int c, int h, int w, float* y) const = 0;
};

// The process-wide CPU backend (stateless apart from per-thread scratch; safe to share between threads).
const Backend& cpu_backend();

// The backend a user names: "cpu", or "cuda" (model/cuda_backend.hpp, builds with AFG_ENABLE_CUDA only). Throws
// ModelError for an unknown name, a build without CUDA, or a machine without a usable CUDA device.
const Backend& backend_named(const std::string& name);

}  // namespace afg::ref
