// Tests of afg/diagnostics/run_stats.hpp: pooled β statistics, within-frame vs per-frame-mean spread, horizons,
// against values worked out by hand and against an exact two-pass computation over the kept values.
#include <doctest/doctest.h>

#include "../common.hpp"

namespace {

bool within_quantile_error(double got, double want) {
  return std::abs(got - want) <= afg::RunStatistics::kQuantileError;
}

// numpy's default quantile of the values (sorted copy, linear interpolation at q·(n−1)).
double exact_quantile(std::vector<double> v, double q) {
  std::sort(v.begin(), v.end());
  const double pos = q * double(v.size() - 1);
  const std::size_t lo = std::size_t(pos), hi = std::min(lo + 1, v.size() - 1);
  return v[lo] + (pos - double(lo)) * (v[hi] - v[lo]);
}

}  // namespace

TEST_CASE("run statistics by hand") {
  afg::RunStatistics stats;
  const std::vector<float> b0{0.2f, 0.4f}, b1{0.3f, 0.3f}, b2{0.1f, 0.5f}, b3{0.6f, 0.6f};
  afg::FrameReport r;
  r.bypass = true;
  r.alpha = 1;
  r.update_norm = 3;
  stats.add(r, afg_test::cvec(b3));  // a bypass frame: its β is pooled, but it wrote nothing (not in β̄_w, α)
  r.bypass = false;
  r.alpha = 0.5;
  r.update_norm = 1;
  stats.add(r, afg_test::cvec(b0));
  stats.add(r, afg_test::cvec(b1));
  r.alpha = 0.25;
  r.update_norm = 2;
  stats.add(r, afg_test::cvec(b2));
  stats.add(r, afg::VectorView<const float>());  // a frame without β
  const auto s = stats.summary();
  CHECK(s.frames == 5);
  CHECK(s.beta_frames == 4);
  CHECK(s.pooled_values == 8);
  // pooled 0.1 0.2 0.3 0.3 0.4 0.5 0.6 0.6: mean 3.0/8, median 0.35, p99 at position 6.93 -> 0.6
  CHECK(s.beta_mean == doctest::Approx(0.375));
  CHECK(s.beta_std == doctest::Approx(std::sqrt(0.235 / 8)));  // squared deviations sum to 0.235
  CHECK(within_quantile_error(s.beta_median, 0.35));
  CHECK(within_quantile_error(s.beta_p99, 0.6));
  CHECK(s.beta_max == doctest::Approx(0.6));
  CHECK(s.within_frame_std == doctest::Approx((0.0 + 0.1 + 0.0 + 0.2) / 4));
  // frame means 0.6 0.3 0.3 0.3: mean 0.375, std sqrt((0.225² + 3·0.075²) / 4)
  CHECK(s.per_frame_mean_std == doctest::Approx(std::sqrt((0.225 * 0.225 + 3 * 0.075 * 0.075) / 4)));
  CHECK(s.alpha_min == 0.25);  // the bypass frame's α = 1 does not count
  CHECK(s.alpha_mean == doctest::Approx((0.5 + 0.5 + 0.25 + 0.25) / 4));
  CHECK(s.written_beta_mean == doctest::Approx(0.3));  // the bypass frame's 0.6 is left out
  CHECK(s.horizon_beta == doctest::Approx(1 / 0.3));
  CHECK(s.horizon_afg == doctest::Approx(1 / (0.25 * 0.3)));
  CHECK(s.mean_update_norm == doctest::Approx(9.0 / 5));
}

TEST_CASE("run statistics: nothing added, and frames from their reports alone") {
  const auto empty = afg::RunStatistics().summary();
  CHECK(empty.frames == 0);
  CHECK(std::isnan(empty.beta_median));
  CHECK(std::isnan(empty.alpha_min));
  CHECK(std::isnan(empty.horizon_afg));
  CHECK(std::isnan(empty.mean_update_norm));

  afg::RunStatistics stats;
  afg::FrameReport r;
  r.bypass = true;
  r.update_norm = 4;
  stats.add(r);  // no β
  r.bypass = false;
  r.alpha = 0.5;
  r.has_beta = true;
  r.beta_mean = 0.25;
  r.beta_std = 0.1;
  r.update_norm = 2;
  stats.add(r);
  r.alpha = 0.7;
  r.beta_mean = 0.75;
  r.beta_std = 0.3;
  stats.add(r);
  const auto s = stats.summary();
  CHECK(s.frames == 3);
  CHECK(s.beta_frames == 2);
  CHECK(s.pooled_values == 0);
  CHECK(std::isnan(s.beta_mean));  // nothing pooled
  CHECK(std::isnan(s.beta_median));
  CHECK(s.alpha_mean == doctest::Approx(0.6));
  CHECK(s.alpha_min == 0.5);
  CHECK(s.written_beta_mean == doctest::Approx(0.5));
  CHECK(s.within_frame_std == doctest::Approx(0.2));
  CHECK(s.per_frame_mean_std == doctest::Approx(0.25));
  CHECK(s.mean_update_norm == doctest::Approx(8.0 / 3));
  CHECK(s.horizon_beta == doctest::Approx(2.0));
  CHECK(s.horizon_afg == doctest::Approx(4.0));
}

TEST_CASE("run statistics over many frames of different sizes equal a two-pass computation over the kept values") {
  afg::RunStatistics stats;
  std::vector<double> all, frame_means, frame_stds;
  afg::FrameReport r;
  r.bypass = false;
  for (int t = 0; t < 300; ++t) {
    const std::size_t n = 50 + std::size_t(t % 7) * 31;
    const auto u = afg_test::noise(n, std::uint64_t(t) + 1);
    std::vector<float> beta(n);
    // a skewed distribution in (0, 1) that drifts with t, so the percentiles are not at bin centres
    for (std::size_t j = 0; j < n; ++j) beta[j] = float(0.02 + 0.3 * std::pow(0.5 * (u[j] + 1), 3) + 0.001 * (t % 13));
    double m = 0, q = 0;
    for (float b : beta) m += b, all.push_back(b);
    m /= double(n);
    for (float b : beta) q += (b - m) * (b - m);
    frame_means.push_back(m);
    frame_stds.push_back(std::sqrt(q / double(n)));
    stats.add(r, afg_test::cvec(beta));
  }
  const auto s = stats.summary();
  double mean = 0, var = 0;
  for (double x : all) mean += x;
  mean /= double(all.size());
  for (double x : all) var += (x - mean) * (x - mean);
  var /= double(all.size());
  CHECK(s.pooled_values == afg::Index(all.size()));
  CHECK(s.beta_mean == doctest::Approx(mean).epsilon(1e-12));
  CHECK(s.beta_std == doctest::Approx(std::sqrt(var)).epsilon(1e-9));
  CHECK(s.beta_max == doctest::Approx(*std::max_element(all.begin(), all.end())).epsilon(1e-12));
  CHECK(within_quantile_error(s.beta_median, exact_quantile(all, 0.5)));
  CHECK(within_quantile_error(s.beta_p99, exact_quantile(all, 0.99)));
  double fm = 0, fq = 0, ws = 0;
  for (double x : frame_means) fm += x;
  fm /= double(frame_means.size());
  for (double x : frame_means) fq += (x - fm) * (x - fm);
  for (double x : frame_stds) ws += x;
  CHECK(s.per_frame_mean_std == doctest::Approx(std::sqrt(fq / double(frame_means.size()))).epsilon(1e-9));
  CHECK(s.within_frame_std == doctest::Approx(ws / double(frame_stds.size())).epsilon(1e-12));
  CHECK(s.written_beta_mean == doctest::Approx(fm).epsilon(1e-12));
}

TEST_CASE("run statistics refuse a non-finite β and keep what they had") {
  afg::RunStatistics stats;
  afg::FrameReport r;
  const std::vector<float> good{0.5f, 0.5f}, bad{0.5f, std::numeric_limits<float>::quiet_NaN()};
  stats.add(r, afg_test::cvec(good));
  CHECK_THROWS_AS(stats.add(r, afg_test::cvec(bad)), afg::NumericError);
  const auto s = stats.summary();
  CHECK(s.frames == 1);
  CHECK(s.pooled_values == 2);
  CHECK(s.beta_mean == 0.5);
}
