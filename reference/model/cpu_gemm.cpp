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
#if defined(__AVX512F__)
#include <immintrin.h>
#define AFG_GEMM_HAS_PACKED 1
#else
#define AFG_GEMM_HAS_PACKED 0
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

/// Sets the calling thread's OpenMP thread count (the nthreads ICV a library's parallel region reads) for a scope.
class ScopedOmpThreads {
 public:
  explicit ScopedOmpThreads(int n) : saved_(omp_get_max_threads()) { omp_set_num_threads(n); }
  ~ScopedOmpThreads() { omp_set_num_threads(saved_); }
  ScopedOmpThreads(const ScopedOmpThreads&) = delete;
  ScopedOmpThreads& operator=(const ScopedOmpThreads&) = delete;

 private:
  int saved_;
};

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

#if AFG_GEMM_HAS_PACKED
namespace {

constexpr int kMR = 14, kNR = 32;  // register tile: 14 rows x 2 zmm
// kc: the k run summed in registers (op(A) panel 14 x kc, op(B) panel kc x 32: both streamed from L2); mc x kc of
// op(A) and kc x nc of op(B) packed per block. Measured on the model's shapes (bench/model BM_Gemm).
constexpr int kKC = 1024, kMC = 336, kNC = 1536;

/// op(A) rows [i0, i0 + mc), columns [p0, p0 + kc) as mc/14 panels, each k-major (14 values per k), zero-padded.
void pack_a(const float* A, std::ptrdiff_t lda, bool at, int i0, int mc, int p0, int kc, float* out) {
  for (int ir = 0; ir < mc; ir += kMR) {
    const int mr = std::min(kMR, mc - ir);
    if (!at) {
      for (int i = 0; i < mr; ++i) {
        const float* row = A + static_cast<std::ptrdiff_t>(i0 + ir + i) * lda + p0;
        for (int p = 0; p < kc; ++p) out[p * kMR + i] = row[p];
      }
    } else {
      for (int p = 0; p < kc; ++p) {
        const float* row = A + static_cast<std::ptrdiff_t>(p0 + p) * lda + i0 + ir;
        for (int i = 0; i < mr; ++i) out[p * kMR + i] = row[i];
      }
    }
    for (int p = 0; p < kc; ++p)
      for (int i = mr; i < kMR; ++i) out[p * kMR + i] = 0.0f;
    out += static_cast<std::ptrdiff_t>(kc) * kMR;
  }
}

/// op(B) rows [p0, p0 + kc), columns [j0, j0 + nc) as nc/32 panels, each k-major (32 values per k), zero-padded.
void pack_b(const float* B, std::ptrdiff_t ldb, bool bt, int p0, int kc, int j0, int nc, float* out) {
  for (int jr = 0; jr < nc; jr += kNR) {
    const int nr = std::min(kNR, nc - jr);
    if (!bt) {
      for (int p = 0; p < kc; ++p) {
        const float* row = B + static_cast<std::ptrdiff_t>(p0 + p) * ldb + j0 + jr;
        float* o = out + static_cast<std::ptrdiff_t>(p) * kNR;
        std::copy(row, row + nr, o);
        std::fill(o + nr, o + kNR, 0.0f);
      }
    } else {
      for (int j = 0; j < nr; ++j) {
        const float* row = B + static_cast<std::ptrdiff_t>(j0 + jr + j) * ldb + p0;
        for (int p = 0; p < kc; ++p) out[p * kNR + j] = row[p];
      }
      for (int p = 0; p < kc; ++p)
        for (int j = nr; j < kNR; ++j) out[p * kNR + j] = 0.0f;
    }
    out += static_cast<std::ptrdiff_t>(kc) * kNR;
  }
}

/// C[0..mr, 0..nr) (= or +=) the panel product Σ_p a[p] ⊗ b[p] over kc.
void micro_kernel(int kc, const float* __restrict a, const float* __restrict b, float* C, std::ptrdiff_t ldc, int mr, int nr,
                  bool accumulate) {
  __m512 c[kMR][2];
  for (int i = 0; i < kMR; ++i) c[i][0] = c[i][1] = _mm512_setzero_ps();
  for (int p = 0; p < kc; ++p) {
    const __m512 b0 = _mm512_loadu_ps(b), b1 = _mm512_loadu_ps(b + 16);
#if defined(__clang__)
#pragma unroll
#elif defined(__GNUC__)
#pragma GCC unroll 14
#endif
    for (int i = 0; i < kMR; ++i) {
      const __m512 ai = _mm512_set1_ps(a[i]);
      c[i][0] = _mm512_fmadd_ps(ai, b0, c[i][0]);
      c[i][1] = _mm512_fmadd_ps(ai, b1, c[i][1]);
    }
    a += kMR;
    b += kNR;
  }
  if (mr == kMR && nr == kNR) {
    for (int i = 0; i < kMR; ++i) {
      float* r = C + static_cast<std::ptrdiff_t>(i) * ldc;
      if (accumulate) {
        c[i][0] = _mm512_add_ps(_mm512_loadu_ps(r), c[i][0]);
        c[i][1] = _mm512_add_ps(_mm512_loadu_ps(r + 16), c[i][1]);
      }
      _mm512_storeu_ps(r, c[i][0]);
      _mm512_storeu_ps(r + 16, c[i][1]);
    }
    return;
  }
  alignas(64) float t[kMR][kNR];
  for (int i = 0; i < kMR; ++i) {
    _mm512_store_ps(t[i], c[i][0]);
    _mm512_store_ps(t[i] + 16, c[i][1]);
  }
  for (int i = 0; i < mr; ++i) {
    float* r = C + static_cast<std::ptrdiff_t>(i) * ldc;
    for (int j = 0; j < nr; ++j) r[j] = accumulate ? r[j] + t[i][j] : t[i][j];
  }
}

float* packing_buffer(int slot, std::size_t n) {
  thread_local std::vector<float> buffers[2];
  auto& v = buffers[slot];
  if (v.size() < n) v.resize(n);
  return v.data();
}

// The packed AVX-512 kernel: blocks of op(B) (kc x nc) and op(A) (mc x kc) copied into panels, a 14 x 32 register tile.
void sgemm_packed(GemmShape s, const float* A, std::ptrdiff_t lda, bool at, const float* B, std::ptrdiff_t ldb, bool bt, float* C,
                  std::ptrdiff_t ldc, bool accumulate) {
  const int kc_max = std::min(kKC, s.k), mc_max = std::min(kMC, (s.m + kMR - 1) / kMR * kMR),
            nc_max = std::min(kNC, (s.n + kNR - 1) / kNR * kNR);
  float* ap = packing_buffer(0, static_cast<std::size_t>(kc_max) * ((mc_max + kMR - 1) / kMR * kMR));
  float* bp = packing_buffer(1, static_cast<std::size_t>(kc_max) * ((nc_max + kNR - 1) / kNR * kNR));
  for (int jc = 0; jc < s.n; jc += kNC) {
    const int nc = std::min(kNC, s.n - jc);
    for (int pc = 0; pc < s.k; pc += kKC) {
      const int kc = std::min(kKC, s.k - pc);
      const bool acc = accumulate || pc > 0;
      pack_b(B, ldb, bt, pc, kc, jc, nc, bp);
      for (int ic = 0; ic < s.m; ic += kMC) {
        const int mc = std::min(kMC, s.m - ic);
        pack_a(A, lda, at, ic, mc, pc, kc, ap);
        for (int jr = 0; jr < nc; jr += kNR)
          for (int ir = 0; ir < mc; ir += kMR)
            micro_kernel(kc, ap + static_cast<std::ptrdiff_t>(ir) * kc, bp + static_cast<std::ptrdiff_t>(jr) * kc,
                         C + static_cast<std::ptrdiff_t>(ic + ir) * ldc + jc + jr, ldc, std::min(kMR, mc - ir),
                         std::min(kNR, nc - jr), acc);
      }
    }
  }
}

}  // namespace
#endif

namespace {

/// One call of lib with `threads` threads inside the library (Eigen and the packed kernel: the calling thread).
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
#if AFG_GEMM_HAS_PACKED
    case GemmLibrary::packed:
      return sgemm_packed(s, A, lda, at, B, ldb, bt, C, ldc, accumulate);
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
      if (sp != std::string::npos) d += " " + config.substr(sp + 1, sp2 - sp - 1);
      return d + " " + openblas_get_corename();
    }
#endif
#if AFG_GEMM_HAS_BLIS
    case GemmLibrary::blis:
      return d + " " + bli_info_get_version_str() + " " + bli_arch_string(bli_arch_query_id());
#endif
#if AFG_GEMM_HAS_PACKED
    case GemmLibrary::packed:
      return d + " avx512 14x32";
#endif
    case GemmLibrary::eigen:
      return d + ' ' + version(EIGEN_WORLD_VERSION, EIGEN_MAJOR_VERSION, EIGEN_MINOR_VERSION) + ' ' +
             Eigen::SimdInstructionSetsInUse();
    default:
      return d + " (not in this build)";
  }
}

}  // namespace

const char* to_string(GemmLibrary lib) {
  switch (lib) {
    case GemmLibrary::onednn: return "onednn";
    case GemmLibrary::openblas: return "openblas";
    case GemmLibrary::blis: return "blis";
    case GemmLibrary::packed: return "packed";
    case GemmLibrary::eigen: return "eigen";
  }
  return "?";
}

bool gemm_library_available(GemmLibrary lib) {
  switch (lib) {
    case GemmLibrary::onednn: return AFG_GEMM_HAS_ONEDNN != 0;
    case GemmLibrary::openblas: return AFG_GEMM_HAS_OPENBLAS != 0;
    case GemmLibrary::blis: return AFG_GEMM_HAS_BLIS != 0;
    case GemmLibrary::packed: return AFG_GEMM_HAS_PACKED != 0;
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
  if (s.m <= 0 || s.n <= 0) return;
  if (s.k <= 0) {
    if (!accumulate) MMap(C, s.m, s.n, Eigen::OuterStride<>(ldc)).setZero();
    return;
  }
  const GemmLibrary lib = gemm_library_available(kernel.library) ? kernel.library : GemmLibrary::eigen;
  const int threads = omp_in_parallel() ? 1 : std::max(1, kernel.threads);
  const bool library_threads = lib != GemmLibrary::eigen && lib != GemmLibrary::packed;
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
