// model/cpu_gemm.hpp: the packed kernel (and its Eigen baseline) against a double-precision sum, on shapes that cut
// every block and register tile (m, n, k below, at and above 14 / 32 / kc / mc / nc), every transposition, strided
// operands and accumulation. Bound: the classic one for any summation order, |c − ĉ| <= γ_(k+1) Σ_p |a_ip b_pj|.
#include <doctest/doctest.h>

#include <cmath>
#include <cstdint>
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

using Gemm = void (*)(GemmShape, const float*, std::ptrdiff_t, bool, const float*, std::ptrdiff_t, bool, float*,
                      std::ptrdiff_t, bool);

/// Runs gemm on op(A) [m, k], op(B) [k, n] with row strides padded by 3, C [m, n] with stride n + 5; returns the number of
/// elements outside the bound (C's padding must stay untouched too).
std::size_t check(Gemm gemm, int m, int n, int k, bool at, bool bt, bool accumulate) {
  const std::ptrdiff_t lda = (at ? m : k) + 3, ldb = (bt ? k : n) + 3, ldc = n + 5;
  const auto A = seeded(std::size_t((at ? k : m)) * lda, 1 + m), B = seeded(std::size_t((bt ? n : k)) * ldb, 2 + n);
  auto C = seeded(std::size_t(m) * ldc, 3 + k);
  const auto C0 = C;
  gemm({m, n, k}, A.data(), lda, at, B.data(), ldb, bt, C.data(), ldc, accumulate);
  auto a = [&](int i, int p) { return double(at ? A[std::size_t(p) * lda + i] : A[std::size_t(i) * lda + p]); };
  auto b = [&](int p, int j) { return double(bt ? B[std::size_t(j) * ldb + p] : B[std::size_t(p) * ldb + j]); };
  const double gamma = (k + 1) * std::ldexp(1.0, -24) / (1 - (k + 1) * std::ldexp(1.0, -24));
  std::size_t bad = 0;
  for (int i = 0; i < m; ++i) {
    for (int j = 0; j < n; ++j) {
      double ref = accumulate ? double(C0[std::size_t(i) * ldc + j]) : 0.0, mag = std::fabs(ref);
      for (int p = 0; p < k; ++p) {
        ref += a(i, p) * b(p, j);
        mag += std::fabs(a(i, p) * b(p, j));
      }
      const double got = C[std::size_t(i) * ldc + j];
      if (!(std::fabs(got - ref) <= gamma * mag + 1e-30)) ++bad;
    }
    for (std::ptrdiff_t j = n; j < ldc; ++j) bad += C[std::size_t(i) * ldc + j] != C0[std::size_t(i) * ldc + j];
  }
  return bad;
}

}  // namespace

TEST_CASE("sgemm: every transposition, edge tiles, strides and accumulation within the summation bound") {
  MESSAGE((std::string("sgemm kernel: ") + sgemm_kernel_name()));
  const int shapes[][3] = {{1, 1, 1},   {13, 31, 7},  {14, 32, 16}, {15, 33, 17}, {28, 64, 5},
                           {29, 65, 70}, {3, 100, 1}, {100, 3, 129}, {47, 97, 1030}};
  for (Gemm gemm : {&sgemm, &sgemm_eigen})
    for (const auto& s : shapes)
      for (int t = 0; t < 4; ++t)
        for (bool acc : {false, true}) {
          const bool at = (t & 1) != 0, bt = (t & 2) != 0;
          INFO("m " << s[0] << " n " << s[1] << " k " << s[2] << " at " << at << " bt " << bt << " acc " << acc
                    << (gemm == &sgemm ? " sgemm" : " eigen"));
          CHECK(check(gemm, s[0], s[1], s[2], at, bt, acc) == 0);
        }
}

TEST_CASE("sgemm: shapes larger than every block (m > mc, n > nc, k > kc)") {
  CHECK(check(&sgemm, 350, 1600, 1100, false, true, false) == 0);  // the linear layout: X · Wᵀ
  CHECK(check(&sgemm, 339, 40, 2100, false, false, true) == 0);     // conv tiles: W · col, accumulated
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
