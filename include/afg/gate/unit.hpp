// afg/gate/unit.hpp — the identity gates: α ≡ 1 (UnitAlpha) and β ≡ 1 (UnitBeta).
#pragma once

#include <string>

#include "afg/gate/state.hpp"

namespace afg {

/// Frame gate α ≡ 1.
template <class T>
struct UnitAlpha {
  using scalar = T;
  RuleNeeds needs() const noexcept { return {}; }
  void check(const GateState<T>&, const FrameSignals<T>&) const noexcept {}
  T alpha(const GateState<T>&, const FrameSignals<T>&) const noexcept { return T(1); }
  void commit(GateState<T>&, const FrameSignals<T>&) const noexcept {}
  void print(std::string& out) const { out += "unit"; }
};

/// Token gate β ≡ 1.
template <class T>
struct UnitBeta {
  using scalar = T;
  static constexpr bool applies_attention = false;
  RuleNeeds needs() const noexcept { return {}; }
  void observe(GateState<T>&, Index, Index, MatrixView<const T>, MatrixView<const T>) const noexcept {}
  void observe_logits(GateState<T>&, Index, Index, MatrixView<const T>) const noexcept {}
  void check(const GateState<T>&, MatrixView<const T>, const FrameSignals<T>&) const noexcept {}
  void compute(GateState<T>& st, MatrixView<const T>, const FrameSignals<T>&, T* out) const noexcept {
    for (Index j = 0; j < st.shape.tokens; ++j) out[j] = T(1);
  }
  void commit(GateState<T>&, MatrixView<const T>, const FrameSignals<T>&) const noexcept {}
  void print(std::string& out) const { out += "unit"; }
};

}  // namespace afg
