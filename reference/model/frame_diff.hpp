// The per-tensor difference of one frame's results between two runs of a model (a reduced precision against fp32):
//   rel_max = max |a − b| / max(1, max |b|)        (the golden parity's measure, tests/reference/test_parity.cpp)
//   rel_l2  = ‖a − b‖₂ / max(‖b‖₂, 1e-30)
// b is the reference run. The tensors: feat, state_new (Ŝ), state_after (S after the update), camera_pose, pts3d_self,
// pts3d_other (the point maps), conf_self, conf, alpha, beta. A NaN anywhere gives an infinite difference.
#pragma once

#include <algorithm>
#include <cmath>
#include <memory>
#include <string>
#include <vector>

#include "model/session.hpp"

namespace afg::ref {

struct TensorDiff {
  std::string name;
  double rel_max = 0, rel_l2 = 0;
};

inline TensorDiff tensor_diff(std::string name, const float* a, const float* b, std::size_t n) {
  double max_abs = 0, max_ref = 0, d2 = 0, b2 = 0;
  for (std::size_t i = 0; i < n; ++i) {
    const double e = std::fabs(double(a[i]) - double(b[i]));
    if (!(e <= max_abs)) max_abs = std::isnan(e) ? INFINITY : e;
    max_ref = std::max(max_ref, std::fabs(double(b[i])));
    d2 += e * e;
    b2 += double(b[i]) * double(b[i]);
  }
  const double l2 = std::isfinite(max_abs) ? std::sqrt(d2) / std::max(std::sqrt(b2), 1e-30) : INFINITY;
  return {std::move(name), max_abs / std::max(1.0, max_ref), l2};
}

/// a against the reference b, frame by frame (same model config, same frames); sizes must agree (else infinite).
inline std::vector<TensorDiff> frame_diff(const FrameResult& a, const FrameResult& b) {
  std::vector<TensorDiff> d;
  auto add = [&](const char* name, const std::vector<float>& x, const std::vector<float>& y) {
    if (x.size() != y.size()) d.push_back({name, INFINITY, INFINITY});
    else d.push_back(tensor_diff(name, x.data(), y.data(), y.size()));
  };
  add("feat", a.feat, b.feat);
  add("state_new", a.state_new, b.state_new);
  add("state_after", a.state_after, b.state_after);
  add("camera_pose", a.out.camera_pose, b.out.camera_pose);
  add("pts3d_self", a.out.pts3d_self, b.out.pts3d_self);
  add("pts3d_other", a.out.pts3d_other, b.out.pts3d_other);
  add("conf_self", a.out.conf_self, b.out.conf_self);
  add("conf", a.out.conf, b.out.conf);
  d.push_back(tensor_diff("alpha", &a.alpha, &b.alpha, 1));
  add("beta", a.beta, b.beta);
  return d;
}

/// The worst difference per tensor over a stream: frames through a Session of `model` and one of `reference` (same
/// config, same rule), a frame of each in turn.
inline std::vector<TensorDiff> stream_diff(const std::shared_ptr<const Model>& model,
                                           const std::shared_ptr<const Model>& reference, const std::string& rule,
                                           const std::vector<FrameInput>& frames) {
  Session a(model, rule), b(reference, rule);
  std::vector<TensorDiff> worst;
  for (const FrameInput& f : frames) {
    const FrameResult& ra = a.step(f);
    const std::vector<TensorDiff> d = frame_diff(ra, b.step(f));
    if (worst.empty()) worst = d;
    for (std::size_t i = 0; i < d.size(); ++i) {
      worst[i].rel_max = std::max(worst[i].rel_max, d[i].rel_max);
      worst[i].rel_l2 = std::max(worst[i].rel_l2, d[i].rel_l2);
    }
  }
  return worst;
}

}  // namespace afg::ref
