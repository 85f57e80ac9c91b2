// 04_custom_rule.cpp — a rule of your own: one frame-gate type with its own state, one registration line, and the
// rule is a spec like any other: `--rule cosine-pose:c=0.05` in the `afg run` command this program carries.
//
//   α_t = clamp( (1 − cos∠(p_t, p_{t−1})) / c, α_min, 1 )     (a cosine novelty of the refined pose token)
//   G_t = α_t · β_t  with β the TTT3R attention-mean gate,     S_t = S_{t−1} + G_t ⊙ (Ŝ_t − S_{t−1})
//
// A frame gate is a small type (afg/gate/concepts.hpp): the State it keeps per stream and how to size it, then
// needs / check / alpha / commit / print. register_rule adds it to the spec registry as a frame gate word, so
// parse_spec, make_rule, the runner and spec() know it wherever a built-in frame gate goes: alone, in fusions
// (`and(img:tau=0.5,cosine-pose)`, `or(pose,cosine-pose)`) and under `alpha-only:cosine-pose`. It is registered by a
// call at the top of main, not by a static registrar: a call cannot be dropped by the linker, wherever this code moves.
//   04_custom_rule [OUT_DIR]    the demo: 24 synthetic frames (default out/04_custom_rule; trajectory.txt, gates.csv, ...)
//   04_custom_rule run ARGS     `afg run` with the rule registered, e.g.
//     04_custom_rule run --random tiny --input synthetic:room,frames=24,size=64x48 --size 64 --rule cosine-pose:c=0.05 --out out/
#include <CLI/CLI.hpp>
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <iostream>
#include <string>
#include <vector>

#include <afg/afg.hpp>

#include "cli/stream_commands.hpp"
#include "runner/stream_runner.hpp"
#include "model/session.hpp"

template <class T>
class CosinePoseGate {
 public:
  using scalar = T;
  /// What the gate remembers per stream: p_{t−1}.
  struct State {
    std::vector<T> previous;
    bool valid = false;
  };

  explicit CosinePoseGate(const afg::RuleArguments& a) : c_(a["c"]), floor_(a["floor"]) {}

  const char* spec_name() const { return "cosine-pose"; }
  afg::RuleNeeds needs() const {
    afg::RuleNeeds n;
    n.pose_feature = true;
    return n;
  }
  State make_state(const afg::GateShape& s) const {
    if (s.pose_feature_dim <= 0) throw afg::ShapeError("cosine-pose: expected GateShape::pose_feature_dim > 0");
    return State{std::vector<T>(std::size_t(s.pose_feature_dim)), false};
  }
  void check(const afg::GateState<T>&, const State& m, const afg::FrameSignals<T>& sig) const {
    if (sig.pose_feature.size() != afg::Index(m.previous.size()))
      throw afg::ShapeError("cosine-pose: expected a pose feature p_t of the state's length, got another");
  }
  T alpha(const afg::GateState<T>&, const State& m, const afg::FrameSignals<T>& sig) const {
    if (!m.valid) return T(1);
    double dot = 0, a = 0, b = 0;
    for (afg::Index i = 0; i < sig.pose_feature.size(); ++i) {
      const double x = sig.pose_feature[i], y = m.previous[std::size_t(i)];
      dot += x * y, a += x * x, b += y * y;
    }
    const double cosine = dot / std::sqrt(std::max(a * b, 1e-24));
    return T(std::clamp((1.0 - cosine) / c_, floor_, 1.0));
  }
  void commit(const afg::GateState<T>&, State& m, const afg::FrameSignals<T>& sig) const {
    for (afg::Index i = 0; i < sig.pose_feature.size(); ++i) m.previous[std::size_t(i)] = sig.pose_feature[i];
    m.valid = true;
  }
  /// `cosine-pose` and the parameters that differ from the registered defaults (make_rule(spec()) reads it back).
  void print(std::string& out) const {
    out += spec_name();
    bool first = true;
    if (c_ != 0.02) afg::append_spec_param(out, first, "c", c_);
    if (floor_ != 0.05) afg::append_spec_param(out, first, "floor", floor_);
  }

 private:
  double c_, floor_;
};

int main(int argc, char** argv) try {
  afg::register_rule<CosinePoseGate>("cosine-pose", {{"c", 0.02, 1e-6, 2.0}, {"floor", 0.05, 0.0, 1.0}});

  if (argc > 1 && std::strcmp(argv[1], "run") == 0) {  // the `afg run` subcommand itself
    CLI::App app{"04_custom_rule: afg run with the cosine-pose rule registered", "04_custom_rule"};
    app.require_subcommand(1);
    afg::cli::add_run_command(app);
    try {
      app.parse(argc, argv);
    } catch (const CLI::ParseError& e) {
      return app.exit(e) == 0 ? 0 : 2;
    }
    return 0;
  }

  afg::runner::RunConfig cfg;
  cfg.rule = "cosine-pose";  // parsed by make_rule in the runner, as `afg run --rule` is
  cfg.out = argc > 1 ? argv[1] : "out/04_custom_rule";
  cfg.size = 64;
  cfg.write_depth = cfg.write_ply = false;
  cfg.keep_records = true;  // print every frame below

  const auto model = afg::ref::Model::random("tiny", 1);
  const auto source = afg::eval::open_source("synthetic:room,frames=24,static=12:24,size=64x48,seed=1");
  const afg::runner::RunResult res = afg::runner::run_stream(model, *source, cfg);
  if (!res.error.empty()) throw std::runtime_error(res.error);

  std::printf("rule %s, %zu frames -> %s\n frame  alpha   beta_mean  update_norm\n",
              afg::make_rule<float>(cfg.rule).spec().c_str(), res.frames.size(), cfg.out.c_str());
  for (std::size_t t = 0; t < res.frames.size(); ++t)
    std::printf("%6zu  %.4f  %.4f     %.5f\n", t, res.frames[t].gate.alpha, res.frames[t].gate.beta_mean, res.frames[t].gate.update_norm);
  return 0;
} catch (const std::exception& e) {
  std::fprintf(stderr, "04_custom_rule: %s\n", e.what());
  return 1;
}
