// Tests of afg/gate/any_rule.hpp: each named spec builds the expected concrete rule, AnyRule behaves exactly like
// it, needs() per rule, copies share the rule.
#include <doctest/doctest.h>

#include "../common.hpp"

using afg_test::Frame;

TEST_CASE("named specs build concrete GateRule types (no virtual call below AnyRule)") {
  CHECK(afg::make_rule<float>("cut3r").target<afg::Cut3rRule<float>>() != nullptr);
  CHECK(afg::make_rule<float>("ttt3r").target<afg::Ttt3rRule<float>>() != nullptr);
  CHECK(afg::make_rule<float>("afg-pose").target<afg::AfgRule<float>>() != nullptr);
  CHECK(afg::make_rule<float>("fixed:0.3").target<afg::FixedRule<float>>() != nullptr);
  CHECK(afg::make_rule<double>("ttsa3r").target<afg::Ttsa3rRule<double>>() != nullptr);
  CHECK(afg::make_rule<double>("memix").target<afg::MemixRule<double>>() != nullptr);
  CHECK(afg::make_rule<double>("ttt3r+memix").target<afg::Ttt3rMemixRule<double>>() != nullptr);
  CHECK(afg::make_rule<float>("alpha-only:pose").target<afg::GateRule<afg::NoveltyGate<float>, afg::UnitBeta<float>>>());
  CHECK(afg::make_rule<float>("or(img,pose)")
            .target<afg::GateRule<afg::DynamicFusion<float>, afg::AttentionMeanGate<float>>>());
  CHECK(afg::make_rule<float>("cut3r").target<afg::Ttt3rRule<float>>() == nullptr);
  CHECK(afg::AnyRule<float>().spec() == "cut3r");
}

TEST_CASE("needs() per rule") {
  const auto n = [](const char* s) { return afg::make_rule<float>(s).needs(); };
  CHECK(!n("cut3r").attention);
  CHECK(n("ttt3r").attention);
  CHECK(n("afg-img").image_feature);
  CHECK(!n("afg-img").pose_feature);
  CHECK(n("afg-pose").pose_feature);
  CHECK(n("and(img,pose)").image_feature);
  CHECK(n("and(img,pose)").pose_feature);
  CHECK(!n("alpha-only:pose").attention);
  CHECK(n("memix").routing_query);
  CHECK(!n("memix").attention);
  CHECK(n("ttsa3r").attention_logits);
  CHECK(n("ttsa3r").patch_features);
  CHECK(n("ttsa3r").previous_candidate);
  CHECK(!n("fixed:0.5").image_feature);
}

TEST_CASE_TEMPLATE("AnyRule gives exactly the results of the concrete rule", T, float, double) {
  const auto shape = afg_test::small_shape();
  const afg::AnyRule<T> any = afg::make_rule<T>("afg-img:tau=0.5,T=0.7");
  afg::NoveltyParams p;
  p.tau = 0.5;
  p.temperature = 0.7;
  const afg::AfgRule<T> concrete(afg::NoveltyGate<T>(afg::FeatureSource::image, p));
  CHECK(concrete.spec() == any.spec());
  auto a = any.make_state(shape), b = concrete.make_state(shape);
  std::vector<T> Sa(std::size_t(shape.tokens * shape.channels), T(0)), Sb = Sa;
  for (std::uint64_t t = 0; t < 5; ++t) {
    const Frame<T> fr(shape, t % 3);
    const auto ra = fr.run(any, a, Sa), rb = fr.run(concrete, b, Sb);
    CHECK(ra.alpha == rb.alpha);
    CHECK(ra.update_norm == rb.update_norm);
    CHECK(Sa == Sb);
  }
  const afg::AnyRule<T> copy = any;  // shares the immutable rule
  CHECK(copy.spec() == any.spec());
}
