// Tests of the streaming runner's library interface (reference/runner/stream_runner.hpp): bounded memory (no per-frame
// records unless asked, gates.svg from a bounded number of bins), running gate statistics, the end-of-run ATE
// against bounds worked out from the records, and cancellation and rollback: every file holds the same whole frames.
#include <doctest/doctest.h>

#include <atomic>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <optional>
#include <sstream>

#include "runner/stream_runner.hpp"
#include "eval/frame_source.hpp"
#include "eval/trajectory.hpp"
#include "model/session.hpp"
#include "../eval/test_util.hpp"

namespace {

std::string slurp(const std::string& path) {
  std::ifstream in(path);
  std::stringstream s;
  s << in.rdbuf();
  return s.str();
}

afg::runner::RunResult run(const std::string& out, std::size_t plot_points, bool keep) {
  static const auto model = afg::ref::Model::random("tiny", 3);
  afg::runner::RunConfig cfg;
  cfg.rule = "afg-img";
  cfg.out = out;
  cfg.size = 64;
  cfg.write_depth = cfg.write_ply = false;
  cfg.plot_points = plot_points;
  cfg.keep_records = keep;
  const auto source = afg::eval::open_source("synthetic:room,frames=40,size=64x48,seed=2");
  return afg::runner::run_stream(model, *source, cfg);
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
  // the expected statistics worked out from the kept records, not through afg::RunStatistics
  double alpha_sum = 0, alpha_min = 1e300, beta_sum = 0, norm_sum = 0;
  int written = 0, bypass = 0;
  for (const auto& f : full.frames) {
    norm_sum += f.gate.update_norm;
    if (f.gate.bypass) {
      ++bypass;
      continue;
    }
    ++written;
    alpha_sum += f.gate.alpha, alpha_min = std::min(alpha_min, f.gate.alpha), beta_sum += f.gate.beta_mean;
  }
  CHECK(bypass == 1);  // the first frame
  CHECK(s["frames"] == 40);
  CHECK(s["gates"]["frames"] == 40);
  CHECK(s["gates"]["alpha_mean"].get<double>() == doctest::Approx(alpha_sum / written).epsilon(1e-12));
  CHECK(s["gates"]["alpha_min"].get<double>() == doctest::Approx(alpha_min).epsilon(1e-12));
  CHECK(s["gates"]["written_beta_mean"].get<double>() == doctest::Approx(beta_sum / written).epsilon(1e-12));
  CHECK(s["gates"]["update_norm_mean"].get<double>() == doctest::Approx(norm_sum / 40).epsilon(1e-12));
  CHECK(s["horizon"]["beta"].get<double>() == doctest::Approx(written / beta_sum).epsilon(1e-12));
  CHECK(s["horizon"]["afg"].get<double>() == doctest::Approx(written / (alpha_min * beta_sum)).epsilon(1e-12));
  const afg::RunSummary segment = afg::runner::gate_stats(full.frames, 10, 20);  // a segment of the records
  CHECK(segment.frames == 10);
  CHECK(segment.alpha_mean == doctest::Approx([&] {
          double a = 0;
          for (int i = 10; i < 20; ++i) a += full.frames[std::size_t(i)].gate.alpha;
          return a / 10;
        }()).epsilon(1e-12));

  // The ATE (Sim(3)-aligned, from the files read back): mean <= RMSE <= max, and no worse than the best translation
  // alone, worked out here from the in-memory poses (a translation is one of the similarities it chooses from).
  std::vector<Eigen::Vector3d> gt, est;
  for (const auto& f : full.frames) gt.push_back(f.gt->translation), est.push_back(f.pose.translation);
  const double rmse = s["ate"]["rmse"].get<double>();
  CHECK(s["ate"]["mean"].get<double>() <= rmse * (1 + 1e-12));
  CHECK(rmse <= s["ate"]["max"].get<double>() * (1 + 1e-12));
  CHECK(rmse <= afg::eval::test::translation_aligned_rmse(gt, est) * (1 + 1e-6) + 1e-9);  // files: 9 digits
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

namespace {

namespace fs = std::filesystem;

// A source that hands out `inner`'s frames and sets `stop` as it hands out frame number `at` (1-based): the run
// steps that frame and starts no other.
class StoppingSource final : public afg::eval::FrameSource {
 public:
  StoppingSource(std::unique_ptr<afg::eval::FrameSource> inner, std::atomic<bool>& stop, std::size_t at)
      : inner_(std::move(inner)), stop_(stop), at_(at) {}
  std::optional<afg::eval::Frame> next() override {
    if (++handed_ == at_) stop_ = true;
    return inner_->next();
  }
  std::size_t size() const override { return inner_->size(); }
  std::string describe() const override { return inner_->describe(); }

 private:
  std::unique_ptr<afg::eval::FrameSource> inner_;
  std::atomic<bool>& stop_;
  std::size_t at_, handed_ = 0;
};

// Lines of a text file that are not '#' comments.
std::size_t data_lines(const std::string& path) {
  std::ifstream in(path);
  std::size_t n = 0;
  for (std::string line; std::getline(in, line);) n += !line.empty() && line[0] != '#';
  return n;
}

// Every output holds exactly `frames` whole frames: trajectory, KITTI poses, ground truth, focal, gates.csv (a
// header and one row per frame), the depth files 000000 .. frames-1 (both formats, nothing else), summary.json.
void check_frames_everywhere(const std::string& o, std::size_t frames) {
  CAPTURE(frames);
  CHECK(data_lines(o + "/trajectory.txt") == frames);
  CHECK(data_lines(o + "/poses_kitti.txt") == frames);
  CHECK(data_lines(o + "/groundtruth.txt") == frames);
  CHECK(data_lines(o + "/focal.txt") == frames);
  CHECK(data_lines(o + "/gates.csv") == frames + 1);
  std::size_t png = 0, npy = 0, other = 0;
  for (const auto& e : fs::directory_iterator(o + "/depth")) {
    const std::string name = e.path().filename().string(), stem = e.path().stem().string();
    const bool in_range = e.is_regular_file() && stem.size() == 6 && std::stoul(stem) < frames;
    png += in_range && e.path().extension() == ".png";
    npy += in_range && e.path().extension() == ".npy";
    other += !in_range;
  }
  CHECK(png == frames);
  CHECK(npy == frames);
  CHECK(other == 0);
  CHECK(nlohmann::json::parse(slurp(o + "/summary.json"))["frames"] == frames);
}

afg::runner::RunConfig depth_config(const std::string& out) {
  afg::runner::RunConfig cfg;
  cfg.rule = "afg-pose";
  cfg.out = out;
  cfg.size = 64;
  cfg.write_ply = false;
  return cfg;
}

}  // namespace

TEST_CASE("a stop token set during frame N: N frames in every output, interrupted, no handler installed") {
  afg::eval::test::TempDir dir;
  static const auto model = afg::ref::Model::random("tiny", 3);
  std::atomic<bool> stop{false};
  StoppingSource source(afg::eval::open_source("synthetic:room,frames=20,size=64x48,seed=2"), stop, 5);
  auto cfg = depth_config(dir.file("run"));
  cfg.stop = &stop;
  const auto r = afg::runner::run_stream(model, source, cfg);
  CHECK(r.error.empty());
  CHECK(r.interrupted);
  CHECK(r.frames_done == 5);
  check_frames_everywhere(dir.file("run"), 5);
  CHECK(nlohmann::json::parse(slurp(dir.file("run") + "/summary.json"))["interrupted"] == true);
  // the same token, never set: the whole input, not interrupted
  std::atomic<bool> never{false};
  auto all = depth_config(dir.file("all"));
  all.stop = &never;
  const auto src = afg::eval::open_source("synthetic:room,frames=6,size=64x48,seed=2");
  const auto full = afg::runner::run_stream(model, *src, all);
  CHECK(!full.interrupted);
  check_frames_everywhere(dir.file("all"), 6);
}

TEST_CASE("a failure inside frame N rolls every output back to N whole frames, the depth files included") {
  afg::eval::test::TempDir dir;
  static const auto model = afg::ref::Model::random("tiny", 3);
  const std::string o = dir.file("run");
  // depth/000003.npy is a folder: frame 3 fails after its lines and its depth PNG are written
  fs::create_directories(o + "/depth/000003.npy");
  const auto source = afg::eval::open_source("synthetic:room,frames=8,size=64x48,seed=2");
  const auto r = afg::runner::run_stream(model, *source, depth_config(o));
  CHECK(r.error.find("000003.npy") != std::string::npos);
  CHECK(r.frames_done == 3);
  fs::remove(o + "/depth/000003.npy");  // the obstacle, not an output
  CHECK(!fs::exists(o + "/depth/000003.png"));
  check_frames_everywhere(o, 3);
}
