// Tests of afg/gate/ttsa.hpp: frame 0 full write, then G = T ⊙ Sp re-derived from the definitions; the previous
// candidate is kept at every frame; the logits path equals the q·kᵀ path; missing inputs throw.
#include <doctest/doctest.h>

#include "../common.hpp"

using afg_test::cmat;
using afg_test::Frame;

namespace {
using LD = long double;
LD sig(LD x) { return 1.0L / (1.0L + std::exp(-x)); }

/// G of TTSA3R at a non-bypass frame, from the definitions (long double).
template <class T>
std::vector<LD> ttsa_by_definition(const Frame<T>& prev, const Frame<T>& cur) {
  const auto& s = cur.shape;
  const afg::Index N = s.tokens, d = s.channels, P = s.patches, E = s.image_feature_dim, dh = s.head_dim;
  std::vector<LD> D(static_cast<std::size_t>(N));
  LD mean_d = 0;
  for (afg::Index j = 0; j < N; ++j) {
    LD a = 0;
    for (afg::Index c = 0; c < d; ++c) {
      const LD e = LD(cur.S_hat[std::size_t(j * d + c)]) - LD(prev.S_hat[std::size_t(j * d + c)]);
      a += e * e;
    }
    D[std::size_t(j)] = std::sqrt(a);
    mean_d += D[std::size_t(j)] / LD(N);
  }
  std::vector<LD> cp(static_cast<std::size_t>(P));
  for (afg::Index p = 0; p < P; ++p) {
    LD nf = 0, ng = 0, dot = 0;
    for (afg::Index e = 0; e < E; ++e) {
      const LD f = cur.f[std::size_t(p * E + e)], g = prev.f[std::size_t(p * E + e)];
      nf += f * f, ng += g * g, dot += f * g;
    }
    cp[std::size_t(p)] = 1 - dot / (std::sqrt(nf) * std::sqrt(ng));
  }
  std::vector<LD> G(static_cast<std::size_t>(N));
  for (afg::Index j = 0; j < N; ++j) {
    LD best = -1e30L;
    for (afg::Index p = 0; p < P; ++p) {
      LD m = 0;
      for (afg::Index i = 0; i < s.layers * s.heads; ++i) {
        LD dot = 0;
        for (afg::Index c = 0; c < dh; ++c)
          dot += LD(cur.q[std::size_t(i)][std::size_t(j * dh + c)]) * LD(cur.k[std::size_t(i)][std::size_t((1 + p) * dh + c)]);
        m += dot / std::sqrt(LD(dh)) / LD(s.layers * s.heads);
      }
      best = std::max(best, std::abs(m) * cp[std::size_t(p)]);
    }
    G[std::size_t(j)] = sig(D[std::size_t(j)] / mean_d - 1.5L) * sig(best);
  }
  return G;
}
}  // namespace

TEST_CASE_TEMPLATE("ttsa3r: full write at frame 0, then G = σ(D/mean D − 1.5) · σ(max_p |m|·c)", T, float, double) {
  afg::GateShape shape = afg_test::small_shape();
  shape.patches = 37;  // more than one 32-key tile and a ragged one
  shape.tokens = 9;    // 4-query tiles plus a ragged one
  const afg::Ttsa3rRule<T> rule;
  CHECK(rule.spec() == "ttsa3r");
  auto st = rule.make_state(shape);
  std::vector<T> S(std::size_t(shape.tokens * shape.channels), T(0));
  const Frame<T> f0(shape, 1), f1(shape, 2), f2(shape, 3);
  CHECK(f0.run(rule, st, S).bypass);
  CHECK(S == f0.S_hat);
  CHECK(afg::member_state<afg::TtsaState<T>>(st).observed == 0);  // no logits formed on a bypass frame
  f1.run(rule, st, S);
  const auto want1 = ttsa_by_definition(f0, f1);
  for (afg::Index j = 0; j < shape.tokens; ++j)
    CHECK(double(st.gate()[j]) == doctest::Approx(double(want1[std::size_t(j)])).epsilon(1e-5));
  // reset: full write, but the candidate is still remembered at the bypass frame
  rule.reset(st);
  f1.run(rule, st, S);
  CHECK(S == f1.S_hat);
  f2.run(rule, st, S);
  const auto want2 = ttsa_by_definition(f1, f2);
  for (afg::Index j = 0; j < shape.tokens; ++j)
    CHECK(double(st.gate()[j]) == doctest::Approx(double(want2[std::size_t(j)])).epsilon(1e-5));
}

TEST_CASE("ttsa3r through observe_logits equals q·kᵀ through observe_attention") {
  const auto shape = afg_test::small_shape();
  const afg::Ttsa3rRule<double> rule;
  auto a = rule.make_state(shape), b = rule.make_state(shape);
  std::vector<double> Sa(std::size_t(shape.tokens * shape.channels), 0.0), Sb = Sa;
  const Frame<double> f0(shape, 4), f1(shape, 5);
  f0.run(rule, a, Sa);
  f0.run(rule, b, Sb);
  f1.run(rule, a, Sa);
  rule.begin_frame(b);
  const afg::Index N = shape.tokens, K = shape.keys(), dh = shape.head_dim;
  for (afg::Index i = 0; i < shape.layers * shape.heads; ++i) {
    std::vector<double> logits(std::size_t(N * K));
    for (afg::Index j = 0; j < N; ++j)
      for (afg::Index k = 0; k < K; ++k) {
        double dot = 0;
        for (afg::Index c = 0; c < dh; ++c)
          dot += f1.q[std::size_t(i)][std::size_t(j * dh + c)] * f1.k[std::size_t(i)][std::size_t(k * dh + c)];
        logits[std::size_t(j * K + k)] = dot / std::sqrt(double(dh));
      }
    rule.observe_logits(b, i / shape.heads, i % shape.heads, cmat(logits, N, K));
  }
  rule.update(b, afg_test::mat(Sb, N, shape.channels), f1.candidate(), f1.signals());
  for (afg::Index j = 0; j < N; ++j) CHECK(a.gate()[j] == doctest::Approx(b.gate()[j]).epsilon(1e-12));
}

TEST_CASE("ttsa3r needs the patch features at every frame and all L x H observations from frame 1") {
  const auto shape = afg_test::small_shape();
  const auto rule = afg::make_rule<float>("ttsa3r");
  CHECK(rule.needs().attention_logits);
  CHECK(rule.needs().patch_features);
  CHECK(!rule.needs().attention);
  auto st = rule.make_state(shape);
  std::vector<float> S(std::size_t(shape.tokens * shape.channels), 0.0f);
  const Frame<float> f0(shape, 1);
  auto sig = f0.signals();
  sig.patch_features = afg::MatrixView<const float>();
  CHECK_THROWS_AS(rule.update(st, afg_test::mat(S, shape.tokens, shape.channels), f0.candidate(), sig),
                  afg::ShapeError);
  CHECK(!afg::member_state<afg::TtsaState<float>>(st).valid);
  f0.run(rule, st, S);
  rule.begin_frame(st);
  CHECK_THROWS_AS(rule.update(st, afg_test::mat(S, shape.tokens, shape.channels), f0.candidate(), f0.signals()),
                  afg::ShapeError);
  afg::GateShape no_patches = shape;
  no_patches.patches = 0;
  CHECK_THROWS_AS(rule.make_state(no_patches), afg::ShapeError);
}
