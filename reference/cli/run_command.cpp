// `afg run`: streams a sequence through the reference model with one rule and writes every output (stream_runner.hpp).
#include <unistd.h>

#include <CLI/CLI.hpp>
#include <iostream>
#include <memory>
#include <optional>

#include "afg/gate/spec.hpp"
#include "cli/commands.hpp"
#include "cli/run_view.hpp"
#include "cli/sigint_stop.hpp"
#include "cli/stream_commands.hpp"
#include "runner/stream_runner.hpp"
#include "eval/frame_source.hpp"
#include "eval/svg_plot.hpp"
#include "model/op_profiler.hpp"
#include "model/session.hpp"

namespace afg::cli {

void add_run_command(CLI::App& app) {
  struct Options {
    ModelOptions model;
    runner::RunConfig run;
    std::string input;
    std::size_t stride = 1, max_frames = 0;
    bool no_depth = false, no_ply = false, no_view = false, quiet = false, profile = false;
  };
  auto opt = std::make_shared<Options>();
  CLI::App* cmd = app.add_subcommand("run", "stream a sequence through the reference model with one gate rule");
  add_model_options(*cmd, opt->model);
  cmd->add_option("--input", opt->input,
                  "image folder | TUM RGB-D folder (rgb.txt) | KITTI sequence (image_2/) | synthetic:room,frames=N,...")
      ->required();
  cmd->add_option("--rule", opt->run.rule, "rule spec (docs/gate-rules.md): cut3r, ttt3r, afg-img, afg-pose:tau=1.25, ...")
      ->capture_default_str();
  opt->run.size = 0;  // not given: the model's own (below)
  cmd->add_option("--size", opt->run.size,
                  "model input long side (default: the size the model folder was built for, else 512; 224 = short side "
                  "+ square crop; the resized image is cropped to multiples of 16, as CUT3R does)")
      ->check(CLI::Range(16, 4096));
  cmd->add_option("--reset-interval", opt->run.reset_interval, "reset state and memory after every R frames (0: never)")
      ->check(CLI::NonNegativeNumber);
  cmd->add_option("--stride", opt->stride, "use every N-th frame of the input")->check(CLI::PositiveNumber);
  cmd->add_option("--max-frames", opt->max_frames, "stop after N frames (0: all)")->check(CLI::NonNegativeNumber);
  cmd->add_option("--out", opt->run.out, "output folder")->required();
  cmd->add_option("--conf-threshold", opt->run.conf_threshold, "points.ply keeps points with confidence >= this")
      ->capture_default_str();
  cmd->add_option("--ply-stride", opt->run.ply_pixel_stride, "points.ply takes every N-th pixel in x and y")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  cmd->add_option("--ply-max-points", opt->run.ply_max_points, "points.ply holds at most N points (0: no limit)")
      ->capture_default_str();
  cmd->add_option("--voxel", opt->run.voxel, "points.ply voxel size for downsampling (0: off)")->check(CLI::NonNegativeNumber);
  cmd->add_flag("--no-depth", opt->no_depth, "do not write depth/*.png and depth/*.npy");
  cmd->add_flag("--no-ply", opt->no_ply, "do not write points.ply");
  cmd->add_flag("--no-view", opt->no_view, "do not write view.html (afg view writes it later)");
  cmd->add_flag("--quiet", opt->quiet, "no progress line (it is shown only on a terminal anyway)");
  cmd->add_flag("--profile", opt->profile,
                "time every backend op over the frames (model loading excluded): a table on stdout and profile.csv");
  cmd->footer(
      "Outputs: trajectory.txt (TUM), poses_kitti.txt, focal.txt, gates.csv, gates.svg, depth/ (16-bit mm PNG + .npy),\n"
      "points.ply, groundtruth.txt (when the input has it), summary.json, view.html (afg view); with --profile,\n"
      "profile.csv.\n"
      "Random weights show the gate mechanics, not the geometry; a converted checkpoint gives real reconstructions.\n"
      "Examples:\n"
      "  afg run --random tiny --input synthetic:room,frames=60,size=64x48 --size 64 --rule afg-img --out out/\n"
      "  afg run --model cut3r_512/ --input rgbd_dataset_freiburg3_walking_xyz/ --rule afg-pose --out out/\n"
      "  afg eval traj --gt out/groundtruth.txt --est out/trajectory.txt");
  cmd->callback([opt]() {
    try {
      afg::parse_spec(opt->run.rule);
    } catch (const afg::SpecError& e) {
      throw CLI::ValidationError("--rule", e.what());  // a usage error: exit 2
    }
    std::shared_ptr<const afg::ref::Model> model;
    std::unique_ptr<afg::eval::FrameSource> src;
    std::optional<afg::ref::OpProfiler> profiler;
    try {
      model = load_model(opt->model);
      if (opt->profile) profiler.emplace(model->network().backend());
      afg::eval::SourceOptions so;
      so.stride = opt->stride;
      so.max_frames = opt->max_frames;
      so.load_depth = false;
      src = afg::eval::open_source(opt->input, so);
    } catch (const std::exception& e) {
      throw CLI::RuntimeError(std::string("afg run: ") + e.what(), 1);
    }
    runner::RunConfig cfg = opt->run;
    if (cfg.size == 0) cfg.size = model->config().preferred_long_side();
    cfg.model_label = opt->model.random.empty() ? opt->model.dir : "random:" + opt->model.random + ":seed=" + std::to_string(opt->model.seed);
    cfg.write_depth = !opt->no_depth;
    cfg.write_ply = !opt->no_ply;
    cfg.progress = !opt->quiet && isatty(STDERR_FILENO);
    const SigintStop sigint;  // SIGINT stops the run after the current frame (exit 130)
    cfg.stop = sigint.token();
    runner::RunResult r;
    try {
      std::optional<afg::ref::ScopedOpHook> hook;  // the run's ops, on this thread, model loading excluded
      if (profiler) hook.emplace(*profiler);
      r = runner::run_stream(model, *src, cfg);
    } catch (const std::exception& e) {
      throw CLI::RuntimeError(std::string("afg run: ") + e.what(), 1);
    }
    std::cout << "afg run: " << r.frames_done << " frames in " << r.seconds << " s -> " << cfg.out << "\n";
    if (!opt->no_view && r.error.empty()) {  // the run's own outputs are complete whether or not the page is written
      try {
        write_run_view(cfg.out);
      } catch (const std::exception& e) {
        std::cerr << "afg run: view.html not written: " << e.what() << "\n";
      }
    }
    if (profiler) {
      const auto frames = static_cast<long long>(r.frames_done);
      std::cout << afg::ref::profile_table(profiler->profile(), frames);
      try {
        afg::eval::write_text_file(cfg.out + "/profile.csv", afg::ref::profile_csv(profiler->profile(), frames));
      } catch (const std::exception& e) {
        throw CLI::RuntimeError(std::string("afg run: ") + e.what(), 1);
      }
    }
    if (!r.error.empty())
      throw CLI::RuntimeError("afg run: stopped after " + std::to_string(r.frames_done) + " frames: " + r.error, 1);
    if (r.interrupted) throw CLI::RuntimeError("afg run: interrupted after " + std::to_string(r.frames_done) + " frames", 130);
  });
}

}  // namespace afg::cli
