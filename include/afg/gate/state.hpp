// afg/gate/state.hpp — the per-stream gate state: a few small structs, one per signal a rule remembers or
// accumulates. Many streams may share one (immutable) rule; each owns a GateState.
//
//   AttentionAccumulator:  x_j = Σ_{(l,h) seen} mean_k ℓ^{(l)}_{h,j,k}   ->  β_j = σ(x_j / #seen)   (per frame)
//   PatchLogitAccumulator: m_{j,p} = Σ_{(l,h)} ℓ^{(l)}_{h,j,1+p}  (TTSA3R, patch keys only)    (per frame)
//   FeatureMemory:         f_{t-1} of the novelty gates (kept across bypass frames and resets)
//   CandidateMemory:       Ŝ_{t-1} and f_{t-1} [P x E] of TTSA3R (kept at every frame, frame 0 included)
#pragma once

#include <vector>

#include "afg/gate/signals.hpp"

namespace afg {

template <class T>
struct FeatureMemory {
  std::vector<T> previous;  ///< f_{t-1} [E or D]; meaningful iff valid
  bool valid = false;
};

struct AttentionAccumulator {
  std::vector<double> logit_mean_sum;  ///< [N] Σ over observed (l,h) of mean_k ℓ_{h,j,k}
  std::vector<unsigned char> seen;     ///< [L*H] which (l,h) were observed this frame
  Index observed = 0;                  ///< number of (l,h) observed this frame
  Index keys = 0;                      ///< K of this frame's observations (all must agree)
};

template <class T>
struct PatchLogitAccumulator {
  std::vector<T> sum;     ///< [N x P] Σ over observed (l,h) of ℓ_{h,j,1+p}
  Index observed = 0;     ///< (l,h) accumulated this frame (0 on bypass frames: nothing is formed)
};

template <class T>
struct CandidateMemory {
  std::vector<T> previous_candidate;  ///< Ŝ_{t-1} [N x d]
  std::vector<T> previous_patches;    ///< f_{t-1} [P x E]
  bool valid = false;
};

template <class T>
class GateState {
 public:
  using scalar = T;

  GateShape shape;             ///< sizes this state was made for
  RuleNeeds sized_for;         ///< the signals its buffers were sized for
  Index frame = 0;             ///< frames updated since make_state
  bool fresh = true;           ///< the next frame is the first of a chunk (bypass)
  bool in_frame = false;       ///< begin_frame() was called and update() not yet
  bool bypass_frame = true;    ///< the current frame bypasses α·β (fixed by begin_frame)

  FeatureMemory<T> image;      ///< g_{t-1}
  FeatureMemory<T> pose;       ///< p_{t-1}
  AttentionAccumulator attention;
  PatchLogitAccumulator<T> patch_logits;
  CandidateMemory<T> candidate;

  std::vector<double> scratch;     ///< [N] per-token scratch (β contributions of a head or layer, scores, D_j)
  std::vector<double> key_scratch; ///< [H * dh] per-head mean keys
  std::vector<T> key_mean;         ///< [H * dh] the mean keys rounded to T (the row dots of the layer form)
  std::vector<T> logit_scratch;    ///< [dh x P] transposed patch keys (TTSA3R)

  T alpha_value = T(1);        ///< α of the last frame
  std::vector<T> beta_values;  ///< [N] β of the last frame (when beta_valid)
  std::vector<T> gate_values;  ///< [N] G of the last frame
  bool beta_valid = false;

  /// α_t of the last updated frame (1 on bypass frames).
  T alpha() const noexcept { return alpha_value; }
  /// β_t [N] of the last frame that observed attention; an empty view if the frame observed none.
  VectorView<const T> beta() const noexcept {
    return beta_valid ? VectorView<const T>(beta_values.data(), Index(beta_values.size())) : VectorView<const T>();
  }
  /// G_t [N] applied by the last update (empty before the first update).
  VectorView<const T> gate() const noexcept {
    return frame > 0 ? VectorView<const T>(gate_values.data(), Index(gate_values.size())) : VectorView<const T>();
  }
};

namespace detail {

/// Sizes a state's buffers for a rule with the given needs (throws ShapeError on a missing size).
template <class T>
GateState<T> make_gate_state(const GateShape& s, const RuleNeeds& n) {
  auto positive = [](Index v, const char* field) {
    require_shape(v > 0, cat("GateShape::", field), "a positive size", cat(v));
  };
  positive(s.tokens, "tokens");
  positive(s.channels, "channels");
  if (n.image_feature) positive(s.image_feature_dim, "image_feature_dim");
  if (n.pose_feature) positive(s.pose_feature_dim, "pose_feature_dim");
  if (n.attention || n.attention_logits) {
    positive(s.layers, "layers");
    positive(s.heads, "heads");
    positive(s.head_dim, "head_dim");
  }
  if (n.attention_logits || n.patch_features) {
    positive(s.patches, "patches");
    positive(s.image_feature_dim, "image_feature_dim");
  }
  GateState<T> st;
  st.shape = s;
  st.sized_for = n;
  const auto N = std::size_t(s.tokens);
  if (n.image_feature) st.image.previous.assign(std::size_t(s.image_feature_dim), T(0));
  if (n.pose_feature) st.pose.previous.assign(std::size_t(s.pose_feature_dim), T(0));
  // β is accumulated whenever attention is observed, for every rule: size it whenever L, H are known
  if (s.layers > 0 && s.heads > 0) {
    st.attention.logit_mean_sum.assign(N, 0.0);
    st.attention.seen.assign(std::size_t(s.layers * s.heads), 0);
    if (s.head_dim > 0) {
      st.key_scratch.assign(std::size_t(s.heads * s.head_dim), 0.0);
      st.key_mean.assign(std::size_t(s.heads * s.head_dim), T(0));
    }
  }
  st.scratch.assign(N, 0.0);
  if (n.attention_logits) {
    st.patch_logits.sum.assign(N * std::size_t(s.patches), T(0));
    st.logit_scratch.assign(std::size_t(s.head_dim * s.patches), T(0));
  }
  if (n.previous_candidate) st.candidate.previous_candidate.assign(N * std::size_t(s.channels), T(0));
  if (n.patch_features) st.candidate.previous_patches.assign(std::size_t(s.patches * s.image_feature_dim), T(0));
  st.beta_values.assign(N, T(0));
  st.gate_values.assign(N, T(0));
  return st;
}

}  // namespace detail
}  // namespace afg
