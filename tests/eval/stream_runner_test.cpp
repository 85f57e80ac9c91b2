// Tests of the streaming runner's library interface (reference/cli/stream_runner.hpp): bounded memory (no per-frame
// records unless asked, gates.svg from a bounded number of bins), running gate statistics, and the end-of-run ATE
// read back from the files against the one computed from in-memory records.
#include <doctest/doctest.h>

#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>

#include "cli/stream_runner.hpp"
#include "eval/frame_source.hpp"
#include "eval/trajectory.hpp"
#include "model/session.hpp"
#include "test_util.hpp"

namespace {

std::string slurp(const std::string& path) {
  std::ifstream in(path);
  std::stringstream s;
  s << in.rdbuf();
  return s.str();
}

afg::cli::RunResult run(const std::string& out, std::size_t plot_points, bool keep) {
  static const auto model = afg::ref::Model::random("tiny", 3);
  afg::cli::RunConfig cfg;
  cfg.rule = "afg-img";
  cfg.out = out;
  cfg.size = 64;
  cfg.write_depth = cfg.write_ply = false;
  cfg.plot_points = plot_points;
  cfg.keep_records = keep;
  const auto source = afg::eval::open_source("synthetic:room,frames=40,size=64x48,seed=2");
  return afg::cli::run_stream(model, *source, cfg);
}

}  // namespace

TEST_CASE("a run keeps no per-frame records unless asked, and its statistics match the records") {
  afg::eval::test::TempDir dir;
  const auto lean = run(dir.file("lean"), 8, false), full = run(dir.file("full"), 4096, true);
  REQUIRE(lean.error.empty());
  REQUIRE(full.error.empty());
  CHECK(lean.frames_done == 40);
  CHECK(lean.frames.empty());
  CHECK(full.frames_done == 40);
  REQUIRE(full.frames.size() == 40);

  const auto s = nlohmann::json::parse(slurp(dir.file("lean") + "/summary.json"));
  const afg::cli::GateStats g = afg::cli::gate_stats(full.frames, 0, 40);
  CHECK(s["frames"] == 40);
  CHECK(s["gates"]["alpha_mean"].get<double>() == doctest::Approx(g.alpha_mean).epsilon(1e-12));
  CHECK(s["gates"]["alpha_min"].get<double>() == doctest::Approx(g.alpha_min).epsilon(1e-12));
  CHECK(s["gates"]["beta_mean"].get<double>() == doctest::Approx(g.beta_mean).epsilon(1e-12));
  CHECK(s["horizon"]["afg"].get<double>() == doctest::Approx(g.horizon_afg).epsilon(1e-12));

  // ATE from trajectory.txt + groundtruth.txt (read back) against the in-memory poses (file rounding: 9 digits)
  afg::eval::Trajectory gt, est;
  for (const auto& f : full.frames) gt.push_back(*f.gt), est.push_back(f.pose);
  const auto m = afg::eval::evaluate_trajectory(gt, est);
  CHECK(s["ate"]["rmse"].get<double>() == doctest::Approx(m.ate.rmse).epsilon(1e-6));
  CHECK(s["ate"]["max"].get<double>() == doctest::Approx(m.ate.max).epsilon(1e-6));
}

TEST_CASE("gates.svg of a long run is drawn from bins of 2^k frames, at most plot_points of them") {
  afg::eval::test::TempDir dir;
  // 40 frames, 8 bins: widths 1 -> 2 (frame 8) -> 4 (frame 24) -> 8 (frame 40): 4 full bins of 8 frames
  REQUIRE(run(dir.file("a"), 8, false).error.empty());
  const std::string svg = slurp(dir.file("a") + "/gates.svg");
  CHECK(svg.find("(means of 8 frames)") != std::string::npos);
  REQUIRE(run(dir.file("b"), 4096, false).error.empty());
  CHECK(slurp(dir.file("b") + "/gates.svg").find("(means of") == std::string::npos);
}

TEST_CASE("GateStatsAccumulator: bypass frames count for the update norm only") {
  afg::cli::GateStatsAccumulator acc;
  afg::cli::FrameRecord f;
  f.bypass = true;
  f.alpha = 1;
  f.update_norm = 4;
  acc.add(f);
  f.bypass = false;
  f.alpha = 0.5;
  f.beta_mean = 0.25;
  f.update_norm = 2;
  acc.add(f);
  f.alpha = 0.7;
  acc.add(f);
  const auto s = acc.stats();
  CHECK(s.frames == 3);
  CHECK(s.alpha_mean == doctest::Approx(0.6));
  CHECK(s.alpha_min == 0.5);
  CHECK(s.beta_mean == 0.25);
  CHECK(s.update_norm_mean == doctest::Approx(8.0 / 3));
  CHECK(s.horizon_beta == 4);
  CHECK(s.horizon_afg == 8);
}
