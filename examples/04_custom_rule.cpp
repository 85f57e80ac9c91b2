// 04_custom_rule.cpp — a rule of your own, passed to the streaming runner behind `afg run`.
//
//   α_t = clamp( (1 − cos∠(p_t, p_{t−1})) / c, α_min, 1 )     (a cosine novelty of the refined pose token)
//   G_t = α_t · β_t  with β the TTT3R attention-mean gate,     S_t = S_{t−1} + G_t ⊙ (Ŝ_t − S_{t−1})
//
// A frame gate is a small type with needs / check / alpha / commit / print (afg/gate/concepts.hpp); GateRule pairs it
// with a token gate without any virtual call, AnyRule erases the type so the runner can take it like a parsed spec.
//   04_custom_rule [OUT_DIR]     (default: out/04_custom_rule; writes trajectory.txt, gates.csv, gates.svg, summary.json)
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <string>

#include <afg/afg.hpp>

#include "cli/stream_runner.hpp"
#include "model/session.hpp"

template <class T>
struct CosinePoseGate {
  using scalar = T;
  double c = 0.02;      // 1 − cos at which α reaches 1
  double floor = 0.05;  // α_min

  afg::RuleNeeds needs() const {
    afg::RuleNeeds n;
    n.pose_feature = true;  // the state keeps p_{t−1} for us (st.pose)
    return n;
  }
  void check(const afg::GateState<T>&, const afg::FrameSignals<T>& sig) const {
    if (sig.pose_feature.size() == 0) throw afg::ShapeError("CosinePoseGate: expected a pose feature p_t, got none");
  }
  T alpha(const afg::GateState<T>& st, const afg::FrameSignals<T>& sig) const {
    if (!st.pose.valid) return T(1);
    double dot = 0, a = 0, b = 0;
    for (afg::Index i = 0; i < sig.pose_feature.size(); ++i) {
      const double x = sig.pose_feature[i], y = st.pose.previous[std::size_t(i)];
      dot += x * y, a += x * x, b += y * y;
    }
    const double cosine = dot / std::sqrt(std::max(a * b, 1e-24));
    return T(std::clamp((1.0 - cosine) / c, floor, 1.0));
  }
  void commit(afg::GateState<T>& st, const afg::FrameSignals<T>& sig) const {
    std::copy(sig.pose_feature.data(), sig.pose_feature.data() + sig.pose_feature.size(), st.pose.previous.begin());
    st.pose.valid = true;
  }
  void print(std::string& out) const { out += "cosine-pose"; }
};

int main(int argc, char** argv) try {
  using Rule = afg::GateRule<CosinePoseGate<float>, afg::AttentionMeanGate<float>>;
  afg::cli::RunConfig cfg;
  cfg.custom_rule = afg::AnyRule<float>(Rule{CosinePoseGate<float>{}});
  cfg.out = argc > 1 ? argv[1] : "out/04_custom_rule";
  cfg.size = 64;
  cfg.write_depth = cfg.write_ply = false;
  cfg.keep_records = true;  // print every frame below

  const auto model = afg::ref::Model::random("tiny", 1);
  const auto source = afg::eval::open_source("synthetic:room,frames=24,static=12:24,size=64x48,seed=1");
  const afg::cli::RunResult res = afg::cli::run_stream(model, *source, cfg);
  if (!res.error.empty()) throw std::runtime_error(res.error);

  std::printf("rule %s, %zu frames -> %s\n frame  alpha   beta_mean  update_norm\n", cfg.custom_rule->spec().c_str(),
              res.frames.size(), cfg.out.c_str());
  for (std::size_t t = 0; t < res.frames.size(); ++t)
    std::printf("%6zu  %.4f  %.4f     %.5f\n", t, res.frames[t].alpha, res.frames[t].beta_mean, res.frames[t].update_norm);
  return 0;
} catch (const std::exception& e) {
  std::fprintf(stderr, "04_custom_rule: %s\n", e.what());
  return 1;
}
