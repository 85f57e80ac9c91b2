// Tests of afg/update/element.hpp, cpu.hpp and apply.hpp: the element formula, the executor's paths, validation.
#include <doctest/doctest.h>

#include <limits>

#include "../common.hpp"

using afg_test::cmat;
using afg_test::cvec;
using afg_test::mat;

TEST_CASE_TEMPLATE("the element update: g = 1 writes ŝ exactly, g = 0 keeps s exactly", T, float, double) {
  CHECK(afg::gated_update<T>(T(1e8), T(1), T(1)) == T(1));  // s + (ŝ − s) would lose ŝ here
  CHECK(afg::gated_update<T>(T(0.3), T(1e30), T(0)) == T(0.3));
  CHECK(afg::gated_update<T>(T(2), T(4), T(0.25)) == T(2.5));
}

TEST_CASE_TEMPLATE("the executor matches the element formula on strided views, serial and threaded", T, float, double) {
  const afg::Index N = 37, d = 53, stride = 61;
  auto S0 = afg_test::noise_as<T>(std::size_t(N * stride), 1);
  const auto S_hat = afg_test::noise_as<T>(std::size_t(N * d), 2);
  auto G = afg_test::noise_as<T>(std::size_t(N), 3);
  for (auto& g : G) g = g < T(-0.5) ? T(0) : g > T(0.5) ? T(1) : (g + T(0.5));
  std::vector<T> want = S0;
  double sq = 0, pt = 0;
  for (afg::Index j = 0; j < N; ++j) {
    double r = 0;
    for (afg::Index c = 0; c < d; ++c) {
      const T s = S0[std::size_t(j * stride + c)], sh = S_hat[std::size_t(j * d + c)];
      r += double(sh - s) * double(sh - s);
      want[std::size_t(j * stride + c)] = afg::gated_update(s, sh, G[std::size_t(j)]);
    }
    sq += double(G[std::size_t(j)]) * double(G[std::size_t(j)]) * r;
    pt += double(G[std::size_t(j)]) * std::sqrt(r);
  }
  std::vector<T> first;
  for (const afg::Index threshold : {afg::Index(1) << 40, afg::Index(0)}) {
    std::vector<T> S = S0;
    afg::CpuExecutor exec;
    exec.parallel_threshold = threshold;
    if (threshold == 0) exec.prefetch_max_bytes = 0;  // threaded without the prefetches, serial with them (kPrefetchBlendRows)
    exec.threads = 2;  // pinned: the threaded pass splits the rows whatever OMP_NUM_THREADS says
    const auto norms = exec(afg::host_matrix(S.data(), N, d, stride), cmat(S_hat, N, d), G.data());
    bool close = true, exact_where_required = true;
    for (afg::Index j = 0; j < N; ++j)
      for (afg::Index c = 0; c < stride; ++c) {
        const auto i = std::size_t(j * stride + c);
        const T g = G[std::size_t(j)];
        close &= afg_test::near(S[i], want[i]);
        if (c >= d || g == T(0) || g == T(1)) exact_where_required &= S[i] == want[i];  // skip / copy / padding
      }
    CHECK(close);
    CHECK(exact_where_required);
    if (first.empty()) first = S;
    CHECK(S == first);  // serial and threaded, with and without prefetches: bitwise equal
    CHECK(norms.squared == doctest::Approx(sq).epsilon(1e-6));
    CHECK(norms.per_token_sum == doctest::Approx(pt).epsilon(1e-6));
  }
}

#if AFG_CPU_VECTOR_TYPES
/// One row through row_vector on vector types of kBytes, with or without prefetches; returns ‖ŝ − s‖².
template <afg::Index kBytes, bool kPrefetch, class T>
double vector_row(std::vector<T>& s, const std::vector<T>& s_hat, afg::Index d, T g) {
  return g == T(1) ? afg::CpuExecutor::row_vector<true, kPrefetch, kBytes>(s.data(), s_hat.data(), d, g)
                   : afg::CpuExecutor::row_vector<false, kPrefetch, kBytes>(s.data(), s_hat.data(), d, g);
}

TEST_CASE_TEMPLATE("the vector-type row loop at every vector width, with and without prefetches, is bitwise the plain "
                   "row loop", T, float, double) {
  CHECK(AFG_CPU_VECTOR_BYTES >= 16);
  for (const afg::Index d : {1, 7, 8, 15, 16, 17, 53, 768, 1029}) {
    const auto S0 = afg_test::noise_as<T>(std::size_t(d), 4), S_hat = afg_test::noise_as<T>(std::size_t(d), 5);
    for (const T g : {T(0.37), T(1)}) {
      std::vector<T> plain = S0;
      const double r_plain = g == T(1) ? afg::CpuExecutor::row_plain<true>(plain.data(), S_hat.data(), d, g)
                                       : afg::CpuExecutor::row_plain<false>(plain.data(), S_hat.data(), d, g);
      INFO("d = " << d << ", g = " << g);
      CHECK(r_plain > 0);
      std::vector<std::vector<T>> rows(7, S0);
      const double r[] = {vector_row<AFG_CPU_VECTOR_BYTES, false>(rows[0], S_hat, d, g),
                          vector_row<AFG_CPU_VECTOR_BYTES, true>(rows[1], S_hat, d, g),
                          vector_row<16, false>(rows[2], S_hat, d, g),
                          vector_row<16, true>(rows[3], S_hat, d, g),
                          vector_row<32, true>(rows[4], S_hat, d, g),
                          vector_row<64, false>(rows[5], S_hat, d, g),
                          vector_row<64, true>(rows[6], S_hat, d, g)};
      for (std::size_t k = 0; k < rows.size(); ++k) {
        INFO("variant " << k);
        CHECK(rows[k] == plain);
        CHECK(r[k] == r_plain);
      }
    }
  }
}
#endif

TEST_CASE_TEMPLATE("the executor's finite check finds one NaN or Inf anywhere in either matrix, serial and threaded", T,
                   float, double) {
  const afg::Index N = 37, d = 53, stride = 61;
  const auto a0 = afg_test::noise_as<T>(std::size_t(N * stride), 1), b0 = afg_test::noise_as<T>(std::size_t(N * d), 2);
  for (const afg::Index threshold : {afg::Index(1) << 40, afg::Index(0)}) {
    afg::CpuExecutor exec;
    exec.parallel_threshold = threshold;
    exec.threads = 2;
    auto check = [&](const std::vector<T>& a, const std::vector<T>& b) {
      return exec.all_finite(afg::host_matrix<const T>(a.data(), N, d, stride), cmat(b, N, d));
    };
    CHECK(check(a0, b0));
    auto a = a0;
    a[std::size_t(N * stride - stride + d)] = std::numeric_limits<T>::quiet_NaN();  // padding: outside the view
    CHECK(check(a, b0));
    for (const T bad : {std::numeric_limits<T>::quiet_NaN(), std::numeric_limits<T>::infinity(),
                        -std::numeric_limits<T>::infinity()})
      for (const afg::Index at : {afg::Index(0), (N - 1) * d + d - 1, afg::Index(19) * d + 7}) {
        auto b = b0;
        b[std::size_t(at)] = bad;
        CHECK_FALSE(check(a0, b));
        a = a0;
        a[std::size_t(at / d * stride + at % d)] = bad;
        CHECK_FALSE(check(a, b0));
      }
  }
}

TEST_CASE("apply_gated_update checks everything before it writes") {
  std::vector<float> S(6, 1.0f), S_hat(6, 2.0f), G{1.0f, 0.5f, 0.0f};
  const std::vector<float> before = S;
  std::vector<float> bad = S_hat;
  bad[4] = std::nanf("");
  CHECK_THROWS_AS(afg::apply_gated_update(mat(S, 3, 2), cmat(bad, 3, 2), cvec(G)), afg::NumericError);
  CHECK(S == before);
  CHECK_THROWS_AS(afg::apply_gated_update(mat(S, 3, 2), cmat(S_hat, 2, 3), cvec(G)), afg::ShapeError);
  CHECK_THROWS_AS(afg::apply_gated_update(mat(S, 3, 2), cmat(S_hat, 3, 2), afg::VectorView<const float>()),
                  afg::ShapeError);
  std::vector<float> G_bad{1.5f, 0, 0};
  CHECK_THROWS_AS(afg::apply_gated_update(mat(S, 3, 2), cmat(S_hat, 3, 2), cvec(G_bad)), afg::NumericError);
  CHECK(S == before);
  const auto n = afg::apply_gated_update(mat(S, 3, 2), cmat(S_hat, 3, 2), cvec(G));
  CHECK(S == std::vector<float>{2, 2, 1.5f, 1.5f, 1, 1});
  CHECK(n.squared == doctest::Approx(2.0 + 0.25 * 2.0));
}
