// The streaming runner behind `afg run` and `afg probe`: frames of a FrameSource -> CUT3R preprocessing ->
// afg::ref::Session::step -> per-frame outputs written as they come (so a run that stops early leaves valid files).
//
// Outputs in cfg.out (each optional part can be switched off):
//   trajectory.txt   TUM: timestamp tx ty tz qx qy qz qw (camera-to-world, chained over resets), one line per frame
//   poses_kitti.txt  the same poses as 3x4 rows
//   focal.txt        "frame focal_px" (dust3r Weiszfeld estimate from the self-view points, principal point W//2, H//2)
//   gates.csv        frame,timestamp,alpha,beta_mean,beta_std,update_norm,bypass
//   depth/NNNNNN.png 16-bit, millimetres (Z of the self-view points);  depth/NNNNNN.npy float32 metres
//   points.ply       world points (camera_to_world · self-view points) with conf_self ≥ conf_threshold, every
//                    ply_pixel_stride-th pixel in x and y, optional voxel downsampling, at most ply_max_points
//                    (uniformly decimated beyond: memory stays flat on long runs); colours from the model input,
//                    and each point's confidence
//   groundtruth.txt  TUM ground truth of the frames that have one (synthetic, TUM, KITTI inputs)
//   gates.svg        α_t, β̄_t (± std) and ‖ΔS_t‖ over the sequence
//   summary.json     rule, model, input, frames, seconds, frames/s, peak RSS, gate statistics, horizons, ATE
// Each output is a sink (stream_runner.cpp: OutputSink): fed every frame, committed when the frame is complete in all
// of them, rolled back after a failure (back to the last commit: every file, the per-frame depth files included, holds
// the same whole frames), finished after the loop; summary.json is a sink too, written last with what the others add.
// A source or model error stops the run after the last good frame: the files above are completed for the frames
// done, summary.json records the error, and RunResult::error is set. Cancellation: RunConfig::stop, a flag the caller
// owns (the `afg` CLI's SIGINT handler sets it), is read before each frame; once set, the run ends as at the end of
// the input, with RunResult::interrupted and summary.json's "interrupted" true. The library installs no handler.
#pragma once

#include <atomic>
#include <cstddef>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include <afg/afg.hpp>

#include "eval/frame_source.hpp"
#include "eval/trajectory.hpp"

namespace afg::ref {
class Model;
}

namespace afg::runner {

struct RunConfig {
  std::string rule = "ttt3r";
  std::optional<afg::AnyRule<float>> custom_rule;  // when set, this rule runs instead of `rule` (outputs name its spec())
  std::string model_label;   // for summary.json
  std::string out;           // output folder ("" = write nothing)
  int size = 512;            // model long side (224: CUT3R's square crop rule)
  int reset_interval = 0;
  bool write_depth = true;
  bool write_ply = true;
  bool write_svg = true;
  float conf_threshold = 1.0f;
  int ply_pixel_stride = 2;
  double voxel = 0.0;
  std::size_t ply_max_points = 2000000;  // memory bound of points.ply (uniform decimation beyond it)
  bool progress = false;     // progress line on stderr
  const std::atomic<bool>* stop = nullptr;  // cancellation: when set, no frame starts once *stop is true
  // Memory stays flat over any length: per-frame values go to the files above as they come and into bounded
  // summaries (running gate statistics; gates.svg from at most plot_points bins, each the mean of 2^k frames);
  // the ATE of summary.json is computed once at the end from trajectory.txt and groundtruth.txt.
  std::size_t plot_points = 4096;
  bool keep_records = false;  // also keep every frame's record in RunResult::frames (grows with the run)
};

struct FrameRecord {
  double timestamp = 0;
  afg::eval::Pose pose;                    // estimated camera-to-world
  std::optional<afg::eval::Pose> gt;       // ground truth when the source has it
  afg::FrameReport gate;                   // the gate's report of this frame (α, β̄, std β, ‖ΔS‖, bypass)
  double focal = 0;
};

struct RunResult {
  std::size_t frames_done = 0;       // frames stepped and written
  std::vector<FrameRecord> frames;   // every frame's record, only with RunConfig::keep_records
  double seconds = 0;
  int width = 0, height = 0;  // model input size
  std::string error;          // empty on success
  bool interrupted = false;   // stopped by RunConfig::stop
};

// Throws afg::eval::IoError when cfg.out cannot be created; every later fault lands in RunResult::error.
RunResult run_stream(std::shared_ptr<const afg::ref::Model> model, afg::eval::FrameSource& source, const RunConfig& cfg);

// The gate statistics (afg::RunStatistics, from the frames' reports) of frames [first, last).
afg::RunSummary gate_stats(const std::vector<FrameRecord>& frames, std::size_t first, std::size_t last);

// Peak resident set size of this process in MiB.
double peak_rss_mib();

}  // namespace afg::runner
