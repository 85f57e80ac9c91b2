// Tests of afg/gate/fusion.hpp: or / and / weighted against their definitions, nesting, explicit weights,
// compile-time and run-time fusions agreeing.
#include <doctest/doctest.h>

#include "../common.hpp"

using afg_test::Frame;

namespace {
template <class T, class F>
std::vector<double> alphas(const F& frame_gate, int frames) {
  const auto shape = afg_test::small_shape();
  const afg::GateRule<F, afg::UnitBeta<T>> rule(frame_gate);
  auto st = rule.make_state(shape);
  std::vector<T> S(std::size_t(shape.tokens * shape.channels), T(0));
  std::vector<double> out;
  for (int t = 0; t < frames; ++t) {
    Frame<T> fr(shape, std::uint64_t(t / 2));  // pairs of identical frames
    out.push_back(fr.run(rule, st, S).alpha);
  }
  return out;
}
}  // namespace

TEST_CASE_TEMPLATE("or = max, and = product, weighted = Σα²/Σα, explicit weights = Σwα/Σw", T, float, double) {
  using N = afg::NoveltyGate<T>;
  afg::NoveltyParams half;
  half.tau = 0.5;
  const N img(afg::FeatureSource::image), pose(afg::FeatureSource::pose);
  const N img5(afg::FeatureSource::image, half), pose5(afg::FeatureSource::pose, half);
  const auto ai = alphas<T>(img, 6), ap = alphas<T>(pose, 6), ai5 = alphas<T>(img5, 6), ap5 = alphas<T>(pose5, 6);
  const auto o = alphas<T>(afg::OrGate<N, N>(img, pose), 6);
  const auto a = alphas<T>(afg::AndGate<N, N>(img5, pose5), 6);
  const auto w = alphas<T>(afg::WeightedGate<N, N>(img, pose), 6);
  const auto we = alphas<T>(afg::WeightedGate<N, N>({2.0, 1.0}, img, pose), 6);
  for (int t = 1; t < 6; ++t) {
    const T x = T(ai[t]), y = T(ap[t]);
    CHECK(T(o[t]) == std::max(x, y));
    CHECK(T(a[t]) == T(ai5[t]) * T(ap5[t]));
    CHECK(afg_test::near(T(w[t]), (x * x + y * y) / (x + y)));  // FMA contraction may differ
    CHECK(afg_test::near(T(we[t]), (T(2) * x + T(1) * y) / T(3)));
  }
  CHECK(o[0] == 1.0);  // bypass
  // duplicate frames: both members at σ(−τ) = 1/(1 + e^τ), τ = 0.5 (in double here; the library rounds in T)
  const double s5 = 1.0 / (1.0 + std::exp(0.5));
  CHECK(a[3] == doctest::Approx(s5 * s5).epsilon(std::is_same_v<T, float> ? 1e-6 : 1e-14));
}

TEST_CASE_TEMPLATE("nested fusions and the run-time form agree with the compile-time form", T, float, double) {
  using N = afg::NoveltyGate<T>;
  const N img(afg::FeatureSource::image), pose(afg::FeatureSource::pose);
  const afg::FixedAlpha<T> half(0.5);
  using Inner = afg::OrGate<N, afg::FixedAlpha<T>>;
  const afg::AndGate<N, Inner> nested(img, Inner(pose, half));
  const afg::DynamicFusion<T> dyn(
      afg::FusionKind::product,
      {afg::AnyFrameGate<T>(img),
       afg::AnyFrameGate<T>(afg::DynamicFusion<T>(afg::FusionKind::max, {afg::AnyFrameGate<T>(pose),
                                                                        afg::AnyFrameGate<T>(half)}))});
  const auto x = alphas<T>(nested, 6), y = alphas<T>(dyn, 6), ai = alphas<T>(img, 6), ap = alphas<T>(pose, 6);
  for (int t = 1; t < 6; ++t) {
    CHECK(x[t] == y[t]);
    CHECK(T(x[t]) == T(ai[t]) * std::max(T(ap[t]), T(0.5)));  // a single product: exact
  }
  std::string s;
  nested.print(s);
  CHECK(s == "and(img:tau=1,or(pose,fixed:0.5))");  // members built with τ = 1 print it inside and(...)
  std::string d;
  dyn.print(d);
  CHECK(d == s);
}

TEST_CASE("fusion arguments are checked") {
  using N = afg::NoveltyGate<float>;
  const N img(afg::FeatureSource::image);
  CHECK_THROWS_AS(afg::DynamicFusion<float>(afg::FusionKind::max, {afg::AnyFrameGate<float>(img)}), afg::ShapeError);
  CHECK_THROWS_AS(afg::DynamicFusion<float>(afg::FusionKind::max, {img, img}, {1.0, 2.0}), afg::ShapeError);
  CHECK_THROWS_AS(afg::DynamicFusion<float>(afg::FusionKind::weighted, {img, img}, {1.0}), afg::ShapeError);
  CHECK_THROWS_AS(afg::DynamicFusion<float>(afg::FusionKind::weighted, {img, img}, {1.0, -2.0}), afg::NumericError);
  CHECK_THROWS_AS((afg::WeightedGate<N, N>({1.0, 0.0}, img, img)), afg::NumericError);
  const float zero[2] = {0, 0};
  CHECK(afg::detail::fuse<float>(afg::FusionKind::weighted, zero, nullptr, 2) == 0.0f);
}
