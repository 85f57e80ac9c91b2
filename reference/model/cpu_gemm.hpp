// The CPU backend's single-precision GEMM:
//
//   C (= or +=) op(A) · op(B)      C [m, n], op(A) [m, k], op(B) [k, n], all row-major with leading dimensions;
//                                  op(X) = X, or Xᵀ of the row-major matrix stored in X (a_transposed / b_transposed)
//
// through a GEMM library with run-time ISA dispatch, the one CMake found and chose (AFG_CPU_GEMM: oneDNN's dnnl_sgemm,
// OpenBLAS's cblas_sgemm, BLIS's bli_sgemm), or Eigen's GEMM where none is found (the no-extra-dependency fallback).
// Every library the build found is compiled in and can be called by name (gemm_library_available), so that
// afg_bench_model's BM_Sgemm measures them side by side in one binary and tests/reference/test_cpu_gemm.cpp checks each
// against a double-precision sum. k = 0 gives C = 0 (accumulate: C unchanged); m = 0 or n = 0 touches nothing.
#pragma once

#include <cstddef>

namespace afg::ref {

struct GemmShape {
  int m = 0, n = 0, k = 0;
};

enum class GemmLibrary { onednn, openblas, blis, eigen };
inline constexpr GemmLibrary kGemmLibraries[] = {GemmLibrary::onednn, GemmLibrary::openblas, GemmLibrary::blis,
                                                 GemmLibrary::eigen};

/// "onednn", "openblas", "blis", "eigen".
const char* to_string(GemmLibrary lib);
/// Whether this build has lib compiled in (Eigen always).
bool gemm_library_available(GemmLibrary lib);
/// The library sgemm uses: CMake's AFG_CPU_GEMM, or the environment variable AFG_CPU_GEMM where set (a library of this
/// build by name, e.g. AFG_CPU_GEMM=eigen; anything else throws std::invalid_argument naming the choices).
GemmLibrary default_gemm_library();

/// How a call with threads > 1 spreads: inside the library (its own OpenMP / pthread pool), or with the columns of C
/// split over OpenMP threads, each running a one-thread library call on its slice.
enum class GemmThreading { library, split };

struct GemmKernel {
  GemmLibrary library = default_gemm_library();
  int threads = 1;  // 1: the calling thread only (also inside an OpenMP parallel region)
  GemmThreading threading = GemmThreading::library;
};

/// Throws std::invalid_argument where kernel.library is not in this build.
void sgemm(const GemmKernel& kernel, GemmShape s, const float* A, std::ptrdiff_t lda, bool a_transposed, const float* B,
           std::ptrdiff_t ldb, bool b_transposed, float* C, std::ptrdiff_t ldc, bool accumulate);

/// The default library on the calling thread only.
inline void sgemm(GemmShape s, const float* A, std::ptrdiff_t lda, bool a_transposed, const float* B, std::ptrdiff_t ldb,
                  bool b_transposed, float* C, std::ptrdiff_t ldc, bool accumulate) {
  sgemm(GemmKernel{}, s, A, lda, a_transposed, B, ldb, b_transposed, C, ldc, accumulate);
}

/// Sets the calling thread's OpenMP thread count (the nthreads ICV a library's parallel region reads, and what oneDNN's
/// primitives are made for) for a scope.
class ScopedOmpThreads {
 public:
  explicit ScopedOmpThreads(int n);
  ~ScopedOmpThreads();
  ScopedOmpThreads(const ScopedOmpThreads&) = delete;
  ScopedOmpThreads& operator=(const ScopedOmpThreads&) = delete;

 private:
  int saved_;
};

/// The library, its version and the kernel (ISA) it selected on this CPU, e.g. "onednn 2.6.3 avx512_core",
/// "openblas 0.3.21 SkylakeX", "blis 0.9.0 skx", "eigen 3.4.0 avx512".
const char* gemm_library_description(GemmLibrary lib);
/// gemm_library_description(default_gemm_library()): what sgemm runs in this build on this CPU.
const char* sgemm_kernel_name();

}  // namespace afg::ref
