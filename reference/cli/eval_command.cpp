#include "cli/eval_command.hpp"

#include <CLI/CLI.hpp>
#include <cstdio>
#include <filesystem>
#include <iostream>
#include <memory>
#include <nlohmann/json.hpp>
#include <ostream>

#include "eval/depth_io.hpp"
#include "eval/depth_metrics.hpp"
#include "eval/error.hpp"
#include "eval/image.hpp"
#include "eval/trajectory.hpp"

namespace afg::cli {

using namespace afg::eval;  // the readers and metrics this command wraps
namespace {

struct TrajArgs {
  std::string gt, est, format = "tum", gt_format, est_format, align = "sim3";
  double max_diff = kDefaultMaxTimeDifference;
  std::size_t delta = 1;
  bool json = false;
};

struct DepthArgs {
  std::string gt, pred, align = "metric";
  double gt_scale = kMillimetresPerMetre, pred_scale = kMillimetresPerMetre, max_depth = 0.0;
  bool json = false;
};

using Figures = std::vector<std::pair<std::string, nlohmann::json>>;

void print(const Figures& f, bool json, std::ostream& out) {
  if (json) {
    nlohmann::ordered_json j;
    for (const auto& [k, v] : f) j[k] = v;
    out << j.dump(2) << "\n";
    return;
  }
  for (const auto& [k, v] : f) {
    if (v.is_number_float()) {
      char b[64];
      std::snprintf(b, sizeof b, "%.6g", v.get<double>());
      out << k << ": " << b << "\n";
    } else if (v.is_string()) {
      out << k << ": " << v.get<std::string>() << "\n";
    } else {
      out << k << ": " << v.dump() << "\n";
    }
  }
}

void add_stats(Figures& f, const std::string& prefix, const ErrorStats& s, const std::string& suffix = "") {
  f.emplace_back(prefix + "_rmse" + suffix, s.rmse);
  f.emplace_back(prefix + "_mean" + suffix, s.mean);
  f.emplace_back(prefix + "_median" + suffix, s.median);
  f.emplace_back(prefix + "_max" + suffix, s.max);
}

int run_traj(const TrajArgs& a, std::ostream& out) {
  const auto gf = parse_trajectory_format(a.gt_format.empty() ? a.format : a.gt_format);
  const auto ef = parse_trajectory_format(a.est_format.empty() ? a.format : a.est_format);
  const Trajectory gt = read_trajectory(a.gt, gf), est = read_trajectory(a.est, ef);
  TrajectoryEvalOptions o;
  o.alignment = parse_alignment(a.align);
  o.max_time_difference = a.max_diff;
  o.rpe_delta = a.delta;
  const TrajectoryMetrics m = evaluate_trajectory(gt, est, o);
  Figures f;
  f.emplace_back("gt_poses", m.gt_poses);
  f.emplace_back("est_poses", m.est_poses);
  f.emplace_back("matched", m.matched);
  f.emplace_back("max_time_difference", a.max_diff);
  f.emplace_back("alignment", to_string(o.alignment));
  f.emplace_back("scale", m.alignment.scale);
  add_stats(f, "ate", m.ate);
  f.emplace_back("rpe_delta", m.rpe_trans.count ? a.delta : 0);
  add_stats(f, "rpe_trans", m.rpe_trans);
  add_stats(f, "rpe_rot", m.rpe_rot_deg, "_deg");
  print(f, a.json, out);
  return 0;
}

std::vector<std::string> depth_files(const std::string& dir) {
  namespace fs = std::filesystem;
  std::error_code ec;
  if (!fs::is_directory(dir, ec)) throw IoError("'" + dir + "' is not a readable folder");
  std::vector<std::string> names;
  for (fs::directory_iterator it(dir, ec), end; !ec && it != end; it.increment(ec)) {
    if (!it->is_regular_file(ec)) continue;
    std::string ext = it->path().extension().string();
    for (char& c : ext) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
    if (ext == ".png" || ext == ".npy") names.push_back(it->path().filename().string());
  }
  if (ec) throw IoError("cannot list folder '" + dir + "': " + ec.message());
  std::sort(names.begin(), names.end(), natural_less);
  for (auto& n : names) n = (fs::path(dir) / n).string();
  return names;
}

int run_depth(const DepthArgs& a, std::ostream& out) {
  const auto align = parse_depth_alignment(a.align);
  const auto gf = depth_files(a.gt), pf = depth_files(a.pred);
  if (gf.empty()) throw FormatError("'" + a.gt + "' holds no .png or .npy depth map");
  if (gf.size() != pf.size())
    throw EvalError("'" + a.gt + "' holds " + std::to_string(gf.size()) + " depth maps but '" + a.pred + "' holds " +
                    std::to_string(pf.size()));
  std::vector<DepthMap> g, p;
  for (std::size_t i = 0; i < gf.size(); ++i) {
    g.push_back(read_depth(gf[i], a.gt_scale));
    p.push_back(read_depth(pf[i], a.pred_scale));
    if (g.back().width != p.back().width || g.back().height != p.back().height)
      throw EvalError("'" + gf[i] + "' is " + std::to_string(g.back().width) + "x" + std::to_string(g.back().height) + " but '" +
                      pf[i] + "' is " + std::to_string(p.back().width) + "x" + std::to_string(p.back().height));
  }
  const DepthMetrics m = depth_metrics(g, p, align, a.max_depth);
  Figures f;
  f.emplace_back("frames", m.frames);
  f.emplace_back("valid_pixels", m.valid_pixels);
  f.emplace_back("alignment", to_string(align));
  f.emplace_back("scale", m.scale);
  f.emplace_back("shift", m.shift);
  f.emplace_back("abs_rel", m.abs_rel);
  f.emplace_back("rmse", m.rmse);
  f.emplace_back("delta_1_25", m.delta_1_25);
  print(f, a.json, out);
  return 0;
}

// Runs fn; a library error becomes CLI::RuntimeError("afg eval <cmd>: <message>", 1), which the tool's main
// prints as one line before exiting with 1.
template <class Fn>
void guarded(const char* cmd, Fn fn) {
  try {
    fn();
  } catch (const std::exception& e) {
    std::string msg = e.what();
    for (char& c : msg)
      if (c == '\n') c = ' ';
    throw CLI::RuntimeError(std::string("afg eval ") + cmd + ": " + msg, 1);
  }
}

}  // namespace

void add_eval_command(CLI::App& app) { add_eval_command(app, std::cout, std::cerr); }

void add_eval_command(CLI::App& app, std::ostream& out, std::ostream& /*err*/) {
  CLI::App* ev = app.add_subcommand("eval", "Evaluate trajectories and depth maps against ground truth");
  ev->require_subcommand(1);
  ev->footer(
      "Examples:\n"
      "  afg eval traj --gt groundtruth.txt --est out/trajectory.txt\n"
      "  afg eval depth --gt gt_depth/ --pred out/depth/ --align median");

  auto ta = std::make_shared<TrajArgs>();
  CLI::App* tr = ev->add_subcommand("traj", "ATE (after Umeyama alignment) and RPE of an estimated trajectory");
  tr->add_option("--gt", ta->gt, "ground-truth trajectory file")->required()->check(CLI::ExistingFile);
  tr->add_option("--est", ta->est, "estimated trajectory file")->required()->check(CLI::ExistingFile);
  tr->add_option("--format", ta->format, "file format of both: tum (timestamp tx ty tz qx qy qz qw) or kitti (3x4 per line)")
      ->check(CLI::IsMember({"tum", "kitti"}))
      ->capture_default_str();
  tr->add_option("--gt-format", ta->gt_format, "format of --gt only (overrides --format)")->check(CLI::IsMember({"tum", "kitti"}));
  tr->add_option("--est-format", ta->est_format, "format of --est only (overrides --format)")->check(CLI::IsMember({"tum", "kitti"}));
  tr->add_option("--align", ta->align, "alignment before the errors: sim3 (Umeyama with scale), se3, none")
      ->check(CLI::IsMember({"sim3", "se3", "none"}))
      ->capture_default_str();
  tr->add_option("--max-diff", ta->max_diff, "timestamp association tolerance in seconds (TUM associate.py)")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  tr->add_option("--delta", ta->delta, "RPE step in associated frames")->check(CLI::PositiveNumber)->capture_default_str();
  tr->add_flag("--json", ta->json, "print one JSON object instead of name: value lines");
  tr->footer(
      "Prints ate_rmse/mean/median/max (m), rpe_trans_* (m per delta) and rpe_rot_*_deg (degrees per delta).\n"
      "RPE follows the TUM benchmark: E_i = (G_i^-1 G_i+d)^-1 (P_i^-1 P_i+d) on the aligned estimate.\n"
      "KITTI files have no timestamps: pose i gets timestamp i.\n"
      "Examples:\n"
      "  afg eval traj --gt groundtruth.txt --est out/trajectory.txt\n"
      "  afg eval traj --gt 00.txt --est out/poses_kitti.txt --format kitti --align se3 --json");
  tr->callback([ta, &out] { guarded("traj", [&] { run_traj(*ta, out); }); });

  auto da = std::make_shared<DepthArgs>();
  CLI::App* dp = ev->add_subcommand("depth", "AbsRel, RMSE and delta<1.25 of predicted depth maps on valid pixels");
  dp->add_option("--gt", da->gt, "folder of ground-truth depth maps (.png 16-bit or .npy float32)")->required();
  dp->add_option("--pred", da->pred, "folder of predicted depth maps (.png 16-bit or .npy float32)")->required();
  dp->add_option("--align", da->align, "metric (none), median (scale), scale-shift (least squares), fitted over all frames")
      ->check(CLI::IsMember({"metric", "median", "scale-shift"}))
      ->capture_default_str();
  dp->add_option("--gt-scale", da->gt_scale, "PNG units per metre of --gt (1000 = millimetres; TUM RGB-D uses 5000)")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  dp->add_option("--pred-scale", da->pred_scale, "PNG units per metre of --pred")->check(CLI::PositiveNumber)->capture_default_str();
  dp->add_option("--max-depth", da->max_depth, "ignore ground truth at or beyond this depth in metres (0: no limit)")
      ->check(CLI::NonNegativeNumber)
      ->capture_default_str();
  dp->add_flag("--json", da->json, "print one JSON object instead of name: value lines");
  dp->footer(
      "Files are paired in natural order; valid pixels have finite ground truth > 0 and a finite prediction.\n"
      "Examples:\n"
      "  afg eval depth --gt gt_depth/ --pred out/depth/ --align median\n"
      "  afg eval depth --gt tum/depth/ --gt-scale 5000 --pred out/depth/ --align scale-shift --json");
  dp->callback([da, &out] { guarded("depth", [&] { run_depth(*da, out); }); });
}

int run_cli(CLI::App& app, const std::vector<std::string>& args, std::ostream& out, std::ostream& err) {
  std::vector<std::string> rev(args.rbegin(), args.rend());  // CLI11 takes them reversed
  try {
    app.parse(rev);
  } catch (const CLI::CallForHelp& e) {
    app.exit(e, out, err);
    return 0;
  } catch (const CLI::CallForAllHelp& e) {
    app.exit(e, out, err);
    return 0;
  } catch (const CLI::CallForVersion& e) {
    app.exit(e, out, err);
    return 0;
  } catch (const CLI::RuntimeError& e) {
    if (e.get_exit_code() != 0) err << e.what() << "\n";
    return e.get_exit_code();
  } catch (const CLI::ParseError& e) {
    app.exit(e, out, err);
    return 2;
  }
  return 0;
}

}  // namespace afg::cli
