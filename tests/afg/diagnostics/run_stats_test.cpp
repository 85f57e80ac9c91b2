// Tests of afg/diagnostics/run_stats.hpp: pooled β statistics, within-frame vs per-frame-mean spread, horizons.
#include <doctest/doctest.h>

#include "../common.hpp"

TEST_CASE("run statistics by hand") {
  afg::RunStatistics stats;
  const std::vector<float> b0{0.2f, 0.4f}, b1{0.3f, 0.3f}, b2{0.1f, 0.5f};
  afg::FrameReport r;
  r.bypass = true;
  r.alpha = 1;
  r.update_norm = 3;
  stats.add(r, afg_test::cvec(b0));
  r.bypass = false;
  r.alpha = 0.5;
  r.update_norm = 1;
  stats.add(r, afg_test::cvec(b1));
  r.alpha = 0.25;
  r.update_norm = 2;
  stats.add(r, afg_test::cvec(b2));
  stats.add(r, afg::VectorView<const float>());  // a frame without β
  const auto s = stats.summary();
  CHECK(s.frames == 4);
  CHECK(s.beta_frames == 3);
  CHECK(s.beta_mean == doctest::Approx(0.3));
  CHECK(s.beta_median == doctest::Approx(0.3));
  CHECK(s.beta_max == doctest::Approx(0.5));
  // sorted 0.1 0.2 0.3 0.3 0.4 0.5: p99 at position 4.95 -> 0.4 + 0.95 * 0.1
  CHECK(s.beta_p99 == doctest::Approx(0.495));
  CHECK(s.within_frame_std == doctest::Approx((0.1 + 0.0 + 0.2) / 3));
  CHECK(s.per_frame_mean_std == doctest::Approx(0.0).epsilon(1e-6));  // every frame mean is 0.3
  CHECK(s.alpha_min == 0.25);  // the bypass frame's α = 1 does not count
  CHECK(s.alpha_mean == doctest::Approx((0.5 + 0.25 + 0.25) / 3));
  CHECK(s.horizon_beta == doctest::Approx(1 / 0.3));
  CHECK(s.horizon_afg == doctest::Approx(1 / (0.25 * 0.3)));
  CHECK(s.mean_update_norm == doctest::Approx(2.0));
  CHECK(std::isnan(afg::RunStatistics().summary().beta_median));
}
