// model/cpu_gemm.hpp: every GEMM library of the build (and Eigen) against a double-precision sum, on shapes that cut
// register tiles and cache blocks (m, n, k below, at and above 14 / 16 / 32 / 64 and the libraries' kc, mc, nc), every
// transposition, strided operands and accumulation, on one thread and on two (threaded by the library, and split).
// Bound: the classic one for any summation order, |c − ĉ| <= γ_(k+1) Σ_p |a_ip b_pj|.
#include <doctest/doctest.h>

#include <cmath>
#include <cstdint>
#include <stdexcept>
#include <string>
#include <vector>

#include "model/cpu_gemm.hpp"

using namespace afg::ref;

namespace {

std::vector<float> seeded(std::size_t n, std::uint32_t seed) {
  std::vector<float> v(n);
  std::uint32_t x = seed * 2654435761u + 7;
  for (auto& e : v) {
    x = x * 1664525u + 1013904223u;
    e = float(x >> 8) / float(1u << 23) - 1.0f;  // [-1, 1)
  }
  return v;
}

/// op(A) [m, k], op(B) [k, n] with row strides padded by 3, C [m, n] with stride n + 5 (seeded, also for accumulation),
/// and the double-precision sum with its magnitude Σ_p |a_ip b_pj| (plus |c| when accumulating).
struct Case {
  Case(int m_, int n_, int k_, bool at_, bool bt_, bool accumulate_)
      : m(m_), n(n_), k(k_), at(at_), bt(bt_), accumulate(accumulate_), lda((at ? m : k) + 3), ldb((bt ? k : n) + 3),
        ldc(n + 5), A(seeded(std::size_t((at ? k : m)) * lda, 1 + m)), B(seeded(std::size_t((bt ? n : k)) * ldb, 2 + n)),
        C0(seeded(std::size_t(m) * ldc, 3 + k)), ref(std::size_t(m) * n), mag(std::size_t(m) * n) {
    for (int i = 0; i < m; ++i)
      for (int j = 0; j < n; ++j) {
        double r = accumulate ? double(C0[std::size_t(i) * ldc + j]) : 0.0, g = std::fabs(r);
        for (int p = 0; p < k; ++p) {
          const double ab = double(at ? A[std::size_t(p) * lda + i] : A[std::size_t(i) * lda + p]) *
                            double(bt ? B[std::size_t(j) * ldb + p] : B[std::size_t(p) * ldb + j]);
          r += ab;
          g += std::fabs(ab);
        }
        ref[std::size_t(i) * n + j] = r;
        mag[std::size_t(i) * n + j] = g;
      }
  }

  /// Runs the kernel; the number of elements outside γ_(k+1)·mag of the sum (C's padding must stay untouched too).
  std::size_t bad(const GemmKernel& kernel) const {
    auto C = C0;
    sgemm(kernel, {m, n, k}, A.data(), lda, at, B.data(), ldb, bt, C.data(), ldc, accumulate);
    const double gamma = (k + 1) * std::ldexp(1.0, -24) / (1 - (k + 1) * std::ldexp(1.0, -24));
    std::size_t count = 0;
    for (int i = 0; i < m; ++i) {
      for (int j = 0; j < n; ++j) {
        const double got = C[std::size_t(i) * ldc + j], r = ref[std::size_t(i) * n + j];
        if (!(std::fabs(got - r) <= gamma * mag[std::size_t(i) * n + j] + 1e-30)) ++count;
      }
      for (std::ptrdiff_t j = n; j < ldc; ++j) count += C[std::size_t(i) * ldc + j] != C0[std::size_t(i) * ldc + j];
    }
    return count;
  }

  int m, n, k;
  bool at, bt, accumulate;
  std::ptrdiff_t lda, ldb, ldc;
  std::vector<float> A, B, C0;
  std::vector<double> ref, mag;
};

/// Every library of this build, on 1 thread and on 2 (library-threaded, split).
std::vector<GemmKernel> kernels() {
  std::vector<GemmKernel> v;
  for (GemmLibrary lib : kGemmLibraries) {
    if (!gemm_library_available(lib)) continue;
    v.push_back({lib, 1, GemmThreading::library});
    v.push_back({lib, 2, GemmThreading::library});
    v.push_back({lib, 2, GemmThreading::split});
  }
  return v;
}

std::string describe(const GemmKernel& k) {
  return std::string(gemm_library_description(k.library)) + ", threads " + std::to_string(k.threads) +
         (k.threading == GemmThreading::split ? " split" : " library");
}

}  // namespace

TEST_CASE("sgemm: every library, transposition, edge tiles, strides and accumulation within the summation bound") {
  MESSAGE((std::string("sgemm default: ") + sgemm_kernel_name()));
  CHECK(gemm_library_available(default_gemm_library()));
  const int shapes[][3] = {{1, 1, 1},   {13, 31, 7},  {14, 32, 16}, {15, 33, 17}, {28, 64, 5},
                           {29, 65, 70}, {3, 100, 1}, {100, 3, 129}, {47, 97, 1030}};
  for (const auto& s : shapes)
    for (int t = 0; t < 4; ++t)
      for (bool acc : {false, true}) {
        const Case c(s[0], s[1], s[2], (t & 1) != 0, (t & 2) != 0, acc);
        for (const GemmKernel& kernel : kernels()) {
          INFO("m " << c.m << " n " << c.n << " k " << c.k << " at " << c.at << " bt " << c.bt << " acc " << acc << " "
                    << describe(kernel));
          CHECK(c.bad(kernel) == 0);
        }
      }
}

TEST_CASE("sgemm: shapes larger than the cache blocks (m > mc, n > nc, k > kc)") {
  const Case cases[] = {
      {350, 1600, 1100, false, true, false},  // the linear layout: X · Wᵀ
      {339, 40, 2100, false, false, true},    // conv tiles: W · col, accumulated
      {70, 300, 90, true, false, false},      // conv_transpose2d: Wᵀ · X
  };
  for (const Case& c : cases)
    for (const GemmKernel& kernel : kernels()) {
      INFO("m " << c.m << " n " << c.n << " k " << c.k << " " << describe(kernel));
      CHECK(c.bad(kernel) == 0);
    }
}

TEST_CASE("sgemm: k = 0 writes zeros, or leaves C with accumulate; empty m or n touches nothing") {
  std::vector<float> C(12, 5.0f);
  sgemm({3, 4, 0}, nullptr, 1, false, nullptr, 4, false, C.data(), 4, true);
  CHECK(C == std::vector<float>(12, 5.0f));
  sgemm({3, 4, 0}, nullptr, 1, false, nullptr, 4, false, C.data(), 4, false);
  CHECK(C == std::vector<float>(12, 0.0f));
  std::vector<float> D(4, 2.0f);
  sgemm({0, 4, 3}, nullptr, 3, false, nullptr, 4, false, D.data(), 4, false);
  sgemm({1, 0, 3}, nullptr, 3, false, nullptr, 4, false, D.data(), 4, false);
  CHECK(D == std::vector<float>(4, 2.0f));
}

TEST_CASE("sgemm: a library that is not in this build is an error, not a silent fallback") {
  std::vector<float> C(4, 1.0f);
  int absent = 0;
  for (GemmLibrary lib : kGemmLibraries) {
    if (gemm_library_available(lib)) continue;
    ++absent;
    CHECK_THROWS_AS(sgemm({lib, 1, GemmThreading::library}, {2, 2, 0}, nullptr, 1, false, nullptr, 2, false, C.data(), 2,
                          false),
                    std::invalid_argument);
  }
  CHECK(gemm_library_available(GemmLibrary::eigen));
  MESSAGE(absent << " of the libraries absent from this build");
}
