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

}  // namespace

double peak_rss_mib() {
  rusage u{};
  getrusage(RUSAGE_SELF, &u);
  return static_cast<double>(u.ru_maxrss) / 1024.0;  // Linux: KiB
}

GateStats gate_stats(const std::vector<FrameRecord>& f, std::size_t first, std::size_t last) {
  GateStats s;
  last = std::min(last, f.size());
  double a = 0, b = 0, u = 0;
  std::size_t na = 0, nb = 0;
  s.alpha_min = std::numeric_limits<double>::infinity();
  for (std::size_t i = first; i < last; ++i) {
    ++s.frames;
    u += f[i].update_norm;
    if (f[i].bypass) continue;
    a += f[i].alpha, ++na;
    s.alpha_min = std::min(s.alpha_min, f[i].alpha);
    if (std::isfinite(f[i].beta_mean)) b += f[i].beta_mean, ++nb;
  }
  const double nan = std::numeric_limits<double>::quiet_NaN();
  s.alpha_mean = na ? a / na : nan;
  if (!na) s.alpha_min = nan;
  s.beta_mean = nb ? b / nb : nan;
  s.update_norm_mean = s.frames ? u / s.frames : nan;
  s.horizon_beta = nb ? 1.0 / s.beta_mean : nan;
  s.horizon_afg = nb && na ? 1.0 / (s.alpha_min * s.beta_mean) : nan;
  return s;
}

RunResult run_stream(std::shared_ptr<const afg::ref::Model> model, ev::FrameSource& source, const RunConfig& cfg) {
  RunResult res;
  const bool out = !cfg.out.empty();
  LineFile traj, kitti, focal, gates;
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
    for (LineFile* f : {&traj, &kitti, &focal, &gates}) f->commit();
  }
  void (*previous)(int) = SIG_DFL;
  if (cfg.install_sigint) {
    g_interrupted = 0;
    previous = std::signal(SIGINT, on_sigint);
  }
  ev::PointCloudBuilder cloud(cfg.voxel, cfg.ply_max_points);
  const auto t0 = std::chrono::steady_clock::now();
  const std::size_t total = source.size();
  try {
    afg::ref::SessionOptions so;
    so.reset_interval = cfg.reset_interval;
    afg::ref::Session session(model, cfg.custom_rule ? *cfg.custom_rule : afg::make_rule<float>(cfg.rule), so);
    ev::PreprocessOptions po;
    po.size = cfg.size;
    while (!(cfg.install_sigint && g_interrupted)) {
      auto frame = source.next();
      if (!frame) break;
      const ev::Preprocessed prep = ev::preprocess(frame->image, po);
      const int w = prep.plan.width, h = prep.plan.height;
      if (res.frames.empty()) res.width = w, res.height = h;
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
      const std::size_t k = res.frames.size();
      if (out) {
        char name[32];
        std::snprintf(name, sizeof name, "%06zu", k);
        {
          Eigen::Quaterniond q(rec.pose.rotation);
          if (q.w() < 0) q.coeffs() *= -1.0;  // canonical hemisphere, as write_tum
          char b[256];
          std::snprintf(b, sizeof b, "%.6f %.9g %.9g %.9g %.9g %.9g %.9g %.9g", rec.timestamp, rec.pose.translation.x(),
                        rec.pose.translation.y(), rec.pose.translation.z(), q.x(), q.y(), q.z(), q.w());
          traj.line(b);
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
      res.frames.push_back(std::move(rec));
      for (LineFile* f : {&traj, &kitti, &focal, &gates}) f->commit();
      if (cfg.progress) {
        const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
        const double fps = res.frames.size() / std::max(s, 1e-9);
        const double eta = total > res.frames.size() ? (total - res.frames.size()) / std::max(fps, 1e-9) : 0.0;
        std::fprintf(stderr, "\r%zu/%zu frames  %.2f frames/s  ETA %.0f s  alpha %.3f   ", res.frames.size(), total, fps, eta,
                     res.frames.back().alpha);
        std::fflush(stderr);
      }
    }
  } catch (const std::exception& e) {
    res.error = e.what();
    for (char& c : res.error)
      if (c == '\n') c = ' ';
    for (LineFile* f : {&traj, &kitti, &focal, &gates}) f->rollback();
  }
  if (cfg.progress) std::fprintf(stderr, "\n");
  res.interrupted = cfg.install_sigint && g_interrupted;
  if (cfg.install_sigint) std::signal(SIGINT, previous);
  res.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  if (!out) return res;

  // Completion for the frames done (also after an error).
  try {
    const fs::path o(cfg.out);
    ev::Trajectory est, gt_all, gt_m, est_m;
    for (const FrameRecord& f : res.frames) {
      est.push_back(f.pose);
      if (f.gt) gt_all.push_back(*f.gt), gt_m.push_back(*f.gt), est_m.push_back(f.pose);
    }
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
    if (!gt_all.empty()) attempt(o / "groundtruth.txt", [&](const std::string& p) { ev::write_tum(p, gt_all); });
    if (cfg.write_ply) attempt(o / "points.ply", [&](const std::string& p) { ev::write_ply(p, cloud.cloud()); });
    if (cfg.write_svg) {
      ev::GateTrace t;
      t.rule = rule_name(cfg);
      for (const FrameRecord& f : res.frames) {
        t.alpha.push_back(f.alpha);
        t.beta_mean.push_back(f.beta_mean);
        t.beta_std.push_back(f.beta_std);
        t.update_norm.push_back(f.update_norm);
      }
      attempt(o / "gates.svg", [&](const std::string& p) { ev::write_text_file(p, ev::gates_svg(t)); });
    }
    nlohmann::ordered_json j;
    j["rule"] = rule_name(cfg);
    j["model"] = cfg.model_label;
    j["input"] = source.describe();
    j["frames"] = res.frames.size();
    j["image_size"] = {res.width, res.height};
    j["reset_interval"] = cfg.reset_interval;
    j["seconds"] = res.seconds;
    j["frames_per_second"] = res.seconds > 0 ? res.frames.size() / res.seconds : 0.0;
    j["peak_rss_mib"] = peak_rss_mib();
    const GateStats gs = gate_stats(res.frames, 0, res.frames.size());
    j["gates"] = stats_json(gs);
    j["horizon"] = {{"beta", stats_json(gs)["horizon_beta"]}, {"afg", stats_json(gs)["horizon_afg"]}};
    if (est_m.size() >= 3) {
      try {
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
