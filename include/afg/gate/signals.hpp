// afg/gate/signals.hpp — what a rule is sized by (GateShape), what it reads (RuleNeeds, FrameSignals) and what
// it reports per frame (FrameReport).
//
//   S_t = S_{t-1} + G_t ⊙ (Ŝ_t − S_{t-1}),   G_t = u_t · α_t · β_t      (S, Ŝ: N x d; G, β: N; α, u: scalars)
#pragma once

#include <limits>
#include <string>

#include "afg/tensor/view.hpp"

namespace afg {

/// Sizes of one stream. Fields a rule does not need may stay 0 (make_state checks those it needs).
struct GateShape {
  Index tokens = 0;              ///< N: state tokens (rows of S)
  Index channels = 0;            ///< d: state channels (cols of S)
  Index image_feature_dim = 0;   ///< E: length of g_t, and columns of the patch features f_t
  Index pose_feature_dim = 0;    ///< D: length of p_t
  Index patches = 0;             ///< P: image tokens without the pose token (cross-attention keys K = 1 + P)
  Index layers = 0;              ///< L: state-decoder layers observed per frame
  Index heads = 0;               ///< H: cross-attention heads per layer
  Index head_dim = 0;            ///< dh: query/key width per head

  Index keys() const noexcept { return patches > 0 ? 1 + patches : 0; }
};

/// Which signals a rule reads. `attention` is true for every rule that applies β; β is accumulated whenever the
/// model calls observe_attention, whatever the rule.
struct RuleNeeds {
  bool image_feature = false;     ///< g_t [E]                (img novelty)
  bool pose_feature = false;      ///< p_t [D]                (pose novelty)
  bool attention = false;         ///< q, k per (layer, head) (β of attention-mean is applied)
  bool attention_logits = false;  ///< the rule forms q·kᵀ over patch keys (TTSA3R)
  bool patch_features = false;    ///< f_t [P x E]            (TTSA3R)
  bool routing_query = false;     ///< x̄_t [d]               (MeMix)
  bool previous_candidate = false;///< the rule keeps Ŝ_{t-1} in its state (TTSA3R)
  bool candidate = false;         ///< the rule reads Ŝ_t on the host (TTSA3R, MeMix's routing scores): update() only

  RuleNeeds& operator|=(const RuleNeeds& o) noexcept {
    image_feature |= o.image_feature;
    pose_feature |= o.pose_feature;
    attention |= o.attention;
    attention_logits |= o.attention_logits;
    patch_features |= o.patch_features;
    routing_query |= o.routing_query;
    previous_candidate |= o.previous_candidate;
    candidate |= o.candidate;
    return *this;
  }
};

/// Per-frame inputs besides S, Ŝ and the attention observations. Views a rule does not need may stay empty.
template <class T>
struct FrameSignals {
  VectorView<const T, Host> image_feature;   ///< g_t [E]
  VectorView<const T, Host> pose_feature;    ///< p_t [D]
  MatrixView<const T, Host> patch_features;  ///< f_t [P x E]
  VectorView<const T, Host> routing_query;   ///< x̄_t [d]
  bool update = true;                        ///< u_t: false marks a read-only frame (G = 0)
};

/// What one call of update() did.
struct FrameReport {
  Index frame = 0;            ///< index of this frame since make_state (0-based)
  bool bypass = false;        ///< first frame of a chunk: α·β replaced by 1
  bool update = true;         ///< u_t
  double alpha = 1;           ///< α_t as applied (1 on bypass frames)
  bool has_beta = false;      ///< β was observed this frame (observe_attention / observe_logits)
  double beta_mean = std::numeric_limits<double>::quiet_NaN();  ///< mean of β_t over tokens
  double beta_std = std::numeric_limits<double>::quiet_NaN();   ///< population std of β_t over tokens
  double gate_mean = 0;       ///< mean of G_t over tokens
  double update_norm = 0;     ///< ‖G ⊙ (Ŝ − S)‖_F, S before the update
  double update_norm_per_token = 0;  ///< (1/N) Σ_j G_j ‖Ŝ_j − S_j‖₂
};

}  // namespace afg
