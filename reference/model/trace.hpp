// Trace runner: feeds the frameTTT.img tensors of an inputs file through a Session and records, per frame, the core tensor
// names of the golden READMEs (init.state, init.state_pos, init.mem; frameTTT.feat, .pos, .g, .pose_in, .pose_out,
// .state_new, .beta, .gate, .alpha, .state_after, .mem_after, .pose_raw, .out.pts3d_in_self_view, .out.conf_self, .out.rgb,
// .out.camera_pose, .out.pts3d_in_other_view, .out.conf). Frames run in numeric order of TTT.
#pragma once

#include <string>

#include "model/safetensors.hpp"
#include "model/session.hpp"

namespace afg::ref {

struct TraceOptions {
  std::string rule = "cut3r";
  SessionOptions session;
  bool per_pixel = true;  // false: skip the per-pixel out.* maps (smaller files)
};

// Runs every frame of `inputs` and returns the trace (throws FormatError if the file has no frameTTT.img tensor).
SafeTensorsWriter run_trace(const std::shared_ptr<const Model>& model, const SafeTensors& inputs, const TraceOptions& opt);

// The frameTTT.img names of an inputs file, in frame order.
std::vector<std::string> input_frames(const SafeTensors& inputs);

}  // namespace afg::ref
