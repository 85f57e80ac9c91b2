#include "runner/stream_runner.hpp"

#include <sys/resource.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <memory>
#include <nlohmann/json.hpp>

#include "eval/camera.hpp"
#include "eval/depth_io.hpp"
#include "eval/error.hpp"
#include "eval/image.hpp"
#include "eval/ply.hpp"
#include "eval/svg_plot.hpp"
#include "model/session.hpp"

namespace afg::runner {
namespace {

namespace ev = afg::eval;
namespace fs = std::filesystem;

// The rule's name in the outputs: the spec as typed, or the custom rule's canonical spec.
std::string rule_name(const RunConfig& cfg) { return cfg.custom_rule ? cfg.custom_rule->spec() : cfg.rule; }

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

// summary.json's "gates": the statistics a run can have without its per-token β (nothing pooled).
nlohmann::ordered_json stats_json(const afg::RunSummary& s) {
  auto num = [](double v) { return std::isfinite(v) ? nlohmann::ordered_json(v) : nlohmann::ordered_json(nullptr); };
  return {{"frames", s.frames},
          {"alpha_mean", num(s.alpha_mean)},
          {"alpha_min", num(s.alpha_min)},
          {"written_beta_mean", num(s.written_beta_mean)},
          {"within_frame_std", num(s.within_frame_std)},
          {"per_frame_mean_std", num(s.per_frame_mean_std)},
          {"update_norm_mean", num(s.mean_update_norm)},
          {"horizon_beta", num(s.horizon_beta)},
          {"horizon_afg", num(s.horizon_afg)}};
}

// gates.svg's series in at most `cap` bins, each the mean of `width` frames; when the bins are full, neighbours
// merge pairwise and the width doubles, so memory stays flat over any length.
class GateSeries {
 public:
  explicit GateSeries(std::size_t cap) : cap_(std::max<std::size_t>(2, cap & ~std::size_t(1))) {}
  void add(const afg::FrameReport& g) {
    const double v[kSeries] = {g.alpha, g.beta_mean, g.beta_std, g.update_norm};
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


// One frame as the output sinks see it.
struct FrameOutput {
  std::size_t index = 0;  // 0-based, frames written before this one
  const FrameRecord& record;
  const afg::ref::FrameResult& result;
  const ev::Preprocessed& input;
  int width = 0, height = 0;
  const float* points = nullptr;  // the self-view points [h, w, 3], nullptr when the heads gave none
};

// What a sink's finish() adds to: the output folder, summary.json (written after every sink finished) and the run's
// first error. A file that cannot be written completely is removed (never left cut) and its error recorded.
struct RunCompletion {
  fs::path folder;
  nlohmann::ordered_json& summary;
  std::string& error;
  const RunResult& result;  // frames done, input size, seconds, interrupted
  template <class Write>
  void write_file(const std::string& name, const Write& write) {
    const fs::path path = folder / name;
    try {
      write(path.string());
    } catch (const std::exception& e) {
      if (error.empty()) error = e.what();
      std::error_code ec;
      fs::remove(path, ec);
    }
  }
};

// An output of the run: fed every frame; commit() when the frame is complete in every sink, rollback() after a
// failure (back to the last commit, so every file holds the same whole frames); finish() once after the loop (its
// files completed, its part of summary.json added), then close() once every sink has finished.
class OutputSink {
 public:
  virtual ~OutputSink() = default;
  virtual void frame(const FrameOutput& f) = 0;
  virtual void commit() {}
  virtual void rollback() {}
  virtual void finish(RunCompletion&) {}
  virtual void close(RunCompletion&) {}
};

// trajectory.txt (TUM), poses_kitti.txt and groundtruth.txt (opened at the first frame that has one); at the end,
// the ATE of the estimate against the ground truth, both read back from the files.
class TrajectorySink final : public OutputSink {
 public:
  explicit TrajectorySink(const fs::path& folder) : folder_(folder) {
    tum_.open((folder / "trajectory.txt").string());
    kitti_.open((folder / "poses_kitti.txt").string());
    tum_.line("# timestamp tx ty tz qx qy qz qw");
    commit();
  }
  void frame(const FrameOutput& f) override {
    const FrameRecord& rec = f.record;
    tum_.line(ev::tum_line(rec.pose));
    if (rec.gt) {
      if (!truth_.is_open()) {
        truth_.open((folder_ / "groundtruth.txt").string());
        truth_.line("# timestamp tx ty tz qx qy qz qw");
      }
      ev::Pose g = *rec.gt;
      g.timestamp = rec.timestamp;
      truth_.line(ev::tum_line(g));
      pending_truth_ = 1;
    }
    char b[64];
    std::string row;
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 4; ++j) {
        std::snprintf(b, sizeof b, "%.9e", j < 3 ? rec.pose.rotation(i, j) : rec.pose.translation(i));
        if (!row.empty()) row += ' ';
        row += b;
      }
    kitti_.line(row);
  }
  void commit() override {
    tum_.commit(), kitti_.commit(), truth_.commit();
    truth_frames_ += pending_truth_, pending_truth_ = 0;
  }
  void rollback() override { tum_.rollback(), kitti_.rollback(), truth_.rollback(); }
  void finish(RunCompletion& c) override {
    if (truth_frames_ < 3) return;
    try {
      const auto [gt_m, est_m] = matched_trajectories(folder_ / "trajectory.txt", folder_ / "groundtruth.txt");
      const auto m = ev::evaluate_trajectory(gt_m, est_m);
      c.summary["ate"] = {{"alignment", "sim3"},      {"rmse", m.ate.rmse},
                          {"mean", m.ate.mean},        {"median", m.ate.median},
                          {"max", m.ate.max},          {"rpe_trans_rmse", m.rpe_trans.rmse},
                          {"rpe_rot_rmse_deg", m.rpe_rot_deg.rmse}};
    } catch (const std::exception& e) {
      c.summary["ate"] = {{"error", e.what()}};
    }
  }

 private:
  fs::path folder_;
  LineFile tum_, kitti_, truth_;
  std::size_t truth_frames_ = 0, pending_truth_ = 0;  // complete frames in groundtruth.txt; this frame's
};

// A line file with a header: focal.txt ("frame focal_px"), gates.csv (one row of the gate's report per frame).
class LineSink final : public OutputSink {
 public:
  using Format = std::string (*)(const FrameOutput&);
  LineSink(const fs::path& path, const std::string& header, Format format) : format_(format) {
    file_.open(path.string());
    file_.line(header);
    file_.commit();
  }
  void frame(const FrameOutput& f) override { file_.line(format_(f)); }
  void commit() override { file_.commit(); }
  void rollback() override { file_.rollback(); }

 private:
  LineFile file_;
  Format format_;
};

std::string focal_line(const FrameOutput& f) { return std::to_string(f.index) + " " + fmt("%.4f", f.record.focal); }

std::string gates_row(const FrameOutput& f) {
  const afg::FrameReport& g = f.record.gate;
  return std::to_string(f.index) + "," + fmt("%.6f", f.record.timestamp) + "," + fmt("%.9g", g.alpha) + "," +
         fmt("%.9g", g.beta_mean) + "," + fmt("%.9g", g.beta_std) + "," + fmt("%.9g", g.update_norm) + "," +
         (g.bypass ? "1" : "0");
}

// depth/NNNNNN.png (16-bit mm) and depth/NNNNNN.npy (float32 m): Z of the self-view points; each file whole.
class DepthSink final : public OutputSink {
 public:
  explicit DepthSink(const fs::path& folder) : folder_(folder / "depth") {
    std::error_code ec;  // a folder that cannot be made fails at the first write, naming the file
    fs::create_directories(folder_, ec);
  }
  void frame(const FrameOutput& f) override {
    if (f.points == nullptr) return;
    char name[32];
    std::snprintf(name, sizeof name, "%06zu", f.index);
    const ev::DepthMap d = ev::depth_from_points(f.points, f.width, f.height);
    const std::string base = (folder_ / name).string();
    pending_.push_back(base + ".png");  // listed before it is written: a file cut by a failure goes too
    ev::write_depth_png16(pending_.back(), d);
    pending_.push_back(base + ".npy");
    ev::write_npy(pending_.back(), d);
  }
  void commit() override { pending_.clear(); }
  // The files of the frame that did not complete are removed.
  void rollback() override {
    std::error_code ec;
    for (const std::string& p : pending_)
      if (fs::is_regular_file(p, ec)) fs::remove(p, ec);
    pending_.clear();
  }

 private:
  fs::path folder_;
  std::vector<std::string> pending_;  // written since the last commit
};

// points.ply: world points of every ply_pixel_stride-th pixel with conf_self >= conf_threshold, bounded by the
// builder (voxels, at most ply_max_points), written at the end.
class PointCloudSink final : public OutputSink {
 public:
  explicit PointCloudSink(const RunConfig& cfg)
      : cloud_(cfg.voxel, cfg.ply_max_points), stride_(std::max(1, cfg.ply_pixel_stride)), threshold_(cfg.conf_threshold) {}
  void frame(const FrameOutput& f) override {
    const auto& conf_self = f.result.out.conf_self;
    if (f.points == nullptr || conf_self.size() != static_cast<std::size_t>(f.width) * f.height) return;
    xyz_.clear(), conf_.clear(), rgb_.clear();
    const Eigen::Matrix3d& R = f.record.pose.rotation;
    const Eigen::Vector3d& T = f.record.pose.translation;
    for (int y = 0; y < f.height; y += stride_)
      for (int x = 0; x < f.width; x += stride_) {
        const std::size_t i = static_cast<std::size_t>(y) * f.width + x;
        const float* p = f.points + 3 * i;
        const Eigen::Vector3d pw = R * Eigen::Vector3d(p[0], p[1], p[2]) + T;
        xyz_.insert(xyz_.end(), {static_cast<float>(pw.x()), static_cast<float>(pw.y()), static_cast<float>(pw.z())});
        conf_.push_back(conf_self[i]);
        const std::uint8_t* c = f.input.image.pixel(x, y);
        rgb_.insert(rgb_.end(), c, c + 3);
      }
    cloud_.add(xyz_.data(), rgb_.data(), conf_.data(), conf_.size(), threshold_);
  }
  void finish(RunCompletion& c) override {
    c.write_file("points.ply", [&](const std::string& p) { ev::write_ply(p, cloud_.cloud()); });
    c.summary["points"] = cloud_.size();
  }

 private:
  ev::PointCloudBuilder cloud_;
  int stride_;
  float threshold_;
  std::vector<float> xyz_, conf_;  // one frame's points, reused
  std::vector<std::uint8_t> rgb_;
};

// A sink of the frames' gate reports, each taken once its frame is committed (a frame that fails in a file never
// counts).
class GateReportSink : public OutputSink {
 public:
  void frame(const FrameOutput& f) final { pending_ = f.record.gate; }
  void commit() final {
    if (pending_) add(*pending_), pending_.reset();
  }
  void rollback() final { pending_.reset(); }

 protected:
  virtual void add(const afg::FrameReport& report) = 0;

 private:
  std::optional<afg::FrameReport> pending_;
};

// gates.svg: α_t, β̄_t (± std) and ‖ΔS_t‖ from bounded bins.
class GatePlotSink final : public GateReportSink {
 public:
  GatePlotSink(std::size_t plot_points, std::string rule) : series_(plot_points), rule_(std::move(rule)) {}
  void add(const afg::FrameReport& report) override { series_.add(report); }
  void finish(RunCompletion& c) override {
    c.write_file("gates.svg", [&](const std::string& p) { ev::write_text_file(p, ev::gates_svg(series_.trace(rule_))); });
  }

 private:
  GateSeries series_;
  std::string rule_;
};

// summary.json's "gates" and "horizon": afg::RunStatistics of the committed frames' reports.
class GateStatsSink final : public GateReportSink {
 public:
  void add(const afg::FrameReport& report) override { stats_.add(report); }
  void finish(RunCompletion& c) override {
    const nlohmann::ordered_json gates = stats_json(stats_.summary());
    c.summary["gates"] = gates;
    c.summary["horizon"] = {{"beta", gates["horizon_beta"]}, {"afg", gates["horizon_afg"]}};
  }

 private:
  afg::RunStatistics stats_;
};

// summary.json: the run's facts (rule, model, input, frames, input size, seconds, frames/s, peak RSS) when it finishes,
// first of all sinks; what the other sinks add follows; at close(), after every sink finished, whether the run was
// interrupted and its first error, then the file.
class SummarySink final : public OutputSink {
 public:
  SummarySink(const RunConfig& cfg, std::string input)
      : rule_(rule_name(cfg)), model_(cfg.model_label), input_(std::move(input)), reset_interval_(cfg.reset_interval) {}
  void frame(const FrameOutput&) override {}
  void finish(RunCompletion& c) override {
    const RunResult& r = c.result;
    nlohmann::ordered_json& j = c.summary;
    j["rule"] = rule_;
    j["model"] = model_;
    j["input"] = input_;
    j["frames"] = r.frames_done;
    j["image_size"] = {r.width, r.height};
    j["reset_interval"] = reset_interval_;
    j["seconds"] = r.seconds;
    j["frames_per_second"] = r.seconds > 0 ? double(r.frames_done) / r.seconds : 0.0;
    j["peak_rss_mib"] = peak_rss_mib();
  }
  void close(RunCompletion& c) override {
    c.summary["interrupted"] = c.result.interrupted;
    c.summary["error"] = c.error.empty() ? nlohmann::json(nullptr) : nlohmann::json(c.error);
    c.write_file("summary.json", [&](const std::string& p) { ev::write_text_file(p, c.summary.dump(2) + "\n"); });
  }

 private:
  std::string rule_, model_, input_;
  int reset_interval_;
};

// The sinks of cfg, in the order they are fed and finished (summary.json's keys follow it).
std::vector<std::unique_ptr<OutputSink>> open_sinks(const RunConfig& cfg, const ev::FrameSource& source) {
  std::vector<std::unique_ptr<OutputSink>> sinks;
  const fs::path o(cfg.out);
  std::error_code ec;
  fs::create_directories(o, ec);
  if (!fs::is_directory(o)) throw ev::IoError("cannot create the output folder '" + cfg.out + "'");
  sinks.push_back(std::make_unique<SummarySink>(cfg, source.describe()));
  sinks.push_back(std::make_unique<GateStatsSink>());
  sinks.push_back(std::make_unique<TrajectorySink>(o));
  sinks.push_back(std::make_unique<LineSink>(o / "focal.txt", "# frame focal_px", focal_line));
  sinks.push_back(
      std::make_unique<LineSink>(o / "gates.csv", "frame,timestamp,alpha,beta_mean,beta_std,update_norm,bypass", gates_row));
  if (cfg.write_depth) sinks.push_back(std::make_unique<DepthSink>(o));
  if (cfg.write_ply) sinks.push_back(std::make_unique<PointCloudSink>(cfg));
  if (cfg.write_svg) sinks.push_back(std::make_unique<GatePlotSink>(cfg.plot_points, rule_name(cfg)));
  return sinks;
}

}  // namespace

double peak_rss_mib() {
  rusage u{};
  getrusage(RUSAGE_SELF, &u);
  return static_cast<double>(u.ru_maxrss) / 1024.0;  // Linux: KiB
}

afg::RunSummary gate_stats(const std::vector<FrameRecord>& f, std::size_t first, std::size_t last) {
  afg::RunStatistics stats;
  for (std::size_t i = first; i < std::min(last, f.size()); ++i) stats.add(f[i].gate);
  return stats.summary();
}

namespace {

// The runner's record of one stepped frame.
FrameRecord make_record(const ev::Frame& frame, const afg::ref::FrameResult& r, bool have_points, int w, int h) {
  FrameRecord rec;
  rec.timestamp = frame.timestamp;
  rec.pose = to_pose(frame.timestamp, r.camera_to_world);
  rec.gt = frame.gt_pose;
  rec.gate = r.report;
  if (have_points) rec.focal = ev::estimate_focal(r.out.pts3d_self.data(), w, h);
  return rec;
}

// The progress line on stderr: frames, rate, ETA, the last α.
void print_progress(std::size_t done, std::size_t total, double seconds, double alpha) {
  const double n = double(done), fps = n / std::max(seconds, 1e-9);
  const double eta = double(total) > n ? (double(total) - n) / std::max(fps, 1e-9) : 0.0;
  std::fprintf(stderr, "\r%zu/%zu frames  %.2f frames/s  ETA %.0f s  alpha %.3f   ", done, total, fps, eta, alpha);
  std::fflush(stderr);
}

bool stop_requested(const RunConfig& cfg) { return cfg.stop != nullptr && cfg.stop->load(); }

}  // namespace

RunResult run_stream(std::shared_ptr<const afg::ref::Model> model, ev::FrameSource& source, const RunConfig& cfg) {
  RunResult res;
  std::vector<std::unique_ptr<OutputSink>> sinks;
  if (!cfg.out.empty()) sinks = open_sinks(cfg, source);
  const auto t0 = std::chrono::steady_clock::now();
  try {
    afg::ref::SessionOptions so;
    so.reset_interval = cfg.reset_interval;
    so.full_result = false;  // the run writes outputs, poses and gates: no state tensors to download from a device
    afg::ref::Session session(model, cfg.custom_rule ? *cfg.custom_rule : afg::make_rule<float>(cfg.rule), so);
    ev::PreprocessOptions po;
    po.size = cfg.size;
    for (;;) {
      if (stop_requested(cfg)) {
        res.interrupted = true;
        break;
      }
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
      const bool have_pts = r.out.pts3d_self.size() == static_cast<std::size_t>(w) * h * 3;
      FrameRecord rec = make_record(*frame, r, have_pts, w, h);
      const FrameOutput fo{res.frames_done, rec, r, prep, w, h, have_pts ? r.out.pts3d_self.data() : nullptr};
      for (auto& sink : sinks) sink->frame(fo);
      for (auto& sink : sinks) sink->commit();
      ++res.frames_done;
      if (cfg.progress)
        print_progress(res.frames_done, source.size(),
                       std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count(), rec.gate.alpha);
      if (cfg.keep_records) res.frames.push_back(std::move(rec));
    }
  } catch (const std::exception& e) {
    res.error = e.what();
    for (char& c : res.error)
      if (c == '\n') c = ' ';
    for (auto& sink : sinks) sink->rollback();
  }
  if (cfg.progress) std::fprintf(stderr, "\n");
  res.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();

  // Completion for the frames done (also after an error): every sink finishes, then closes (summary.json last).
  try {
    nlohmann::ordered_json summary;
    RunCompletion done{fs::path(cfg.out), summary, res.error, res};
    for (auto& sink : sinks) sink->finish(done);
    for (auto& sink : sinks) sink->close(done);
  } catch (const std::exception& e) {
    if (res.error.empty()) res.error = e.what();
  }
  return res;
}

}  // namespace afg::runner
