// The CUDA backend of the reference model: the Backend interface (model/backend.hpp) on one NVIDIA GPU, float32.
//
//   linear            GEMM: cuBLAS sgemm (AFG_CUDA_CUBLAS builds, libcublas loaded at run time when present), else
//                     or with CudaGemm::builtin the built-in tiled fp32 kernel; then the bias
//   layernorm         one block per row, moments in double, PyTorch's float epilogue (as the CPU backend)
//   gelu, rope2d      element kernels (rope2d rounds to binary16 before and after when fp16, as the CPU backend)
//   attention         per query block: S = Q Kᵀ for all heads (batched GEMM), row softmax, O = S V; S is
//                     [heads x block x K], the block sized so that S stays <= 64 MiB
//   conv2d            im2col on the device + GEMM (1x1 convolutions: GEMM on the input directly)
//   conv_transpose2d  GEMM + scatter;  upsample2x: one thread per output pixel
//
// Limitations, plainly: the Backend interface passes host pointers, so every call copies its inputs to the device
// and its outputs back and waits for the GPU (one synchronisation per call). That makes this backend a parity
// and correctness tool, not a fast one; a device-resident network (one stream per frame) needs a device-pointer
// interface in model/network.* first. Weights (LinearW / NormW / ConvW pointers) are uploaded on first use and
// cached by host pointer and size for the backend's lifetime: they must not change in place. A cached pointer is
// re-uploaded when its size or 8 probed values differ (memory reused for other weights, e.g. a second model loaded
// after the first was freed), which catches reuse in practice but is no proof: call clear_weight_cache() when a
// model is dropped. Calls are serialised by a
// mutex (safe to share between threads, no concurrency). CUDA errors throw ModelError naming the operation.
// Results match the CPU backend up to float summation order and the device's erf/exp/sin/cos (a few ulps).
#pragma once

#include <memory>

#include "model/backend.hpp"

namespace afg::ref {

/// Which GEMM the CUDA backend runs: automatic = cuBLAS where the build has it (AFG_CUDA_CUBLAS) and libcublas loads,
/// else the built-in kernel; builtin = always the built-in kernel.
enum class CudaGemm { automatic, builtin };

class CudaBackend final : public Backend {
 public:
  /// Uses CUDA device `device`; throws ModelError when there is none.
  explicit CudaBackend(int device = 0, CudaGemm gemm = CudaGemm::automatic);
  ~CudaBackend() override;
  CudaBackend(const CudaBackend&) = delete;
  CudaBackend& operator=(const CudaBackend&) = delete;

  const char* name() const override { return "cuda"; }

  void linear(const float* x, int n, int ldx, const LinearW& w, float* y, int ldy, bool accumulate = false) const override;
  void layernorm(const float* x, int n, int ldx, const NormW& w, float eps, float* y, int ldy) const override;
  void gelu(float* x, std::size_t count) const override;
  void rope2d(float* x, int n, int ld, int heads, int head_dim, const std::int64_t* pos, float base,
              bool fp16) const override;
  void attention(const float* q, int ldq, const float* k, int ldk, const float* v, int ldv, int nq, int nk, int heads,
                 int head_dim, float* out, int ldo) const override;
  void conv2d(const float* x, int h, int w, const ConvW& c, int stride, int pad, float* y) const override;
  void conv_transpose2d(const float* x, int h, int w, const ConvW& c, float* y) const override;
  void upsample2x(const float* x, int c, int h, int w, float* y) const override;

  /// Frees the cached device copies of the weights.
  void clear_weight_cache() const;
  /// Bytes of device memory held (weights + scratch).
  std::size_t device_bytes() const;
  /// "cublas" or "builtin": the GEMM this instance runs.
  const char* gemm_name() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

/// True when a CUDA device is present and usable by this build's runtime.
bool cuda_device_available() noexcept;

/// The process-wide CUDA backend on device 0 (created on first call; throws ModelError without a device).
const Backend& cuda_backend();

}  // namespace afg::ref
