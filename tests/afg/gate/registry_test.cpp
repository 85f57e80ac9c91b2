// Tests of afg/gate/registry.hpp: a frame gate registered with register_rule is a word like the built-in ones —
// a rule alone, a fusion member, under alpha-only:, with +memix, its parameters parsed, checked and printed back —
// and the registry may be read from several threads while another registers.
#include <doctest/doctest.h>

#include <atomic>
#include <string>
#include <thread>
#include <vector>

#include "../common.hpp"
#include "spec_errors.hpp"

using afg_test::Frame;

namespace {

/// α_t = c on every second frame this gate has committed (the 1st, 3rd, ...), 1 on the others; its State counts
/// the frames. Defined here, so the expectations below come from this definition, not from the library.
template <class T>
class AlternatingGate {
 public:
  using scalar = T;
  struct State {
    int committed = 0;
  };
  explicit AlternatingGate(const afg::RuleArguments& a) : c_(a["c"]) {}
  const char* spec_name() const { return "alternating"; }
  afg::RuleNeeds needs() const { return {}; }
  State make_state(const afg::GateShape&) const { return {}; }
  void check(const afg::GateState<T>&, const State&, const afg::FrameSignals<T>&) const {}
  T alpha(const afg::GateState<T>&, const State& s, const afg::FrameSignals<T>&) const {
    return s.committed % 2 == 1 ? T(c_) : T(1);
  }
  void commit(const afg::GateState<T>&, State& s, const afg::FrameSignals<T>&) const { ++s.committed; }
  void print(std::string& out) const {
    out += spec_name();
    bool first = true;
    if (c_ != 0.5) afg::append_spec_param(out, first, "c", c_);
  }

 private:
  double c_;
};

/// Registered once per process, before the first test reads it.
const bool registered = afg::register_rule<AlternatingGate>("alternating", {{"c", 0.5, 0.0, 1.0}});

/// α of frames 0..n-1 of `spec` on the small stream (frames t/2: pairs of identical features).
template <class T>
std::vector<double> alphas(const std::string& spec, int n) {
  const auto rule = afg::make_rule<T>(spec);
  const auto shape = afg_test::small_shape();
  auto st = rule.make_state(shape);
  std::vector<T> S(std::size_t(shape.tokens * shape.channels), T(0));
  std::vector<double> out;
  for (int t = 0; t < n; ++t) out.push_back(Frame<T>(shape, std::uint64_t(t / 2)).run(rule, st, S).alpha);
  return out;
}

/// The gate's own definition: frame 0 bypasses (α = 1); frame t >= 1 has t frames committed before it.
double alternating(int t, double c) { return t == 0 || t % 2 == 0 ? 1.0 : c; }

}  // namespace

TEST_CASE("a registered frame gate: a rule alone, its parameters parsed, range-checked and printed back") {
  REQUIRE(registered);
  const std::pair<const char*, const char*> cases[] = {
      {"alternating", "alternating"},
      {"alternating:c=0.5", "alternating"},  // the default is not printed
      {"alternating:c=0.25", "alternating:c=0.25"},
      {"alternating:c=0.25+memix:k=3", "alternating:c=0.25+memix:k=3"},
      {"alpha-only:alternating:c=0.25", "alpha-only:alternating:c=0.25"},
      {"and(img:tau=0.5,alternating)", "and(img,alternating)"},
      {"and(img,alternating:c=0.25)", "and(img,alternating:c=0.25)"},
      {"or(pose,alternating)", "or(pose,alternating)"},
      {"or(alternating,and(pose,alternating:c=0))", "or(alternating,and(pose,alternating:c=0))"},
      {"weighted(alternating:w=2,pose:w=1)", "weighted(alternating:w=2,pose:w=1)"},
      {"weighted(alternating:c=0.25,w=2,fixed:0.5,w=1)", "weighted(alternating:c=0.25,w=2,fixed:0.5,w=1)"},
      {"alpha-only:or(img,alternating:c=1)", "alpha-only:or(img,alternating:c=1)"},
  };
  for (const auto& c : cases) {
    const auto& in = c.first;
    const auto& canon = c.second;
    CAPTURE(in);
    CHECK(afg::make_rule<float>(in).spec() == canon);
    CHECK(afg::make_rule<double>(canon).spec() == canon);
  }
  const auto t = afg::parse_spec("and(img,alternating:c=0.25)");
  REQUIRE(t.frame.members.size() == 2);
  CHECK(t.frame.members[1].name == "alternating");
  CHECK(t.frame.members[1].number("c") == 0.25);
  CHECK(afg::parse_spec("or(img,alternating)").frame.members[1].number("c") == 0.5);  // the fallback
  // concrete types, as the built-ins
  CHECK(afg::make_rule<float>("alternating").target<afg::GateRule<AlternatingGate<float>, afg::AttentionMeanGate<float>>>());
  CHECK(afg::make_rule<float>("alpha-only:alternating").target<afg::GateRule<AlternatingGate<float>, afg::UnitBeta<float>>>());
}

TEST_CASE("a registered frame gate in bad specs: SpecError at the offending character") {
  const std::pair<const char*, std::size_t> cases[] = {
      {"alternating:d=1", 12},            // not one of its keys
      {"alternating:c=2", 14},            // outside [0, 1]
      {"alternating:c=0.1,c=0.2", 18},    // twice
      {"or(img,alternating:w=2)", 19},    // w= outside weighted(...)
      {"weighted(alternating:w=2,pose)", 25},
      {"alternating:", 12},
      {"alpha-only:alternatin", 11},
  };
  for (const auto& c : cases) afg_test::check_spec_error(c.first, c.second);
  try {
    afg::make_rule<float>("or(img,cam)");
    FAIL("no throw");
  } catch (const afg::SpecError& e) {  // the member list names the registered gate with the built-in ones
    CHECK(std::string(e.what()).find("expected a frame gate (img, pose, fixed:c, or(...), and(...), weighted(...), "
                                     "alternating") != std::string::npos);
  }
  CHECK_THROWS_AS(afg::register_rule<AlternatingGate>("alternating"), afg::Error);  // taken: a frame gate
  CHECK_THROWS_AS(afg::register_rule<AlternatingGate>("img"), afg::Error);
  CHECK_THROWS_AS(afg::register_rule<AlternatingGate>("ttt3r"), afg::Error);        // taken: a rule name
}

TEST_CASE_TEMPLATE("a registered frame gate's α: alone, in and/or/weighted, under alpha-only", T, float, double) {
  const int n = 7;
  const auto alone = alphas<T>("alternating:c=0.25", n);
  const auto only = alphas<T>("alpha-only:alternating:c=0.25", n);
  const auto img5 = alphas<T>("alpha-only:img:tau=0.5", n);
  const auto pose = alphas<T>("alpha-only:pose", n);
  const auto a = alphas<T>("and(img:tau=0.5,alternating:c=0.25)", n);
  const auto o = alphas<T>("or(pose,alternating:c=0.25)", n);
  const auto w = alphas<T>("weighted(alternating:c=0.25,w=3,pose:w=1)", n);
  for (int t = 0; t < n; ++t) {
    CAPTURE(t);
    const T x = T(alternating(t, 0.25));
    CHECK(T(alone[t]) == x);
    CHECK(T(only[t]) == x);
    if (t == 0) {
      CHECK(a[t] == 1.0);  // bypass
      continue;
    }
    CHECK(T(a[t]) == T(img5[t]) * x);
    CHECK(T(o[t]) == std::max(T(pose[t]), x));
    CHECK(afg_test::near(T(w[t]), (T(3) * x + T(1) * T(pose[t])) / T(4)));
  }
  CHECK(alone[1] != alone[2]);  // the sequence does alternate: the gate's State is kept per stream
}

TEST_CASE("the registry is read from several threads while another thread registers") {
  const std::vector<std::pair<std::string, std::string>> specs = {
      {"and(img:tau=0.5,alternating)", "and(img,alternating)"},
      {"alpha-only:alternating:c=0.25", "alpha-only:alternating:c=0.25"},
      {"afg-pose:tau=1.25", "afg-pose:tau=1.25"},
      {"ttt3r+memix", "ttt3r+memix"},
      {"or(img,and(pose,img:T=2),fixed:0.5)", "or(img,and(pose,img:T=2),fixed:0.5)"},
  };
  std::atomic<int> wrong{0}, done{0};
  std::vector<std::thread> readers;
  for (int i = 0; i < 4; ++i)
    readers.emplace_back([&, i] {
      for (int k = 0; k < 200; ++k) {
        const auto& s = specs[std::size_t(i + k) % specs.size()];
        if (afg::make_rule<float>(s.first).spec() != s.second) ++wrong;
      }
      ++done;
    });
  int added = 0;
  for (; added < 50; ++added)
    afg::register_rule<AlternatingGate>("alternating-" + std::to_string(added), {{"c", 0.5, 0.0, 1.0}});
  for (auto& t : readers) t.join();
  CHECK(done == 4);
  CHECK(wrong == 0);
  // every registration landed, and each new name composes
  for (int k = 0; k < added; ++k) {
    const std::string name = "alternating-" + std::to_string(k);
    CHECK_THROWS_AS(afg::register_rule<AlternatingGate>(name), afg::Error);
    // spec() prints spec_name(), "alternating": the names registered here differ only to load the registry
    CHECK(afg::make_rule<float>("or(img," + name + ")").spec() == "or(img,alternating)");
  }
}
