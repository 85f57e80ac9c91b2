// The CPU backend's single-precision GEMM, on the calling thread (the backend splits work over its threads):
//
//   C (= or +=) op(A) · op(B)      C [m, n], op(A) [m, k], op(B) [k, n], all row-major with leading dimensions;
//                                  op(X) = X, or Xᵀ of the row-major matrix stored in X (a_transposed / b_transposed)
//
// With AVX-512 (x86 builds with -march that has it) a packed kernel: blocks of op(B) (kc x nc) and op(A) (mc x kc)
// copied into panels, a 14 x 32 register tile (28 zmm accumulators, 14 broadcasts and 2 loads per k), fp32 sums in k
// order within a kc block. Elsewhere Eigen's GEMM. k = 0 gives C = 0 (accumulate: C unchanged).
// afg_bench_model's BM_Gemm measures it against Eigen in the same binary; tests/reference/test_cpu_gemm.cpp checks it
// against a double-precision sum on every edge shape.
#pragma once

#include <cstddef>

namespace afg::ref {

struct GemmShape {
  int m = 0, n = 0, k = 0;
};

void sgemm(GemmShape s, const float* A, std::ptrdiff_t lda, bool a_transposed, const float* B, std::ptrdiff_t ldb,
           bool b_transposed, float* C, std::ptrdiff_t ldc, bool accumulate);

/// Eigen's GEMM with the same arguments (the baseline the packed kernel is measured and tested against).
void sgemm_eigen(GemmShape s, const float* A, std::ptrdiff_t lda, bool a_transposed, const float* B, std::ptrdiff_t ldb,
                 bool b_transposed, float* C, std::ptrdiff_t ldc, bool accumulate);

/// "avx512-14x32" or "eigen": what sgemm runs in this build.
const char* sgemm_kernel_name();

}  // namespace afg::ref
