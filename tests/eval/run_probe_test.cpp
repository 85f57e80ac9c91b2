// End-to-end tests of `afg run` and `afg probe` (reference/runner/stream_runner.hpp, reference/runner/probe.hpp) through the real executable:
// a random-weight tiny model on synthetic scenes, outputs re-read with afg::eval's readers.
#include <doctest/doctest.h>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <string>
#include <tuple>
#include <sys/wait.h>

#include "eval/depth_io.hpp"
#include "eval/image.hpp"
#include "eval/ply.hpp"
#include "eval/trajectory.hpp"
#include "test_util.hpp"

using namespace afg::eval;
using afg::eval::test::TempDir;

namespace {

struct Result {
  int code;
  std::string out, err;
};

std::string slurp(const std::string& path) {
  std::ifstream in(path);
  std::stringstream s;
  s << in.rdbuf();
  return s.str();
}

Result run_afg(const TempDir& dir, const std::string& args) {
  const std::string out = dir.file("stdout.txt"), err = dir.file("stderr.txt");
  const std::string cmd = std::string("'") + AFG_CLI_PATH + "' " + args + " > '" + out + "' 2> '" + err + "'";
  const int status = std::system(cmd.c_str());
  return {WIFEXITED(status) ? WEXITSTATUS(status) : -1, slurp(out), slurp(err)};
}

nlohmann::json json_file(const std::string& path) { return nlohmann::json::parse(slurp(path)); }

}  // namespace

TEST_SUITE("run_probe") {

TEST_CASE("a 30-frame synthetic run writes every output file") {
  TempDir dir;
  const std::string o = dir.file("run");
  const Result r = run_afg(dir, "run --random tiny --input synthetic:room,frames=30,size=64x48 --size 64 --rule afg-img --out '" + o + "'");
  INFO(r.err);
  REQUIRE(r.code == 0);
  namespace fs = std::filesystem;
  for (const char* f : {"trajectory.txt", "poses_kitti.txt", "focal.txt", "gates.csv", "gates.svg", "points.ply",
                        "groundtruth.txt", "summary.json"})
    CHECK(fs::exists(fs::path(o) / f));
  const Trajectory t = read_tum(o + "/trajectory.txt");
  CHECK(t.size() == 30);
  CHECK(t[1].timestamp == doctest::Approx(1.0 / 30).epsilon(1e-5));
  CHECK(read_kitti(o + "/poses_kitti.txt").size() == 30);
  CHECK(read_tum(o + "/groundtruth.txt").size() == 30);
  for (int f : {0, 29}) {
    char name[16];
    std::snprintf(name, sizeof name, "/%06d", f);
    const DepthMap png = read_depth_png16(o + "/depth" + name + ".png");
    const DepthMap npy = read_npy(o + "/depth" + name + ".npy");
    CHECK(png.width == 64);
    CHECK(png.height == 48);
    CHECK(npy.width == 64);
    for (std::size_t i = 0; i < npy.data.size(); i += 97)
      if (npy.data[i] > 0 && npy.data[i] < 65) CHECK(std::abs(png.data[i] - npy.data[i]) <= 0.0005f + 1e-6f);
  }
  CHECK(read_ply(o + "/points.ply").size() > 0);
  const auto s = json_file(o + "/summary.json");
  CHECK(s["frames"] == 30);
  CHECK(s["rule"] == "afg-img");
  CHECK(s["error"].is_null());
  CHECK(s["image_size"][0] == 64);
  CHECK(s["frames_per_second"].get<double>() == doctest::Approx(30 / s["seconds"].get<double>()).epsilon(1e-12));
  {  // the ATE of summary.json: mean <= RMSE <= max, and no worse than a translation-only alignment of the files
    const Trajectory gt = read_tum(o + "/groundtruth.txt");
    REQUIRE(gt.size() == t.size());
    std::vector<Eigen::Vector3d> a, b;
    for (std::size_t i = 0; i < t.size(); ++i) a.push_back(gt[i].translation), b.push_back(t[i].translation);
    const double rmse = s["ate"]["rmse"].get<double>();
    CHECK(s["ate"]["mean"].get<double>() <= rmse * (1 + 1e-12));
    CHECK(rmse <= s["ate"]["max"].get<double>() * (1 + 1e-12));
    CHECK(rmse <= afg::eval::test::translation_aligned_rmse(a, b) * (1 + 1e-9) + 1e-12);
  }
  CHECK(s["horizon"]["afg"].get<double>() > s["horizon"]["beta"].get<double>());
  const std::string csv = slurp(o + "/gates.csv");
  CHECK(std::count(csv.begin(), csv.end(), '\n') == 31);
  CHECK(slurp(o + "/gates.svg").find("</svg>") != std::string::npos);
  // The written files feed `afg eval traj`.
  const Result e = run_afg(dir, "eval traj --gt '" + o + "/groundtruth.txt' --est '" + o + "/trajectory.txt'");
  CHECK(e.code == 0);
  CHECK(e.out.find("ate_rmse: ") != std::string::npos);
}

TEST_CASE("a model folder runs at the input size its config.json names unless --size is given") {
  // golden_linear was built with img_size=(24, 40): long side 40; a 64x48 frame resized to 40x30 and cropped to
  // multiples of 16 is 32x16. --size 64 keeps the frame at 64x48.
  TempDir dir;
  const std::string model = std::string(AFG_TEST_DATA_DIR) + "/golden_linear";
  for (const auto& [size, w, h] : {std::tuple<std::string, int, int>{"", 32, 16}, {" --size 64", 64, 48}}) {
    const std::string o = dir.file("run" + size.substr(size.empty() ? 0 : 8));
    const Result r = run_afg(dir, "run --model '" + model + "' --input synthetic:room,frames=2,size=64x48" + size +
                                      " --no-ply --no-depth --quiet --out '" + o + "'");
    INFO(r.err);
    REQUIRE(r.code == 0);
    const auto s = json_file(o + "/summary.json");
    CHECK(s["image_size"][0] == w);
    CHECK(s["image_size"][1] == h);
  }
}

TEST_CASE("--profile prints the per-op table and writes profile.csv with one row per op that ran") {
  TempDir dir;
  const std::string o = dir.file("run");
  const Result r = run_afg(dir, "run --random tiny --input synthetic:room,frames=4,size=64x48 --size 64 --rule ttt3r "
                                "--no-ply --no-depth --profile --out '" + o + "'");
  INFO(r.err);
  REQUIRE(r.code == 0);
  CHECK(r.out.find("GFLOP/s") != std::string::npos);
  CHECK(r.out.find("all ops") != std::string::npos);
  std::istringstream csv(slurp(o + "/profile.csv"));
  std::string line;
  REQUIRE(std::getline(csv, line));
  CHECK(line == "op,calls,seconds,seconds_per_frame,share,gflops_per_s");
  bool linear = false;
  double share = 0;
  while (std::getline(csv, line)) {
    std::istringstream row(line);
    std::string op, calls, seconds, per_frame, sh;
    std::getline(row, op, ',');
    std::getline(row, calls, ',');
    std::getline(row, seconds, ',');
    std::getline(row, per_frame, ',');
    std::getline(row, sh, ',');
    CHECK(std::stoll(calls) > 0);
    CHECK(std::fabs(std::stod(per_frame) - std::stod(seconds) / 4) <= 1e-6);  // both printed to 1e-6
    share += std::stod(sh);
    linear = linear || op == "linear";
  }
  CHECK(linear);
  CHECK(share == doctest::Approx(1.0).epsilon(0.01));  // the shares cover every op
}

TEST_CASE("a corrupt image stops the run cleanly, keeping what was written") {
  TempDir dir;
  namespace fs = std::filesystem;
  fs::create_directories(dir.file("seq"));
  Image im(64, 48);
  for (std::size_t i = 0; i < im.rgb.size(); ++i) im.rgb[i] = static_cast<std::uint8_t>(i * 7);
  for (int f = 0; f < 5; ++f) write_png(dir.file("seq/" + std::to_string(f) + ".png"), im);
  afg::eval::test::write_text(dir.file("seq/3.png"), "not a png");
  const std::string o = dir.file("run");
  const Result r = run_afg(dir, "run --random tiny --input '" + dir.file("seq") + "' --size 64 --out '" + o + "'");
  CHECK(r.code == 1);
  CHECK(r.err.find(dir.file("seq/3.png")) != std::string::npos);
  CHECK(r.err.find("stopped after 3 frames") != std::string::npos);
  CHECK(read_tum(o + "/trajectory.txt").size() == 3);
  CHECK(read_kitti(o + "/poses_kitti.txt").size() == 3);
  CHECK(read_ply(o + "/points.ply").size() > 0);
  const auto s = json_file(o + "/summary.json");
  CHECK(s["frames"] == 3);
  CHECK(s["error"].get<std::string>().find("3.png") != std::string::npos);
}

TEST_CASE("SIGINT stops the run after the current frame with every file closed properly") {
  TempDir dir;
  const std::string o = dir.file("run");
  if (std::system("command -v bash > /dev/null 2>&1") != 0) {  // bash runs the run in the background and signals it
    std::printf("no bash on PATH: the SIGINT case is skipped\n");
    std::exit(77);  // its own ctest entry (eval_run_probe_sigint): reported skipped
  }
  // SIGINT only once trajectory.txt holds 3 frames (its header + 3 lines; at most 120 s), so the run is interrupted
  // mid-stream, never before its first frame
  const std::string script = dir.file("sigint.sh");
  afg::eval::test::write_text(script,
      "'" + std::string(AFG_CLI_PATH) + "' run --random tiny --input synthetic:room,frames=1000000,size=64x48 --size 64 "
      "--out '" + o + "' > /dev/null 2> '" + dir.file("err.txt") + "' &\n"
      "pid=$!\n"
      "for i in $(seq 1200); do\n"
      "  [ \"$(grep -vc '^#' '" + o + "/trajectory.txt' 2>/dev/null)\" -ge 3 ] 2>/dev/null && break\n"
      "  sleep 0.1\n"
      "done\n"
      "kill -INT $pid\n"
      "wait $pid\n");
  const int status = std::system(("bash '" + script + "'").c_str());
  REQUIRE(WIFEXITED(status));
  CHECK(WEXITSTATUS(status) == 130);
  CHECK(slurp(dir.file("err.txt")).find("interrupted after") != std::string::npos);
  const auto s = json_file(o + "/summary.json");
  CHECK(s["interrupted"] == true);
  const std::size_t frames = s["frames"].get<std::size_t>();
  CHECK(frames >= 3);
  CHECK(frames < 1000000);
  CHECK(read_tum(o + "/trajectory.txt").size() == frames);
  CHECK(read_kitti(o + "/poses_kitti.txt").size() == frames);
  std::size_t depth_files = 0;
  for (const auto& e : std::filesystem::directory_iterator(o + "/depth")) depth_files += e.is_regular_file();
  CHECK(depth_files == 2 * frames);  // a .png and a .npy per frame, none of a frame that did not complete
  CHECK(read_ply(o + "/points.ply").size() <= frames * 64 * 48);
}

TEST_CASE("usage errors exit 2 and --help shows examples") {
  TempDir dir;
  CHECK(run_afg(dir, "run --random tiny --out x").code == 2);  // --input missing
  CHECK(run_afg(dir, "run --random tiny --input synthetic:room --rule afg-imgg --out '" + dir.file("x") + "'").code == 2);
  CHECK(run_afg(dir, "probe --random tiny --input synthetic:room --copies 0 --out x").code == 2);
  const Result h = run_afg(dir, "run --help");
  CHECK(h.code == 0);
  CHECK(h.out.find("Examples:") != std::string::npos);
  CHECK(run_afg(dir, "probe --help").out.find("Examples:") != std::string::npos);
  const Result bad = run_afg(dir, "run --random tiny --input synthetic:room,frames=x --out '" + dir.file("x") + "'");
  CHECK(bad.code == 1);
  CHECK(bad.err.find("synthetic:room,frames=x") != std::string::npos);
}

TEST_CASE("afg probe: alpha at sigma(-tau) on the duplicates, the segment's update norms from gates.csv") {
  TempDir dir;
  const std::string o = dir.file("probe");
  const Result r = run_afg(dir, "probe --random tiny --input synthetic:room,frames=20,size=64x48 --size 64 --copies 12 --out '" + o + "'");
  INFO(r.err);
  REQUIRE(r.code == 0);
  CHECK(r.out.find("afg-img") != std::string::npos);
  const auto j = json_file(o + "/probe.json");
  CHECK(j["segment"][0] == 20);
  CHECK(j["segment"][1] == 31);
  REQUIRE(j["rules"].size() == 3);
  const auto& ttt3r = j["rules"][0];
  const auto& img = j["rules"][1];
  CHECK(ttt3r["rule"] == "ttt3r");
  CHECK(img["rule"] == "afg-img");
  // Pixel-identical frames: Δg = 0, so α = σ(0 − τ) with τ = 1.
  CHECK(img["alpha_min_segment"].get<double>() == doctest::Approx(1.0 / (1.0 + std::exp(1.0))).epsilon(1e-5));
  CHECK(img["alpha_mean_segment"].get<double>() == doctest::Approx(1.0 / (1.0 + std::exp(1.0))).epsilon(1e-5));
  CHECK(ttt3r["alpha_min_segment"].get<double>() == 1.0);
  // the segment's update norm: the mean of gates.csv's update_norm over the copies (rows 20..31), and the ratio
  // against ttt3r's, from the files (which one is larger depends on the model: README's trained model has afg-img's
  // larger, a random model may not)
  auto segment_norm = [&](const std::string& rule) {
    std::istringstream csv(slurp(o + "/" + rule + "/gates.csv"));
    std::string line;
    std::getline(csv, line);  // header
    double sum = 0;
    int n = 0;
    while (std::getline(csv, line)) {
      int frame = 0;
      double ts = 0, alpha = 0, beta = 0, beta_std = 0, norm = 0;
      REQUIRE(std::sscanf(line.c_str(), "%d,%lf,%lf,%lf,%lf,%lf", &frame, &ts, &alpha, &beta, &beta_std, &norm) == 6);
      if (frame >= 20 && frame <= 31) sum += norm, ++n;
    }
    REQUIRE(n == 12);
    return sum / n;
  };
  const double seg_img = segment_norm("afg-img"), seg_ttt3r = segment_norm("ttt3r");
  CHECK(img["update_norm_segment"].get<double>() == doctest::Approx(seg_img).epsilon(1e-7));
  CHECK(ttt3r["update_norm_segment"].get<double>() == doctest::Approx(seg_ttt3r).epsilon(1e-7));
  CHECK(img["update_ratio_vs_ttt3r"].get<double>() == doctest::Approx(seg_img / seg_ttt3r).epsilon(1e-7));
  CHECK(img["horizon_afg"].get<double>() > img["horizon_beta"].get<double>());
  for (const char* f : {"probe.svg", "probe.csv", "ttt3r/trajectory.txt", "afg-img/gates.csv", "afg-pose/summary.json"})
    CHECK(std::filesystem::exists(std::filesystem::path(o) / f));
  CHECK(read_tum(o + "/afg-pose/trajectory.txt").size() == 32);
}

}  // TEST_SUITE
