// afg/gate/state.hpp — the per-stream gate state. Many streams may share one (immutable) rule; each owns a
// GateState: the frame's progress and outputs here, and what the rule's policies remember, each in the `State`
// type the policy itself declares (afg/gate/concepts.hpp):
//
//   GateState = { shape, frame, fresh, bypass_frame, α_t, β_t [N], G_t [N] }  +  members: one State per policy
//   (NoveltyGate: f_{t-1};  AttentionMeanGate: the β sums of the frame;  TtsaGate: Ŝ_{t-1}, f_{t-1}, patch logits)
#pragma once

#include <memory>
#include <utility>
#include <vector>

#include "afg/gate/signals.hpp"

namespace afg {

/// The State of a policy that remembers nothing.
struct NoState {};

namespace detail {

/// The largest GateShape field: products of two fields (the policies' buffers: N·d, N·P, L·H, H·dh, P·E) then fit
/// an Index: a state too large for memory fails to allocate instead of wrapping round to a small one.
inline constexpr Index kMaxGateSize = (Index(1) << 31) - 1;

/// Throws ShapeError unless a GateShape field is positive.
inline void require_size(Index v, const char* field) {
  require_shape(v > 0, cat("GateShape::", field), "a positive size", cat(v));
}

/// Throws ShapeError unless every GateShape field lies in [0, kMaxGateSize] (0: a size the rule does not use).
inline void require_sizes_in_range(const GateShape& s) {
  const std::pair<Index, const char*> fields[] = {
      {s.tokens, "tokens"},   {s.channels, "channels"}, {s.image_feature_dim, "image_feature_dim"},
      {s.pose_feature_dim, "pose_feature_dim"}, {s.patches, "patches"}, {s.layers, "layers"},
      {s.heads, "heads"},     {s.head_dim, "head_dim"}};
  for (const auto& [v, field] : fields)
    require_shape(v >= 0 && v <= kMaxGateSize, cat("GateShape::", field), cat("a size in [0, ", kMaxGateSize, "]"),
                  cat(v));
}

/// Throws ShapeError unless the attention's sizes (layers L, heads H, head_dim dh) are positive.
inline void require_attention_sizes(const GateShape& s) {
  require_size(s.layers, "layers");
  require_size(s.heads, "heads");
  require_size(s.head_dim, "head_dim");
}

/// One policy's State, type-erased and deep-copied with the GateState (the rule looks it up by position and type).
class StateBox {
 public:
  StateBox() = default;
  template <class S>
  explicit StateBox(S s) : p_(std::make_unique<Holder<S>>(std::move(s))) {}
  StateBox(const StateBox& o) : p_(o.p_ ? o.p_->clone() : nullptr) {}
  StateBox& operator=(const StateBox& o) {
    if (this != &o) p_ = o.p_ ? o.p_->clone() : nullptr;
    return *this;
  }
  StateBox(StateBox&&) noexcept = default;
  StateBox& operator=(StateBox&&) noexcept = default;

  /// The held State if it is an S, else nullptr.
  template <class S>
  S* get() const noexcept {
    auto* h = dynamic_cast<Holder<S>*>(p_.get());
    return h ? &h->value : nullptr;
  }

 private:
  struct Base {
    virtual ~Base() = default;
    virtual std::unique_ptr<Base> clone() const = 0;
  };
  template <class S>
  struct Holder final : Base {
    explicit Holder(S s) : value(std::move(s)) {}
    std::unique_ptr<Base> clone() const override { return std::make_unique<Holder>(value); }
    S value;
  };
  std::unique_ptr<Base> p_;
};

/// The S in a box, or ShapeError: the state was made by another rule.
template <class S>
S& unbox(const StateBox& b) {
  if (S* s = b.get<S>()) return *s;
  throw ShapeError("gate state", "a state made by make_state of this rule", "a state made by another rule");
}

}  // namespace detail

template <class T>
class GateState {
 public:
  using scalar = T;

  GateShape shape;             ///< sizes this state was made for
  Index frame = 0;             ///< frames updated since make_state
  bool fresh = true;           ///< the next frame is the first of a chunk (bypass)
  bool in_frame = false;       ///< begin_frame() was called and update() not yet
  bool bypass_frame = true;    ///< the current frame bypasses α·β (fixed by begin_frame)

  T alpha_value = T(1);        ///< α of the last frame
  std::vector<T> beta_values;  ///< [N] β of the last frame (when beta_valid)
  std::vector<T> gate_values;  ///< [N] G of the last frame
  bool beta_valid = false;

  /// The rule's policies' States, in the order the rule made them (GateRule::make_state; read with member_state).
  std::vector<detail::StateBox> members;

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

/// The first member State of type S (e.g. FeatureMemory<T> of a novelty gate); throws Error if there is none.
template <class S, class T>
S& member_state(GateState<T>& st) {
  for (auto& m : st.members)
    if (S* s = m.template get<S>()) return *s;
  throw Error("afg: member_state: the gate state holds no member state of the requested type");
}
template <class S, class T>
const S& member_state(const GateState<T>& st) {
  return member_state<S>(const_cast<GateState<T>&>(st));
}

}  // namespace afg
