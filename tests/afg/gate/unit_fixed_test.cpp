// Tests of afg/gate/unit.hpp and fixed.hpp: cut3r replaces the state, fixed:1 with unit β equals cut3r,
// fixed:c applies α = T(c) after the first frame.
#include <doctest/doctest.h>

#include "../common.hpp"

using afg_test::Frame;

TEST_CASE_TEMPLATE("cut3r replaces the state at every frame", T, float, double) {
  const auto shape = afg_test::small_shape();
  const afg::Cut3rRule<T> rule;
  auto st = rule.make_state(shape);
  std::vector<T> S = afg_test::noise_as<T>(std::size_t(shape.tokens * shape.channels), 99, 1e6);
  for (std::uint64_t t = 0; t < 3; ++t) {
    const Frame<T> fr(shape, t);
    const auto rep = fr.run(rule, st, S);
    CHECK(S == fr.S_hat);  // bitwise, even with |S| ~ 1e6
    CHECK(rep.alpha == 1.0);
    CHECK(rep.gate_mean == 1.0);
    CHECK(rep.bypass == (t == 0));
    CHECK(rep.has_beta);  // β is observed for every rule
  }
}

TEST_CASE_TEMPLATE("fixed:1 with unit β equals cut3r", T, float, double) {
  const auto shape = afg_test::small_shape();
  const afg::Cut3rRule<T> cut;
  const afg::GateRule<afg::FixedAlpha<T>, afg::UnitBeta<T>> fixed1(afg::FixedAlpha<T>(1.0));
  auto a = cut.make_state(shape);
  auto b = fixed1.make_state(shape);
  std::vector<T> Sa(std::size_t(shape.tokens * shape.channels), T(0.5)), Sb = Sa;
  for (std::uint64_t t = 0; t < 4; ++t) {
    const Frame<T> fr(shape, t + 10);
    fr.run(cut, a, Sa);
    fr.run(fixed1, b, Sb);
    CHECK(Sa == Sb);
  }
  CHECK(fixed1.spec() == "alpha-only:fixed:1");
}

TEST_CASE_TEMPLATE("fixed:c: α = T(c) from frame 1 on, G = α·β, a full write at frame 0", T, float, double) {
  const auto shape = afg_test::small_shape();
  const afg::FixedRule<T> rule{afg::FixedAlpha<T>(0.3)};
  CHECK(rule.spec() == "fixed:0.3");
  auto st = rule.make_state(shape);
  std::vector<T> S(std::size_t(shape.tokens * shape.channels), T(0));
  const Frame<T> f0(shape, 1), f1(shape, 2);
  CHECK(f0.run(rule, st, S).alpha == 1.0);
  CHECK(S == f0.S_hat);
  const std::vector<T> prev = S;
  const auto rep = f1.run(rule, st, S);
  CHECK(rep.alpha == double(T(0.3)));
  for (afg::Index j = 0; j < shape.tokens; ++j) {
    const T g = T(0.3) * st.beta()[j];
    CHECK(st.gate()[j] == g);
    for (afg::Index c = 0; c < shape.channels; ++c) {
      const auto i = std::size_t(j * shape.channels + c);
      CHECK(afg_test::near(S[i], prev[i] + g * (f1.S_hat[i] - prev[i])));  // the update, written out
    }
  }
  CHECK_THROWS_AS(afg::FixedAlpha<T>(1.5), afg::NumericError);
  CHECK_THROWS_AS(afg::FixedAlpha<T>(-0.1), afg::NumericError);
}

TEST_CASE("a read-only frame (u = 0) writes nothing, in every rule") {
  const auto shape = afg_test::small_shape();
  for (const char* spec : {"cut3r", "ttt3r", "afg-pose", "memix", "ttt3r+memix", "ttsa3r", "fixed:0.5"}) {
    CAPTURE(spec);
    const auto rule = afg::make_rule<float>(spec);
    auto st = rule.make_state(shape);
    std::vector<float> S(std::size_t(shape.tokens * shape.channels), 0.25f);
    const Frame<float> f0(shape, 5), f1(shape, 6);
    f0.run(rule, st, S, false);  // frame 0 read-only
    CHECK(S == std::vector<float>(S.size(), 0.25f));
    const auto before = S;
    const auto rep = f1.run(rule, st, S, false);
    CHECK(S == before);
    CHECK(rep.gate_mean == 0.0);
    CHECK(rep.update_norm == 0.0);
  }
}
