// afg/diagnostics/run_stats.hpp — the gate statistics of the paper's section 3, accumulated one frame at a time in
// constant memory (a run of any length costs the same):
//
//   per frame t (its FrameReport):  α_t, β̄_t = mean_j β_{t,j}, σ_t = std_j β_{t,j}, ‖ΔS_t‖ = ‖G ⊙ (Ŝ − S)‖_F
//   α:          min and mean over the frames that wrote (not bypass)
//   horizons:   β̄_w = mean of β̄_t over the frames that wrote and carried β;   1/β̄_w (TTT3R's EMA reading)
//               and 1/(α_min · β̄_w) (AFG)
//   β spread:   within frames  mean_t σ_t    vs   across frames  std_t β̄_t     (every frame that carried β)
//   pooled β over all (t, j), when add() is given the frame's β:  mean, std and max exact; median and p99 from a
//               histogram of kBetaBins bins over [0, 1]: each order statistic is placed inside its bin (uniform
//               spread) and interpolated at position q·(n−1) as numpy's default does, so the estimate is within
//               kQuantileError = 1/kBetaBins of the exact quantile (G and β lie in [0, 1]: docs/gate-rules.md).
#pragma once

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <limits>
#include <string>

#include "afg/config.hpp"
#include "afg/gate/signals.hpp"

namespace afg {

struct RunSummary {
  static constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
  Index frames = 0;                   ///< frames added
  Index beta_frames = 0;              ///< frames that carried β
  Index pooled_values = 0;            ///< β values pooled (frames added with their β vector)
  double beta_median = kNaN, beta_p99 = kNaN;  ///< pooled, within kQuantileError
  double beta_max = kNaN, beta_mean = kNaN, beta_std = kNaN;  ///< pooled, exact
  double within_frame_std = kNaN;     ///< mean over frames of σ_t
  double per_frame_mean_std = kNaN;   ///< std over frames of β̄_t
  double alpha_min = kNaN;            ///< smallest α over the frames that wrote
  double alpha_mean = kNaN;           ///< mean α over the frames that wrote
  double written_beta_mean = kNaN;    ///< β̄_w: mean of β̄_t over the frames that wrote and carried β
  double horizon_beta = kNaN;         ///< 1 / β̄_w
  double horizon_afg = kNaN;          ///< 1 / (α_min · β̄_w)
  double mean_update_norm = kNaN;     ///< mean over frames of ‖G ⊙ (Ŝ − S)‖_F
};

class RunStatistics {
 public:
  static constexpr int kBetaBins = 8192;
  static constexpr double kQuantileError = 1.0 / kBetaBins;

  /// Adds one frame from its report alone (β̄_t and σ_t as the report gives them; nothing is pooled).
  void add(const FrameReport& r) { add_frame(r, r.has_beta, r.beta_mean, r.beta_std); }

  /// Adds one frame with its β over the tokens (empty: the frame carried none). Throws NumericError, and adds
  /// nothing, when a β value is not finite.
  template <class T>
  void add(const FrameReport& r, VectorView<const T> beta) {
    const Index n = beta.size();
    double m = 0, q = 0;
    for (Index j = 0; j < n; ++j) {
      if (!std::isfinite(double(beta[j])))
        throw NumericError("RunStatistics::add", "finite β", "a non-finite value at token " + std::to_string(j));
      m += double(beta[j]);
    }
    if (n > 0) m /= double(n);
    for (Index j = 0; j < n; ++j) q += (double(beta[j]) - m) * (double(beta[j]) - m);
    for (Index j = 0; j < n; ++j) {
      const double b = double(beta[j]);
      ++histogram_[std::size_t(std::clamp(int(b * kBetaBins), 0, kBetaBins - 1))];
      pooled_max_ = std::max(pooled_max_, b);
      pooled_min_ = std::min(pooled_min_, b);
    }
    if (n > 0) {  // Chan et al.'s merge of (count, mean, M2) keeps the pooled variance exact without the values
      const double na = double(pooled_n_), nb = double(n), delta = m - pooled_mean_;
      pooled_n_ += n;
      pooled_mean_ += delta * nb / double(pooled_n_);
      pooled_m2_ += q + delta * delta * na * nb / double(pooled_n_);
    }
    add_frame(r, n > 0, m, std::sqrt(q / double(std::max<Index>(n, 1))));
  }

  RunSummary summary() const {
    RunSummary s;
    s.frames = frames_;
    s.beta_frames = beta_frames_;
    s.pooled_values = pooled_n_;
    if (frames_ > 0) s.mean_update_norm = update_norm_sum_ / double(frames_);
    if (written_ > 0) {
      s.alpha_min = alpha_min_;
      s.alpha_mean = alpha_sum_ / double(written_);
    }
    if (beta_frames_ > 0) {
      s.within_frame_std = frame_std_sum_ / double(beta_frames_);
      s.per_frame_mean_std = std::sqrt(frame_mean_m2_ / double(beta_frames_));
    }
    if (written_beta_frames_ > 0) {
      s.written_beta_mean = written_beta_sum_ / double(written_beta_frames_);
      s.horizon_beta = 1.0 / s.written_beta_mean;
      s.horizon_afg = 1.0 / (s.alpha_min * s.written_beta_mean);
    }
    if (pooled_n_ > 0) {
      s.beta_mean = pooled_mean_;
      s.beta_std = std::sqrt(pooled_m2_ / double(pooled_n_));
      s.beta_max = pooled_max_;
      s.beta_median = pooled_quantile(0.5);
      s.beta_p99 = pooled_quantile(0.99);
    }
    return s;
  }

 private:
  void add_frame(const FrameReport& r, bool has_beta, double beta_mean, double beta_std) {
    ++frames_;
    update_norm_sum_ += r.update_norm;
    if (!r.bypass) {
      alpha_min_ = std::min(alpha_min_, r.alpha);
      alpha_sum_ += r.alpha;
      ++written_;
    }
    if (!has_beta) return;
    ++beta_frames_;
    frame_std_sum_ += beta_std;
    const double delta = beta_mean - frame_mean_mean_;  // Welford over the frame means
    frame_mean_mean_ += delta / double(beta_frames_);
    frame_mean_m2_ += delta * (beta_mean - frame_mean_mean_);
    if (!r.bypass) written_beta_sum_ += beta_mean, ++written_beta_frames_;
  }

  // The i-th order statistic (0-based) placed inside its bin, clamped to the exact extremes.
  double order_statistic(std::int64_t i) const {
    std::int64_t below = 0;
    for (int b = 0; b < kBetaBins; ++b) {
      const std::int64_t c = histogram_[std::size_t(b)];
      if (i < below + c) {
        const double x = (double(b) + (double(i - below) + 0.5) / double(c)) / kBetaBins;
        return std::clamp(x, pooled_min_, pooled_max_);
      }
      below += c;
    }
    return pooled_max_;
  }

  double pooled_quantile(double q) const {
    const double pos = q * double(pooled_n_ - 1);
    const auto lo = std::int64_t(std::floor(pos));
    const std::int64_t hi = std::min<std::int64_t>(lo + 1, pooled_n_ - 1);
    const double a = order_statistic(lo), b = order_statistic(hi);
    return a + (pos - double(lo)) * (b - a);
  }

  Index frames_ = 0, written_ = 0, beta_frames_ = 0, written_beta_frames_ = 0;
  double alpha_min_ = std::numeric_limits<double>::infinity(), alpha_sum_ = 0, update_norm_sum_ = 0;
  double frame_std_sum_ = 0, frame_mean_mean_ = 0, frame_mean_m2_ = 0, written_beta_sum_ = 0;
  Index pooled_n_ = 0;
  double pooled_mean_ = 0, pooled_m2_ = 0;
  double pooled_min_ = std::numeric_limits<double>::infinity(), pooled_max_ = -std::numeric_limits<double>::infinity();
  std::array<std::int64_t, kBetaBins> histogram_{};
};

}  // namespace afg
