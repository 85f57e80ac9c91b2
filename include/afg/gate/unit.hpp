// afg/gate/unit.hpp — the identity gates: α ≡ 1 (UnitAlpha) and β ≡ 1 (UnitBeta), and Stateless, the base of
// every policy that remembers nothing.
#pragma once

#include <string>

#include "afg/gate/state.hpp"

namespace afg {

/// The State declaration of a policy that remembers and reads nothing (derive from it).
struct Stateless {
  using State = NoState;
  NoState make_state(const GateShape&) const noexcept { return {}; }
  RuleNeeds needs() const noexcept { return {}; }
};

/// Frame gate α ≡ 1.
template <class T>
struct UnitAlpha : Stateless {
  using scalar = T;
  const char* spec_name() const noexcept { return "unit"; }
  void check(const GateState<T>&, const NoState&, const FrameSignals<T>&) const noexcept {}
  T alpha(const GateState<T>&, const NoState&, const FrameSignals<T>&) const noexcept { return T(1); }
  void commit(const GateState<T>&, NoState&, const FrameSignals<T>&) const noexcept {}
  void print(std::string& out) const { out += spec_name(); }
};

/// Token gate β ≡ 1.
template <class T>
struct UnitBeta : Stateless {
  using scalar = T;
  static constexpr bool applies_attention = false;
  const char* spec_name() const noexcept { return "unit"; }
  /// The rule this token gate forms with α ≡ 1.
  const char* rule_name() const noexcept { return "cut3r"; }
  void begin_frame(NoState&) const noexcept {}
  void observe(const GateState<T>&, NoState&, Index, Index, MatrixView<const T>, MatrixView<const T>) const noexcept {}
  void observe_logits(const GateState<T>&, NoState&, Index, Index, MatrixView<const T>) const noexcept {}
  void check(const GateState<T>&, const NoState&, MatrixView<const T>, const FrameSignals<T>&) const noexcept {}
  void compute(const GateState<T>& st, NoState&, MatrixView<const T>, const FrameSignals<T>&, T* out) const noexcept {
    for (Index j = 0; j < st.shape.tokens; ++j) out[j] = T(1);
  }
  void commit(const GateState<T>&, NoState&, MatrixView<const T>, const FrameSignals<T>&) const noexcept {}
  void print(std::string& out) const { out += spec_name(); }
};

}  // namespace afg
