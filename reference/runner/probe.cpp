#include "runner/probe.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>

#include "eval/trajectory.hpp"

namespace afg::runner {
namespace {

namespace ev = afg::eval;

nlohmann::ordered_json num(double v) {
  return std::isfinite(v) ? nlohmann::ordered_json(v) : nlohmann::ordered_json(nullptr);
}

}  // namespace

ProbeRuleReport analyse_probe_run(const std::string& rule, const RunResult& run, std::size_t seg0, std::size_t seg1) {
  ProbeRuleReport rep;
  rep.rule = rule;
  rep.error = run.error;
  const std::vector<FrameRecord>& f = run.frames;
  rep.before = gate_stats(f, 0, seg0);
  rep.on = gate_stats(f, seg0, seg1);
  // Sim(3) alignment to the ground truth (when every frame has one) gives the ATE and the unit of the drift.
  ev::Trajectory gt, est;
  for (const FrameRecord& x : f)
    if (x.gt) gt.push_back(*x.gt), est.push_back(x.pose);
  double scale = 1.0;
  if (gt.size() >= 3 && gt.size() == f.size()) {
    try {
      const auto m = ev::evaluate_trajectory(gt, est);
      rep.ate = m.ate.rmse;
      scale = m.alignment.scale;
      if (gt.size() <= 5000) rep.curve.cumulative_ate = ev::cumulative_ate_rmse(gt, est, ev::Alignment::kSim3);
    } catch (const std::exception&) {
      // a degenerate trajectory (e.g. no motion): no ATE, the drift in the estimate's own units
    }
  }
  if (f.size() > seg0) {
    const Eigen::Vector3d start = f[seg0].pose.translation;
    rep.drift_max = 0;
    for (std::size_t t = seg0; t < f.size(); ++t) {
      const double d = scale * (f[t].pose.translation - start).norm();
      rep.curve.drift.push_back(d);
      rep.drift_max = std::max(rep.drift_max, d);
    }
    rep.drift_final = rep.curve.drift.back();
  }
  rep.curve.rule = rule;
  for (const FrameRecord& x : f) {
    rep.curve.alpha.push_back(x.gate.bypass ? std::nan("") : x.gate.alpha);
    rep.curve.beta_mean.push_back(x.gate.beta_mean);
    rep.curve.update_norm.push_back(x.gate.update_norm);
  }
  return rep;
}

void set_update_ratios(std::vector<ProbeRuleReport>& reports, const std::string& reference) {
  const auto ref = std::find_if(reports.begin(), reports.end(), [&](const ProbeRuleReport& r) { return r.rule == reference; });
  if (ref == reports.end() || !(ref->on.mean_update_norm > 0)) return;
  const double base = ref->on.mean_update_norm;
  for (auto& r : reports) r.update_ratio = r.on.mean_update_norm / base;
}

nlohmann::ordered_json probe_json(const std::vector<ProbeRuleReport>& reports, const std::string& input,
                                  std::size_t copies, std::size_t seg0, std::size_t seg1) {
  nlohmann::ordered_json j;
  j["input"] = input;
  j["input_frames"] = seg0;
  j["copies"] = copies;
  j["segment"] = {seg0, seg1 - 1};
  j["rules"] = nlohmann::ordered_json::array();
  for (const auto& r : reports)
    j["rules"].push_back({{"rule", r.rule},
                          {"beta_before", num(r.before.written_beta_mean)},
                          {"beta_segment", num(r.on.written_beta_mean)},
                          {"alpha_min_segment", num(r.on.alpha_min)},
                          {"alpha_mean_segment", num(r.on.alpha_mean)},
                          {"update_norm_segment", num(r.on.mean_update_norm)},
                          {"update_ratio_vs_ttt3r", num(r.update_ratio)},
                          {"drift_max", num(r.drift_max)},
                          {"drift_final", num(r.drift_final)},
                          {"ate_rmse", num(r.ate)},
                          {"horizon_beta", num(r.on.horizon_beta)},
                          {"horizon_afg", num(r.on.horizon_afg)},
                          {"error", r.error.empty() ? nlohmann::ordered_json(nullptr) : nlohmann::ordered_json(r.error)}});
  return j;
}

std::string probe_csv(const std::vector<ProbeRuleReport>& reports) {
  std::string csv = "rule,frame,alpha,beta_mean,update_norm\n";
  for (const auto& r : reports)
    for (std::size_t t = 0; t < r.curve.alpha.size(); ++t) {
      char b[160];
      std::snprintf(b, sizeof b, "%zu,%.9g,%.9g,%.9g\n", t, r.curve.alpha[t], r.curve.beta_mean[t], r.curve.update_norm[t]);
      csv += r.rule + "," + b;
    }
  return csv;
}

}  // namespace afg::runner
