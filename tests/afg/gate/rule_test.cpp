// Tests of afg/gate/rule.hpp: ttt3r's frame-0 replacement, G = α·β, reset/bypass, bad input leaving S and the
// state untouched, many streams on one rule.
#include <doctest/doctest.h>

#include "../common.hpp"

using afg_test::Frame;

TEST_CASE_TEMPLATE("ttt3r replaces the state at frame 0, then G = β", T, float, double) {
  const auto shape = afg_test::small_shape();
  const afg::Ttt3rRule<T> rule;
  auto st = rule.make_state(shape);
  std::vector<T> S(std::size_t(shape.tokens * shape.channels), T(3));
  const Frame<T> f0(shape, 1), f1(shape, 2);
  const auto r0 = f0.run(rule, st, S);
  CHECK(r0.bypass);
  CHECK(S == f0.S_hat);
  const auto prev = S;
  const auto r1 = f1.run(rule, st, S);
  CHECK(!r1.bypass);
  double m = 0, sq = 0;
  for (afg::Index j = 0; j < shape.tokens; ++j) {
    CHECK(st.gate()[j] == st.beta()[j]);
    m += double(st.beta()[j]) / double(shape.tokens);
    for (afg::Index c = 0; c < shape.channels; ++c) {
      const auto i = std::size_t(j * shape.channels + c);
      CHECK(afg_test::near(S[i], prev[i] + st.beta()[j] * (f1.S_hat[i] - prev[i])));
      const double e = double(st.beta()[j]) * (double(f1.S_hat[i]) - double(prev[i]));
      sq += e * e;
    }
  }
  CHECK(r1.beta_mean == doctest::Approx(m));
  CHECK(r1.update_norm == doctest::Approx(std::sqrt(sq)).epsilon(1e-6));
  rule.reset(st);
  CHECK(f1.run(rule, st, S).bypass);
  CHECK(S == f1.S_hat);
}

TEST_CASE_TEMPLATE("afg: G = α·β as one product per token", T, float, double) {
  const auto shape = afg_test::small_shape();
  const afg::AfgRule<T> rule{afg::NoveltyGate<T>(afg::FeatureSource::pose)};
  CHECK(rule.spec() == "afg-pose");
  auto st = rule.make_state(shape);
  std::vector<T> S(std::size_t(shape.tokens * shape.channels), T(0));
  Frame<T>(shape, 1).run(rule, st, S);
  const auto r = Frame<T>(shape, 2).run(rule, st, S);
  CHECK(r.alpha < 1.0);
  for (afg::Index j = 0; j < shape.tokens; ++j) CHECK(st.gate()[j] == st.alpha() * st.beta()[j]);
}

TEST_CASE("bad input throws an afg exception naming expected and got; S and the state stay untouched") {
  const auto shape = afg_test::small_shape();
  const auto rule = afg::make_rule<float>("afg-img");
  auto st = rule.make_state(shape);
  std::vector<float> S(std::size_t(shape.tokens * shape.channels), 0.0f);
  const Frame<float> f0(shape, 1), f1(shape, 2);
  f0.run(rule, st, S);
  const auto S0 = S;
  const auto frame0 = st.frame;
  const auto img0 = afg::member_state<afg::FeatureMemory<float>>(st).previous;
  const auto gate0 = st.gate_values;
  auto expect_untouched = [&] {
    CHECK(S == S0);
    CHECK(st.frame == frame0);
    CHECK(afg::member_state<afg::FeatureMemory<float>>(st).previous == img0);
    CHECK(st.gate_values == gate0);
  };
  auto observe_all = [&] {
    rule.begin_frame(st);
    for (afg::Index i = 0; i < shape.layers * shape.heads; ++i)
      rule.observe_attention(st, i / shape.heads, i % shape.heads,
                             afg_test::cmat(f1.q[std::size_t(i)], shape.tokens, shape.head_dim),
                             afg_test::cmat(f1.k[std::size_t(i)], shape.keys(), shape.head_dim));
  };
  // S of the wrong shape
  observe_all();
  try {
    rule.update(st, afg_test::mat(S, shape.channels, shape.tokens), f1.candidate(), f1.signals());
    FAIL("no throw");
  } catch (const afg::ShapeError& e) {
    CHECK(std::string(e.what()) == "afg: state S: expected a 6 x 5 matrix, got a 5 x 6 matrix");
  }
  expect_untouched();
  // NaN in Ŝ
  std::vector<float> bad = f1.S_hat;
  bad[7] = std::nanf("");
  try {
    rule.update(st, afg_test::mat(S, shape.tokens, shape.channels), afg_test::cmat(bad, shape.tokens, shape.channels),
                f1.signals());
    FAIL("no throw");
  } catch (const afg::NumericError& e) {
    CHECK(std::string(e.what()) == "afg: candidate state Ŝ: expected finite values, got nan at (1, 2)");
  }
  expect_untouched();
  // Inf in S
  std::vector<float> Sbad = S;
  Sbad[0] = std::numeric_limits<float>::infinity();
  CHECK_THROWS_AS(rule.update(st, afg_test::mat(Sbad, shape.tokens, shape.channels), f1.candidate(), f1.signals()),
                  afg::NumericError);
  // empty Ŝ, missing feature
  CHECK_THROWS_AS(rule.update(st, afg_test::mat(S, shape.tokens, shape.channels), afg::MatrixView<const float>(),
                              f1.signals()),
                  afg::ShapeError);
  auto sig = f1.signals();
  sig.image_feature = afg::VectorView<const float>();
  CHECK_THROWS_AS(rule.update(st, afg_test::mat(S, shape.tokens, shape.channels), f1.candidate(), sig),
                  afg::ShapeError);
  expect_untouched();
  // a state made for another rule that needs fewer signals
  auto small = afg::make_rule<float>("cut3r").make_state(shape);
  CHECK_THROWS_AS(rule.update(small, afg_test::mat(S, shape.tokens, shape.channels), f1.candidate(), f1.signals()),
                  afg::ShapeError);
  // the same frame now goes through
  rule.update(st, afg_test::mat(S, shape.tokens, shape.channels), f1.candidate(), f1.signals());
  CHECK(st.frame == 2);
  // shape fields a rule needs are checked by make_state
  afg::GateShape no_img = shape;
  no_img.image_feature_dim = 0;
  CHECK_THROWS_AS(rule.make_state(no_img), afg::ShapeError);
  // every field, used or not, must be a size: negative or past 2^31 - 1 (where products of two fields could wrap)
  afg::GateShape negative = shape;
  negative.pose_feature_dim = -3;
  try {
    (void)rule.make_state(negative);
    FAIL("no throw");
  } catch (const afg::ShapeError& e) {
    CHECK(std::string(e.what()) == "afg: GateShape::pose_feature_dim: expected a size in [0, 2147483647], got -3");
  }
  afg::GateShape huge = shape;
  huge.layers = afg::Index(1) << 32;
  huge.heads = afg::Index(1) << 32;  // layers x heads would wrap to 0 observations per frame
  try {
    (void)rule.make_state(huge);
    FAIL("no throw");
  } catch (const afg::ShapeError& e) {
    CHECK(std::string(e.what()) == "afg: GateShape::layers: expected a size in [0, 2147483647], got 4294967296");
  }
  huge.layers = afg::detail::kMaxGateSize + 1;  // the first size out of range
  huge.heads = 1;
  CHECK_THROWS_AS(rule.make_state(huge), afg::ShapeError);
}

TEST_CASE("one rule drives many streams; each stream's state is its own") {
  const auto shape = afg_test::small_shape();
  const auto rule = afg::make_rule<double>("and(img,pose)");
  auto a = rule.make_state(shape), b = rule.make_state(shape), a2 = rule.make_state(shape);
  std::vector<double> Sa(std::size_t(shape.tokens * shape.channels), 0.0), Sb = Sa, Sa2 = Sa;
  for (std::uint64_t t = 0; t < 4; ++t) {
    Frame<double>(shape, t).run(rule, a, Sa);
    Frame<double>(shape, 100 + t).run(rule, b, Sb);
  }
  for (std::uint64_t t = 0; t < 4; ++t) Frame<double>(shape, t).run(rule, a2, Sa2);
  CHECK(Sa == Sa2);
  CHECK(Sa != Sb);
}

TEST_CASE("update without begin_frame is a frame without observations") {
  afg::GateShape shape;
  shape.tokens = 2;
  shape.channels = 2;
  const afg::Cut3rRule<float> rule;
  auto st = rule.make_state(shape);
  std::vector<float> S{0, 0, 0, 0}, S_hat{1, 2, 3, 4};
  const auto r = rule.update(st, afg_test::mat(S, 2, 2), afg_test::cmat(S_hat, 2, 2), {});
  CHECK(!r.has_beta);
  CHECK(st.beta().size() == 0);
  CHECK(S == S_hat);
  CHECK(r.update_norm == doctest::Approx(std::sqrt(30.0)));
  CHECK(r.update_norm_per_token == doctest::Approx((std::sqrt(5.0) + 5.0) / 2));
}

TEST_CASE("update_elsewhere: G formed here, the update applied by the caller, frame by frame the same as update()") {
  const auto shape = afg_test::small_shape();
  for (const char* spec : {"cut3r", "ttt3r", "afg-pose", "afg-img:tau=0.5", "fixed:0.3", "or(img,pose)"}) {
    INFO(spec);
    const auto rule = afg::make_rule<double>(spec);
    auto here = rule.make_state(shape), there = rule.make_state(shape);
    std::vector<double> S1(std::size_t(shape.tokens * shape.channels), 0.25), S2 = S1;
    int applied = 0;
    for (std::uint64_t t = 0; t < 5; ++t) {
      if (t == 3) rule.reset(here), rule.reset(there);
      const Frame<double> fr(shape, 10 + t);
      const bool update = t != 2;  // frame 2 is read-only (G = 0)
      const auto a = fr.run(rule, here, S1, update);
      rule.begin_frame(there);
      for (afg::Index l = 0; l < shape.layers; ++l)
        for (afg::Index h = 0; h < shape.heads; ++h) {
          const auto i = std::size_t(l * shape.heads + h);
          rule.observe_attention(there, l, h, afg_test::cmat(fr.q[i], shape.tokens, shape.head_dim),
                                 afg_test::cmat(fr.k[i], shape.keys(), shape.head_dim));
        }
      const auto b = rule.update_elsewhere(there, fr.signals(update), [&](const double* G) {
        ++applied;
        return afg::CpuExecutor{}(afg_test::mat(S2, shape.tokens, shape.channels), fr.candidate(), G);
      });
      CHECK(S1 == S2);
      CHECK(a.bypass == b.bypass);
      CHECK(a.alpha == b.alpha);
      CHECK(a.gate_mean == b.gate_mean);
      CHECK(a.update_norm == b.update_norm);
      CHECK(here.gate_values == there.gate_values);
    }
    CHECK(applied == 5);
  }
  // a bad signal throws before apply is called; the state is as before
  const auto afg_pose = afg::make_rule<double>("afg-pose");
  auto st = afg_pose.make_state(shape);
  const Frame<double> fr(shape, 1);
  std::vector<double> S(std::size_t(shape.tokens * shape.channels), 0.0);
  fr.run(afg_pose, st, S);
  auto sig = fr.signals();
  std::vector<double> bad_pose(std::size_t(shape.pose_feature_dim), 0.5);
  bad_pose[1] = std::numeric_limits<double>::infinity();
  sig.pose_feature = afg_test::cvec(bad_pose);
  bool called = false;
  const auto frame_before = st.frame;
  CHECK_THROWS_AS(afg_pose.update_elsewhere(st, sig, [&](const double*) {
    called = true;
    return afg::UpdateNorms{};
  }),
                  afg::NumericError);
  CHECK_FALSE(called);
  CHECK(st.frame == frame_before);
  // rules that read Ŝ on the host refuse, naming the rule
  for (const char* spec : {"ttsa3r", "memix", "ttt3r+memix"}) {
    INFO(spec);
    const auto r = afg::make_rule<double>(spec);
    auto s2 = r.make_state(shape);
    CHECK(r.needs().candidate);
    try {
      r.update_elsewhere(s2, fr.signals(), [](const double*) { return afg::UpdateNorms{}; });
      FAIL("expected an afg::Error");
    } catch (const afg::Error& e) {
      CHECK(std::string(e.what()).find("reads the candidate state") != std::string::npos);
      CHECK(std::string(e.what()).find(r.spec()) != std::string::npos);
    }
    CHECK(s2.frame == 0);
  }
}
