#include "eval/camera.hpp"

#include <algorithm>
#include <cmath>

namespace afg::eval {

double estimate_focal(const float* p, int w, int h, int iterations) {
  const std::size_t n = static_cast<std::size_t>(w) * h;
  std::vector<double> rx(n), ry(n), ux(n), uy(n);
  const int cx = w / 2, cy = h / 2;
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      const std::size_t i = static_cast<std::size_t>(y) * w + x;
      const double z = p[3 * i + 2];
      double a = p[3 * i] / z, b = p[3 * i + 1] / z;
      if (!std::isfinite(a) || !std::isfinite(b)) a = b = 0;
      rx[i] = a;
      ry[i] = b;
      ux[i] = x - cx;
      uy[i] = y - cy;
    }
  double num = 0, den = 0;
  for (std::size_t i = 0; i < n; ++i) num += rx[i] * ux[i] + ry[i] * uy[i], den += rx[i] * rx[i] + ry[i] * ry[i];
  if (!(den > 0)) return 0.0;
  double f = num / den;
  for (int it = 0; it < iterations; ++it) {
    num = den = 0;
    for (std::size_t i = 0; i < n; ++i) {
      const double dx = ux[i] - f * rx[i], dy = uy[i] - f * ry[i];
      const double wgt = 1.0 / std::max(std::sqrt(dx * dx + dy * dy), 1e-8);
      num += wgt * (rx[i] * ux[i] + ry[i] * uy[i]);
      den += wgt * (rx[i] * rx[i] + ry[i] * ry[i]);
    }
    if (!(den > 0)) break;
    f = num / den;
  }
  return std::isfinite(f) ? f : 0.0;
}

DepthMap depth_from_points(const float* p, int w, int h) {
  DepthMap d;
  d.width = w;
  d.height = h;
  d.data.resize(static_cast<std::size_t>(w) * h);
  for (std::size_t i = 0; i < d.data.size(); ++i) d.data[i] = p[3 * i + 2];
  return d;
}

}  // namespace afg::eval
