// A query camera and its ray map, the input of CUT3R's ray-map encoder (upstream
// src/dust3r/datasets/base/base_multiview_dataset.py get_ray_map), pixel (i, j) = (column, row) at integer coordinates:
//   ro(i, j) = t
//   rd(i, j) = normalize(R K⁻¹ [i, j, 1]ᵀ + t)
//   rays [6, H, W] = [ro; rd], in double, stored as float
// with [R | t] the camera-to-first-frame pose (the model's world is the first frame's camera coordinates) and K the
// intrinsics of the H x W query. Upstream multiplies the homogeneous [K⁻¹ [i, j, 1]; 1] by the 4x4 pose, so the
// translation enters the direction too; this reproduces that.
#pragma once

#include <array>

namespace afg::ref {

struct QueryCamera {
  // row-major 4x4 camera-to-world, the world = the session's first frame's camera coordinates; rigid: R orthonormal
  // with det 1 (within 1e-4), last row 0 0 0 1
  std::array<float, 16> camera_to_world{1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1};
  // row-major 3x3 [fx s cx; 0 fy cy; 0 0 1] in pixels of the query's size; fx, fy > 0, all finite
  std::array<float, 9> intrinsics{};
  int height = 0;
  int width = 0;
};

// Throws ModelError naming what is wrong (non-finite or non-positive focal, a non-rigid pose, a bad last row) and what
// was expected. The size is checked against the model by Session::query (multiples of the patch size).
void check_camera(const QueryCamera& camera);

// rays [6, H, W] of a checked camera.
void ray_map(const QueryCamera& camera, float* rays);

// Intrinsics of a pinhole with focal f (pixels) and the principal point at the image centre (W / 2, H / 2).
std::array<float, 9> centred_intrinsics(float focal, int height, int width);

}  // namespace afg::ref
