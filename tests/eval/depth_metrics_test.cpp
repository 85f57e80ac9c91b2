#include "eval/depth_metrics.hpp"

#include <doctest/doctest.h>

#include <cmath>
#include <limits>

#include "eval/error.hpp"

using namespace afg::eval;

namespace {
DepthMap map(int w, int h, std::vector<float> v) {
  DepthMap d;
  d.width = w;
  d.height = h;
  d.data = std::move(v);
  return d;
}
}  // namespace

TEST_SUITE("depth_metrics") {

TEST_CASE("metric alignment on a hand-computed map") {
  const float nan = std::numeric_limits<float>::quiet_NaN();
  // gt 0 and NaN are invalid; so is a NaN prediction.
  const auto gt = map(3, 2, {1, 2, 4, 0, nan, 3});
  const auto pr = map(3, 2, {1, 2, 2, 5, 1, nan});
  const auto m = depth_metrics({gt}, {pr}, DepthAlignment::kMetric);
  CHECK(m.valid_pixels == 3);
  CHECK(m.abs_rel == doctest::Approx(0.5 / 3));
  CHECK(m.rmse == doctest::Approx(std::sqrt(4.0 / 3)));
  CHECK(m.delta_1_25 == doctest::Approx(2.0 / 3));
  CHECK(m.scale == 1.0);
  // max_depth drops gt ≥ 4.
  const auto m2 = depth_metrics({gt}, {pr}, DepthAlignment::kMetric, 4.0);
  CHECK(m2.valid_pixels == 2);
  CHECK(m2.abs_rel == 0.0);
}

TEST_CASE("median alignment uses the lower median over all frames") {
  // gt {1,2,3,10}, pred {1,2,4,4}: lower medians 2 and 2 -> s = 1 (the mean-of-middle median would give 2.5/3).
  const auto m = depth_metrics({map(2, 1, {1, 2}), map(2, 1, {3, 10})}, {map(2, 1, {1, 2}), map(2, 1, {4, 4})},
                               DepthAlignment::kMedian);
  CHECK(m.frames == 2);
  CHECK(m.scale == doctest::Approx(1.0));
  CHECK(m.abs_rel == doctest::Approx((1.0 / 3 + 0.6) / 4));
  CHECK(m.rmse == doctest::Approx(std::sqrt((1.0 + 36.0) / 4)));
  CHECK(m.delta_1_25 == doctest::Approx(0.5));
  // A prediction off by a factor 2 is fixed exactly.
  const auto m2 = depth_metrics({map(3, 1, {1, 2, 4})}, {map(3, 1, {2, 4, 8})}, DepthAlignment::kMedian);
  CHECK(m2.scale == doctest::Approx(0.5));
  CHECK(m2.abs_rel == doctest::Approx(0.0));
  CHECK(m2.delta_1_25 == doctest::Approx(1.0));
}

TEST_CASE("scale-shift alignment is the least-squares fit") {
  // pred = 2 gt + 1 exactly.
  const auto m = depth_metrics({map(4, 1, {1, 2, 3, 5})}, {map(4, 1, {3, 5, 7, 11})}, DepthAlignment::kScaleShift);
  CHECK(m.scale == doctest::Approx(0.5));
  CHECK(m.shift == doctest::Approx(-0.5));
  CHECK(m.abs_rel == doctest::Approx(0.0).epsilon(1e-12));
  // gt {1,2,3}, pred {1,1,2}: s = 1.5, t = 0 -> d' = {1.5, 1.5, 3}.
  const auto m2 = depth_metrics({map(3, 1, {1, 2, 3})}, {map(3, 1, {1, 1, 2})}, DepthAlignment::kScaleShift);
  CHECK(m2.scale == doctest::Approx(1.5));
  CHECK(m2.shift == doctest::Approx(0.0).epsilon(1e-12));
  CHECK(m2.abs_rel == doctest::Approx(0.25));
  CHECK(m2.rmse == doctest::Approx(std::sqrt(1.0 / 6)));
  CHECK(m2.delta_1_25 == doctest::Approx(1.0 / 3));
}

TEST_CASE("depth metrics reject mismatched or empty inputs") {
  CHECK_THROWS_AS(depth_metrics({map(2, 1, {1, 2})}, {map(1, 2, {1, 2})}, DepthAlignment::kMetric), EvalError);
  CHECK_THROWS_AS(depth_metrics({map(2, 1, {0, 0})}, {map(2, 1, {1, 2})}, DepthAlignment::kMetric), EvalError);
  CHECK_THROWS_AS(depth_metrics({}, {map(2, 1, {1, 2})}, DepthAlignment::kMetric), EvalError);
  CHECK(parse_depth_alignment("scale-shift") == DepthAlignment::kScaleShift);
  CHECK_THROWS_AS(parse_depth_alignment("lstsq"), FormatError);
}

}  // TEST_SUITE
