// reference/model/cuda/gemm.hpp — the CUDA backend's GEMM dispatch. Row-major, batched over z with element strides:
//
//   C[m x n] (ldc) = op(A)[m x k] · op(B)[k x n]  (+ C when accumulate),
//   A(i, p) = ta ? a[p·lda + i] : a[i·lda + p],  B(p, j) = tb ? b[j·ldb + p] : b[p·ldb + j]
//
// CudaGemmEngine runs it as cuBLAS's sgemm (fp32; TF32 tensor cores at CudaPrecision::tf32), as cuBLAS's
// GemmStridedBatchedEx with both operands in 16 bits and fp32 accumulation and output (fp16 / bf16: an operand given
// in 16 bits, a16 / b16 — a cached weight — as is, an fp32 one rounded into scratch over the span it occupies), or as
// the built-in tiled fp32 kernel (gemm.cuh) where the build or the machine has no cuBLAS or CudaGemm::builtin asks.
// cuBLAS is loaded at run time (dlopen), not linked.
#pragma once

#include <cuda_runtime.h>

#include "model/cuda/scratch.hpp"
#include "model/cuda_backend.hpp"

struct cublasContext;  // cublasHandle_t

namespace afg::ref {

struct GemmArgs {
  bool ta = false, tb = false;
  int m = 0, n = 0, k = 0;
  const float* a = nullptr;
  const void* a16 = nullptr;  // A already in 16 bits (reduced precisions only; a unused then)
  long long lda = 0, sa = 0;
  const float* b = nullptr;
  const void* b16 = nullptr;  // B already in 16 bits
  long long ldb = 0, sb = 0;
  float* c = nullptr;
  long long ldc = 0, sc = 0;
  int batch = 1;
  bool accumulate = false;
};

class CudaGemmEngine {
 public:
  /// Throws ModelError for a precision other than fp32 without cuBLAS.
  CudaGemmEngine(cudaStream_t stream, CudaGemm choice, CudaPrecision precision);
  ~CudaGemmEngine();
  CudaGemmEngine(const CudaGemmEngine&) = delete;
  CudaGemmEngine& operator=(const CudaGemmEngine&) = delete;

  /// "cublas" or "builtin".
  const char* name() const { return blas_ != nullptr ? "cublas" : "builtin"; }
  CudaPrecision precision() const { return precision_; }
  /// Whether the operands are 16 bits (fp16 / bf16): the GEMM weights are then cached in 16 bits.
  bool sixteen_bit() const { return precision_ == CudaPrecision::fp16 || precision_ == CudaPrecision::bf16; }
  /// Enqueues C (+)= op(A) op(B) on the stream (nothing when m, n or batch is 0).
  void run(const GemmArgs& g, CudaScratch& scratch) const;

 private:
  void run16(const GemmArgs& g, CudaScratch& scratch) const;
  cudaStream_t stream_;
  CudaPrecision precision_;
  cublasContext* blas_ = nullptr;
};

}  // namespace afg::ref
