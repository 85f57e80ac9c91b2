// afg/gate/novelty.hpp — the AFG frame gate on a feature f (g_t for `img`, p_t for `pose`):
//
//   α_t = clamp( σ( (n(f_t, f_{t-1}) − τ) / T ), α_min, 1 ),    α = 1 on the first frame and after a reset
//   n = ‖f_t − f_{t-1}‖₂                      (norm=raw, the paper's)
//     = ‖f_t/‖f_t‖ − f_{t-1}/‖f_{t-1}‖‖₂      (norm=l2: each vector divided by its own norm, no epsilon)
//     = ‖f_t − f_{t-1}‖₂ / ‖f_{t-1}‖₂          (norm=relative)
//
// Bounds: with α_min = 0, α ∈ [σ(−τ/T), 1) and α = σ(−τ/T) exactly on identical features (n = 0).
// Arithmetic: norms accumulate in double and round to T once; (n − τ)/T, σ and the clamp run in T with
// τ, T, α_min rounded to T (as float32 PyTorch evaluates the same expression). f_{t-1} is remembered at every
// frame, bypass frames included, so after a reset the chunk's second frame compares with its first. The gate's
// State (FeatureMemory) holds f_{t-1}.
#pragma once

#include <algorithm>
#include <string>
#include <string_view>
#include <vector>

#include "afg/gate/math.hpp"
#include "afg/gate/state.hpp"
#include "afg/gate/text.hpp"

namespace afg {
namespace detail {

/// α = clamp(σ((n − τ)/T), α_min, 1) in T; the clamp is std::max(α_min, std::min(a, 1)) written out, so that
/// the device kernels (afg/gate/cuda.cuh) share the formula.
template <class T>
AFG_HOST_DEVICE inline T novelty_alpha(T n, T tau, T temperature, T floor) {
  const T a = sigmoid<T>((n - tau) / temperature);
  const T upper = T(1) < a ? T(1) : a;
  return floor < upper ? upper : floor;
}

/// One term of the l2 novelty, (f/‖f‖ − p/‖p‖)², each quotient rounded to T, in double.
template <class T>
AFG_HOST_DEVICE inline double unit_difference_squared(T f, T nf, T p, T np) {
  const double e = double(T(f / nf)) - double(T(p / np));
  return e * e;
}

}  // namespace detail

enum class FeatureSource { image, pose };
enum class NoveltyNorm { raw, l2, relative };

inline const char* to_string(FeatureSource s) noexcept { return s == FeatureSource::image ? "img" : "pose"; }
inline const char* to_string(NoveltyNorm n) noexcept {
  return n == NoveltyNorm::raw ? "raw" : n == NoveltyNorm::l2 ? "l2" : "relative";
}
/// The norm a spec word names (to_string's inverse); false for any other word.
inline bool from_string(std::string_view w, NoveltyNorm& n) noexcept {
  for (NoveltyNorm c : {NoveltyNorm::raw, NoveltyNorm::l2, NoveltyNorm::relative})
    if (w == to_string(c)) {
      n = c;
      return true;
    }
  return false;
}

/// Parameters of a novelty gate (paper defaults: τ = 1, T = 1, α_min = 0, raw).
struct NoveltyParams {
  double tau = 1.0;
  double temperature = 1.0;
  double floor = 0.0;
  NoveltyNorm norm = NoveltyNorm::raw;
};

/// What a novelty gate remembers: f_{t-1}.
template <class T>
struct FeatureMemory {
  std::vector<T> previous;  ///< f_{t-1} [E or D]; meaningful iff valid
  bool valid = false;
};

template <class T>
class NoveltyGate {
 public:
  using scalar = T;
  using State = FeatureMemory<T>;

  NoveltyGate() = default;
  explicit NoveltyGate(FeatureSource source, NoveltyParams p = {}) : source_(source), p_(p) {
    detail::require_numeric(std::isfinite(p.tau), "novelty gate tau", "a finite value", detail::cat(p.tau));
    detail::require_numeric(std::isfinite(p.temperature) && p.temperature > 0, "novelty gate temperature T",
                            "a finite value > 0", detail::cat(p.temperature));
    detail::require_numeric(p.floor >= 0 && p.floor <= 1, "novelty gate floor", "a value in [0, 1]",
                            detail::cat(p.floor));
  }

  FeatureSource source() const noexcept { return source_; }
  const NoveltyParams& params() const noexcept { return p_; }
  const char* spec_name() const noexcept { return to_string(source_); }

  RuleNeeds needs() const noexcept {
    RuleNeeds n;
    (source_ == FeatureSource::image ? n.image_feature : n.pose_feature) = true;
    return n;
  }

  /// f_{t-1} of the feature's length (E or D), not yet valid.
  State make_state(const GateShape& s) const {
    const Index n = expected_size(s);
    detail::require_size(n, source_ == FeatureSource::image ? "image_feature_dim" : "pose_feature_dim");
    return State{std::vector<T>(std::size_t(n), T(0)), false};
  }

  void check(const GateState<T>& st, const State& mem, const FrameSignals<T>& sig) const {
    const auto f = feature(sig);
    const char* what = source_ == FeatureSource::image ? "image_feature g_t" : "pose_feature p_t";
    detail::check_vector(f, expected_size(st.shape), what);
    detail::check_finite(f, what);
    if (p_.norm == NoveltyNorm::l2)
      detail::require_numeric(detail::norm2(f) > 0, what, "a non-zero feature (norm=l2)", "a zero vector");
    if (p_.norm == NoveltyNorm::relative && mem.valid && !st.bypass_frame)
      detail::require_numeric(detail::norm2(previous(mem)) > 0, what, "a non-zero previous feature (norm=relative)",
                              "a zero vector");
  }

  /// n(f_t, f_{t-1}) rounded to T.
  T novelty(const State& mem, const FrameSignals<T>& sig) const {
    const auto f = feature(sig);
    const auto prev = previous(mem);
    switch (p_.norm) {
      case NoveltyNorm::raw: return T(detail::distance2(f, prev));
      case NoveltyNorm::relative: return T(detail::distance2(f, prev) / detail::norm2(prev));
      case NoveltyNorm::l2: {
        const T nf = T(detail::norm2(f)), np = T(detail::norm2(prev));
        double s = 0;
        for (Index i = 0; i < f.size(); ++i) s += detail::unit_difference_squared(f[i], nf, prev[i], np);
        return T(std::sqrt(s));
      }
    }
    return T(0);
  }

  /// α_t from the novelty n (one source of truth for the formula).
  T alpha_of(T n) const noexcept {
    return detail::novelty_alpha(n, T(p_.tau), T(p_.temperature), T(p_.floor));
  }

  T alpha(const GateState<T>&, const State& mem, const FrameSignals<T>& sig) const {
    if (!mem.valid) return T(1);
    return alpha_of(novelty(mem, sig));
  }

  void commit(const GateState<T>&, State& mem, const FrameSignals<T>& sig) const {
    const auto f = feature(sig);
    for (Index i = 0; i < f.size(); ++i) mem.previous[std::size_t(i)] = f[i];
    mem.valid = true;
  }

  /// `img` / `pose` followed by the parameters that differ from their defaults (τ = 1).
  void print(std::string& out) const { print_with(out, nullptr, 1.0); }
  /// As print(), with the τ its context implies (0.5 inside and(...)) and an optional weight `w=`.
  void print_with(std::string& out, const std::string* weight, double context_tau) const {
    out += spec_name();
    print_params_with(out, weight, context_tau);
  }
  /// As a whole rule (with the attention-mean β): `afg-img` / `afg-pose` and the parameters.
  void print_rule(std::string& out) const {
    out += "afg-";
    print(out);
  }

 private:
  void print_params_with(std::string& out, const std::string* weight, double context_tau) const {
    bool first = true;
    if (p_.tau != context_tau) detail::append_param(out, first, "tau", detail::number_text(p_.tau));
    if (p_.temperature != 1.0) detail::append_param(out, first, "T", detail::number_text(p_.temperature));
    if (p_.floor != 0.0) detail::append_param(out, first, "floor", detail::number_text(p_.floor));
    if (p_.norm != NoveltyNorm::raw) detail::append_param(out, first, "norm", to_string(p_.norm));
    if (weight) detail::append_param(out, first, "w", *weight);
  }
  Index expected_size(const GateShape& s) const noexcept {
    return source_ == FeatureSource::image ? s.image_feature_dim : s.pose_feature_dim;
  }
  VectorView<const T> feature(const FrameSignals<T>& sig) const noexcept {
    return source_ == FeatureSource::image ? sig.image_feature : sig.pose_feature;
  }
  static VectorView<const T> previous(const State& m) noexcept {
    return VectorView<const T>(m.previous.data(), Index(m.previous.size()));
  }

  FeatureSource source_ = FeatureSource::image;
  NoveltyParams p_{};
};

}  // namespace afg
