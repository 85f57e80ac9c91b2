#include "cli/eval_command.hpp"

#include <doctest/doctest.h>

#include <CLI/CLI.hpp>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <sstream>

#include "eval/depth_io.hpp"
#include "eval/trajectory.hpp"
#include "../eval/test_util.hpp"

using namespace afg::eval;
using afg::cli::add_eval_command;
using afg::cli::run_cli;
using afg::eval::test::TempDir;
using afg::eval::test::write_text;

namespace {

struct Run {
  int code;
  std::string out, err;
};

Run run(const std::vector<std::string>& args) {
  CLI::App app{"afg", "afg"};
  app.require_subcommand(1);
  std::ostringstream out, err;
  add_eval_command(app, out, err);
  const int code = run_cli(app, args, out, err);
  return {code, out.str(), err.str()};
}

double value(const std::string& text, const std::string& key) {
  const auto p = text.find(key + ": ");
  REQUIRE(p != std::string::npos);
  return std::stod(text.substr(p + key.size() + 2));
}

Trajectory line(int n, double scale, double z_offset) {
  Trajectory t;
  for (int i = 0; i < n; ++i) {
    Pose p;
    p.timestamp = i * 0.1;
    p.translation = scale * Eigen::Vector3d(i, 0.1 * i * i, z_offset + std::sin(i));
    t.push_back(p);
  }
  return t;
}

}  // namespace

TEST_SUITE("eval_command") {

TEST_CASE("eval traj prints name: value lines and JSON") {
  TempDir dir;
  write_tum(dir.file("gt.txt"), line(20, 1.0, 0.0));
  Trajectory est = line(20, 1.0, 0.0);
  est[7].translation.x() += 0.2;
  write_tum(dir.file("est.txt"), est);
  auto r = run({"eval", "traj", "--gt", dir.file("gt.txt"), "--est", dir.file("est.txt"), "--align", "none"});
  CHECK(r.code == 0);
  CHECK(r.err.empty());
  CHECK(value(r.out, "matched") == 20);
  CHECK(value(r.out, "ate_rmse") == doctest::Approx(0.2 / std::sqrt(20.0)).epsilon(1e-5));
  CHECK(value(r.out, "ate_max") == doctest::Approx(0.2).epsilon(1e-5));
  CHECK(r.out.find("rpe_rot_rmse_deg: ") != std::string::npos);
  CHECK(r.out.find("alignment: none") != std::string::npos);

  r = run({"eval", "traj", "--gt", dir.file("gt.txt"), "--est", dir.file("est.txt"), "--json"});
  CHECK(r.code == 0);
  const auto j = nlohmann::json::parse(r.out);
  CHECK(j["alignment"] == "sim3");
  CHECK(j["matched"] == 20);
  CHECK(j["ate_rmse"].get<double>() < 0.2);

  write_kitti(dir.file("gt.kitti"), line(20, 1.0, 0.0));
  write_kitti(dir.file("est.kitti"), line(20, 2.0, 0.0));
  r = run({"eval", "traj", "--gt", dir.file("gt.kitti"), "--est", dir.file("est.kitti"), "--format", "kitti"});
  CHECK(r.code == 0);
  CHECK(value(r.out, "ate_rmse") < 1e-6);
  CHECK(value(r.out, "scale") == doctest::Approx(0.5).epsilon(1e-6));
}

TEST_CASE("eval traj: usage errors exit 2, runtime errors exit 1 with a one-line message") {
  TempDir dir;
  write_tum(dir.file("gt.txt"), line(5, 1, 0));
  write_text(dir.file("bad.txt"), "0 0 0 0 0 0 0 1\n0.1 0 0 0 0 0 1\n");
  CHECK(run({"eval", "traj", "--gt", dir.file("gt.txt")}).code == 2);  // --est missing
  CHECK(run({"eval", "traj", "--gt", dir.file("gt.txt"), "--est", dir.file("gt.txt"), "--align", "sim2"}).code == 2);
  CHECK(run({"eval", "traj", "--gt", dir.file("gt.txt"), "--est", dir.file("missing.txt")}).code == 2);
  CHECK(run({"eval"}).code == 2);
  const auto r = run({"eval", "traj", "--gt", dir.file("gt.txt"), "--est", dir.file("bad.txt")});
  CHECK(r.code == 1);
  CHECK(r.err.find(dir.file("bad.txt") + ":2:") != std::string::npos);
  CHECK(std::count(r.err.begin(), r.err.end(), '\n') == 1);
  const auto h = run({"eval", "traj", "--help"});
  CHECK(h.code == 0);
  CHECK(h.out.find("Examples:") != std::string::npos);
  CHECK(h.out.find("--align") != std::string::npos);
  CHECK(run({"eval", "depth", "--help"}).out.find("Examples:") != std::string::npos);
}

TEST_CASE("eval depth over folders for each alignment") {
  TempDir dir;
  std::filesystem::create_directories(dir.file("gt"));
  std::filesystem::create_directories(dir.file("pred"));
  for (int f = 0; f < 3; ++f) {
    DepthMap g, p;
    g.width = p.width = 4;
    g.height = p.height = 2;
    for (int i = 0; i < 8; ++i) {
      g.data.push_back(1.0f + 0.5f * static_cast<float>(i + f));
      p.data.push_back(2.0f * g.data.back() + 0.5f);  // scale-shift recovers exactly
    }
    g.data[0] = 0.0f;  // invalid
    write_depth_png16(dir.file("gt/" + std::to_string(f) + ".png"), g);
    write_npy(dir.file("pred/" + std::to_string(f) + ".npy"), p);
  }
  auto r = run({"eval", "depth", "--gt", dir.file("gt"), "--pred", dir.file("pred"), "--align", "scale-shift"});
  CHECK(r.code == 0);
  CHECK(value(r.out, "valid_pixels") == 21);
  CHECK(value(r.out, "abs_rel") < 1e-4);
  CHECK(value(r.out, "delta_1_25") == 1.0);
  CHECK(value(r.out, "scale") == doctest::Approx(0.5).epsilon(1e-4));
  r = run({"eval", "depth", "--gt", dir.file("gt"), "--pred", dir.file("pred")});
  CHECK(r.code == 0);
  CHECK(r.out.find("alignment: metric") != std::string::npos);
  CHECK(value(r.out, "abs_rel") > 1.0);
  r = run({"eval", "depth", "--gt", dir.file("gt"), "--pred", dir.file("pred"), "--align", "median", "--json"});
  CHECK(nlohmann::json::parse(r.out)["abs_rel"].get<double>() < 0.2);
  CHECK(run({"eval", "depth", "--gt", dir.file("gt"), "--pred", dir.file("pred"), "--align", "lstsq"}).code == 2);
  std::filesystem::remove(dir.file("pred/2.npy"));
  r = run({"eval", "depth", "--gt", dir.file("gt"), "--pred", dir.file("pred")});
  CHECK(r.code == 1);
  CHECK(r.err.find("holds 3 depth maps") != std::string::npos);
}

}  // TEST_SUITE
