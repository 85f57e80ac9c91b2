// `afg query`: streams a sequence as `afg run` does and, after the chosen frames, reads the state through cameras
// (Session::query, CUT3R's ray-map query: the state's view of a camera; nothing is written). Per query and camera:
//   query/TTTTTT_NAME.png  16-bit depth, millimetres (Z of the view's points in its own camera)
//   query/TTTTTT_NAME.npy  the same depth, float32 metres
//   query/TTTTTT_NAME.ply  the view's points in the first frame's camera coordinates, coloured by the RGB head
//   queries.csv            frame,camera,file,depth_median,conf_mean
// Cameras: first (the first frame's camera, the identity), frame:N (the run's own estimate of input frame N's camera,
// from the frame after it was streamed), gt:N (frame N's ground-truth camera relative to frame 0, where the input has
// one: synthetic, TUM, KITTI), pose:tx,ty,tz,qx,qy,qz,qw (TUM order, the first frame's camera coordinates).
// Intrinsics: --focal F (pixels at the model's input size, principal point at the centre), else the input's own
// (synthetic scenes; mapped through the resize and crop), else the focal estimated from frame 0's points.
#include <CLI/CLI.hpp>
#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <memory>
#include <set>
#include <sstream>

#include "afg/gate/spec.hpp"
#include "cli/commands.hpp"
#include "cli/stream_commands.hpp"
#include "eval/camera.hpp"
#include "eval/depth_io.hpp"
#include "eval/error.hpp"
#include "eval/frame_source.hpp"
#include "eval/image.hpp"
#include "eval/ply.hpp"
#include "eval/synthetic.hpp"
#include "model/session.hpp"

namespace afg::cli {

namespace {

struct CameraSpec {
  enum class Kind { First, Frame, Gt, Pose } kind = Kind::First;
  std::size_t frame = 0;
  Eigen::Matrix4d pose = Eigen::Matrix4d::Identity();
  std::string name;  // in file names
};

CameraSpec parse_camera(const std::string& s) {
  CameraSpec c;
  auto index = [&](const std::string& rest) {
    try {
      std::size_t used = 0;
      const long long v = std::stoll(rest, &used);
      if (used == rest.size() && v >= 0) return static_cast<std::size_t>(v);
    } catch (const std::exception&) {
    }
    throw CLI::ValidationError("--camera", "'" + s + "': expected a frame index >= 0 after the colon");
  };
  if (s == "first") {
    c.name = "first";
  } else if (s.rfind("frame:", 0) == 0) {
    c.kind = CameraSpec::Kind::Frame;
    c.frame = index(s.substr(6));
    c.name = "frame" + std::to_string(c.frame);
  } else if (s.rfind("gt:", 0) == 0) {
    c.kind = CameraSpec::Kind::Gt;
    c.frame = index(s.substr(3));
    c.name = "gt" + std::to_string(c.frame);
  } else if (s.rfind("pose:", 0) == 0) {
    std::vector<double> v;
    std::stringstream in(s.substr(5));
    std::string item;
    while (std::getline(in, item, ',')) {
      try {
        std::size_t used = 0;
        v.push_back(std::stod(item, &used));
        if (used != item.size()) v.clear();
      } catch (const std::exception&) {
        v.clear();
      }
      if (v.empty()) break;
    }
    const Eigen::Quaterniond q(v.size() == 7 ? v[6] : 1, v.size() == 7 ? v[3] : 0, v.size() == 7 ? v[4] : 0,
                               v.size() == 7 ? v[5] : 0);
    if (v.size() != 7 || !(q.norm() > 0))
      throw CLI::ValidationError("--camera", "'" + s + "': expected pose:tx,ty,tz,qx,qy,qz,qw (7 numbers, |q| > 0)");
    c.kind = CameraSpec::Kind::Pose;
    c.pose.topLeftCorner<3, 3>() = q.normalized().toRotationMatrix();
    c.pose.topRightCorner<3, 1>() = Eigen::Vector3d(v[0], v[1], v[2]);
    static int n = 0;
    c.name = "pose" + std::to_string(n++);
  } else {
    throw CLI::ValidationError("--camera", "'" + s + "': expected first, frame:N, gt:N or pose:tx,ty,tz,qx,qy,qz,qw");
  }
  return c;
}

std::string frame_name(std::size_t t) {
  char b[16];
  std::snprintf(b, sizeof b, "%06zu", t);
  return b;
}

}  // namespace

void add_query_command(CLI::App& app) {
  struct Options {
    ModelOptions model;
    std::string input, out, rule = "ttt3r";
    std::vector<std::string> cameras{"first"};
    std::vector<std::size_t> at;
    std::size_t every = 0, stride = 1, max_frames = 0;
    int size = 0, reset_interval = 0;
    double focal = 0;
    bool no_ply = false;
  };
  auto opt = std::make_shared<Options>();
  CLI::App* cmd = app.add_subcommand("query", "stream a sequence and render cameras from the state at chosen frames");
  add_model_options(*cmd, opt->model);
  cmd->add_option("--input", opt->input, "as afg run: image folder | TUM | KITTI | synthetic:room,...")->required();
  cmd->add_option("--rule", opt->rule, "rule spec (docs/gate-rules.md)")->capture_default_str();
  cmd->add_option("--camera", opt->cameras, "first | frame:N | gt:N | pose:tx,ty,tz,qx,qy,qz,qw (repeatable)")
      ->capture_default_str();
  auto* at = cmd->add_option("--at", opt->at, "query after these frames (0-based, comma-separated)")->delimiter(',');
  auto* every = cmd->add_option("--every", opt->every, "query after every K-th frame (frames K-1, 2K-1, ...)")
                    ->check(CLI::PositiveNumber);
  at->excludes(every);
  cmd->add_option("--focal", opt->focal, "focal length in pixels at the model's input size (default: the input's "
                  "intrinsics, else frame 0's estimate)")->check(CLI::PositiveNumber);
  cmd->add_option("--size", opt->size, "model input long side (default: the model's own)")->check(CLI::Range(16, 4096));
  cmd->add_option("--reset-interval", opt->reset_interval, "reset after every R frames (0: never)")
      ->check(CLI::NonNegativeNumber);
  cmd->add_option("--stride", opt->stride, "use every N-th frame of the input")->check(CLI::PositiveNumber);
  cmd->add_option("--max-frames", opt->max_frames, "stop after N frames (0: all)")->check(CLI::NonNegativeNumber);
  cmd->add_flag("--no-ply", opt->no_ply, "do not write the .ply point clouds");
  cmd->add_option("--out", opt->out, "output folder")->required();
  cmd->footer(
      "Outputs: query/TTTTTT_CAMERA.png (16-bit mm depth), .npy (float32 m), .ply (points, first frame's camera\n"
      "coordinates), queries.csv. A query writes nothing: the run's state and outputs are those of `afg run`.\n"
      "Examples:\n"
      "  # what the state holds of the first frame's view, every 10 frames\n"
      "  afg query --model models/cut3r-small --input synthetic:room,frames=100,size=128x96 --every 10 --out q/\n"
      "  # the cameras of frames 0 and 5 (ground truth) and an unseen one, after frames 20 and 60\n"
      "  afg query --model models/cut3r-small --input synthetic:room,frames=100,size=128x96 --camera gt:0 \\\n"
      "      --camera gt:5 --camera pose:0.3,0,0.2,0,0.2588,0,0.9659 --at 20,60 --out q/");
  cmd->callback([opt]() {
    std::vector<CameraSpec> cams;
    for (const auto& s : opt->cameras) cams.push_back(parse_camera(s));
    if (opt->at.empty() && opt->every == 0) throw CLI::ValidationError("--at/--every", "expected one of them");
    try {
      afg::parse_spec(opt->rule);
    } catch (const afg::SpecError& e) {
      throw CLI::ValidationError("--rule", e.what());
    }
    const std::set<std::size_t> at(opt->at.begin(), opt->at.end());
    try {
      auto model = load_model(opt->model);
      eval::SourceOptions so;
      so.stride = opt->stride;
      so.max_frames = opt->max_frames;
      so.load_depth = false;
      auto src = eval::open_source(opt->input, so);
      ref::SessionOptions sopt;
      sopt.reset_interval = opt->reset_interval;
      ref::Session session(model, opt->rule, sopt);
      eval::PreprocessOptions po;
      po.size = opt->size > 0 ? opt->size : model->config().preferred_long_side();
      std::error_code ec;
      std::filesystem::create_directories(opt->out + "/query", ec);
      if (ec) throw eval::IoError("cannot create " + opt->out + "/query: " + ec.message());
      std::ofstream csv(opt->out + "/queries.csv");
      csv << "frame,camera,file,depth_median,conf_mean\n";
      std::vector<Eigen::Matrix4d> estimated, truth;  // camera-to-world per streamed frame
      std::array<float, 9> K{};
      std::size_t done = 0, queries = 0;
      while (auto f = src->next()) {
        const eval::Preprocessed prep = eval::preprocess(f->image, po);
        const ref::FrameResult& r = session.step({prep.chw.data(), prep.plan.height, prep.plan.width, true});
        Eigen::Matrix4d e;
        for (int i = 0; i < 16; ++i) e(i / 4, i % 4) = r.camera_to_world[i];
        estimated.push_back(e);
        truth.push_back(f->gt_pose ? f->gt_pose->matrix() : Eigen::Matrix4d::Constant(NAN));
        const int H = prep.plan.height, W = prep.plan.width;
        if (done == 0) {  // intrinsics of the model's input (ray map: pixel (i, j) at integer coordinates)
          const auto& p = prep.plan;
          if (opt->focal > 0) {
            K = ref::centred_intrinsics(static_cast<float>(opt->focal), H, W);
          } else if (const auto k = src->intrinsics()) {  // renderer: pixel centres at x + 0.5
            const double sx = double(p.resized_width) / k->width, sy = double(p.resized_height) / k->height;
            K = {float(k->fx * sx), 0, float(k->cx * sx - 0.5 - p.crop_x), 0, float(k->fy * sy),
                 float(k->cy * sy - 0.5 - p.crop_y), 0, 0, 1};
          } else {
            K = ref::centred_intrinsics(
                static_cast<float>(eval::estimate_focal(r.out.pts3d_self.data(), W, H)), H, W);
          }
        }
        const std::size_t t = done++;
        if (!(at.count(t) || (opt->every > 0 && (t + 1) % opt->every == 0))) continue;
        for (const auto& c : cams) {
          Eigen::Matrix4d pose = c.pose;
          if (c.kind != CameraSpec::Kind::First && c.kind != CameraSpec::Kind::Pose) {
            if (c.frame > t) continue;  // not streamed yet
            if (c.kind == CameraSpec::Kind::Frame) {
              pose = estimated[c.frame];
            } else {
              if (!truth[0].allFinite() || !truth[c.frame].allFinite())
                throw ref::ModelError("--camera gt:" + std::to_string(c.frame) + ": the input has no ground-truth pose");
              pose = truth[0].inverse() * truth[c.frame];
            }
          }
          ref::QueryCamera cam;
          for (int i = 0; i < 16; ++i) cam.camera_to_world[i] = static_cast<float>(pose(i / 4, i % 4));
          cam.intrinsics = K;
          cam.height = H;
          cam.width = W;
          const ref::QueryResult q = session.query(cam);
          const std::string base = frame_name(t) + "_" + c.name;
          const eval::DepthMap depth = eval::depth_from_points(q.out.pts3d_self.data(), W, H);
          eval::write_depth_png16(opt->out + "/query/" + base + ".png", depth);
          eval::write_npy(opt->out + "/query/" + base + ".npy", depth);
          if (!opt->no_ply) {
            std::vector<std::uint8_t> rgb(q.out.rgb.size());
            for (std::size_t i = 0; i < rgb.size(); ++i)
              rgb[i] = static_cast<std::uint8_t>(std::clamp(std::lround((q.out.rgb[i] * 0.5f + 0.5f) * 255.0f), 0L, 255L));
            eval::PointCloudBuilder b;
            b.add(q.out.pts3d_other.data(), rgb.data(), nullptr, static_cast<std::size_t>(H) * W, 0.0f);
            eval::write_ply(opt->out + "/query/" + base + ".ply", b.cloud());
          }
          std::vector<float> z = depth.data;
          std::nth_element(z.begin(), z.begin() + z.size() / 2, z.end());
          double conf = 0;
          for (float v : q.out.conf_self) conf += v;
          csv << t << "," << c.name << ",query/" << base << ".png," << z[z.size() / 2] << ","
              << conf / double(q.out.conf_self.size()) << "\n";
          ++queries;
        }
      }
      std::cout << "afg query: " << done << " frames, " << queries << " queries -> " << opt->out << "\n";
    } catch (const CLI::Error&) {
      throw;
    } catch (const std::exception& e) {
      throw CLI::RuntimeError(std::string("afg query: ") + e.what(), 1);
    }
  });
}

}  // namespace afg::cli
