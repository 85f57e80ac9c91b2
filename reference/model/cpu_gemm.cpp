#include "model/cpu_gemm.hpp"

#include <omp.h>

#include <Eigen/Dense>
#include <algorithm>
#include <cstdlib>
#include <mutex>
#include <stdexcept>
#include <string>
#include <vector>

#ifndef AFG_GEMM_HAS_ONEDNN
#define AFG_GEMM_HAS_ONEDNN 0
#endif
#ifndef AFG_GEMM_HAS_OPENBLAS
#define AFG_GEMM_HAS_OPENBLAS 0
#endif
#ifndef AFG_GEMM_HAS_BLIS
#define AFG_GEMM_HAS_BLIS 0
#endif
#ifndef AFG_GEMM_DEFAULT
#define AFG_GEMM_DEFAULT eigen
#endif

#if AFG_GEMM_HAS_ONEDNN
#include <oneapi/dnnl/dnnl.h>
#endif
#if AFG_GEMM_HAS_OPENBLAS
#include <cblas.h>
#endif
#if AFG_GEMM_HAS_BLIS
#pragma GCC diagnostic push  // blis.h's inline accessors trip -Wextra
#pragma GCC diagnostic ignored "-Wunused-parameter"
#pragma GCC diagnostic ignored "-Wtype-limits"
#include AFG_GEMM_BLIS_HEADER
#pragma GCC diagnostic pop
#endif

namespace afg::ref {

namespace {

using RowMat = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using CMap = Eigen::Map<const RowMat, 0, Eigen::OuterStride<>>;
using MMap = Eigen::Map<RowMat, 0, Eigen::OuterStride<>>;

template <class L, class R>
void eigen_product(const L& a, const R& b, MMap& c, bool accumulate) {
  if (accumulate) c.noalias() += a * b;
  else c.noalias() = a * b;
}

// Eigen's GEMM (built with EIGEN_DONT_PARALLELIZE: the calling thread).
void sgemm_eigen(GemmShape s, const float* A, std::ptrdiff_t lda, bool at, const float* B, std::ptrdiff_t ldb, bool bt,
                 float* C, std::ptrdiff_t ldc, bool accumulate) {
  MMap c(C, s.m, s.n, Eigen::OuterStride<>(ldc));
  const CMap a(A, at ? s.k : s.m, at ? s.m : s.k, Eigen::OuterStride<>(lda));
  const CMap b(B, bt ? s.n : s.k, bt ? s.k : s.n, Eigen::OuterStride<>(ldb));
  if (at && bt) eigen_product(a.transpose(), b.transpose(), c, accumulate);
  else if (at) eigen_product(a.transpose(), b, c, accumulate);
  else if (bt) eigen_product(a, b.transpose(), c, accumulate);
  else eigen_product(a, b, c, accumulate);
}


#if AFG_GEMM_HAS_ONEDNN
// dnnl_sgemm: row-major, threads from the OpenMP runtime (one inside a parallel region).
void sgemm_onednn(int threads, GemmShape s, const float* A, std::ptrdiff_t lda, bool at, const float* B,
                  std::ptrdiff_t ldb, bool bt, float* C, std::ptrdiff_t ldc, bool accumulate) {
  const ScopedOmpThreads scope(threads);
  const dnnl_status_t st = dnnl_sgemm(at ? 'T' : 'N', bt ? 'T' : 'N', s.m, s.n, s.k, 1.0f, A, lda, B, ldb,
                                      accumulate ? 1.0f : 0.0f, C, ldc);
  if (st != dnnl_success) sgemm_eigen(s, A, lda, at, B, ldb, bt, C, ldc, accumulate);  // only on bad arguments
}
#endif

#if AFG_GEMM_HAS_OPENBLAS
// cblas_sgemm: Debian's default libopenblas0 is the pthreads build, whose thread count is one process-wide setting:
// changed only when a call asks for another one (between calls; never inside a parallel region, where calls ask for 1).
void sgemm_openblas(int threads, GemmShape s, const float* A, std::ptrdiff_t lda, bool at, const float* B,
                    std::ptrdiff_t ldb, bool bt, float* C, std::ptrdiff_t ldc, bool accumulate) {
  static std::mutex mutex;
  static int current = 0;
  {
    const std::lock_guard<std::mutex> lock(mutex);
    if (current != threads) {
      openblas_set_num_threads(threads);
      current = threads;
    }
  }
  cblas_sgemm(CblasRowMajor, at ? CblasTrans : CblasNoTrans, bt ? CblasTrans : CblasNoTrans, s.m, s.n, s.k, 1.0f, A,
              static_cast<int>(lda), B, static_cast<int>(ldb), accumulate ? 1.0f : 0.0f, C, static_cast<int>(ldc));
}
#endif

#if AFG_GEMM_HAS_BLIS
// bli_sgemm_ex: general strides (a transposition is a swap of the row and column strides), threads per call (rntm_t).
void sgemm_blis(int threads, GemmShape s, const float* A, std::ptrdiff_t lda, bool at, const float* B,
                std::ptrdiff_t ldb, bool bt, float* C, std::ptrdiff_t ldc, bool accumulate) {
  rntm_t rntm = BLIS_RNTM_INITIALIZER;
  bli_rntm_set_num_threads(threads, &rntm);
  float alpha = 1.0f, beta = accumulate ? 1.0f : 0.0f;
  bli_sgemm_ex(BLIS_NO_TRANSPOSE, BLIS_NO_TRANSPOSE, s.m, s.n, s.k, &alpha, const_cast<float*>(A), at ? 1 : lda,
               at ? lda : 1, const_cast<float*>(B), bt ? 1 : ldb, bt ? ldb : 1, &beta, C, ldc, 1, nullptr, &rntm);
}
#endif

}  // namespace


namespace {

/// One call of lib with `threads` threads inside the library (Eigen: the calling thread).
void run_library(GemmLibrary lib, int threads, GemmShape s, const float* A, std::ptrdiff_t lda, bool at,
                 const float* B, std::ptrdiff_t ldb, bool bt, float* C, std::ptrdiff_t ldc, bool accumulate) {
  switch (lib) {
#if AFG_GEMM_HAS_ONEDNN
    case GemmLibrary::onednn:
      return sgemm_onednn(threads, s, A, lda, at, B, ldb, bt, C, ldc, accumulate);
#endif
#if AFG_GEMM_HAS_OPENBLAS
    case GemmLibrary::openblas:
      return sgemm_openblas(threads, s, A, lda, at, B, ldb, bt, C, ldc, accumulate);
#endif
#if AFG_GEMM_HAS_BLIS
    case GemmLibrary::blis:
      return sgemm_blis(threads, s, A, lda, at, B, ldb, bt, C, ldc, accumulate);
#endif
    default:
      return sgemm_eigen(s, A, lda, at, B, ldb, bt, C, ldc, accumulate);
  }
}

std::string version(int major, int minor, int patch) {
  std::string v = std::to_string(major);
  for (int part : {minor, patch}) {
    v += '.';
    v += std::to_string(part);
  }
  return v;
}

std::string describe(GemmLibrary lib) {
  std::string d = to_string(lib);
  switch (lib) {
#if AFG_GEMM_HAS_ONEDNN
    case GemmLibrary::onednn: {
      const dnnl_version_t* v = dnnl_version();
      d += ' ' + version(v->major, v->minor, v->patch);
      switch (dnnl_get_effective_cpu_isa()) {
        case dnnl_cpu_isa_sse41: return d + " sse41";
        case dnnl_cpu_isa_avx: return d + " avx";
        case dnnl_cpu_isa_avx2: return d + " avx2";
        case dnnl_cpu_isa_avx2_vnni: return d + " avx2_vnni";
        case dnnl_cpu_isa_avx512_core: return d + " avx512_core";
        case dnnl_cpu_isa_avx512_core_vnni: return d + " avx512_core_vnni";
        case dnnl_cpu_isa_avx512_core_bf16: return d + " avx512_core_bf16";
        case dnnl_cpu_isa_avx512_core_amx: return d + " avx512_core_amx";
        default: return d + " isa " + version(int(dnnl_get_effective_cpu_isa()), 0, 0);
      }
    }
#endif
#if AFG_GEMM_HAS_OPENBLAS
    case GemmLibrary::openblas: {
      std::string config = openblas_get_config();  // "OpenBLAS 0.3.21 DYNAMIC_ARCH NO_AFFINITY ..."
      const auto sp = config.find(' '), sp2 = config.find(' ', sp + 1);
      if (sp != std::string::npos) {
        d += ' ';
        d += config.substr(sp + 1, sp2 - sp - 1);
      }
      return d + " " + openblas_get_corename();
    }
#endif
#if AFG_GEMM_HAS_BLIS
    case GemmLibrary::blis:
      return d + " " + bli_info_get_version_str() + " " + bli_arch_string(bli_arch_query_id());
#endif
    case GemmLibrary::eigen:
    {  // the widest instruction set it was compiled for: "AVX512, FMA, AVX2, ..." -> "AVX512"
      const std::string isa = Eigen::SimdInstructionSetsInUse();
      return d + ' ' + version(EIGEN_WORLD_VERSION, EIGEN_MAJOR_VERSION, EIGEN_MINOR_VERSION) + ' ' +
             isa.substr(0, isa.find(','));
    }
    default:
      return d + " (not in this build)";
  }
}

}  // namespace

ScopedOmpThreads::ScopedOmpThreads(int n) : saved_(omp_get_max_threads()) { omp_set_num_threads(n); }
ScopedOmpThreads::~ScopedOmpThreads() { omp_set_num_threads(saved_); }

const char* to_string(GemmLibrary lib) {
  switch (lib) {
    case GemmLibrary::onednn: return "onednn";
    case GemmLibrary::openblas: return "openblas";
    case GemmLibrary::blis: return "blis";
    case GemmLibrary::eigen: return "eigen";
  }
  return "?";
}

bool gemm_library_available(GemmLibrary lib) {
  switch (lib) {
    case GemmLibrary::onednn: return AFG_GEMM_HAS_ONEDNN != 0;
    case GemmLibrary::openblas: return AFG_GEMM_HAS_OPENBLAS != 0;
    case GemmLibrary::blis: return AFG_GEMM_HAS_BLIS != 0;
    case GemmLibrary::eigen: return true;
  }
  return false;
}

GemmLibrary default_gemm_library() {
  static const GemmLibrary lib = [] {
    const char* env = std::getenv("AFG_CPU_GEMM");
    if (env == nullptr || *env == '\0') return GemmLibrary::AFG_GEMM_DEFAULT;
    std::string known;
    for (GemmLibrary l : kGemmLibraries) {
      if (!gemm_library_available(l)) continue;
      if (to_string(l) == std::string(env)) return l;
      known += std::string(known.empty() ? "" : ", ") + to_string(l);
    }
    throw std::invalid_argument(std::string("AFG_CPU_GEMM=") + env + ": not a GEMM library of this build (" + known + ")");
  }();
  return lib;
}

void sgemm(const GemmKernel& kernel, GemmShape s, const float* A, std::ptrdiff_t lda, bool at, const float* B,
           std::ptrdiff_t ldb, bool bt, float* C, std::ptrdiff_t ldc, bool accumulate) {
  const GemmLibrary lib = kernel.library;
  if (!gemm_library_available(lib))
    throw std::invalid_argument(std::string("sgemm: ") + to_string(lib) + " is not compiled into this build");
  if (s.m <= 0 || s.n <= 0) return;
  if (s.k <= 0) {
    if (!accumulate) MMap(C, s.m, s.n, Eigen::OuterStride<>(ldc)).setZero();
    return;
  }
  const int threads = omp_in_parallel() ? 1 : std::max(1, kernel.threads);
  const bool library_threads = lib != GemmLibrary::eigen;
  if (threads == 1 || (kernel.threading == GemmThreading::library && library_threads)) {
    run_library(lib, threads, s, A, lda, at, B, ldb, bt, C, ldc, accumulate);
    return;
  }
  // split: the longer side of C in whole 32-wide blocks, one slice per thread
  const bool by_columns = s.n >= s.m;
  const int extent = by_columns ? s.n : s.m;
#pragma omp parallel num_threads(threads)
  {
    const int t = omp_get_thread_num(), nt = omp_get_num_threads();
    const int step = ((extent + nt - 1) / nt + 31) / 32 * 32;
    const int c0 = std::min(extent, step * t), c1 = std::min(extent, c0 + step);
    if (c1 > c0) {
      if (by_columns) {
        const float* Bc = bt ? B + static_cast<std::ptrdiff_t>(c0) * ldb : B + c0;
        run_library(lib, 1, {s.m, c1 - c0, s.k}, A, lda, at, Bc, ldb, bt, C + c0, ldc, accumulate);
      } else {
        const float* Ar = at ? A + c0 : A + static_cast<std::ptrdiff_t>(c0) * lda;
        run_library(lib, 1, {c1 - c0, s.n, s.k}, Ar, lda, at, B, ldb, bt, C + static_cast<std::ptrdiff_t>(c0) * ldc,
                    ldc, accumulate);
      }
    }
  }
}

const char* gemm_library_description(GemmLibrary lib) {
  static const std::vector<std::string> names = [] {
    std::vector<std::string> v;
    for (int i = 0; i <= int(GemmLibrary::eigen); ++i) v.push_back(describe(GemmLibrary(i)));
    return v;
  }();
  return names[static_cast<std::size_t>(lib)].c_str();
}

const char* sgemm_kernel_name() { return gemm_library_description(default_gemm_library()); }

}  // namespace afg::ref
