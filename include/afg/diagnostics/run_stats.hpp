// afg/diagnostics/run_stats.hpp — the gate statistics of the paper's section 3, over a run:
//
//   pooled β over all (t, j):  median, p99, max, mean β̄, std
//   within-frame std:          mean over frames of std_j β_{t,j}     vs   std over frames of β̄_t = mean_j β_{t,j}
//   memory horizon:            1/β̄ (TTT3R's EMA reading)           and  1/(α_min · β̄)  (AFG, α_min over non-bypass frames)
//
// Percentiles interpolate linearly between order statistics (position q·(n−1), numpy's default).
// Per-frame quantities come from FrameReport (α, β mean/std, update norm) and st.beta().
#pragma once

#include <algorithm>
#include <cmath>
#include <limits>
#include <vector>

#include "afg/gate/signals.hpp"

namespace afg {

struct RunSummary {
  Index frames = 0;               ///< frames added
  Index beta_frames = 0;          ///< frames that carried β
  double beta_median = kNaN, beta_p99 = kNaN, beta_max = kNaN, beta_mean = kNaN, beta_std = kNaN;
  double within_frame_std = kNaN;     ///< mean over frames of the per-frame std of β
  double per_frame_mean_std = kNaN;   ///< std over frames of the per-frame mean of β
  double alpha_min = kNaN;            ///< smallest α over non-bypass frames
  double alpha_mean = kNaN;           ///< mean α over non-bypass frames
  double horizon_beta = kNaN;         ///< 1 / β̄
  double horizon_afg = kNaN;          ///< 1 / (α_min · β̄)
  double mean_update_norm = kNaN;     ///< mean over frames of ‖G ⊙ (Ŝ − S)‖_F
  static constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
};

/// Linear-interpolation quantile of a sorted sequence, q in [0, 1].
inline double sorted_quantile(const std::vector<float>& v, double q) {
  if (v.empty()) return std::numeric_limits<double>::quiet_NaN();
  const double pos = q * double(v.size() - 1);
  const std::size_t lo = std::size_t(std::floor(pos));
  const std::size_t hi = std::min(lo + 1, v.size() - 1);
  return double(v[lo]) + (pos - double(lo)) * (double(v[hi]) - double(v[lo]));
}

class RunStatistics {
 public:
  /// Adds one frame: its report and its β (may be empty).
  template <class T>
  void add(const FrameReport& r, VectorView<const T> beta) {
    ++frames_;
    update_norm_sum_ += r.update_norm;
    if (!r.bypass) {
      alpha_min_ = std::min(alpha_min_, r.alpha);
      alpha_sum_ += r.alpha;
      ++alpha_frames_;
    }
    if (beta.size() == 0) return;
    double m = 0, q = 0;
    for (Index j = 0; j < beta.size(); ++j) {
      pooled_.push_back(float(beta[j]));
      m += double(beta[j]);
    }
    m /= double(beta.size());
    for (Index j = 0; j < beta.size(); ++j) q += (double(beta[j]) - m) * (double(beta[j]) - m);
    frame_means_.push_back(m);
    frame_stds_.push_back(std::sqrt(q / double(beta.size())));
  }

  RunSummary summary() const {
    RunSummary s;
    s.frames = frames_;
    s.beta_frames = Index(frame_means_.size());
    if (frames_ > 0) s.mean_update_norm = update_norm_sum_ / double(frames_);
    if (alpha_frames_ > 0) {
      s.alpha_min = alpha_min_;
      s.alpha_mean = alpha_sum_ / double(alpha_frames_);
    }
    if (pooled_.empty()) return s;
    std::vector<float> v = pooled_;
    std::sort(v.begin(), v.end());
    s.beta_median = sorted_quantile(v, 0.5);
    s.beta_p99 = sorted_quantile(v, 0.99);
    s.beta_max = double(v.back());
    double m = 0;
    for (float x : v) m += double(x);
    m /= double(v.size());
    double q = 0;
    for (float x : v) q += (double(x) - m) * (double(x) - m);
    s.beta_mean = m;
    s.beta_std = std::sqrt(q / double(v.size()));
    double ws = 0, fm = 0, fq = 0;
    for (double x : frame_stds_) ws += x;
    for (double x : frame_means_) fm += x;
    fm /= double(frame_means_.size());
    for (double x : frame_means_) fq += (x - fm) * (x - fm);
    s.within_frame_std = ws / double(frame_stds_.size());
    s.per_frame_mean_std = std::sqrt(fq / double(frame_means_.size()));
    s.horizon_beta = 1.0 / m;
    if (alpha_frames_ > 0) s.horizon_afg = 1.0 / (alpha_min_ * m);
    return s;
  }

 private:
  Index frames_ = 0;
  Index alpha_frames_ = 0;
  double alpha_min_ = std::numeric_limits<double>::infinity();
  double alpha_sum_ = 0;
  double update_norm_sum_ = 0;
  std::vector<float> pooled_;
  std::vector<double> frame_means_, frame_stds_;
};

}  // namespace afg
