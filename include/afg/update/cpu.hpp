// afg/update/cpu.hpp — the CPU executor of S ← S + G ⊙ (Ŝ − S) (G per row, broadcast over the d columns).
//
// One pass over S and Ŝ: each row reads s and ŝ once, writes s once, and accumulates ‖ŝ − s‖² on the way
// (W = 64 / sizeof(T) lane sums in T, folded as a tree per row, so no reassociation flag is needed). Rows with
// g = 0 are skipped. With GCC or Clang the row loop is written on vector types of the target's register width
// (AFG_CPU_VECTOR_BYTES: 64 with AVX-512, 32 with AVX, else 16), 64 / AFG_CPU_VECTOR_BYTES of them per 64
// bytes, so the W lanes are the same on every target: 64-byte vector types on a target with narrower registers
// make GCC keep the lanes on the stack (several times slower at x86-64-v3), and Clang does not vectorise the plain
// loop well.
// While S and Ŝ fit in prefetch_max_bytes (the cache-resident case: a 768 x 768 state lives in L3, where the
// hardware prefetcher alone leaves the loop waiting) the loop prefetches both rows kPrefetchBytes ahead; the
// compilers' vectorisers treat a prefetch as a memory clobber, hence the vector types. Larger states stream from
// DRAM, where the hardware prefetcher does better alone. On x86 without AVX (16-byte vectors, no FMA) only the
// copying rows (g = 1) prefetch (kPrefetchBlendRows): the blending loop is bound by its vector adds there, and the
// prefetches slowed it (bench/gate BM_RowPrefetch and BM_Update, g++ 12 and clang++ 14 at x86-64-v2).
// Elsewhere the row loop is the plain one. Every variant
// computes the same lanes in the same order with the same expressions: the results are bitwise the same.
// Threads: OpenMP over rows only when N·d >= parallel_threshold (an OpenMP region costs microseconds, so the
// small sizes run on the calling thread with no OpenMP call at all).
#pragma once

#include <cmath>
#include <cstdint>

#include "afg/gate/math.hpp"
#include "afg/tensor/view.hpp"
#include "afg/update/element.hpp"

#if AFG_HAS_OPENMP
#include <omp.h>
#endif

#if defined(__GNUC__) || defined(__clang__)
#define AFG_CPU_VECTOR_TYPES 1  ///< GCC/Clang vector types: CpuExecutor::row_vector is the row loop
#if defined(__AVX512F__)
#define AFG_CPU_VECTOR_BYTES 64  ///< the target's vector register width
#elif defined(__AVX__)
#define AFG_CPU_VECTOR_BYTES 32
#else
#define AFG_CPU_VECTOR_BYTES 16  ///< SSE2, NEON and the rest
#endif
#else
#define AFG_CPU_VECTOR_TYPES 0
#endif

namespace afg {

struct CpuExecutor {
  static constexpr Index kDefaultParallelThreshold = Index(1) << 17;
  Index parallel_threshold = kDefaultParallelThreshold;  ///< elements from which OpenMP threads are used
  int threads = 0;                                        ///< 0: OpenMP's default; 1: never parallel
  Index prefetch_max_bytes = Index(16) << 20;             ///< S and Ŝ together up to this: the row loop prefetches

#if (defined(__x86_64__) || defined(__i386__)) && AFG_CPU_VECTOR_TYPES && AFG_CPU_VECTOR_BYTES == 16
  static constexpr bool kPrefetchBlendRows = false;  ///< SSE: the blending loop is bound by its adds (see the top)
#else
  static constexpr bool kPrefetchBlendRows = true;   ///< rows with 0 < g < 1 prefetch as the copying rows do
#endif

  /// Applies the update in place; returns the applied-update norms. Views must already be checked.
  template <class T>
  UpdateNorms operator()(MatrixView<T> S, MatrixView<const T> S_hat, const T* G) const {
    const Index N = S.rows(), d = S.cols();
    const bool prefetch = 2 * N * d * Index(sizeof(T)) <= prefetch_max_bytes;
    double sq = 0, pt = 0;
    auto row = [&](Index j, double& squared, double& per_token) {
      if (G[j] == T(0)) return;
      const double r = update_row(S.row(j), S_hat.row(j), d, G[j], prefetch);
      squared += double(G[j]) * double(G[j]) * r;
      per_token += double(G[j]) * std::sqrt(r);
    };
#if AFG_HAS_OPENMP
    const int nt = threads > 0 ? threads : omp_get_max_threads();
    if (nt > 1 && N * d >= parallel_threshold) {
#pragma omp parallel for num_threads(nt) schedule(static) reduction(+ : sq, pt)
      for (Index j = 0; j < N; ++j) row(j, sq, pt);
      return {sq, pt};
    }
#endif
    for (Index j = 0; j < N; ++j) row(j, sq, pt);
    return {sq, pt};
  }

  /// True when two matrices of the same rows (S and Ŝ) hold no NaN/Inf: one read of both, on the threads from
  /// parallel_threshold like the update (the check rule.update() runs before it writes anything).
  template <class T>
  bool all_finite(MatrixView<const T> a, MatrixView<const T> b) const {
    const Index N = a.rows();
    auto bad_row = [&](Index j) {
      return detail::row_has_non_finite(a.row(j), a.cols()) || detail::row_has_non_finite(b.row(j), b.cols());
    };
    bool bad = false;
#if AFG_HAS_OPENMP
    const int nt = threads > 0 ? threads : omp_get_max_threads();
    if (nt > 1 && N * a.cols() >= parallel_threshold) {
#pragma omp parallel for num_threads(nt) schedule(static) reduction(|| : bad)
      for (Index j = 0; j < N; ++j) bad = bad || bad_row(j);
      return !bad;
    }
#endif
    for (Index j = 0; j < N && !bad; ++j) bad = bad_row(j);
    return !bad;
  }

  /// One row: s ← gated_update(s, ŝ, g); returns ‖ŝ − s‖² (s before the update); prefetch: see prefetch_max_bytes.
  template <class T>
  static double update_row(T* s, const T* sh, Index d, T g, bool prefetch = false) {
#if AFG_CPU_VECTOR_TYPES
    if (prefetch && g == T(1)) return row_vector<true, true>(s, sh, d, g);
    if (prefetch && kPrefetchBlendRows) return row_vector<false, true>(s, sh, d, g);
    return g == T(1) ? row_vector<true, false>(s, sh, d, g) : row_vector<false, false>(s, sh, d, g);
#else
    (void)prefetch;
    return g == T(1) ? row_plain<true>(s, sh, d, g) : row_plain<false>(s, sh, d, g);
#endif
  }

  /// The row loop in plain C++ (the compilers vectorise it; no prefetch).
  template <bool kFull, class T>
  static double row_plain(T* __restrict s, const T* __restrict sh, Index d, T g) {
    constexpr Index W = 64 / Index(sizeof(T));
    const Index full = d - d % W;
    T lane[W] = {};
    for (Index c = 0; c < full; c += W)
      for (Index w = 0; w < W; ++w) {
        const T a = s[c + w], b = sh[c + w];
        const T e = b - a;
        lane[w] += e * e;
        s[c + w] = kFull ? b : blend(a, b, g);
      }
    return fold_and_tail<kFull>(lane, s, sh, full, d, g);
  }

#if AFG_CPU_VECTOR_TYPES
  static constexpr Index kPrefetchBytes = 1536;  ///< 24 cache lines ahead (README.md, Performance: BM_Update)

  /// The address the row loop prefetches for p, kPrefetchBytes ahead, formed as an integer (an address past an
  /// array's end is fine for a prefetch, not for pointer arithmetic).
  static const void* prefetch_address(const void* p) {
    return reinterpret_cast<const void*>(reinterpret_cast<std::uintptr_t>(p) + std::uintptr_t(kPrefetchBytes));
  }

  /// The same lanes in the same order on vector types of kBytes (the register width unless a test asks for
  /// another), K of them per W lanes, with or without the prefetches (one pair per 64 bytes).
  template <bool kFull, bool kPrefetch, Index kBytes = AFG_CPU_VECTOR_BYTES, class T>
  static double row_vector(T* __restrict s, const T* __restrict sh, Index d, T g) {
    static_assert(kBytes >= Index(sizeof(T)) && 64 % kBytes == 0, "kBytes: a power of two up to 64");
    constexpr Index W = 64 / Index(sizeof(T)), R = kBytes / Index(sizeof(T)), K = W / R;
    typedef T Lanes __attribute__((vector_size(kBytes)));
    const Index full = d - d % W;
    Lanes acc[K] = {};
    for (Index c = 0; c < full; c += W) {
      if constexpr (kPrefetch) {
        __builtin_prefetch(prefetch_address(s + c), 1, 3);
        __builtin_prefetch(prefetch_address(sh + c), 0, 3);
      }
      for (Index k = 0; k < K; ++k) {
        Lanes a, b;
        __builtin_memcpy(&a, s + c + k * R, sizeof a);
        __builtin_memcpy(&b, sh + c + k * R, sizeof b);
        const Lanes e = b - a;
        acc[k] += e * e;
        if constexpr (kFull) {
          __builtin_memcpy(s + c + k * R, &b, sizeof b);
        } else {
          const Lanes out = a + g * e;  // blend(a, b, g), lane by lane
          __builtin_memcpy(s + c + k * R, &out, sizeof out);
        }
      }
    }
    T lane[W];
    __builtin_memcpy(lane, acc, sizeof lane);
    return fold_and_tail<kFull>(lane, s, sh, full, d, g);
  }
#endif

 private:
  /// The lane sums folded as a tree (positive terms: ~log2(W) ulp), then the columns past the last full W.
  template <bool kFull, class T>
  static double fold_and_tail(T* lane, T* s, const T* sh, Index from, Index d, T g) {
    constexpr Index W = 64 / Index(sizeof(T));
    detail::fold_lanes<W / 2>(lane);
    double r = double(lane[0]);
    for (Index c = from; c < d; ++c) {
      const T a = s[c], b = sh[c];
      r += double(b - a) * double(b - a);
      s[c] = kFull ? b : blend(a, b, g);
    }
    return r;
  }
};

}  // namespace afg
