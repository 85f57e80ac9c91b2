// Every rule and option of docs/gate-rules.md, built from its spec string by make_rule and run over a stream with
// read-only frames, duplicate frames, a reset and a zero patch feature, against a plain double-precision
// implementation of the document written here (it shares no code with the library, so an expectation can never
// be produced by the code under test). Plus hand-computed values and MeMix's chunking corner cases.
//
//   S_t = S_{t-1} + G_t ⊙ (Ŝ_t − S_{t-1}),  G_t = u_t · α_t · β_t ⊙ M_t   (bypass: α·β := 1; memix: M every frame)
#include <doctest/doctest.h>

#include <cmath>
#include <numeric>
#include <string>
#include <vector>

#include "../common.hpp"

using afg_test::Frame;

namespace {

double sig(double x) { return 1.0 / (1.0 + std::exp(-x)); }
double norm(const std::vector<double>& a) {
  double s = 0;
  for (double x : a) s += x * x;
  return std::sqrt(s);
}

// ---- the reference rule, written from docs/gate-rules.md ----
struct RefGate {
  enum Kind { unit, fixed, img, pose, max, product, weighted } kind = unit;
  double c = 1, tau = 1, T = 1, floor = 0;
  int norm = 0;  // 0 raw, 1 l2, 2 relative
  std::vector<RefGate> m;
  std::vector<double> w;
};
RefGate fixed(double c) {
  RefGate g;
  g.kind = RefGate::fixed;
  g.c = c;
  return g;
}
RefGate nov(RefGate::Kind src, double tau = 1, double T = 1, double floor = 0, int n = 0) {
  RefGate g;
  g.kind = src;
  g.tau = tau;
  g.T = T;
  g.floor = floor;
  g.norm = n;
  return g;
}
RefGate fuse(RefGate::Kind k, std::vector<RefGate> m, std::vector<double> w = {}) {
  RefGate g;
  g.kind = k;
  g.m = std::move(m);
  g.w = std::move(w);
  return g;
}

struct RefRule {
  RefGate alpha;
  enum Beta { unit, attention, ttsa } beta = unit;
  bool memix = false;
  int patches = 768, k = 708;
};

struct RefStream {
  std::vector<double> S;
  bool fresh = true;
  std::vector<double> g_prev, p_prev, shat_prev, f_prev;  // empty: none yet
};

double novelty(const RefGate& g, const std::vector<double>& f, const std::vector<double>& prev) {
  std::vector<double> d(f.size());
  if (g.norm == 1) {
    const double a = norm(f), b = norm(prev);
    for (std::size_t i = 0; i < f.size(); ++i) d[i] = f[i] / a - prev[i] / b;
  } else {
    for (std::size_t i = 0; i < f.size(); ++i) d[i] = f[i] - prev[i];
  }
  return g.norm == 2 ? norm(d) / norm(prev) : norm(d);
}

double ref_alpha(const RefGate& g, const Frame<double>& fr, const RefStream& s) {
  switch (g.kind) {
    case RefGate::unit: return 1;
    case RefGate::fixed: return g.c;
    case RefGate::img:
    case RefGate::pose: {
      const auto& prev = g.kind == RefGate::img ? s.g_prev : s.p_prev;
      if (prev.empty()) return 1;
      const double a = sig((novelty(g, g.kind == RefGate::img ? fr.g : fr.p, prev) - g.tau) / g.T);
      return std::max(a, g.floor);
    }
    default: break;
  }
  std::vector<double> a;
  for (const auto& m : g.m) a.push_back(ref_alpha(m, fr, s));
  if (g.kind == RefGate::max) return *std::max_element(a.begin(), a.end());
  if (g.kind == RefGate::product) return std::accumulate(a.begin(), a.end(), 1.0, std::multiplies<>());
  double num = 0, den = 0;
  for (std::size_t i = 0; i < a.size(); ++i) {
    const double wi = g.w.empty() ? a[i] : g.w[i];
    num += wi * a[i];
    den += wi;
  }
  return den > 0 ? num / den : 0;
}

/// β of attention-mean: σ(mean over (l, h, k) of ⟨q_j, k_k⟩ / sqrt(dh)), pose key included.
std::vector<double> ref_attention_beta(const Frame<double>& fr) {
  const auto& s = fr.shape;
  std::vector<double> b(std::size_t(s.tokens), 0.0);
  for (afg::Index j = 0; j < s.tokens; ++j) {
    double acc = 0;
    for (std::size_t i = 0; i < fr.q.size(); ++i)
      for (afg::Index k = 0; k < s.keys(); ++k) {
        double dot = 0;
        for (afg::Index c = 0; c < s.head_dim; ++c)
          dot += fr.q[i][std::size_t(j * s.head_dim + c)] * fr.k[i][std::size_t(k * s.head_dim + c)];
        acc += dot / std::sqrt(double(s.head_dim));
      }
    b[std::size_t(j)] = sig(acc / double(fr.q.size() * std::size_t(s.keys())));
  }
  return b;
}

/// TTSA3R's G = T ⊙ Sp (frame >= 1), with the ε = 1e-12 guards of docs/gate-rules.md.
std::vector<double> ref_ttsa(const Frame<double>& fr, const RefStream& st) {
  const auto& s = fr.shape;
  const auto N = std::size_t(s.tokens), d = std::size_t(s.channels), E = std::size_t(s.image_feature_dim),
             P = std::size_t(s.patches);
  std::vector<double> D(N), G(N), c(P);
  double mean = 0;
  for (std::size_t j = 0; j < N; ++j) {
    double q = 0;
    for (std::size_t i = 0; i < d; ++i) q += std::pow(fr.S_hat[j * d + i] - st.shat_prev[j * d + i], 2);
    D[j] = std::sqrt(q);
    mean += D[j] / double(N);
  }
  for (std::size_t p = 0; p < P; ++p) {
    double a = 0, b = 0, ab = 0;
    for (std::size_t e = 0; e < E; ++e) {
      a += fr.f[p * E + e] * fr.f[p * E + e];
      b += st.f_prev[p * E + e] * st.f_prev[p * E + e];
      ab += fr.f[p * E + e] * st.f_prev[p * E + e];
    }
    c[p] = 1 - ab / (std::max(std::sqrt(a), 1e-12) * std::max(std::sqrt(b), 1e-12));
  }
  for (std::size_t j = 0; j < N; ++j) {
    double best = 0;
    for (std::size_t p = 0; p < P; ++p) {
      double m = 0;
      for (std::size_t i = 0; i < fr.q.size(); ++i) {
        double dot = 0;
        for (std::size_t x = 0; x < std::size_t(s.head_dim); ++x)
          dot += fr.q[i][j * std::size_t(s.head_dim) + x] * fr.k[i][(1 + p) * std::size_t(s.head_dim) + x];
        m += dot / std::sqrt(double(s.head_dim)) / double(fr.q.size());
      }
      best = std::max(best, std::abs(m) * c[p]);
    }
    G[j] = sig(D[j] / std::max(mean, 1e-12) - 1.5) * sig(best);
  }
  return G;
}

/// MeMix's mask: chunks as torch.chunk(r, min(P_m, N)), chunk score = mean r, the k lowest (ties: lower index) written.
std::vector<double> ref_memix(const std::vector<double>& r, int patches, int k) {
  const std::size_t N = r.size(), want = std::min(std::size_t(patches), N), size = (N + want - 1) / want,
                    count = (N + size - 1) / size;
  std::vector<double> M(N, 1.0);
  if (count <= 1 || std::size_t(k) >= count) return M;
  std::vector<double> score(count, 0.0);
  for (std::size_t c = 0; c < count; ++c) {
    const std::size_t a = c * size, b = std::min(N, a + size);
    for (std::size_t j = a; j < b; ++j) score[c] += r[j];
    score[c] /= double(b - a);
  }
  std::vector<std::size_t> order(count);
  std::iota(order.begin(), order.end(), std::size_t(0));
  std::stable_sort(order.begin(), order.end(), [&](std::size_t x, std::size_t y) { return score[x] < score[y]; });
  std::fill(M.begin(), M.end(), 0.0);
  for (std::size_t i = 0; i < std::size_t(k); ++i)
    for (std::size_t j = order[i] * size; j < std::min(N, (order[i] + 1) * size); ++j) M[j] = 1.0;
  return M;
}

std::vector<double> routing(const Frame<double>& fr) {
  const auto N = std::size_t(fr.shape.tokens), d = std::size_t(fr.shape.channels);
  std::vector<double> r(N, 0.0);
  for (std::size_t j = 0; j < N; ++j)
    for (std::size_t i = 0; i < d; ++i) r[j] += fr.S_hat[j * d + i] * fr.x[i];
  return r;
}

/// One frame of the reference rule; returns α as applied.
double ref_update(const RefRule& rule, RefStream& st, const Frame<double>& fr, bool u) {
  const auto N = std::size_t(fr.shape.tokens), d = std::size_t(fr.shape.channels);
  std::vector<double> G(N, 1.0);
  double alpha = 1;
  const bool bypass = st.fresh;
  if (!bypass) {
    alpha = ref_alpha(rule.alpha, fr, st);
    const std::vector<double> beta = rule.beta == RefRule::attention ? ref_attention_beta(fr)
                                     : rule.beta == RefRule::ttsa    ? ref_ttsa(fr, st)
                                                                     : std::vector<double>(N, 1.0);
    for (std::size_t j = 0; j < N; ++j) G[j] = alpha * beta[j];
  }
  if (rule.memix) {
    const auto M = ref_memix(routing(fr), rule.patches, rule.k);
    for (std::size_t j = 0; j < N; ++j) G[j] *= M[j];
  }
  for (std::size_t j = 0; j < N; ++j)
    for (std::size_t i = 0; i < d; ++i)
      st.S[j * d + i] += (u ? G[j] : 0.0) * (fr.S_hat[j * d + i] - st.S[j * d + i]);
  st.g_prev = fr.g;
  st.p_prev = fr.p;
  st.shat_prev = fr.S_hat;
  st.f_prev = fr.f;
  st.fresh = false;
  return alpha;
}

// ---- the stream: read-only frame 0, duplicates (ε of TTSA3R's mean distance), a read-only frame, a reset,
// a zero patch feature ----
struct Step {
  std::uint64_t seed;
  bool update = true, reset_before = false, zero_patch = false;
};
const Step kStream[] = {{1, false}, {2}, {2}, {3}, {4, false}, {5, true, true}, {6, true, false, true},
                        {7, true, false, true}, {7}, {8}};

afg::GateShape shape7() {
  auto s = afg_test::small_shape();
  s.tokens = 7;  // not a multiple of the MeMix chunk counts used below
  return s;
}

Frame<double> frame_of(const Step& step, const afg::GateShape& shape) {
  Frame<double> fr(shape, step.seed);
  if (step.zero_patch)
    for (afg::Index e = 0; e < shape.image_feature_dim; ++e) fr.f[std::size_t(e)] = 0.0;  // patch 0
  return fr;
}

void check_stream(const char* spec, const RefRule& ref) {
  CAPTURE(spec);
  const auto shape = shape7();
  const auto rule = afg::make_rule<double>(spec);
  auto st = rule.make_state(shape);
  const std::vector<double> S0 = afg_test::noise(std::size_t(shape.tokens * shape.channels), 99);
  std::vector<double> S = S0;
  RefStream rs;
  rs.S = S0;
  int t = 0;
  for (const auto& step : kStream) {
    CAPTURE(t);
    if (step.reset_before) {
      rule.reset(st);
      rs.fresh = true;
    }
    const auto fr = frame_of(step, shape);
    const bool bypass = rs.fresh;
    const double a = ref_update(ref, rs, fr, step.update);
    const auto rep = fr.run(rule, st, S, step.update);
    CHECK(rep.bypass == bypass);
    CHECK(rep.alpha == doctest::Approx(a).epsilon(1e-12));
    double worst = 0;
    for (std::size_t i = 0; i < S.size(); ++i) worst = std::max(worst, std::abs(S[i] - rs.S[i]));
    CHECK(worst <= 1e-12);
    ++t;
  }
}

RefRule attn(RefGate a) { return {std::move(a), RefRule::attention}; }
RefRule alpha_only(RefGate a) { return {std::move(a), RefRule::unit}; }
RefRule memix(RefRule r, int patches, int k) {
  r.memix = true;
  r.patches = patches;
  r.k = k;
  return r;
}
constexpr auto I = RefGate::img, P = RefGate::pose;

}  // namespace

TEST_CASE("named rules against the plain implementation of docs/gate-rules.md") {
  check_stream("cut3r", {});
  check_stream("ttt3r", attn({}));
  check_stream("afg-img", attn(nov(I)));
  check_stream("afg-pose", attn(nov(P)));
  check_stream("ttsa3r", {{}, RefRule::ttsa});
}

TEST_CASE("novelty options: tau, T, floor (boundaries included), norm=raw|l2|relative over many frames") {
  check_stream("afg-img:tau=0.2,T=0.1,norm=l2,floor=0.15", attn(nov(I, 0.2, 0.1, 0.15, 1)));
  check_stream("afg-pose:tau=0.5,T=2.5", attn(nov(P, 0.5, 2.5)));
  check_stream("afg-img:norm=relative,tau=0.3,T=0.7", attn(nov(I, 0.3, 0.7, 0, 2)));
  check_stream("afg-pose:norm=relative", attn(nov(P, 1, 1, 0, 2)));
  check_stream("afg-pose:norm=l2,T=0.4", attn(nov(P, 1, 0.4, 0, 1)));
  check_stream("afg-img:floor=1", attn(nov(I, 1, 1, 1)));
  check_stream("afg-img:floor=0,tau=-2", attn(nov(I, -2)));
  check_stream("alpha-only:pose", alpha_only(nov(P)));
  check_stream("alpha-only:img:tau=0.4,T=3", alpha_only(nov(I, 0.4, 3)));
}

TEST_CASE("fixed:c, boundaries fixed:0 and fixed:1 included") {
  check_stream("fixed:0.3", attn(fixed(0.3)));
  check_stream("fixed:0", attn(fixed(0)));
  check_stream("fixed:1", attn(fixed(1)));
  check_stream("alpha-only:fixed:0.7", alpha_only(fixed(0.7)));
}

TEST_CASE("fusions on frames that differ (α_img != α_pose): defaults, spec weights, three or more members, nesting") {
  check_stream("or(img,pose)", attn(fuse(RefGate::max, {nov(I), nov(P)})));
  check_stream("and(img,pose)", attn(fuse(RefGate::product, {nov(I, 0.5), nov(P, 0.5)})));
  check_stream("weighted(img,pose)", attn(fuse(RefGate::weighted, {nov(I), nov(P)})));
  check_stream("weighted(img:w=2,pose:w=1)", attn(fuse(RefGate::weighted, {nov(I), nov(P)}, {2, 1})));
  check_stream("weighted(img:w=0.25,pose:tau=0.5,w=3,fixed:0.4,w=1)",
               attn(fuse(RefGate::weighted, {nov(I), nov(P, 0.5), fixed(0.4)}, {0.25, 3, 1})));
  check_stream("weighted(img,pose:T=2,fixed:0.6)", attn(fuse(RefGate::weighted, {nov(I), nov(P, 1, 2), fixed(0.6)})));
  check_stream("and(img,pose,fixed:0.9)", attn(fuse(RefGate::product, {nov(I, 0.5), nov(P, 0.5), fixed(0.9)})));
  // the last member decides: fixed 0.95 above both novelty members, or the only member with a low τ
  check_stream("or(img:tau=3,pose:tau=3,fixed:0.95)",
               attn(fuse(RefGate::max, {nov(I, 3), nov(P, 3), fixed(0.95)})));
  check_stream("or(pose:tau=3,img:tau=3,img:tau=0.2,T=0.5)",
               attn(fuse(RefGate::max, {nov(P, 3), nov(I, 3), nov(I, 0.2, 0.5)})));
  check_stream("or(img:tau=0.3,pose:tau=2,img:norm=l2)",
               attn(fuse(RefGate::max, {nov(I, 0.3), nov(P, 2), nov(I, 1, 1, 0, 1)})));
  check_stream("or(img,and(pose,img:T=2),fixed:0.2)",
               attn(fuse(RefGate::max, {nov(I), fuse(RefGate::product, {nov(P, 0.5), nov(I, 0.5, 2)}), fixed(0.2)})));
  check_stream("weighted(and(img,pose),w=3,or(pose:tau=0.2,fixed:0.1),w=1)",
               attn(fuse(RefGate::weighted,
                         {fuse(RefGate::product, {nov(I, 0.5), nov(P, 0.5)}),
                          fuse(RefGate::max, {nov(P, 0.2), fixed(0.1)})},
                         {3, 1})));
  check_stream("alpha-only:weighted(img:w=1,pose:w=4)", alpha_only(fuse(RefGate::weighted, {nov(I), nov(P)}, {1, 4})));
}

TEST_CASE("MeMix: unequal chunks (N = 7), fewer chunks than P_m, k >= chunks, with and without attention-mean") {
  // N = 7: P_m = 3 -> chunks of 3,3,1; P_m = 4 -> 2,2,2,1; P_m = 6 -> size 2, only 4 chunks; P_m = 7 -> one token each
  check_stream("memix:patches=3,k=2", memix({}, 3, 2));
  check_stream("memix:patches=3,k=1", memix({}, 3, 1));
  check_stream("memix:patches=4,k=2", memix({}, 4, 2));
  check_stream("memix:patches=6,k=3", memix({}, 6, 3));
  check_stream("memix:patches=6,k=4", memix({}, 6, 4));  // k = #chunks < P_m: every token written
  check_stream("memix:patches=7,k=5", memix({}, 7, 5));
  check_stream("memix:patches=1,k=1", memix({}, 1, 1));  // one chunk: M ≡ 1
  check_stream("memix", memix({}, 768, 708));            // P_m > N
  check_stream("ttt3r+memix:patches=3,k=2", memix(attn({}), 3, 2));  // β from frame 1 and again after the reset
  check_stream("afg-pose+memix:patches=4,k=3", memix(attn(nov(P)), 4, 3));
  check_stream("ttsa3r+memix:patches=7,k=4", memix({{}, RefRule::ttsa}, 7, 4));
}

TEST_CASE("hand-computed values: duplicate frames give σ(−τ/T), fixed α scales the write, a read-only frame 0") {
  const auto shape = afg_test::small_shape();
  const Frame<double> a(shape, 3), b(shape, 4);
  struct Case {
    const char* spec;
    double alpha;  // α on a duplicate of the previous frame
  } cases[] = {
      {"afg-pose:tau=0.5,T=2.5", 0.45016600268752216},  // σ(−0.2)
      {"afg-img:tau=1.5,T=0.5", 0.04742587317756678},   // σ(−3)
      {"afg-img", 0.2689414213699951},                  // σ(−1)
      {"afg-img:tau=3,floor=0.3", 0.3},                 // σ(−3) = 0.047 under the floor
      {"and(img,pose)", 0.1425369565965509},            // σ(−0.5)²
      {"weighted(img:w=1,pose:w=3,fixed:0.5,w=4)", (0.2689414213699951 * 4 + 0.5 * 4) / 8},
  };
  for (const auto& c : cases) {
    CAPTURE(c.spec);
    const auto rule = afg::make_rule<double>(c.spec);
    auto st = rule.make_state(shape);
    std::vector<double> S(std::size_t(shape.tokens * shape.channels), 0.0);
    const auto r0 = a.run(rule, st, S, false);  // read-only frame 0: nothing written, features remembered
    CHECK(r0.bypass);
    CHECK(r0.gate_mean == 0.0);
    CHECK(std::all_of(S.begin(), S.end(), [](double x) { return x == 0.0; }));
    const auto r1 = a.run(rule, st, S);  // a normal frame, a duplicate of frame 0: not a bypass
    CHECK_FALSE(r1.bypass);
    CHECK(r1.alpha == doctest::Approx(c.alpha).epsilon(1e-14));
    (void)b;
  }
  // fixed:0.5 with unit β: S_1 = 0.5·Ŝ from S_0 = 0 (frame 1; frame 0 is read-only)
  const auto rule = afg::make_rule<double>("alpha-only:fixed:0.5");
  auto st = rule.make_state(shape);
  std::vector<double> S(std::size_t(shape.tokens * shape.channels), 0.0);
  a.run(rule, st, S, false);
  b.run(rule, st, S);
  for (std::size_t i = 0; i < S.size(); ++i) CHECK(S[i] == 0.5 * b.S_hat[i]);
}

TEST_CASE("MeMix ties: equal chunk scores are ordered by index, lower first") {
  afg::GateShape s = afg_test::small_shape();
  s.tokens = 8;
  s.channels = 1;
  // x̄ = 1, so r_j = Ŝ_j. Chunks of 2 (P_m = 4): scores 1, 0.5, 1, 0.5 -> chunks 1 and 3 tie lowest, then 0 and 2 tie.
  Frame<double> fr(s, 1);
  fr.S_hat = {1, 1, 0.25, 0.75, 2, 0, 0.5, 0.5};
  fr.x = {1};
  const struct {
    const char* spec;
    std::vector<int> written;
  } cases[] = {{"memix:patches=4,k=1", {0, 0, 1, 1, 0, 0, 0, 0}},
               {"memix:patches=4,k=2", {0, 0, 1, 1, 0, 0, 1, 1}},
               {"memix:patches=4,k=3", {1, 1, 1, 1, 0, 0, 1, 1}}};
  for (const auto& c : cases) {
    CAPTURE(c.spec);
    const auto rule = afg::make_rule<double>(c.spec);
    auto st = rule.make_state(s);
    std::vector<double> S(8, -1.0);
    fr.run(rule, st, S);
    for (std::size_t j = 0; j < 8; ++j) CHECK(S[j] == (c.written[j] ? fr.S_hat[j] : -1.0));
  }
}

TEST_CASE("MeMix at the defaults (N = 768, P_m = 768, k = 708): the 60 highest r_j kept, even at gaps of 1e-3·|r|") {
  afg::GateShape s = afg_test::small_shape();
  s.tokens = 768;
  s.channels = 2;
  Frame<double> fr(s, 5);
  fr.x = {1, 0};
  // r_j = Ŝ_{j,0}: a permutation of 1000 + 0.001·i (i = 0..767); the gap between neighbours is 1e-6 of |r|.
  for (std::size_t j = 0; j < 768; ++j) {
    const std::size_t i = (j * 331) % 768;  // 331 is prime to 768
    fr.S_hat[2 * j] = 1000 + 0.001 * double(i);
    fr.S_hat[2 * j + 1] = double(j);
  }
  const auto rule = afg::make_rule<double>("memix");
  auto st = rule.make_state(s);
  std::vector<double> S(768 * 2, -5.0);
  const auto rep = fr.run(rule, st, S);
  int kept = 0;
  for (std::size_t j = 0; j < 768; ++j) {
    const bool high = (j * 331) % 768 >= 708;
    kept += S[2 * j] == -5.0;
    CHECK(S[2 * j] == (high ? -5.0 : fr.S_hat[2 * j]));
  }
  CHECK(kept == 60);
  CHECK(rep.gate_mean == doctest::Approx(708.0 / 768.0).epsilon(1e-15));
}

TEST_CASE("TTSA3R's ε guards: a duplicate candidate (mean D = 0) gives T = σ(−1.5), a zero patch feature c = 1") {
  const auto shape = afg_test::small_shape();
  const auto rule = afg::make_rule<double>("ttsa3r");
  auto st = rule.make_state(shape);
  const Frame<double> a(shape, 2);
  std::vector<double> S(std::size_t(shape.tokens * shape.channels), 0.0);
  a.run(rule, st, S);  // frame 0: full write, S = Ŝ
  std::vector<double> S1(S.size(), 0.0);
  const auto r = a.run(rule, st, S1);  // the same frame again: D ≡ 0, c ≡ 0 -> Sp = σ(0) = 0.5
  // G = σ(0/ε − 1.5)·0.5 = 0.09121276190317817 for every token; S1 starts at 0
  for (std::size_t i = 0; i < S1.size(); ++i)
    CHECK(S1[i] == doctest::Approx(0.09121276190317817 * a.S_hat[i]).epsilon(1e-13));
  CHECK(r.gate_mean == doctest::Approx(0.09121276190317817).epsilon(1e-13));
  for (double x : S1) CHECK(std::isfinite(x));
}
