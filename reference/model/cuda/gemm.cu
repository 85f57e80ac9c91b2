#include "model/cuda/gemm.hpp"

#include <string>

#include "model/cuda/gemm.cuh"
#include "model/cuda/rounding.hpp"

namespace afg::ref {

CudaGemmEngine::CudaGemmEngine(cudaStream_t stream, CudaGemm choice, CudaPrecision precision)
    : stream_(stream), precision_(precision) {
#if AFG_CUDA_CUBLAS
  if (choice == CudaGemm::automatic && cublas().ok()) {  // else the built-in GEMM
    if (cublas().create(&blas_) != CUBLAS_STATUS_SUCCESS) throw ModelError("cuda backend: cublasCreate failed");
    cublas().set_stream(blas_, stream_);
    // full fp32 unless TF32 was asked for (fp16 / bf16 name their compute type per call: CUBLAS_COMPUTE_32F)
    cublas().set_math_mode(blas_, precision == CudaPrecision::tf32 ? CUBLAS_TF32_TENSOR_OP_MATH : CUBLAS_DEFAULT_MATH);
  }
#else
  (void)choice;
#endif
  if (precision != CudaPrecision::fp32 && blas_ == nullptr)
    throw ModelError(std::string("cuda backend: precision ") + to_string(precision) +
                     " needs cuBLAS, this backend runs the built-in fp32 GEMM");
}

CudaGemmEngine::~CudaGemmEngine() {
#if AFG_CUDA_CUBLAS
  if (blas_ != nullptr) cublas().destroy(blas_);
#endif
}

void CudaGemmEngine::run(const GemmArgs& g, CudaScratch& scratch) const {
  if (g.m == 0 || g.n == 0 || g.batch == 0) return;
#if AFG_CUDA_CUBLAS
  if (blas_ != nullptr && sixteen_bit()) {
    run16(g, scratch);
    return;
  }
  if (blas_ != nullptr) {
    // row-major C = op(A) op(B)  <=>  column-major Cᵀ = op(B)ᵀ op(A)ᵀ: swap the operands, keep the flags
    const float one = 1.0f, beta = g.accumulate ? 1.0f : 0.0f;
    const cublasStatus_t s = cublas().sgemm_strided_batched(
        blas_, g.tb ? CUBLAS_OP_T : CUBLAS_OP_N, g.ta ? CUBLAS_OP_T : CUBLAS_OP_N, g.n, g.m, g.k, &one, g.b,
        int(g.ldb), g.sb, g.a, int(g.lda), g.sa, &beta, g.c, int(g.ldc), g.sc, g.batch);
    if (s != CUBLAS_STATUS_SUCCESS)
      throw ModelError("cuda backend: cublasSgemmStridedBatched failed (status " + std::to_string(int(s)) + ")");
    return;
  }
#else
  (void)scratch;
#endif
  const dim3 grid(unsigned((g.n + kTile - 1) / kTile), unsigned((g.m + kTile - 1) / kTile), unsigned(g.batch));
  if (g.ta && g.tb) gemm_kernel<true, true><<<grid, 256, 0, stream_>>>(g);
  else if (g.ta) gemm_kernel<true, false><<<grid, 256, 0, stream_>>>(g);
  else if (g.tb) gemm_kernel<false, true><<<grid, 256, 0, stream_>>>(g);
  else gemm_kernel<false, false><<<grid, 256, 0, stream_>>>(g);
  check_launch("gemm kernel");
}

#if AFG_CUDA_CUBLAS
namespace {
/// Elements an operand spans: rows x cols at row stride ld, `batch` times at element stride `stride`.
std::size_t span(int rows, int cols, long long ld, long long stride, int batch) {
  return std::size_t(batch - 1) * std::size_t(stride) + std::size_t(rows - 1) * std::size_t(ld) + std::size_t(cols);
}
}  // namespace

// The operands in 16 bits: a cached weight (a16 / b16) as is, an activation rounded into kOperandA16 / B16 over the
// span it occupies (strides kept); fp32 accumulation and output.
void CudaGemmEngine::run16(const GemmArgs& g, CudaScratch& scratch) const {
  if (cublas().gemm_strided_batched_ex == nullptr)
    throw ModelError("cuda backend: this libcublas has no cublasGemmStridedBatchedEx (needed by fp16 / bf16)");
  const auto operand16 = [&](const void* cached, const float* x, int rows, int cols, long long ld, long long stride,
                             CudaScratch::Slot slot) -> const void* {
    if (cached != nullptr) return cached;
    const std::size_t n = span(rows, cols, ld, stride, g.batch);
    void* y = scratch.get(slot, (n + 1) / 2);
    round_to_16bit(x, n, y, precision_, stream_);
    return y;
  };
  // op(A) [m x k] is stored [k x m] when ta, op(B) [k x n] stored [n x k] when tb
  const void* A = operand16(g.a16, g.a, g.ta ? g.k : g.m, g.ta ? g.m : g.k, g.lda, g.sa, CudaScratch::kOperandA16);
  const void* B = operand16(g.b16, g.b, g.tb ? g.n : g.k, g.tb ? g.k : g.n, g.ldb, g.sb, CudaScratch::kOperandB16);
  const cudaDataType t = precision_ == CudaPrecision::fp16 ? CUDA_R_16F : CUDA_R_16BF;
  const float one = 1.0f, beta = g.accumulate ? 1.0f : 0.0f;
  // row-major C = op(A) op(B)  <=>  column-major Cᵀ = op(B)ᵀ op(A)ᵀ (as the fp32 path)
  const cublasStatus_t s = cublas().gemm_strided_batched_ex(
      blas_, g.tb ? CUBLAS_OP_T : CUBLAS_OP_N, g.ta ? CUBLAS_OP_T : CUBLAS_OP_N, g.n, g.m, g.k, &one, B, t, int(g.ldb),
      g.sb, A, t, int(g.lda), g.sa, &beta, g.c, CUDA_R_32F, int(g.ldc), g.sc, g.batch, CUBLAS_COMPUTE_32F,
      CUBLAS_GEMM_DEFAULT);
  if (s != CUBLAS_STATUS_SUCCESS)
    throw ModelError("cuda backend: cublasGemmStridedBatchedEx (" + std::string(to_string(precision_)) +
                     ") failed (status " + std::to_string(int(s)) + ")");
}
#endif

}  // namespace afg::ref
