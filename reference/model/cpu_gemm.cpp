#include "model/cpu_gemm.hpp"

#include <Eigen/Dense>
#include <algorithm>
#include <vector>

#if defined(__AVX512F__)
#include <immintrin.h>
#define AFG_REF_GEMM_AVX512 1
#else
#define AFG_REF_GEMM_AVX512 0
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

}  // namespace

void sgemm_eigen(GemmShape s, const float* A, std::ptrdiff_t lda, bool at, const float* B, std::ptrdiff_t ldb, bool bt,
                 float* C, std::ptrdiff_t ldc, bool accumulate) {
  if (s.m <= 0 || s.n <= 0) return;
  MMap c(C, s.m, s.n, Eigen::OuterStride<>(ldc));
  if (s.k <= 0) {
    if (!accumulate) c.setZero();
    return;
  }
  const CMap a(A, at ? s.k : s.m, at ? s.m : s.k, Eigen::OuterStride<>(lda));
  const CMap b(B, bt ? s.n : s.k, bt ? s.k : s.n, Eigen::OuterStride<>(ldb));
  if (at && bt) eigen_product(a.transpose(), b.transpose(), c, accumulate);
  else if (at) eigen_product(a.transpose(), b, c, accumulate);
  else if (bt) eigen_product(a, b.transpose(), c, accumulate);
  else eigen_product(a, b, c, accumulate);
}

#if AFG_REF_GEMM_AVX512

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

}  // namespace

void sgemm(GemmShape s, const float* A, std::ptrdiff_t lda, bool at, const float* B, std::ptrdiff_t ldb, bool bt, float* C,
           std::ptrdiff_t ldc, bool accumulate) {
  if (s.m <= 0 || s.n <= 0) return;
  if (s.k <= 0) {
    if (!accumulate)
      for (int i = 0; i < s.m; ++i) std::fill(C + static_cast<std::ptrdiff_t>(i) * ldc, C + static_cast<std::ptrdiff_t>(i) * ldc + s.n, 0.0f);
    return;
  }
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

const char* sgemm_kernel_name() { return "avx512-14x32"; }

#else

void sgemm(GemmShape s, const float* A, std::ptrdiff_t lda, bool at, const float* B, std::ptrdiff_t ldb, bool bt, float* C,
           std::ptrdiff_t ldc, bool accumulate) {
  sgemm_eigen(s, A, lda, at, B, ldb, bt, C, ldc, accumulate);
}

const char* sgemm_kernel_name() { return "eigen"; }

#endif

}  // namespace afg::ref
