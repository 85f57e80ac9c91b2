// The redundancy-injection probe's analytics (the AFG paper's appendix A), from the per-frame records of one run per
// rule over the same stream: the input frames [0, seg0) followed by pixel-identical copies of the last, [seg0, seg1)
// (the camera is still there, so any motion of the estimate inside the segment is drift).
//
//   per rule:  gate statistics before and on the segment (afg::RunStatistics: β̄_w, α_min, mean ‖ΔS‖, horizons),
//              the segment's mean update against the reference rule's (ttt3r), the drift ‖x̂_t − x̂_seg0‖ inside the
//              segment (scaled by the Sim(3) alignment when every frame has ground truth), the ATE, and the curves
//              of probe.svg (α, β̄, ‖ΔS‖ per frame, drift, cumulative ATE).
// `afg probe` (reference/cli/probe_command.cpp) runs the rules, prints the table and writes these as files.
#pragma once

#include <cstddef>
#include <limits>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "eval/svg_plot.hpp"
#include "runner/stream_runner.hpp"

namespace afg::runner {

struct ProbeRuleReport {
  static constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
  std::string rule;
  afg::RunSummary before, on;  // frames [0, seg0) and [seg0, seg1)
  double update_ratio = kNaN;  // on.mean_update_norm / the reference rule's
  double drift_max = kNaN, drift_final = kNaN, ate = kNaN;
  afg::eval::ProbeCurve curve;
  std::string error;  // the run's error ("" when it completed)
};

// The report of one rule's run (run.frames: every frame's record, RunConfig::keep_records).
ProbeRuleReport analyse_probe_run(const std::string& rule, const RunResult& run, std::size_t seg0, std::size_t seg1);

// Sets every report's update_ratio against the report of `reference` (unchanged when it is missing or wrote nothing).
void set_update_ratios(std::vector<ProbeRuleReport>& reports, const std::string& reference = "ttt3r");

// probe.json: the input, the segment and one object per rule; probe.csv: rule,frame,alpha,beta_mean,update_norm.
nlohmann::ordered_json probe_json(const std::vector<ProbeRuleReport>& reports, const std::string& input,
                                  std::size_t copies, std::size_t seg0, std::size_t seg1);
std::string probe_csv(const std::vector<ProbeRuleReport>& reports);

}  // namespace afg::runner
