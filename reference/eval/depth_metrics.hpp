// Depth metrics on valid pixels, after one alignment over the whole sequence (as CUT3R's video-depth evaluation).
//
// Valid pixel: gt finite and gt > 0 (and gt < max_depth when max_depth > 0), pred finite.
// Alignment of pred to gt, fitted on all valid pixels of all frames together:
//   metric:      d' = d
//   median:      d' = s·d,      s = median(gt) / median(pred)   (lower median for an even count, as torch.median)
//   scale-shift: d' = s·d + t,  (s, t) = argmin Σ (s·d + t − gt)²   (ordinary least squares, closed form)
// Then, over valid pixels (with r = max(d'/gt, gt/d'), d' clamped to ≥ 1e-5 for the ratio only):
//   AbsRel = mean |d' − gt| / gt,  RMSE = sqrt(mean (d' − gt)²),  δ<1.25 = fraction of pixels with r < 1.25.
#pragma once

#include <cstddef>
#include <string>
#include <vector>

namespace afg::eval {

// A single-channel float depth map in metres, row-major [height x width].
struct DepthMap {
  int width = 0, height = 0;
  std::vector<float> data;

  float at(int x, int y) const { return data[static_cast<std::size_t>(y) * width + x]; }
};

enum class DepthAlignment { kMetric, kMedian, kScaleShift };
DepthAlignment parse_depth_alignment(const std::string& name);  // "metric" | "median" | "scale-shift"
const char* to_string(DepthAlignment a);

struct DepthMetrics {
  double abs_rel = 0, rmse = 0, delta_1_25 = 0;
  double scale = 1, shift = 0;  // the fitted alignment
  std::size_t valid_pixels = 0, frames = 0;
};

// gt[i] and pred[i] must have the same size; throws EvalError on a size mismatch or no valid pixel.
DepthMetrics depth_metrics(const std::vector<DepthMap>& gt, const std::vector<DepthMap>& pred,
                           DepthAlignment alignment, double max_depth = 0.0);

}  // namespace afg::eval
