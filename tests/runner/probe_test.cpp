// Tests of reference/runner/probe.hpp: the probe's analytics on records written by hand (3 input frames, then 3
// copies of the last), against values worked out here.
#include <doctest/doctest.h>

#include <algorithm>
#include <cmath>

#include "runner/probe.hpp"

namespace {

using afg::runner::FrameRecord;

// Frame t at position p, with the gate's α and ‖ΔS‖ (frame 0: the bypass frame).
FrameRecord record(int t, Eigen::Vector3d p, double alpha, double update_norm, bool with_gt) {
  FrameRecord r;
  r.timestamp = t;
  r.pose.timestamp = t;
  r.pose.rotation.setIdentity();
  r.pose.translation = p;
  if (with_gt) r.gt = r.pose;
  r.gate.bypass = t == 0;
  r.gate.alpha = alpha;
  r.gate.has_beta = true;
  r.gate.beta_mean = t < 3 ? 0.4 : 0.5;
  r.gate.beta_std = 0.01;
  r.gate.update_norm = update_norm;
  return r;
}

afg::runner::RunResult run(const double (&alpha)[6], const double (&norm)[6], const Eigen::Vector3d (&pos)[6], bool gt) {
  afg::runner::RunResult r;
  for (int t = 0; t < 6; ++t) r.frames.push_back(record(t, pos[t], alpha[t], norm[t], gt));
  r.frames_done = 6;
  return r;
}

}  // namespace

TEST_CASE("probe analytics: segment statistics, drift, update ratio, curves, files") {
  const Eigen::Vector3d still(1, 1, 0);
  // the estimate drifts inside the segment: 0, 0.5, 0.2 from its first frame (no ground truth: drift in its units)
  const Eigen::Vector3d drifting[6] = {{0, 0, 0}, {1, 0, 0}, still, still, still + Eigen::Vector3d(0, 0.5, 0),
                                       still + Eigen::Vector3d(0, 0.2, 0)};
  const double ttt3r_alpha[6] = {1, 1, 1, 1, 1, 1}, ttt3r_norm[6] = {5, 3, 3, 2, 2, 2};
  const double afg_alpha[6] = {1, 0.9, 0.8, 0.2, 0.1, 0.3}, afg_norm[6] = {5, 3, 3, 0.4, 0.6, 0.5};
  std::vector<afg::runner::ProbeRuleReport> reports;
  reports.push_back(afg::runner::analyse_probe_run("ttt3r", run(ttt3r_alpha, ttt3r_norm, drifting, false), 3, 6));
  reports.push_back(afg::runner::analyse_probe_run("afg-img", run(afg_alpha, afg_norm, drifting, false), 3, 6));
  afg::runner::set_update_ratios(reports, "ttt3r");

  const auto& a = reports[1];
  CHECK(a.before.frames == 3);
  CHECK(a.on.frames == 3);
  CHECK(a.before.alpha_min == doctest::Approx(0.8));  // the bypass frame does not count
  CHECK(a.on.alpha_min == doctest::Approx(0.1));
  CHECK(a.on.alpha_mean == doctest::Approx(0.2));
  CHECK(a.before.written_beta_mean == doctest::Approx(0.4));
  CHECK(a.on.written_beta_mean == doctest::Approx(0.5));
  CHECK(a.on.mean_update_norm == doctest::Approx(0.5));
  CHECK(a.on.horizon_afg == doctest::Approx(1 / (0.1 * 0.5)));
  CHECK(reports[0].update_ratio == doctest::Approx(1.0));
  CHECK(a.update_ratio == doctest::Approx(0.25));  // 0.5 against ttt3r's 2
  CHECK(a.drift_max == doctest::Approx(0.5));
  CHECK(a.drift_final == doctest::Approx(0.2));
  CHECK(std::isnan(a.ate));  // no ground truth
  REQUIRE(a.curve.alpha.size() == 6);
  CHECK(std::isnan(a.curve.alpha[0]));  // the bypass frame's α is not drawn
  CHECK(a.curve.alpha[4] == doctest::Approx(0.1));
  CHECK(a.curve.drift.size() == 3);
  CHECK(a.curve.cumulative_ate.empty());

  const auto j = afg::runner::probe_json(reports, "synthetic:room", 3, 3, 6);
  CHECK(j["input_frames"] == 3);
  CHECK(j["segment"][0] == 3);
  CHECK(j["segment"][1] == 5);
  REQUIRE(j["rules"].size() == 2);
  CHECK(j["rules"][1]["rule"] == "afg-img");
  CHECK(j["rules"][1]["update_ratio_vs_ttt3r"].get<double>() == doctest::Approx(0.25));
  CHECK(j["rules"][1]["ate_rmse"].is_null());
  CHECK(j["rules"][1]["error"].is_null());
  const std::string csv = afg::runner::probe_csv(reports);
  CHECK(std::count(csv.begin(), csv.end(), '\n') == 1 + 2 * 6);
  CHECK(csv.find("afg-img,4,0.1,0.5,0.6\n") != std::string::npos);
}

TEST_CASE("probe analytics: with ground truth the ATE is computed, and a missing reference leaves the ratios unset") {
  const Eigen::Vector3d pos[6] = {{0, 0, 0}, {1, 0, 0}, {1, 1, 0}, {1, 1, 0}, {1, 1, 0}, {1, 1, 0}};
  const double alpha[6] = {1, 1, 1, 1, 1, 1}, norm[6] = {1, 1, 1, 1, 1, 1};
  std::vector<afg::runner::ProbeRuleReport> reports{
      afg::runner::analyse_probe_run("afg-pose", run(alpha, norm, pos, true), 3, 6)};
  afg::runner::set_update_ratios(reports, "ttt3r");
  CHECK(std::isnan(reports[0].update_ratio));
  CHECK(reports[0].ate == doctest::Approx(0.0).epsilon(1e-9));  // the estimate is the ground truth
  CHECK(reports[0].drift_max == doctest::Approx(0.0));
  CHECK(reports[0].curve.cumulative_ate.size() == 6);
}
