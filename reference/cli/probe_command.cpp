// `afg probe`: the AFG paper's redundancy-injection probe (appendix A). The input stream is followed by M
// pixel-identical copies of its last frame (GT pose held); every rule runs on the same stream and we report, per
// rule (runner/probe.hpp computes them): β̄ before and on the injected segment, α_min on it, the mean update norm
// ‖ΔS_t‖ on it and its ratio to ttt3r's, the drift inside it, the ATE, and the horizons 1/β̄ and 1/(α_min·β̄).
// Outputs: a table on stdout, probe.svg (four panels), probe.json, probe.csv, and each rule's run outputs in
// <out>/<rule>/.
#include <algorithm>
#include <CLI/CLI.hpp>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <iostream>
#include <memory>
#include <nlohmann/json.hpp>

#include "afg/gate/spec.hpp"
#include "cli/commands.hpp"
#include "cli/stream_commands.hpp"
#include "eval/frame_source.hpp"
#include "eval/svg_plot.hpp"
#include "runner/probe.hpp"
#include "model/session.hpp"

namespace afg::cli {
namespace {

namespace ev = afg::eval;

std::string folder_name(const std::string& rule) {
  std::string s;
  for (char c : rule) s += (std::isalnum(static_cast<unsigned char>(c)) || c == '-' || c == '.' || c == '=') ? c : '_';
  return s.empty() ? "rule" : s;
}

}  // namespace

void add_probe_command(CLI::App& app) {
  struct Options {
    ModelOptions model;
    std::string input, out;
    std::vector<std::string> rules;
    std::size_t copies = 100, stride = 1, max_frames = 0;
    int size = 0, reset_interval = 0;  // size 0: the model's own
  };
  auto opt = std::make_shared<Options>();
  CLI::App* cmd = app.add_subcommand("probe", "the paper's redundancy-injection probe: append M identical frames, compare rules");
  add_model_options(*cmd, opt->model);
  cmd->add_option("--input", opt->input, "image folder | TUM RGB-D folder | KITTI sequence | synthetic:room,...")->required();
  cmd->add_option("--rule", opt->rules, "a rule to compare (repeat the option; default: ttt3r, afg-img, afg-pose; ttt3r always runs)");
  cmd->add_option("--copies", opt->copies, "M: pixel-identical copies of the last frame appended")
      ->check(CLI::Range(std::size_t{1}, std::size_t{1000000}))
      ->capture_default_str();
  cmd->add_option("--size", opt->size,
                  "model input long side (default: the size the model folder was built for, else 512; the resized "
                  "image is cropped to multiples of 16, as CUT3R does)")
      ->check(CLI::Range(16, 4096));
  cmd->add_option("--reset-interval", opt->reset_interval, "reset state and memory after every R frames (0: never)")
      ->check(CLI::NonNegativeNumber);
  cmd->add_option("--stride", opt->stride, "use every N-th frame of the input")->check(CLI::PositiveNumber);
  cmd->add_option("--max-frames", opt->max_frames, "use the first N frames of the input (0: all)")->check(CLI::NonNegativeNumber);
  cmd->add_option("--out", opt->out, "output folder")->required();
  cmd->footer(
      "Random weights show the gate mechanics (α falls to its floor on the duplicates, ‖ΔS‖ shrinks), not the geometry.\n"
      "Examples:\n"
      "  afg probe --random tiny --input synthetic:room,frames=60,size=64x48 --size 64 --copies 40 --out probe/\n"
      "  afg probe --model cut3r_512/ --input walking_xyz/ --max-frames 500 --copies 100 --out probe/ \\\n"
      "            --rule ttt3r --rule afg-img --rule afg-pose");
  cmd->callback([opt]() {
    std::vector<std::string> rules = opt->rules.empty() ? std::vector<std::string>{"ttt3r", "afg-img", "afg-pose"} : opt->rules;
    if (std::find(rules.begin(), rules.end(), "ttt3r") == rules.end()) rules.insert(rules.begin(), "ttt3r");
    for (const std::string& rule : rules) {
      try {
        afg::parse_spec(rule);
      } catch (const afg::SpecError& e) {
        throw CLI::ValidationError("--rule", e.what());  // a usage error: exit 2
      }
    }
    std::shared_ptr<const afg::ref::Model> model;
    std::size_t n_input = 0;
    ev::SourceOptions so;
    so.stride = opt->stride;
    so.max_frames = opt->max_frames;
    so.load_depth = false;
    try {
      model = load_model(opt->model);
      n_input = ev::open_source(opt->input, so)->size();
    } catch (const std::exception& e) {
      throw CLI::RuntimeError(std::string("afg probe: ") + e.what(), 1);
    }
    const std::size_t seg0 = n_input, seg1 = n_input + opt->copies;  // [seg0, seg1)
    std::vector<runner::ProbeRuleReport> reports;
    std::string first_error;
    for (const std::string& rule : rules) {
      runner::RunConfig cfg;
      cfg.rule = rule;
      cfg.size = opt->size > 0 ? opt->size : model->config().preferred_long_side();
      cfg.reset_interval = opt->reset_interval;
      cfg.out = (std::filesystem::path(opt->out) / folder_name(rule)).string();
      cfg.write_depth = cfg.write_ply = false;
      cfg.keep_records = true;  // the probe's segment statistics and curves need every frame (short runs)
      cfg.model_label = opt->model.random.empty() ? opt->model.dir : "random:" + opt->model.random;
      runner::RunResult r;
      try {
        auto src = ev::append_copies(ev::open_source(opt->input, so), opt->copies);
        r = runner::run_stream(model, *src, cfg);
      } catch (const std::exception& e) {
        r.error = e.what();
      }
      if (!r.error.empty() && first_error.empty()) first_error = rule + ": " + r.error;
      reports.push_back(runner::analyse_probe_run(rule, r, seg0, seg1));
    }
    runner::set_update_ratios(reports, "ttt3r");

    // Table.
    std::printf("redundancy-injection probe: %zu input frames + %zu copies of the last (frames %zu-%zu)\n", n_input,
                opt->copies, seg0, seg1 - 1);
    int name_width = 22;  // the rule column fits the longest spec
    for (const auto& r : reports) name_width = std::max(name_width, static_cast<int>(r.rule.size()));
    std::printf("%-*s %9s %9s %9s %11s %9s %10s %10s %8s %10s\n", name_width, "rule", "beta_pre", "beta_seg", "alpha_min",
                "update_seg", "vs_ttt3r", "drift_max", "ate_rmse", "1/beta", "1/(a*b)");
    for (const auto& r : reports)
      std::printf("%-*s %9.4f %9.4f %9.4f %11.4g %9.3f %10.4g %10.4g %8.2f %10.2f\n", name_width, r.rule.c_str(),
                  r.before.written_beta_mean, r.on.written_beta_mean, r.on.alpha_min, r.on.mean_update_norm,
                  r.update_ratio, r.drift_max, r.ate, r.on.horizon_beta, r.on.horizon_afg);
    try {
      std::vector<ev::ProbeCurve> curves;
      for (const auto& r : reports) curves.push_back(r.curve);
      const std::filesystem::path o(opt->out);
      ev::write_text_file((o / "probe.json").string(),
                          runner::probe_json(reports, opt->input, opt->copies, seg0, seg1).dump(2) + "\n");
      ev::write_text_file((o / "probe.csv").string(), runner::probe_csv(reports));
      ev::write_text_file((o / "probe.svg").string(),
                          ev::probe_svg(curves, {static_cast<double>(seg0), static_cast<double>(seg1 - 1)}));
    } catch (const std::exception& e) {
      throw CLI::RuntimeError(std::string("afg probe: ") + e.what(), 1);
    }
    if (!first_error.empty()) throw CLI::RuntimeError("afg probe: " + first_error, 1);
  });
}

}  // namespace afg::cli
