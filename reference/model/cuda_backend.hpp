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
//   element ops       add, add_row, column_mean (one thread per column, rows in order in double: the CPU's sum),
//                     silu, modulate, relu, transpose, crop, unpatchify: grid-stride kernels
//   attention_mean    afg::attention_mean_layer (afg/gate/cuda.cuh): k̄ and ⟨q_j, k̄⟩ in double, x stays on the device
//   all_finite,       the library's afg::CudaExecutor (afg/update/cuda.cuh) on the backend's stream: G copied from the
//   gated_update      host, per-row ‖ŝ − s‖² in double, the two norms summed in row order, the update; one
//                     synchronisation each (the answer reaches the host)
//
// Memory: activations are device memory from allocate() (cudaMalloc, zero-filled); every op takes device pointers and
// is enqueued on the backend's one stream without waiting for the GPU, so a frame runs as one stream of kernels. Only
// upload and download synchronise (download: the host data is ready on return; upload: the host array may change after
// return), as does release (queued ops may still read the memory). The host edges of the network (model/network.hpp)
// are therefore the image, the outputs, probes, the β sums (N doubles per frame: q and k stay on the device, except
// for a rule that forms the logits itself, TTSA3R, whose observer downloads them per layer) and the session's S / Ŝ
// around the rule (the rule is host code): each a download or upload, i.e. a synchronisation point.
// Limitations, plainly: positions (int64) stay host arrays; rope2d keeps the frequencies 1 / base^(j/q) and each
// position array on the device keyed by content (a table is uploaded once, a changed or evicted one again); the
// per-frame syncs above remain; no second stream, no graph capture; fp16 / bf16 / TF32 for the GEMMs only
// (CudaPrecision). Weights (LinearW / NormW / ConvW) are uploaded on first use, each device copy kept in the weight's
// PreparedForms (model/weights.hpp, cuda/weight_cache.hpp): it lives while the weight's views do and the backend
// does, whichever ends first, so a new weight at a freed one's address is uploaded afresh; a weight's values must not
// change while its views live. Calls are serialised by a mutex (safe to share between threads, no concurrency).
// CUDA errors throw ModelError naming the operation; an error of an enqueued kernel surfaces at the next
// synchronising call.
// Files: cuda_backend.cpp (lifetime, memory), cuda/backend_state.hpp (the parts the backend holds, one file each),
// cuda/ops.cu (the ops), cuda/factory.cpp (the process-wide instances); kernels in cuda/*.cuh.
// Results match the CPU backend up to float summation order and the device's erf/exp/sin/cos (a few ulps).
#pragma once

#include <memory>

#include "model/backend.hpp"

namespace afg::ref {

/// Which GEMM the CUDA backend runs: automatic = cuBLAS where the build has it (AFG_CUDA_CUBLAS) and libcublas loads,
/// else the built-in kernel; builtin = always the built-in kernel.
enum class CudaGemm { automatic, builtin };

/// The GEMM inputs (every other op stays fp32): fp32 (the default, parity with the CPU backend); tf32 (tensor cores on
/// fp32 storage: cuBLAS's TF32 math mode); fp16 / bf16 (both operands rounded to 16 bits, fp32 accumulation and fp32
/// output: cublasGemmStridedBatchedEx; the GEMM weights are held in 16 bits only, activations converted per GEMM).
/// Anything but fp32 needs cuBLAS: the constructor throws ModelError with the built-in GEMM.
enum class CudaPrecision { fp32, tf32, fp16, bf16 };
const char* to_string(CudaPrecision p) noexcept;

class CudaBackend final : public Backend {
 public:
  /// Uses CUDA device `device`; throws ModelError when there is none (or `precision` needs a cuBLAS it lacks).
  explicit CudaBackend(int device = 0, CudaGemm gemm = CudaGemm::automatic,
                       CudaPrecision precision = CudaPrecision::fp32);
  ~CudaBackend() override;
  CudaBackend(const CudaBackend&) = delete;
  CudaBackend& operator=(const CudaBackend&) = delete;

  const char* name() const override { return "cuda"; }

  // memory
  bool host_memory() const override { return false; }

  /// Waits for every op enqueued so far (timing; errors of enqueued kernels surface here).
  void synchronize() const override;

  /// Bytes of device memory held for weights: the device copies of the weights alive, and the RoPE tables.
  std::size_t weight_bytes() const;
  /// Bytes of device memory held (weight_bytes() + scratch + allocate()d activations).
  std::size_t device_bytes() const;
  /// "cublas" or "builtin": the GEMM this instance runs.
  const char* gemm_name() const;
  CudaPrecision precision() const;

 protected:
  BackendPtr<float> do_allocate(std::size_t count) const override;
  void do_release(BackendPtr<float> p) const override;
  void do_upload(BackendPtr<float> dst, const float* host, std::size_t n) const override;
  void do_download(float* host, BackendPtr<const float> src, std::size_t n) const override;
  void do_copy(BackendPtr<float> dst, BackendPtr<const float> src, std::size_t n) const override;
  void do_linear(BackendMatrix<const float> x, const LinearW& w, BackendMatrix<float> y, bool accumulate) const override;
  void do_layernorm(BackendMatrix<const float> x, const NormW& w, float eps, BackendMatrix<float> y) const override;
  void do_gelu(BackendPtr<float> x, std::size_t count) const override;
  void do_rope2d(BackendMatrix<float> x, int heads, const std::int64_t* pos, float base, bool fp16) const override;
  void do_attention(BackendMatrix<const float> q, BackendMatrix<const float> k, BackendMatrix<const float> v, int heads,
                    BackendMatrix<float> out) const override;
  void do_conv2d(BackendMaps<const float> x, const ConvW& c, int stride, int pad, BackendMaps<float> y) const override;
  void do_conv_transpose2d(BackendMaps<const float> x, const ConvW& c, BackendMaps<float> y) const override;
  void do_upsample2x(BackendMaps<const float> x, BackendMaps<float> y) const override;
  // element ops
  void do_add(BackendPtr<float> x, BackendPtr<const float> y, std::size_t n) const override;
  void do_add_row(BackendMatrix<float> x, BackendPtr<const float> v) const override;
  void do_column_mean(BackendMatrix<const float> x, BackendPtr<float> mean) const override;
  void do_silu(BackendPtr<const float> x, BackendPtr<float> y, std::size_t n) const override;
  void do_modulate(BackendMatrix<float> x, BackendPtr<const float> shift, BackendPtr<const float> scale) const override;
  void do_relu(BackendPtr<const float> x, BackendPtr<float> y, std::size_t n) const override;
  void do_transpose(BackendMatrix<const float> x, BackendMatrix<float> y) const override;
  void do_crop(BackendMaps<const float> x, BackendMaps<float> y) const override;
  void do_unpatchify(BackendMatrix<const float> x, int patch, BackendMaps<float> y) const override;
  // the gate's device side
  void do_attention_mean(BackendMatrix<const float> q, BackendMatrix<const float> k, int head_dim, BackendPtr<double> x,
                         bool accumulate) const override;
  bool do_all_finite(BackendMatrix<const float> a, BackendMatrix<const float> b) const override;
  afg::UpdateNorms do_gated_update(BackendMatrix<float> S, BackendMatrix<const float> S_hat,
                                   const float* G) const override;

 public:
  struct Impl;  // what the backend holds (cuda/backend_state.hpp), complete in the backend's own files only

 private:
  std::unique_ptr<Impl> impl_;
};

/// True when a CUDA device is present and usable by this build's runtime.
bool cuda_device_available() noexcept;

/// The process-wide CUDA backend on device 0 for each precision (created on first call; throws ModelError without a
/// device, or for a reduced precision without cuBLAS).
const Backend& cuda_backend(CudaPrecision precision = CudaPrecision::fp32);

}  // namespace afg::ref
