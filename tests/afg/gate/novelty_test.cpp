// Tests of afg/gate/novelty.hpp: hand-computed α for each normalisation, the bounds [σ(−τ), 1], exactly σ(−τ) on
// identical features, temperature, floor, first-frame / reset bypass and the memory kept across bypass frames.
#include <doctest/doctest.h>

#include "../common.hpp"

namespace {

template <class T>
struct NoveltyRig {
  afg::GateShape shape;
  afg::GateRule<afg::NoveltyGate<T>, afg::UnitBeta<T>> rule;
  afg::GateState<T> st;
  std::vector<T> S, S_hat;
  explicit NoveltyRig(afg::NoveltyGate<T> g, afg::Index E = 2) : rule(g) {
    shape.tokens = 2;
    shape.channels = 2;
    shape.image_feature_dim = E;
    shape.pose_feature_dim = E;
    st = rule.make_state(shape);
    S.assign(4, T(0));
    S_hat.assign(4, T(1));
  }
  afg::FrameReport step(const std::vector<T>& f) {
    afg::FrameSignals<T> sig;
    sig.image_feature = afg_test::cvec(f);
    sig.pose_feature = afg_test::cvec(f);
    return rule.update(st, afg_test::mat(S, 2, 2), afg_test::cmat(S_hat, 2, 2), sig);
  }
};

double sigmoid(double x) { return 1.0 / (1.0 + std::exp(-x)); }

}  // namespace

TEST_CASE_TEMPLATE("raw novelty: α = σ(‖Δf‖ − τ), hand-computed", T, float, double) {
  NoveltyRig<T> rig{afg::NoveltyGate<T>(afg::FeatureSource::image)};
  CHECK(rig.step({0, 0}).alpha == 1.0);  // first frame
  const auto r = rig.step({3, 4});       // ‖Δ‖ = 5
  CHECK(r.alpha == doctest::Approx(sigmoid(4.0)).epsilon(1e-6));
  CHECK(r.alpha == doctest::Approx(0.98201379003790845).epsilon(1e-6));
  CHECK(rig.st.gate()[0] == T(r.alpha));  // alpha-only: G = α
}

TEST_CASE_TEMPLATE("identical features give exactly σ(−τ/T); α stays in [σ(−τ/T), 1]", T, float, double) {
  for (const double tau : {0.5, 1.0, 1.5, 3.0}) {
    afg::NoveltyParams p;
    p.tau = tau;
    const afg::NoveltyGate<T> gate(afg::FeatureSource::pose, p);
    NoveltyRig<T> rig(gate, 3);
    rig.step({0.1, 0.2, 0.3});
    const auto r = rig.step({0.1, 0.2, 0.3});
    CHECK(T(r.alpha) == afg::detail::sigmoid<T>(T(-tau)));
    CHECK(r.alpha == doctest::Approx(sigmoid(-tau)).epsilon(1e-6));
    if (tau == 1.5) CHECK(r.alpha == doctest::Approx(0.18242552380635635).epsilon(1e-6));  // hand value
    if (tau == 3.0) CHECK(r.alpha == doctest::Approx(0.04742587317756678).epsilon(1e-6));
    for (std::uint64_t s = 0; s < 50; ++s) {
      const auto f = afg_test::noise_as<T>(3, s, 3.0 * double(s % 5));
      const double a = rig.step(f).alpha;
      CHECK(a >= double(afg::detail::sigmoid<T>(T(-tau))));
      CHECK(a <= 1.0);
    }
  }
  // (the paper's duplicate-frame readings σ(−1.5) = 0.18 and σ(−3) = 0.047 need τ = 1.5 / 3, not τ = 1: checked above)
}

TEST_CASE_TEMPLATE("temperature and floor: α = clamp(σ((n − τ)/T), floor, 1)", T, float, double) {
  afg::NoveltyParams p;
  p.tau = 0.2;
  p.temperature = 0.1;
  p.floor = 0.15;
  NoveltyRig<T> rig(afg::NoveltyGate<T>(afg::FeatureSource::image, p));
  rig.step({1, 0});
  CHECK(rig.step({1, 0}).alpha == double(T(0.15)));  // σ(−2) = 0.119 < floor: the floor binds
  const auto r = rig.step({1, 0.3});                  // n = 0.3: σ(1) = 0.731
  CHECK(r.alpha == doctest::Approx(sigmoid(1.0)).epsilon(1e-6));
}

TEST_CASE_TEMPLATE("l2 and relative normalisations, hand-computed", T, float, double) {
  afg::NoveltyParams l2;
  l2.norm = afg::NoveltyNorm::l2;
  NoveltyRig<T> a(afg::NoveltyGate<T>(afg::FeatureSource::image, l2));
  a.step({2, 0});
  // f̂_{t-1} = (1, 0), f̂_t = (0.6, 0.8): n = sqrt(0.16 + 0.64) = sqrt(0.8)
  CHECK(a.step({3, 4}).alpha == doctest::Approx(sigmoid(std::sqrt(0.8) - 1.0)).epsilon(1e-6));
  CHECK_THROWS_AS(a.step({0, 0}), afg::NumericError);  // a zero feature has no direction

  afg::NoveltyParams rel;
  rel.norm = afg::NoveltyNorm::relative;
  NoveltyRig<T> b(afg::NoveltyGate<T>(afg::FeatureSource::image, rel));
  b.step({2, 0});
  // ‖(3,4) − (2,0)‖ / ‖(2,0)‖ = sqrt(17) / 2
  CHECK(b.step({3, 4}).alpha == doctest::Approx(sigmoid(std::sqrt(17.0) / 2 - 1.0)).epsilon(1e-6));
}

TEST_CASE_TEMPLATE("bypass on the first frame and after reset; f_{t-1} is kept across bypass frames", T, float,
                   double) {
  NoveltyRig<T> rig{afg::NoveltyGate<T>(afg::FeatureSource::image)};
  CHECK(rig.step({1, 1}).bypass);
  CHECK(rig.step({1, 1}).alpha == doctest::Approx(sigmoid(-1)).epsilon(1e-6));
  rig.rule.reset(rig.st);
  const auto r = rig.step({5, 5});
  CHECK(r.bypass);
  CHECK(r.alpha == 1.0);
  CHECK(rig.st.gate()[0] == T(1));
  CHECK(rig.step({5, 5}).alpha == doctest::Approx(sigmoid(-1)).epsilon(1e-6));  // compares with the bypass frame
}

TEST_CASE("novelty parameters are checked, feature shapes and values too; nothing is written on a throw") {
  afg::NoveltyParams p;
  p.temperature = 0;
  CHECK_THROWS_AS(afg::NoveltyGate<float>(afg::FeatureSource::image, p), afg::NumericError);
  p.temperature = 1;
  p.floor = 2;
  CHECK_THROWS_AS(afg::NoveltyGate<float>(afg::FeatureSource::image, p), afg::NumericError);
  NoveltyRig<float> rig(afg::NoveltyGate<float>(afg::FeatureSource::image), 2);
  rig.step({1, 1});
  const auto S = rig.S;
  CHECK_THROWS_AS(rig.step({1, 1, 1}), afg::ShapeError);
  CHECK_THROWS_AS(rig.step({1, std::numeric_limits<float>::infinity()}), afg::NumericError);
  CHECK(rig.S == S);
  CHECK(rig.st.frame == 1);
  CHECK(afg::member_state<afg::FeatureMemory<float>>(rig.st).previous == std::vector<float>{1, 1});
  try {
    rig.step({1});
    FAIL("no throw");
  } catch (const afg::ShapeError& e) {
    CHECK(std::string(e.what()) == "afg: image_feature g_t: expected a vector of 2 elements, got 1 elements");
  }
}
