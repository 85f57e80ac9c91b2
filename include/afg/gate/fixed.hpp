// afg/gate/fixed.hpp — the constant frame gate α ≡ c, c ∈ [0, 1] (the paper's fixed-α probe, c ∈ {0.3, 0.5, 0.7}).
// α = T(c): one rounding of the spec's value to the scalar type.
#pragma once

#include <string>

#include "afg/gate/text.hpp"
#include "afg/gate/unit.hpp"

namespace afg {

template <class T>
class FixedAlpha : public Stateless {
 public:
  using scalar = T;
  FixedAlpha() = default;
  explicit FixedAlpha(double c) : c_(c) {
    detail::require_numeric(c >= 0.0 && c <= 1.0, "fixed frame gate", "a constant in [0, 1]",
                            detail::cat(c));
  }
  double value() const noexcept { return c_; }

  const char* spec_name() const noexcept { return "fixed"; }
  void check(const GateState<T>&, const NoState&, const FrameSignals<T>&) const noexcept {}
  T alpha(const GateState<T>&, const NoState&, const FrameSignals<T>&) const noexcept { return T(c_); }
  void commit(const GateState<T>&, NoState&, const FrameSignals<T>&) const noexcept {}
  void print(std::string& out) const { out += "fixed:" + detail::number_text(c_); }

 private:
  double c_ = 1.0;
};

}  // namespace afg
