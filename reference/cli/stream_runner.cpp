#include "cli/stream_runner.hpp"

#include <sys/resource.h>
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <csignal>
#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <limits>
#include <nlohmann/json.hpp>

#include "eval/camera.hpp"
#include "eval/depth_io.hpp"
#include "eval/error.hpp"
#include "eval/image.hpp"
#include "eval/ply.hpp"
#include "eval/svg_plot.hpp"
#include "model/session.hpp"

namespace afg::cli {
namespace {

namespace ev = afg::eval;
namespace fs = std::filesystem;

// The rule's name in the outputs: the spec as typed, or the custom rule's canonical spec.
std::string rule_name(const RunConfig& cfg) { return cfg.custom_rule ? cfg.custom_rule->spec() : cfg.rule; }

volatile std::sig_atomic_t g_interrupted = 0;
extern "C" void on_sigint(int) { g_interrupted = 1; }

// Line-oriented output that is flushed per frame and checked.
class LineFile {
 public:
  LineFile() = default;
  void open(const std::string& path) {
    path_ = path;
    out_.open(path, std::ios::trunc);
    if (!out_) throw ev::IoError("cannot open '" + path + "' for writing");
  }
  bool is_open() const { return out_.is_open(); }
  void line(const std::string& s) {
    if (!out_.is_open()) return;
    out_ << s << '\n';
    out_.flush();
    if (!out_) throw ev::IoError("could not write '" + path_ + "' (disk full or not writable?)");
  }
  // The lines so far belong to complete frames.
  void commit() {
    if (out_.is_open()) committed_ = static_cast<std::uintmax_t>(out_.tellp());
  }
  // After a failure: drop what was written since the last commit (a partial line, or the lines of a frame that did
  // not complete), so every file holds the same frames and ends with a whole line.
  void rollback() {
    if (!out_.is_open()) return;
    out_.close();
    std::error_code ec;
    fs::resize_file(path_, committed_, ec);
  }

 private:
  std::string path_;
  std::ofstream out_;
  std::uintmax_t committed_ = 0;
};

std::string fmt(const char* f, double a) {
  char b[64];
  std::snprintf(b, sizeof b, f, a);
  return b;
}

ev::Pose to_pose(double timestamp, const std::array<float, 16>& m) {
  Eigen::Matrix4d t;
  for (int r = 0; r < 4; ++r)
    for (int c = 0; c < 4; ++c) t(r, c) = m[r * 4 + c];
  ev::Pose p = ev::Pose::from_matrix(timestamp, t);
  // Re-orthonormalise the float rotation (quaternion round trip).
  p.rotation = Eigen::Quaterniond(p.rotation).normalized().toRotationMatrix();
  return p;
}

nlohmann::json stats_json(const GateStats& s) {
  auto num = [](double v) { return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(nullptr); };
  return {{"frames", s.frames},          {"alpha_mean", num(s.alpha_mean)},   {"alpha_min", num(s.alpha_min)},
          {"beta_mean", num(s.beta_mean)}, {"update_norm_mean", num(s.update_norm_mean)},
          {"horizon_beta", num(s.horizon_beta)}, {"horizon_afg", num(s.horizon_afg)}};
}

// gates.svg's series in at most `cap` bins, each the mean of `width` frames; when the bins are full, neighbours
// merge pairwise and the width doubles, so memory stays flat over any length.
class GateSeries {
 public:
  explicit GateSeries(std::size_t cap) : cap_(std::max<std::size_t>(2, cap & ~std::size_t(1))) {}
  void add(const FrameRecord& f) {
    const double v[kSeries] = {f.alpha, f.beta_mean, f.beta_std, f.update_norm};
    for (int i = 0; i < kSeries; ++i) open_[i] += v[i];
    if (++open_n_ < width_) return;
    for (int i = 0; i < kSeries; ++i) bins_[i].push_back(open_[i] / double(width_)), open_[i] = 0;
    open_n_ = 0;
    if (bins_[0].size() < cap_) return;
    for (auto& b : bins_) {
      for (std::size_t k = 0; k < cap_ / 2; ++k) b[k] = 0.5 * (b[2 * k] + b[2 * k + 1]);
      b.resize(cap_ / 2);
    }
    width_ *= 2;
  }
  ev::GateTrace trace(const std::string& rule) const {
    ev::GateTrace t;
    t.rule = rule;
    t.frames_per_point = double(width_);
    std::vector<double>* out[kSeries] = {&t.alpha, &t.beta_mean, &t.beta_std, &t.update_norm};
    for (int i = 0; i < kSeries; ++i) {
      *out[i] = bins_[i];
      if (open_n_ > 0) out[i]->push_back(open_[i] / double(open_n_));  // the last, partial bin
    }
    return t;
  }

 private:
  static constexpr int kSeries = 4;  // α, β̄, std β, ‖ΔS‖
  std::size_t cap_, width_ = 1, open_n_ = 0;
  double open_[kSeries] = {0, 0, 0, 0};
  std::vector<double> bins_[kSeries];
};

// The estimated poses of the frames that have ground truth: trajectory.txt holds every frame in order and
// groundtruth.txt a subsequence of them, both written by this runner with the same timestamps.
std::pair<ev::Trajectory, ev::Trajectory> matched_trajectories(const fs::path& est_file, const fs::path& gt_file) {
  const ev::Trajectory est = ev::read_tum(est_file.string()), gt = ev::read_tum(gt_file.string());
  ev::Trajectory matched;
  std::size_t e = 0;
  for (const ev::Pose& g : gt) {
    while (e < est.size() && est[e].timestamp != g.timestamp) ++e;
    if (e == est.size()) throw ev::IoError("groundtruth.txt: no estimated pose for timestamp " + fmt("%.6f", g.timestamp));
    matched.push_back(est[e++]);
  }
  return {gt, matched};
}

}  // namespace

double peak_rss_mib() {
  rusage u{};
  getrusage(RUSAGE_SELF, &u);
  return static_cast<double>(u.ru_maxrss) / 1024.0;  // Linux: KiB
}

void GateStatsAccumulator::add(const FrameRecord& f) {
  ++frames_;
  update_sum_ += f.update_norm;
  if (f.bypass) return;
  alpha_min_ = alpha_n_ == 0 ? f.alpha : std::min(alpha_min_, f.alpha);
  alpha_sum_ += f.alpha, ++alpha_n_;
  if (std::isfinite(f.beta_mean)) beta_sum_ += f.beta_mean, ++beta_n_;
}

GateStats GateStatsAccumulator::stats() const {
  GateStats s;
  const double nan = std::numeric_limits<double>::quiet_NaN();
  s.frames = frames_;
  s.alpha_mean = alpha_n_ ? alpha_sum_ / double(alpha_n_) : nan;
  s.alpha_min = alpha_n_ ? alpha_min_ : nan;
  s.beta_mean = beta_n_ ? beta_sum_ / double(beta_n_) : nan;
  s.update_norm_mean = frames_ ? update_sum_ / double(frames_) : nan;
  s.horizon_beta = beta_n_ ? 1.0 / s.beta_mean : nan;
  s.horizon_afg = beta_n_ && alpha_n_ ? 1.0 / (s.alpha_min * s.beta_mean) : nan;
  return s;
}

GateStats gate_stats(const std::vector<FrameRecord>& f, std::size_t first, std::size_t last) {
  GateStatsAccumulator acc;
  for (std::size_t i = first; i < std::min(last, f.size()); ++i) acc.add(f[i]);
  return acc.stats();
}

RunResult run_stream(std::shared_ptr<const afg::ref::Model> model, ev::FrameSource& source, const RunConfig& cfg) {
  RunResult res;
  const bool out = !cfg.out.empty();
  LineFile traj, kitti, focal, gates, truth;  // truth: groundtruth.txt, opened at the first frame that has one
  LineFile* const files[] = {&traj, &kitti, &focal, &gates, &truth};
  std::size_t truth_frames = 0;  // complete frames in groundtruth.txt
  if (out) {
    std::error_code ec;
    fs::create_directories(cfg.out, ec);
    if (!fs::is_directory(cfg.out)) throw ev::IoError("cannot create the output folder '" + cfg.out + "'");
    if (cfg.write_depth) fs::create_directories(fs::path(cfg.out) / "depth", ec);
    traj.open((fs::path(cfg.out) / "trajectory.txt").string());
    kitti.open((fs::path(cfg.out) / "poses_kitti.txt").string());
    focal.open((fs::path(cfg.out) / "focal.txt").string());
    gates.open((fs::path(cfg.out) / "gates.csv").string());
    traj.line("# timestamp tx ty tz qx qy qz qw");
    focal.line("# frame focal_px");
    gates.line("frame,timestamp,alpha,beta_mean,beta_std,update_norm,bypass");
    for (LineFile* f : files) f->commit();
  }
  void (*previous)(int) = SIG_DFL;
  if (cfg.install_sigint) {
    g_interrupted = 0;
    previous = std::signal(SIGINT, on_sigint);
  }
  ev::PointCloudBuilder cloud(cfg.voxel, cfg.ply_max_points);
  GateStatsAccumulator stats;
  GateSeries series(cfg.plot_points);
  const auto t0 = std::chrono::steady_clock::now();
  const std::size_t total = source.size();
  try {
    afg::ref::SessionOptions so;
    so.reset_interval = cfg.reset_interval;
    so.full_result = false;  // the run writes outputs, poses and gates: no state tensors to download from a device
    afg::ref::Session session(model, cfg.custom_rule ? *cfg.custom_rule : afg::make_rule<float>(cfg.rule), so);
    ev::PreprocessOptions po;
    po.size = cfg.size;
    while (!(cfg.install_sigint && g_interrupted)) {
      auto frame = source.next();
      if (!frame) break;
      const ev::Preprocessed prep = ev::preprocess(frame->image, po);
      const int w = prep.plan.width, h = prep.plan.height;
      if (res.frames_done == 0) res.width = w, res.height = h;
      afg::ref::FrameInput in;
      in.image = prep.chw.data();
      in.width = w;
      in.height = h;
      const afg::ref::FrameResult& r = session.step(in);
      FrameRecord rec;
      rec.timestamp = frame->timestamp;
      rec.pose = to_pose(frame->timestamp, r.camera_to_world);
      rec.gt = frame->gt_pose;
      rec.alpha = r.report.alpha;
      rec.beta_mean = r.report.beta_mean;
      rec.beta_std = r.report.beta_std;
      rec.update_norm = r.report.update_norm;
      rec.bypass = r.report.bypass;
      const float* pts = r.out.pts3d_self.data();
      const bool have_pts = r.out.pts3d_self.size() == static_cast<std::size_t>(w) * h * 3;
      if (have_pts) rec.focal = ev::estimate_focal(pts, w, h);
      const std::size_t k = res.frames_done;
      if (out) {
        char name[32];
        std::snprintf(name, sizeof name, "%06zu", k);
        {
          traj.line(ev::tum_line(rec.pose));
          if (rec.gt) {
            if (!truth.is_open()) {
              truth.open((fs::path(cfg.out) / "groundtruth.txt").string());
              truth.line("# timestamp tx ty tz qx qy qz qw");
            }
            ev::Pose g = *rec.gt;
            g.timestamp = rec.timestamp;
            truth.line(ev::tum_line(g));
          }
          char b[64];
          std::string row;
          for (int i = 0; i < 3; ++i)
            for (int j = 0; j < 4; ++j) {
              std::snprintf(b, sizeof b, "%.9e", j < 3 ? rec.pose.rotation(i, j) : rec.pose.translation(i));
              if (!row.empty()) row += ' ';
              row += b;
            }
          kitti.line(row);
          focal.line(std::to_string(k) + " " + fmt("%.4f", rec.focal));
          gates.line(std::to_string(k) + "," + fmt("%.6f", rec.timestamp) + "," + fmt("%.9g", rec.alpha) + "," +
                     fmt("%.9g", rec.beta_mean) + "," + fmt("%.9g", rec.beta_std) + "," + fmt("%.9g", rec.update_norm) +
                     "," + (rec.bypass ? "1" : "0"));
        }
        if (cfg.write_depth && have_pts) {
          const ev::DepthMap d = ev::depth_from_points(pts, w, h);
          const fs::path base = fs::path(cfg.out) / "depth" / name;
          ev::write_depth_png16(base.string() + ".png", d);
          ev::write_npy(base.string() + ".npy", d);
        }
        if (cfg.write_ply && have_pts && r.out.conf_self.size() == static_cast<std::size_t>(w) * h) {
          const int st = std::max(1, cfg.ply_pixel_stride);
          std::vector<float> xyz, conf;
          std::vector<std::uint8_t> rgb;
          const Eigen::Matrix3d& R = rec.pose.rotation;
          const Eigen::Vector3d& T = rec.pose.translation;
          for (int y = 0; y < h; y += st)
            for (int x = 0; x < w; x += st) {
              const std::size_t i = static_cast<std::size_t>(y) * w + x;
              const Eigen::Vector3d pw = R * Eigen::Vector3d(pts[3 * i], pts[3 * i + 1], pts[3 * i + 2]) + T;
              xyz.insert(xyz.end(), {static_cast<float>(pw.x()), static_cast<float>(pw.y()), static_cast<float>(pw.z())});
              conf.push_back(r.out.conf_self[i]);
              const std::uint8_t* c = prep.image.pixel(x, y);
              rgb.insert(rgb.end(), c, c + 3);
            }
          cloud.add(xyz.data(), rgb.data(), conf.data(), conf.size(), cfg.conf_threshold);
        }
      }
      for (LineFile* f : files) f->commit();
      ++res.frames_done;
      if (out && rec.gt) ++truth_frames;
      stats.add(rec);
      series.add(rec);
      if (cfg.progress) {
        const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
        const double n = double(res.frames_done), fps = n / std::max(s, 1e-9);
        const double eta = double(total) > n ? (double(total) - n) / std::max(fps, 1e-9) : 0.0;
        std::fprintf(stderr, "\r%zu/%zu frames  %.2f frames/s  ETA %.0f s  alpha %.3f   ", res.frames_done, total, fps, eta,
                     rec.alpha);
        std::fflush(stderr);
      }
      if (cfg.keep_records) res.frames.push_back(std::move(rec));
    }
  } catch (const std::exception& e) {
    res.error = e.what();
    for (char& c : res.error)
      if (c == '\n') c = ' ';
    for (LineFile* f : files) f->rollback();
  }
  if (cfg.progress) std::fprintf(stderr, "\n");
  res.interrupted = cfg.install_sigint && g_interrupted;
  if (cfg.install_sigint) std::signal(SIGINT, previous);
  res.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  if (!out) return res;

  // Completion for the frames done (also after an error).
  try {
    const fs::path o(cfg.out);
    // Each file on its own: one that cannot be written completely is removed (never left cut) and the error is
    // recorded; the others, summary.json last, are still written.
    auto attempt = [&res](const fs::path& path, const auto& write) {
      try {
        write(path.string());
      } catch (const std::exception& e) {
        if (res.error.empty()) res.error = e.what();
        std::error_code ec;
        fs::remove(path, ec);
      }
    };
    if (cfg.write_ply) attempt(o / "points.ply", [&](const std::string& p) { ev::write_ply(p, cloud.cloud()); });
    if (cfg.write_svg)
      attempt(o / "gates.svg", [&](const std::string& p) { ev::write_text_file(p, ev::gates_svg(series.trace(rule_name(cfg)))); });
    nlohmann::ordered_json j;
    j["rule"] = rule_name(cfg);
    j["model"] = cfg.model_label;
    j["input"] = source.describe();
    j["frames"] = res.frames_done;
    j["image_size"] = {res.width, res.height};
    j["reset_interval"] = cfg.reset_interval;
    j["seconds"] = res.seconds;
    j["frames_per_second"] = res.seconds > 0 ? double(res.frames_done) / res.seconds : 0.0;
    j["peak_rss_mib"] = peak_rss_mib();
    const GateStats gs = stats.stats();
    j["gates"] = stats_json(gs);
    j["horizon"] = {{"beta", stats_json(gs)["horizon_beta"]}, {"afg", stats_json(gs)["horizon_afg"]}};
    if (truth_frames >= 3) {
      try {
        const auto [gt_m, est_m] = matched_trajectories(o / "trajectory.txt", o / "groundtruth.txt");
        const auto m = ev::evaluate_trajectory(gt_m, est_m);
        j["ate"] = {{"alignment", "sim3"}, {"rmse", m.ate.rmse}, {"mean", m.ate.mean}, {"median", m.ate.median},
                    {"max", m.ate.max}, {"rpe_trans_rmse", m.rpe_trans.rmse}, {"rpe_rot_rmse_deg", m.rpe_rot_deg.rmse}};
      } catch (const std::exception& e) {
        j["ate"] = {{"error", e.what()}};
      }
    }
    if (cfg.write_ply) j["points"] = cloud.size();
    j["interrupted"] = res.interrupted;
    j["error"] = res.error.empty() ? nlohmann::json(nullptr) : nlohmann::json(res.error);
    attempt(o / "summary.json", [&](const std::string& p) { ev::write_text_file(p, j.dump(2) + "\n"); });
  } catch (const std::exception& e) {
    if (res.error.empty()) res.error = e.what();
  }
  return res;
}

}  // namespace afg::cli
