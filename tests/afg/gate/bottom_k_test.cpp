// Tests of afg/gate/bottom_k.hpp: torch.chunk chunking (N not divisible by P_m), the k lowest chunks written,
// the rest kept exactly, no bypass at frame 0, ttt3r+memix's β from frame 1.
#include <doctest/doctest.h>

#include "../common.hpp"

using afg_test::cmat;

TEST_CASE("chunking follows torch.chunk: size ⌈N/min(P,N)⌉, possibly fewer chunks") {
  afg::Index count = 0, size = 0;
  afg::BottomKMask<float>::chunking(10, 4, count, size);
  CHECK(size == 3);
  CHECK(count == 4);  // 3 + 3 + 3 + 1
  afg::BottomKMask<float>::chunking(10, 6, count, size);
  CHECK(size == 2);
  CHECK(count == 5);  // fewer chunks than P_m
  afg::BottomKMask<float>::chunking(768, 768, count, size);
  CHECK(size == 1);
  CHECK(count == 768);
  afg::BottomKMask<float>::chunking(16, 768, count, size);
  CHECK(size == 1);
  CHECK(count == 16);
}

TEST_CASE_TEMPLATE("the k lowest-scoring chunks are written, by hand (N = 10, P_m = 4, k = 2)", T, float, double) {
  // Ŝ_j = (r_j, 0) with x̄ = (1, 0): r_j = Ŝ_j0. Chunks {0,1,2} {3,4,5} {6,7,8} {9}.
  const std::vector<T> r{5, 5, 5, -1, 0, 1, 2, 2, 2, -3};  // chunk means 5, 0, 2, -3: lowest two = chunks 3, 1
  std::vector<T> S_hat(20, T(0));
  for (int j = 0; j < 10; ++j) S_hat[std::size_t(2 * j)] = r[std::size_t(j)], S_hat[std::size_t(2 * j + 1)] = T(7);
  const std::vector<T> x{1, 0};
  const afg::BottomKMask<T> m(afg::BottomKParams{4, 2});
  std::vector<double> score(10);
  std::vector<T> mask(10);
  m.mask(cmat(S_hat, 10, 2), afg_test::cvec(x), score.data(), mask.data());
  CHECK(mask == std::vector<T>{0, 0, 0, 1, 1, 1, 0, 0, 0, 1});
  CHECK(score[9] == -3.0);

  // the rule: memix writes the selected rows at frame 0 already and keeps the others bitwise
  const afg::MemixRule<T> rule(afg::UnitAlpha<T>{}, afg::UnitBeta<T>{}, m);
  CHECK(rule.spec() == "memix:patches=4,k=2");
  afg::GateShape shape;
  shape.tokens = 10;
  shape.channels = 2;
  auto st = rule.make_state(shape);
  std::vector<T> S = afg_test::noise_as<T>(20, 4);
  const auto before = S;
  afg::FrameSignals<T> sig;
  sig.routing_query = afg_test::cvec(x);
  const auto rep = rule.update(st, afg_test::mat(S, 10, 2), cmat(S_hat, 10, 2), sig);
  CHECK(rep.bypass);
  for (int j = 0; j < 10; ++j)
    for (int c = 0; c < 2; ++c) {
      const auto i = std::size_t(2 * j + c);
      CHECK(S[i] == (mask[std::size_t(j)] == T(1) ? S_hat[i] : before[i]));
    }
  // after a reset: still no bypass of M
  rule.reset(st);
  std::vector<T> S2 = before;
  rule.update(st, afg_test::mat(S2, 10, 2), cmat(S_hat, 10, 2), sig);
  CHECK(S2 == S);
}

TEST_CASE("k >= the number of chunks, or a single chunk, writes every token") {
  std::vector<float> S_hat = afg_test::noise_as<float>(20, 1), x{1, 1};
  std::vector<double> score(10);
  std::vector<float> mask(10);
  for (const afg::BottomKParams p : {afg::BottomKParams{4, 4}, afg::BottomKParams{6, 5}, afg::BottomKParams{1, 1},
                                     afg::BottomKParams{768, 708}}) {
    afg::BottomKMask<float>(p).mask(cmat(S_hat, 10, 2), afg_test::cvec(x), score.data(), mask.data());
    CHECK(mask == std::vector<float>(10, 1.0f));
  }
  afg::BottomKMask<float>(afg::BottomKParams{6, 4}).mask(cmat(S_hat, 10, 2), afg_test::cvec(x), score.data(),
                                                          mask.data());
  float written = 0;
  for (float v : mask) written += v;
  CHECK(written == 8.0f);  // 4 of the 5 chunks of 2
  CHECK_THROWS_AS(afg::BottomKMask<float>(afg::BottomKParams{0, 1}), afg::NumericError);
  CHECK_THROWS_AS(afg::BottomKMask<float>(afg::BottomKParams{4, 0}), afg::NumericError);
}

TEST_CASE("ttt3r+memix: G = M at frame 0, G = M·β from frame 1 on") {
  const auto shape = afg_test::small_shape();  // N = 6
  const auto rule = afg::make_rule<float>("ttt3r+memix:patches=3,k=2");
  CHECK(rule.needs().routing_query);
  CHECK(rule.needs().attention);
  auto st = rule.make_state(shape);
  std::vector<float> S(std::size_t(shape.tokens * shape.channels), 0.0f);
  const afg_test::Frame<float> f0(shape, 1), f1(shape, 2);
  // M by hand: r = Ŝ·x̄, chunks {0,1} {2,3} {4,5}; the two lowest chunk means are written
  auto mask_of = [](const afg_test::Frame<float>& f) {
    double c[3] = {0, 0, 0};
    for (int j = 0; j < 6; ++j)
      for (int i = 0; i < 5; ++i) c[j / 2] += double(f.S_hat[std::size_t(5 * j + i)]) * double(f.x[std::size_t(i)]);
    const int high = c[0] >= c[1] && c[0] >= c[2] ? 0 : c[1] >= c[2] ? 1 : 2;
    std::vector<float> m(6, 1.0f);
    m[std::size_t(2 * high)] = m[std::size_t(2 * high + 1)] = 0.0f;
    return m;
  };
  const std::vector<float> m0 = mask_of(f0), m1 = mask_of(f1);
  f0.run(rule, st, S);
  for (int j = 0; j < 6; ++j) CHECK(st.gate()[j] == m0[std::size_t(j)]);
  f1.run(rule, st, S);
  for (int j = 0; j < 6; ++j) CHECK(st.gate()[j] == m1[std::size_t(j)] * st.beta()[j]);
  afg::FrameSignals<float> sig = f1.signals();
  sig.routing_query = afg::VectorView<const float>();
  rule.begin_frame(st);
  CHECK_THROWS_AS(rule.update(st, afg_test::mat(S, 6, 5), f1.candidate(), sig), afg::ShapeError);
}
