// The rules on the golden numbers: signals and gates recorded from the unmodified PyTorch code (float32) on
// ../shared/golden/golden_linear, written down in golden_values.hpp (no file access needed).
//   - α of afg-img:tau=0.2,T=0.1,norm=l2,floor=0.15, afg-pose, afg-pose:tau=1.5,T=0.5, and/or/weighted(img,pose)
//     from the recorded g_t and p_t;
//   - TTT3R's β from the recorded state cross-attention logits (4 layers x 2 heads x 16 tokens x 16 keys);
//   - the whole afg-img-l2 run: G = α·β and S_t = S_{t-1} + G ⊙ (Ŝ_t − S_{t-1}) against the recorded state_after.
#include <doctest/doctest.h>

#include "../common.hpp"
#include "golden_values.hpp"

namespace {
constexpr int kFrames = 8, kN = 16, kD = 16, kE = 32, kP = 16;

/// α per frame of an alpha-only rule fed the recorded g_t and p_t.
std::vector<float> run_alpha(const char* spec, const float* pose) {
  const auto rule = afg::make_rule<float>(spec);
  afg::GateShape shape;
  shape.tokens = kN;
  shape.channels = kD;
  shape.image_feature_dim = kE;
  shape.pose_feature_dim = kP;
  auto st = rule.make_state(shape);
  std::vector<float> S(kN * kD, 0.0f), S_hat(kN * kD, 1.0f);
  std::vector<float> out;
  for (int t = 0; t < kFrames; ++t) {
    afg::FrameSignals<float> sig;
    sig.image_feature = afg::host_vector(golden::kG + t * kE, kE);
    sig.pose_feature = afg::host_vector(pose + t * kP, kP);
    out.push_back(float(rule.update(st, afg_test::mat(S, kN, kD), afg_test::cmat(S_hat, kN, kD), sig).alpha));
  }
  return out;
}

void check_alpha(const char* spec, const float* pose, const float* want) {
  CAPTURE(spec);
  const auto a = run_alpha(spec, pose);
  for (int t = 0; t < kFrames; ++t) {
    CAPTURE(t);
    CHECK(std::abs(a[std::size_t(t)] - want[t]) <= 1e-6f);
  }
}
}  // namespace

TEST_CASE("golden α: novelty (raw, l2 + floor, temperature) and the three fusions") {
  check_alpha("alpha-only:img:tau=0.2,T=0.1,norm=l2,floor=0.15", golden::kPoseP, golden::kL2Alpha);
  check_alpha("alpha-only:pose", golden::kPoseP, golden::kPoseAlpha);
  check_alpha("alpha-only:pose:tau=1.5,T=0.5", golden::kPose15P, golden::kPose15Alpha);
  check_alpha("alpha-only:and(img,pose)", golden::kAndP, golden::kAndAlpha);
  check_alpha("alpha-only:or(img,pose)", golden::kOrP, golden::kOrAlpha);
  check_alpha("alpha-only:weighted(img,pose)", golden::kWeightedP, golden::kWeightedAlpha);
  // the floor binds exactly at the duplicate frames 4 and 5: float32(0.15)
  const auto a = run_alpha("alpha-only:img:tau=0.2,T=0.1,norm=l2,floor=0.15", golden::kPoseP);
  CHECK(a[4] == 0.15f);
  CHECK(a[5] == 0.15f);
}

TEST_CASE("golden β: TTT3R's attention-mean from the recorded logits (pose key included)") {
  const auto rule = afg::make_rule<float>("ttt3r");
  afg::GateShape shape;
  shape.tokens = kN;
  shape.channels = kD;
  shape.layers = 4;
  shape.heads = 2;
  shape.head_dim = 8;
  shape.patches = 15;
  auto st = rule.make_state(shape);
  rule.begin_frame(st);
  for (int l = 0; l < 4; ++l)
    for (int h = 0; h < 2; ++h)
      rule.observe_logits(st, l, h, afg::host_matrix(golden::kTtt3rLogits1 + (l * 2 + h) * kN * kN, kN, kN));
  std::vector<float> S(kN * kD, 0.0f), S_hat(kN * kD, 1.0f);
  rule.update(st, afg_test::mat(S, kN, kD), afg_test::cmat(S_hat, kN, kD), {});
  for (int j = 0; j < kN; ++j) CHECK(st.beta()[j] == doctest::Approx(golden::kTtt3rBeta1[j]).epsilon(1e-6));
}

TEST_CASE("golden run: afg-img:tau=0.2,T=0.1,norm=l2,floor=0.15, G = α·β and the recorded state_after") {
  const auto rule = afg::make_rule<float>("afg-img:tau=0.2,T=0.1,norm=l2,floor=0.15");
  afg::GateShape shape;
  shape.tokens = kN;
  shape.channels = kD;
  shape.image_feature_dim = kE;
  shape.layers = 1;
  shape.heads = 1;
  shape.head_dim = 1;
  auto st = rule.make_state(shape);
  std::vector<float> S(golden::kL2Init, golden::kL2Init + kN * kD);
  for (int t = 0; t < kFrames; ++t) {
    CAPTURE(t);
    // feed the recorded β through the logits form: one key per token with logit σ⁻¹(β)
    std::vector<float> logit(kN);
    for (int j = 0; j < kN; ++j) {
      const double b = golden::kL2Beta[t * kN + j];
      logit[std::size_t(j)] = float(std::log(b / (1 - b)));
    }
    rule.begin_frame(st);
    rule.observe_logits(st, 0, 0, afg_test::cmat(logit, kN, 1));
    afg::FrameSignals<float> sig;
    sig.image_feature = afg::host_vector(golden::kG + t * kE, kE);
    const auto rep = rule.update(st, afg_test::mat(S, kN, kD), afg::host_matrix(golden::kL2StateNew + t * kN * kD, kN, kD), sig);
    CHECK(std::abs(rep.alpha - golden::kL2Alpha[t]) <= 1e-6);
    for (int j = 0; j < kN; ++j) CHECK(std::abs(st.gate()[j] - golden::kL2Gate[t * kN + j]) <= 1e-6f);
    for (int i = 0; i < kN * kD; ++i) CHECK(std::abs(S[std::size_t(i)] - golden::kL2StateAfter[t * kN * kD + i]) <= 2e-6f);
    // continue from the recorded state so errors do not compound
    std::copy(golden::kL2StateAfter + t * kN * kD, golden::kL2StateAfter + (t + 1) * kN * kD, S.begin());
  }
}
