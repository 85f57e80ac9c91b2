#include "eval/depth_metrics.hpp"

#include <algorithm>
#include <cmath>

#include "eval/error.hpp"

namespace afg::eval {

DepthAlignment parse_depth_alignment(const std::string& name) {
  if (name == "metric") return DepthAlignment::kMetric;
  if (name == "median") return DepthAlignment::kMedian;
  if (name == "scale-shift") return DepthAlignment::kScaleShift;
  throw FormatError("unknown depth alignment '" + name + "' (expected metric, median or scale-shift)");
}

const char* to_string(DepthAlignment a) {
  switch (a) {
    case DepthAlignment::kMetric: return "metric";
    case DepthAlignment::kMedian: return "median";
    default: return "scale-shift";
  }
}

namespace {

// torch.median semantics: the lower of the two middle values.
double lower_median(std::vector<double> v) {
  const std::size_t m = (v.size() - 1) / 2;
  std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(m), v.end());
  return v[m];
}

}  // namespace

DepthMetrics depth_metrics(const std::vector<DepthMap>& gt, const std::vector<DepthMap>& pred,
                           DepthAlignment alignment, double max_depth) {
  if (gt.size() != pred.size())
    throw EvalError("depth metrics: " + std::to_string(gt.size()) + " ground-truth maps but " + std::to_string(pred.size()) + " predictions");
  std::vector<double> g, p;
  for (std::size_t f = 0; f < gt.size(); ++f) {
    if (gt[f].width != pred[f].width || gt[f].height != pred[f].height)
      throw EvalError("depth metrics: frame " + std::to_string(f) + " ground truth is " + std::to_string(gt[f].width) + "x" +
                      std::to_string(gt[f].height) + " but the prediction is " + std::to_string(pred[f].width) + "x" +
                      std::to_string(pred[f].height));
    const std::size_t n = gt[f].data.size();
    if (pred[f].data.size() != n) throw EvalError("depth metrics: frame " + std::to_string(f) + " has inconsistent buffer sizes");
    for (std::size_t i = 0; i < n; ++i) {
      const double a = gt[f].data[i], b = pred[f].data[i];
      if (!std::isfinite(a) || !(a > 0) || !std::isfinite(b)) continue;
      if (max_depth > 0 && !(a < max_depth)) continue;
      g.push_back(a);
      p.push_back(b);
    }
  }
  if (g.empty()) throw EvalError("depth metrics: no valid pixel (ground truth > 0 and finite) in " + std::to_string(gt.size()) + " frames");
  DepthMetrics m;
  m.frames = gt.size();
  m.valid_pixels = g.size();
  const double n = static_cast<double>(g.size());
  if (alignment == DepthAlignment::kMedian) {
    const double mp = lower_median(p);
    if (!(std::abs(mp) > 0)) throw EvalError("depth metrics: median alignment needs a non-zero median prediction");
    m.scale = lower_median(g) / mp;
  } else if (alignment == DepthAlignment::kScaleShift) {
    double sp = 0, sg = 0, spp = 0, spg = 0;
    for (std::size_t i = 0; i < g.size(); ++i) sp += p[i], sg += g[i], spp += p[i] * p[i], spg += p[i] * g[i];
    const double det = n * spp - sp * sp;
    if (std::abs(det) <= 1e-12 * std::max(1.0, n * spp)) {
      m.scale = 0;  // constant prediction: the best fit is the mean depth
      m.shift = sg / n;
    } else {
      m.scale = (n * spg - sp * sg) / det;
      m.shift = (sg - m.scale * sp) / n;
    }
  }
  double abs_rel = 0, sq = 0, good = 0;
  for (std::size_t i = 0; i < g.size(); ++i) {
    const double d = m.scale * p[i] + m.shift;
    abs_rel += std::abs(d - g[i]) / g[i];
    sq += (d - g[i]) * (d - g[i]);
    const double dc = std::max(d, 1e-5);
    if (std::max(dc / g[i], g[i] / dc) < 1.25) good += 1;
  }
  m.abs_rel = abs_rel / n;
  m.rmse = std::sqrt(sq / n);
  m.delta_1_25 = good / n;
  return m;
}

}  // namespace afg::eval
