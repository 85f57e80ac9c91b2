// Camera quantities derived from a model's per-pixel 3D points (CUT3R demo post-processing).
//
// estimate_focal (dust3r estimate_focal_knowing_depth, Weiszfeld mode): with pixel offsets
//   u = (x − W//2, y − H//2) on the integer pixel grid and r = (X/Z, Y/Z) of the camera-frame point,
//   f₀ = Σ⟨r, u⟩ / Σ⟨r, r⟩, then 10 reweighted steps f ← Σ w⟨r, u⟩ / Σ w⟨r, r⟩ with w = 1 / max(‖u − f·r‖, 1e-8).
//   Pixels whose Z is 0 or not finite contribute r = 0.
// depth_from_points: Z of each camera-frame point.
#pragma once

#include <vector>

#include "eval/depth_metrics.hpp"

namespace afg::eval {

// points [H x W x 3], camera frame. Returns 0 when no pixel carries information.
double estimate_focal(const float* points, int width, int height, int iterations = 10);

DepthMap depth_from_points(const float* points, int width, int height);

}  // namespace afg::eval
