// Tests of afg/gate/attention_mean.hpp: the mean-key β equals the logits β, hand-computed β, the layer form,
// observation checks, and β accumulated for every rule.
#include <doctest/doctest.h>

#include <string>
#include <type_traits>

#include "../common.hpp"

using afg_test::cmat;
using afg_test::Frame;

namespace {
/// β from the full logits, the definition: σ(mean over (l, h, k) of ⟨q, k⟩/sqrt(dh)), in long double.
template <class T>
std::vector<long double> beta_by_definition(const Frame<T>& fr) {
  const auto& s = fr.shape;
  std::vector<long double> x(std::size_t(s.tokens), 0.0L);
  for (afg::Index i = 0; i < s.layers * s.heads; ++i)
    for (afg::Index j = 0; j < s.tokens; ++j)
      for (afg::Index k = 0; k < s.keys(); ++k) {
        long double dot = 0;
        for (afg::Index c = 0; c < s.head_dim; ++c)
          dot += (long double)fr.q[std::size_t(i)][std::size_t(j * s.head_dim + c)] *
                 (long double)fr.k[std::size_t(i)][std::size_t(k * s.head_dim + c)];
        x[std::size_t(j)] += dot / std::sqrt((long double)s.head_dim);
      }
  for (auto& v : x) v = 1.0L / (1.0L + std::exp(-v / (long double)(s.layers * s.heads * s.keys())));
  return x;
}

/// Layer l's per-head matrices [rows x dh] side by side: [rows x H·dh], head h in columns h·dh .. (h+1)·dh.
template <class T>
std::vector<T> fused_heads(const std::vector<std::vector<T>>& per_head, afg::Index l, const afg::GateShape& s,
                           afg::Index rows) {
  const afg::Index H = s.heads, dh = s.head_dim;
  std::vector<T> out(std::size_t(rows * H * dh));
  for (afg::Index h = 0; h < H; ++h)
    for (afg::Index j = 0; j < rows; ++j)
      for (afg::Index c = 0; c < dh; ++c)
        out[std::size_t(j * H * dh + h * dh + c)] = per_head[std::size_t(l * H + h)][std::size_t(j * dh + c)];
  return out;
}
}  // namespace

TEST_CASE_TEMPLATE("mean-key β equals logits β to 1e-6 relative, and the definition", T, float, double) {
  afg::GateShape shape = afg_test::small_shape();
  shape.patches = 40;
  shape.head_dim = 48;
  const afg::Ttt3rRule<T> rule;
  const Frame<T> fr(shape, 3);
  auto a = rule.make_state(shape), b = rule.make_state(shape);
  rule.begin_frame(a);
  rule.begin_frame(b);
  for (afg::Index l = 0; l < shape.layers; ++l)
    for (afg::Index h = 0; h < shape.heads; ++h) {
      const auto i = std::size_t(l * shape.heads + h);
      rule.observe_attention(a, l, h, cmat(fr.q[i], shape.tokens, shape.head_dim),
                             cmat(fr.k[i], shape.keys(), shape.head_dim));
      std::vector<T> logits(std::size_t(shape.tokens * shape.keys()));
      for (afg::Index j = 0; j < shape.tokens; ++j)
        for (afg::Index k = 0; k < shape.keys(); ++k) {
          T dot = 0;
          for (afg::Index c = 0; c < shape.head_dim; ++c)
            dot += fr.q[i][std::size_t(j * shape.head_dim + c)] * fr.k[i][std::size_t(k * shape.head_dim + c)];
          logits[std::size_t(j * shape.keys() + k)] = dot / std::sqrt(T(shape.head_dim));
        }
      rule.observe_logits(b, l, h, cmat(logits, shape.tokens, shape.keys()));
    }
  std::vector<T> Sa(std::size_t(shape.tokens * shape.channels), T(0)), Sb = Sa;
  rule.update(a, afg_test::mat(Sa, shape.tokens, shape.channels), fr.candidate(), fr.signals());
  rule.update(b, afg_test::mat(Sb, shape.tokens, shape.channels), fr.candidate(), fr.signals());
  const auto want = beta_by_definition(fr);
  for (afg::Index j = 0; j < shape.tokens; ++j) {
    CHECK(double(a.beta()[j]) == doctest::Approx(double(b.beta()[j])).epsilon(1e-6));
    CHECK(double(a.beta()[j]) == doctest::Approx(double(want[std::size_t(j)])).epsilon(1e-6));
  }
}

TEST_CASE("β by hand: one layer, one head, dh = 4") {
  afg::GateShape s;
  s.tokens = 2;
  s.channels = 1;
  s.layers = 1;
  s.heads = 1;
  s.head_dim = 4;
  s.patches = 1;
  const std::vector<float> q{1, 0, 0, 0, 0, 2, 0, 0}, k{2, 2, 0, 0, 4, 0, 0, 0};  // k̄ = (3, 1, 0, 0)
  const afg::Ttt3rRule<float> rule;
  auto st = rule.make_state(s);
  rule.begin_frame(st);
  rule.observe_attention(st, 0, 0, cmat(q, 2, 4), cmat(k, 2, 4));
  std::vector<float> S{0, 0}, S_hat{1, 1};
  rule.update(st, afg_test::mat(S, 2, 1), cmat(S_hat, 2, 1), {});
  // mean logits: ⟨q_0, k̄⟩/2 = 1.5, ⟨q_1, k̄⟩/2 = 1
  CHECK(st.beta()[0] == doctest::Approx(1 / (1 + std::exp(-1.5))));
  CHECK(st.beta()[1] == doctest::Approx(1 / (1 + std::exp(-1.0))));
  CHECK(st.gate()[0] == 1.0f);  // frame 0: full write
  CHECK(S == S_hat);
}

TEST_CASE_TEMPLATE("the layer form (fused heads) equals the per-head form; serial and threaded agree bitwise", T, float,
                   double) {
  auto wide = afg_test::small_shape();  // C = 48 columns, 37 rows: the 4-row and 16-column blocks and their tails
  wide.tokens = 37;
  wide.heads = 4;
  wide.head_dim = 12;
  wide.patches = 9;
  for (const afg::GateShape& shape : {afg_test::small_shape(), wide}) {
  const afg::Ttt3rRule<T> rule;
  const Frame<T> fr(shape, 8);
  const afg::Index H = shape.heads, dh = shape.head_dim, N = shape.tokens, K = shape.keys();
  auto per_head = rule.make_state(shape), serial = rule.make_state(shape), threaded = rule.make_state(shape);
  for (auto* st : {&per_head, &serial, &threaded}) rule.begin_frame(*st);
  for (afg::Index l = 0; l < shape.layers; ++l) {
    const auto qf = fused_heads(fr.q, l, shape, N), kf = fused_heads(fr.k, l, shape, K);
    for (afg::Index h = 0; h < H; ++h) {
      const auto i = std::size_t(l * H + h);
      rule.observe_attention(per_head, l, h, cmat(fr.q[i], N, dh), cmat(fr.k[i], K, dh));
    }
    afg::CpuExecutor one, two;
    one.parallel_threshold = afg::Index(1) << 40;
    two.threads = 2;
    two.parallel_threshold = 0;
    rule.observe_attention_layer(serial, l, cmat(qf, N, H * dh), cmat(kf, K, H * dh), one);
    rule.observe_attention_layer(threaded, l, cmat(qf, N, H * dh), cmat(kf, K, H * dh), two);
  }
  // Σ_h ⟨q_h, k̄_h⟩ with the products and lane sums in T (the per-head form: in double): equal to T rounding
  const double eps = std::is_same_v<T, float> ? 2e-6 : 1e-12;
  for (afg::Index j = 0; j < N; ++j) {
    const double x = afg::member_state<afg::AttentionAccumulator<T>>(per_head).logit_mean_sum[std::size_t(j)];
    CHECK(afg::member_state<afg::AttentionAccumulator<T>>(serial).logit_mean_sum[std::size_t(j)] == doctest::Approx(x).epsilon(eps));
  }
  CHECK(afg::member_state<afg::AttentionAccumulator<T>>(serial).logit_mean_sum == afg::member_state<afg::AttentionAccumulator<T>>(threaded).logit_mean_sum);
  CHECK(afg::member_state<afg::AttentionAccumulator<T>>(serial).observed == shape.layers * H);
  CHECK(afg::member_state<afg::AttentionAccumulator<T>>(threaded).observed == shape.layers * H);
  }
}

TEST_CASE("observations are checked: frame started, range, once each, shapes, keys, finiteness, completeness") {
  const auto shape = afg_test::small_shape();
  const afg::Ttt3rRule<float> rule;
  const Frame<float> fr(shape, 1);
  auto st = rule.make_state(shape);
  const auto q = cmat(fr.q[0], shape.tokens, shape.head_dim);
  const auto k = cmat(fr.k[0], shape.keys(), shape.head_dim);
  CHECK_THROWS_AS(rule.observe_attention(st, 0, 0, q, k), afg::Error);  // no begin_frame
  rule.begin_frame(st);
  CHECK_THROWS_AS(rule.observe_attention(st, 2, 0, q, k), afg::ShapeError);
  CHECK_THROWS_AS(rule.observe_attention(st, 0, 3, q, k), afg::ShapeError);
  CHECK_THROWS_AS(rule.observe_attention(st, 0, 0, k, k), afg::ShapeError);
  CHECK_THROWS_AS(rule.observe_attention(st, 0, 0, q, k.middle_rows(0, 5)), afg::ShapeError);
  CHECK_THROWS_AS(rule.observe_attention(st, 0, 0, q, afg::MatrixView<const float>()), afg::ShapeError);
  std::vector<float> bad = fr.q[0];
  bad[5] = std::nanf("");
  CHECK_THROWS_AS(rule.observe_attention(st, 0, 0, cmat(bad, shape.tokens, shape.head_dim), k), afg::NumericError);
  std::vector<float> badk = fr.k[0];
  badk[0] = std::numeric_limits<float>::infinity();
  CHECK_THROWS_AS(rule.observe_attention(st, 0, 0, q, cmat(badk, shape.keys(), shape.head_dim)), afg::NumericError);
  CHECK(afg::member_state<afg::AttentionAccumulator<float>>(st).observed == 0);  // nothing accumulated by the failed calls
  rule.observe_attention(st, 0, 0, q, k);
  CHECK_THROWS_AS(rule.observe_attention(st, 0, 0, q, k), afg::ShapeError);  // twice
  // frame 0 bypasses β, so an incomplete frame 0 is fine; frame 1 needs all L x H
  std::vector<float> S(std::size_t(shape.tokens * shape.channels), 0.0f);
  rule.update(st, afg_test::mat(S, shape.tokens, shape.channels), fr.candidate(), fr.signals());
  rule.begin_frame(st);
  rule.observe_attention(st, 0, 0, q, k);
  const auto before = S;
  try {
    rule.update(st, afg_test::mat(S, shape.tokens, shape.channels), fr.candidate(), fr.signals());
    FAIL("no throw");
  } catch (const afg::ShapeError& e) {
    CHECK(std::string(e.what()) ==
          "afg: attention-mean β: expected observations of all L x H = 6 (layer, head) pairs this frame, got 1");
  }
  CHECK(S == before);
  CHECK(st.frame == 1);
}

TEST_CASE("β is accumulated and exposed for every rule, also those that do not apply it") {
  const auto shape = afg_test::small_shape();
  const Frame<float> f0(shape, 2), f1(shape, 3);
  const afg::Ttt3rRule<float> ttt;
  auto ref = ttt.make_state(shape);
  std::vector<float> Sref(std::size_t(shape.tokens * shape.channels), 0.0f);
  f0.run(ttt, ref, Sref);
  f1.run(ttt, ref, Sref);
  for (const char* spec : {"cut3r", "afg-img", "alpha-only:pose", "memix", "ttsa3r", "and(img,pose)"}) {
    CAPTURE(spec);
    const auto rule = afg::make_rule<float>(spec);
    auto st = rule.make_state(shape);
    std::vector<float> S(Sref.size(), 0.0f);
    f0.run(rule, st, S);
    const auto rep = f1.run(rule, st, S);
    REQUIRE(rep.has_beta);
    for (afg::Index j = 0; j < shape.tokens; ++j) CHECK(st.beta()[j] == ref.beta()[j]);
  }
}

TEST_CASE_TEMPLATE("sums observed elsewhere (observe_attention_sums) give the definition's β; bad sums throw",
                   T, float, double) {
  const afg::GateShape shape = afg_test::small_shape();
  const afg::AnyRule<T> rule = afg::make_rule<T>("ttt3r");
  const Frame<T> fr(shape, 9);
  const afg::Index H = shape.heads, dh = shape.head_dim, N = shape.tokens, K = shape.keys(), L = shape.layers;
  auto layer = rule.make_state(shape), summed = rule.make_state(shape);
  rule.begin_frame(layer);
  rule.begin_frame(summed);
  // what a device accumulates: x_j = Σ_{l,h} mean_k ⟨q_j, k_k⟩ / sqrt(dh), here a plain double loop over the heads
  std::vector<double> x(std::size_t(N), 0.0);
  for (afg::Index l = 0; l < L; ++l) {
    const auto qf = fused_heads(fr.q, l, shape, N), kf = fused_heads(fr.k, l, shape, K);
    rule.observe_attention_layer(layer, l, cmat(qf, N, H * dh), cmat(kf, K, H * dh));
    for (afg::Index h = 0; h < H; ++h)
      for (afg::Index j = 0; j < N; ++j) {
        double acc = 0;
        for (afg::Index k = 0; k < K; ++k)
          for (afg::Index c = 0; c < dh; ++c)
            acc += double(fr.q[std::size_t(l * H + h)][std::size_t(j * dh + c)]) *
                   double(fr.k[std::size_t(l * H + h)][std::size_t(k * dh + c)]);
        x[std::size_t(j)] += acc / double(K) / std::sqrt(double(dh));
      }
  }
  const double tol = std::is_same_v<T, float> ? 2e-6 : 1e-13;  // the layer form rounds mean keys and dots to T
  const afg::VectorView<const double> xv(x.data(), N);
  // bad sums first: nothing is accumulated by a call that throws
  std::vector<double> bad = x;
  bad[3] = std::numeric_limits<double>::quiet_NaN();
  CHECK_THROWS_AS(rule.observe_attention_sums(summed, 0, L, afg::VectorView<const double>(bad.data(), N), K),
                  afg::NumericError);
  CHECK_THROWS_AS(rule.observe_attention_sums(summed, 0, L, afg::VectorView<const double>(x.data(), N - 1), K),
                  afg::ShapeError);
  CHECK_THROWS_AS(rule.observe_attention_sums(summed, 0, L + 1, xv, K), afg::ShapeError);  // layer L does not exist
  CHECK_THROWS_AS(rule.observe_attention_sums(summed, 0, 0, xv, K), afg::ShapeError);
  CHECK_THROWS_AS(rule.observe_attention_sums(summed, 0, L, xv, K + 1), afg::ShapeError);  // K = 1 + P
  CHECK(afg::member_state<afg::AttentionAccumulator<T>>(summed).observed == 0);
  CHECK(std::all_of(afg::member_state<afg::AttentionAccumulator<T>>(summed).logit_mean_sum.begin(), afg::member_state<afg::AttentionAccumulator<T>>(summed).logit_mean_sum.end(),
                    [](double v) { return v == 0.0; }));
  rule.observe_attention_sums(summed, 0, L, xv, K);
  const auto& summed_acc = afg::member_state<afg::AttentionAccumulator<T>>(summed);
  const auto& layer_acc = afg::member_state<afg::AttentionAccumulator<T>>(layer);
  CHECK(summed_acc.observed == L * H);
  for (afg::Index j = 0; j < N; ++j)
    CHECK(summed_acc.logit_mean_sum[std::size_t(j)] ==
          doctest::Approx(layer_acc.logit_mean_sum[std::size_t(j)]).epsilon(tol).scale(1.0));
  CHECK_THROWS_AS(rule.observe_attention_sums(summed, 0, 1, xv, K), afg::ShapeError);  // layer 0 a second time
  // the frame completes like the layer form's: same β, same state
  std::vector<T> S1(std::size_t(N * shape.channels), T(0.5)), S2 = S1, Sh(S1.size(), T(-1));
  afg::FrameSignals<T> sig;
  rule.update(layer, afg::MatrixView<T>(S1.data(), N, shape.channels), cmat(Sh, N, shape.channels), sig);
  rule.update(summed, afg::MatrixView<T>(S2.data(), N, shape.channels), cmat(Sh, N, shape.channels), sig);
  for (std::size_t i = 0; i < S1.size(); ++i) CHECK(double(S2[i]) == doctest::Approx(double(S1[i])).epsilon(tol));
  for (afg::Index j = 0; j < N; ++j) {  // β_j = σ(x_j / (L·H)), the definition
    const double b = 1.0 / (1.0 + std::exp(-x[std::size_t(j)] / double(L * H)));
    CHECK(double(summed.beta_values[std::size_t(j)]) == doctest::Approx(b).epsilon(tol));
    CHECK(double(layer.beta_values[std::size_t(j)]) == doctest::Approx(b).epsilon(tol));
  }
  // a rule that forms the logits itself (TTSA3R) refuses sums, saying so
  const afg::AnyRule<T> ttsa = afg::make_rule<T>("ttsa3r");
  auto st = ttsa.make_state(shape);
  ttsa.begin_frame(st);
  try {
    ttsa.observe_attention_sums(st, 0, L, xv, K);
    FAIL("expected an afg::Error");
  } catch (const afg::Error& e) {
    CHECK(std::string(e.what()).find("reads the attention's q and k itself") != std::string::npos);
  }
}
