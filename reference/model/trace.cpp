#include "model/trace.hpp"

#include <algorithm>
#include <cstdio>

#include "model/error.hpp"

namespace afg::ref {

std::vector<std::string> input_frames(const SafeTensors& inputs) {
  std::vector<std::pair<long, std::string>> frames;
  for (const auto& n : inputs.names()) {
    if (n.size() < 10 || n.rfind("frame", 0) != 0 || n.substr(n.size() - 4) != ".img") continue;
    const std::string num = n.substr(5, n.size() - 9);
    if (num.empty() || num.find_first_not_of("0123456789") != std::string::npos) continue;
    frames.emplace_back(std::stol(num), n);
  }
  std::sort(frames.begin(), frames.end());
  std::vector<std::string> out;
  for (auto& f : frames) out.push_back(f.second);
  if (out.empty()) throw FormatError(inputs.path() + ": no frameTTT.img tensor found");
  return out;
}

SafeTensorsWriter run_trace(const std::shared_ptr<const Model>& model, const SafeTensors& inputs, const TraceOptions& opt) {
  const ModelConfig& c = model->config();
  Session session(model, opt.rule, opt.session);
  SafeTensorsWriter w;
  w.set_metadata("rule", session.rule().spec());
  w.set_metadata("producer", "afg trace (afg::ref CPU port of CUT3R)");
  const std::int64_t N = c.state_size, D = c.dec_embed_dim, M = c.local_mem_size, P = c.pose_retriever.dim;
  w.add_f32("init.state", {N, D}, model->initial_state().data());
  w.add_i64("init.state_pos", {N, 2}, model->state_pos().data());
  w.add_f32("init.mem", {M, P}, model->initial_memory().data());
  const auto frames = input_frames(inputs);
  for (const auto& name : frames) {
    const auto img = inputs.f32(name);
    if (img.shape.size() != 3 || img.shape[0] != 3)
      throw FormatError(inputs.path() + ": tensor '" + name + "' must be [3, H, W]");
    FrameInput in{img.data, static_cast<int>(img.shape[1]), static_cast<int>(img.shape[2]), true};
    const FrameResult& r = session.step(in);
    const std::string pre = name.substr(0, name.size() - 3);  // "frameTTT."
    const std::int64_t K = r.tokens, E = c.enc_embed_dim, H = r.height, W = r.width;
    w.add_f32(pre + "feat", {K, E}, r.feat.data());
    w.add_i64(pre + "pos", {K, 2}, r.pos.data());
    w.add_f32(pre + "g", {E}, r.g.data());
    w.add_f32(pre + "pose_in", {D}, r.pose_in.data());
    w.add_f32(pre + "pose_out", {D}, r.pose_out.data());
    w.add_f32(pre + "state_new", {N, D}, r.state_new.data());
    w.add_f32(pre + "beta", {N}, r.beta.data());
    w.add_f32(pre + "gate", {N}, r.gate.data());
    w.add_f32(pre + "alpha", {1}, &r.alpha);
    w.add_f32(pre + "state_after", {N, D}, r.state_after.data());
    w.add_f32(pre + "mem_after", {M, P}, r.mem_after.data());
    w.add_f32(pre + "pose_raw", {7}, r.out.pose_raw.data());
    if (opt.per_pixel) {
      w.add_f32(pre + "out.pts3d_in_self_view", {H, W, 3}, r.out.pts3d_self.data());
      w.add_f32(pre + "out.conf_self", {H, W}, r.out.conf_self.data());
      if (c.rgb_head) w.add_f32(pre + "out.rgb", {H, W, 3}, r.out.rgb.data());
    }
    w.add_f32(pre + "out.camera_pose", {7}, r.out.camera_pose.data());
    if (opt.per_pixel) {
      w.add_f32(pre + "out.pts3d_in_other_view", {H, W, 3}, r.out.pts3d_other.data());
      w.add_f32(pre + "out.conf", {H, W}, r.out.conf.data());
    }
  }
  return w;
}

}  // namespace afg::ref
