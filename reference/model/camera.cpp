#include "model/camera.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <string>

#include "model/error.hpp"

namespace afg::ref {

namespace {

std::string num(double v) {
  char b[32];
  std::snprintf(b, sizeof b, "%.6g", v);
  return b;
}

}  // namespace

void check_camera(const QueryCamera& cam) {
  const auto& K = cam.intrinsics;
  const auto& P = cam.camera_to_world;
  auto fail = [](const std::string& m) { throw ModelError("query camera: " + m); };
  for (int i = 0; i < 9; ++i)
    if (!std::isfinite(K[i])) fail("intrinsics: expected finite values, got " + num(K[i]) + " at [" +
                                   std::to_string(i / 3) + "][" + std::to_string(i % 3) + "]");
  if (!(K[0] > 0)) fail("intrinsics: expected a positive focal length fx = K[0][0], got " + num(K[0]));
  if (!(K[4] > 0)) fail("intrinsics: expected a positive focal length fy = K[1][1], got " + num(K[4]));
  if (K[3] != 0 || K[6] != 0 || K[7] != 0 || K[8] != 1)
    fail("intrinsics: expected the rows [fx s cx; 0 fy cy; 0 0 1], got [" + num(K[3]) + " " + num(K[4]) + " " +
         num(K[5]) + "; " + num(K[6]) + " " + num(K[7]) + " " + num(K[8]) + "] below the first");
  for (int i = 0; i < 16; ++i)
    if (!std::isfinite(P[i])) fail("pose: expected finite values, got " + num(P[i]) + " at [" +
                                   std::to_string(i / 4) + "][" + std::to_string(i % 4) + "]");
  if (P[12] != 0 || P[13] != 0 || P[14] != 0 || P[15] != 1)
    fail("pose: expected the last row 0 0 0 1, got " + num(P[12]) + " " + num(P[13]) + " " + num(P[14]) + " " +
         num(P[15]));
  double worst = 0;  // max |RᵀR − I|
  for (int a = 0; a < 3; ++a)
    for (int b = 0; b < 3; ++b) {
      double s = 0;
      for (int k = 0; k < 3; ++k) s += double(P[k * 4 + a]) * P[k * 4 + b];
      worst = std::max(worst, std::fabs(s - (a == b ? 1.0 : 0.0)));
    }
  if (worst > 1e-4) fail("pose: expected a rotation (RᵀR = I within 1e-4), got max |RᵀR − I| = " + num(worst));
  const double det = double(P[0]) * (double(P[5]) * P[10] - double(P[6]) * P[9]) -
                     double(P[1]) * (double(P[4]) * P[10] - double(P[6]) * P[8]) +
                     double(P[2]) * (double(P[4]) * P[9] - double(P[5]) * P[8]);
  if (std::fabs(det - 1.0) > 1e-4) fail("pose: expected a rotation with det R = 1, got det " + num(det));
}

void ray_map(const QueryCamera& cam, float* rays) {
  const auto& K = cam.intrinsics;
  const auto& P = cam.camera_to_world;
  const int H = cam.height, W = cam.width;
  const std::size_t plane = static_cast<std::size_t>(H) * W;
  // K⁻¹ of [fx s cx; 0 fy cy; 0 0 1]
  const double fx = K[0], s = K[1], cx = K[2], fy = K[4], cy = K[5];
  for (int j = 0; j < H; ++j)
    for (int i = 0; i < W; ++i) {
      const double y = (j - cy) / fy, x = (i - cx - s * y) / fx;  // K⁻¹ [i, j, 1] = [x, y, 1]
      double d[3];
      for (int r = 0; r < 3; ++r) d[r] = P[r * 4] * x + P[r * 4 + 1] * y + P[r * 4 + 2] + double(P[r * 4 + 3]);
      const double n = std::sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
      const std::size_t at = static_cast<std::size_t>(j) * W + i;
      for (int r = 0; r < 3; ++r) {
        rays[r * plane + at] = P[r * 4 + 3];
        rays[(3 + r) * plane + at] = static_cast<float>(d[r] / n);
      }
    }
}

std::array<float, 9> centred_intrinsics(float focal, int height, int width) {
  return {focal, 0, 0.5f * width, 0, focal, 0.5f * height, 0, 0, 1};
}

}  // namespace afg::ref
