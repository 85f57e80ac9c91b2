// afg/gate/fusion.hpp — fusions of two or more frame gates (nestable):
//
//   or(a, b, ...)        α = max_i α_i
//   and(a, b, ...)       α = Π_i α_i                 (members default to the paper's relaxed τ = 0.5)
//   weighted(a, b, ...)  α = Σ α_i² / Σ α_i          (each gate weighted by its own signal strength; 0 if Σ α_i = 0)
//   weighted(a:w, b:w)   α = Σ w_i α_i / Σ w_i       (explicit weights w_i > 0)
//
// Each member is evaluated in T and combined in T, left to right (for two members: exactly the float32
// expressions max(a,b), a·b, (a·a + b·b)/(a + b)). FusionGate<Kind, Gates...> is the compile-time form (no
// virtual call); DynamicFusion<T> is the run-time form the spec registry builds, over AnyFrameGate<T> members (any
// frame gate, a registered one included).
#pragma once

#include <array>
#include <cmath>
#include <memory>
#include <string>
#include <tuple>
#include <utility>
#include <type_traits>
#include <vector>

#include "afg/gate/concepts.hpp"
#include "afg/gate/text.hpp"
#include "afg/gate/unit.hpp"

namespace afg {

enum class FusionKind { max, product, weighted };

inline const char* to_string(FusionKind k) noexcept {
  return k == FusionKind::max ? "or" : k == FusionKind::product ? "and" : "weighted";
}

namespace detail {

/// The fusion formula, written once. `w` may be null (self-weighted) for FusionKind::weighted.
template <class T>
T fuse(FusionKind kind, const T* a, const double* w, std::size_t n) noexcept {
  switch (kind) {
    case FusionKind::max: {
      T r = a[0];
      for (std::size_t i = 1; i < n; ++i) r = a[i] > r ? a[i] : r;
      return r;
    }
    case FusionKind::product: {
      T r = a[0];
      for (std::size_t i = 1; i < n; ++i) r = r * a[i];
      return r;
    }
    case FusionKind::weighted: {
      T num = w ? T(w[0]) * a[0] : a[0] * a[0];
      T den = w ? T(w[0]) : a[0];
      for (std::size_t i = 1; i < n; ++i) {
        num = num + (w ? T(w[i]) * a[i] : a[i] * a[i]);
        den = den + (w ? T(w[i]) : a[i]);
      }
      return den > T(0) ? num / den : T(0);
    }
  }
  return T(1);
}

inline void check_weights(FusionKind kind, std::size_t members, const std::vector<double>& w) {
  require_shape(members >= 2, cat(to_string(kind), "(...)"), "two or more members", cat(members));
  if (w.empty()) return;
  require_shape(kind == FusionKind::weighted, cat(to_string(kind), "(...)"), "weights only in weighted(...)",
                cat(w.size(), " weights"));
  require_shape(w.size() == members, "weighted(...)", cat("one weight per member (", members, ")"),
                cat(w.size(), " weights"));
  for (double x : w)
    require_numeric(std::isfinite(x) && x > 0, "weighted(...) weight", "a finite weight > 0", cat(x));
}

/// The τ a novelty member of a `kind` fusion defaults to.
constexpr double context_tau(FusionKind kind) noexcept { return kind == FusionKind::product ? 0.5 : 1.0; }

/// Appends a member's text (relative to the fusion's default τ), with its weight when the fusion has weights.
template <class G>
void print_member(std::string& out, const G& g, const double* w, FusionKind kind) {
  const std::string ws = w ? number_text(*w) : std::string();
  print_member_text(out, g, w ? &ws : nullptr, context_tau(kind));
}

}  // namespace detail

/// Compile-time fusion of frame gates (all with the same scalar).
template <FusionKind Kind, class... Gates>
class FusionGate {
  static_assert(sizeof...(Gates) >= 2, "a fusion needs two or more members");

 public:
  using scalar = typename std::tuple_element_t<0, std::tuple<Gates...>>::scalar;
  static_assert((std::is_same_v<typename Gates::scalar, scalar> && ...), "fusion members must share the scalar");
  static constexpr std::size_t size = sizeof...(Gates);

  explicit FusionGate(Gates... g) : members_(std::move(g)...) {}
  /// Explicit weights (weighted only): α = Σ w_i α_i / Σ w_i.
  FusionGate(std::array<double, size> weights, Gates... g) : members_(std::move(g)...), weights_(weights),
                                                             has_weights_(true) {
    detail::check_weights(Kind, size, std::vector<double>(weights.begin(), weights.end()));
  }

  const std::tuple<Gates...>& members() const noexcept { return members_; }

  using State = std::tuple<typename Gates::State...>;  ///< the members' States, in order

  const char* spec_name() const noexcept { return to_string(Kind); }
  RuleNeeds needs() const {
    RuleNeeds n;
    std::apply([&](const auto&... g) { ((n |= g.needs()), ...); }, members_);
    return n;
  }
  State make_state(const GateShape& shape) const {
    return std::apply([&](const auto&... g) { return State{g.make_state(shape)...}; }, members_);
  }
  void check(const GateState<scalar>& st, const State& s, const FrameSignals<scalar>& sig) const {
    each([&](const auto& g, const auto& gs) { g.check(st, gs, sig); }, s);
  }
  scalar alpha(const GateState<scalar>& st, const State& s, const FrameSignals<scalar>& sig) const {
    std::array<scalar, size> a{};
    std::size_t i = 0;
    each([&](const auto& g, const auto& gs) { a[i++] = g.alpha(st, gs, sig); }, s);
    return detail::fuse<scalar>(Kind, a.data(), has_weights_ ? weights_.data() : nullptr, size);
  }
  void commit(const GateState<scalar>& st, State& s, const FrameSignals<scalar>& sig) const {
    each([&](const auto& g, auto& gs) { g.commit(st, gs, sig); }, s);
  }
  void print(std::string& out) const {
    out += to_string(Kind);
    out += '(';
    std::size_t i = 0;
    std::apply([&](const auto&... g) {
      ((out += (i ? "," : ""), detail::print_member(out, g, has_weights_ ? &weights_[i] : nullptr, Kind), ++i), ...);
    }, members_);
    out += ')';
  }

 private:
  /// f(member i, its State i) for every member, in order.
  template <class F, class S>
  void each(F&& f, S& s) const {
    each_impl(f, s, std::index_sequence_for<Gates...>{});
  }
  template <class F, class S, std::size_t... I>
  void each_impl(F& f, S& s, std::index_sequence<I...>) const {
    (f(std::get<I>(members_), std::get<I>(s)), ...);
  }

  std::tuple<Gates...> members_;
  std::array<double, size> weights_{};
  bool has_weights_ = false;
};

template <class... G>
using OrGate = FusionGate<FusionKind::max, G...>;
template <class... G>
using AndGate = FusionGate<FusionKind::product, G...>;
template <class... G>
using WeightedGate = FusionGate<FusionKind::weighted, G...>;

/// A run-time frame gate: any frame gate (afg/gate/concepts.hpp) behind one virtual call per method, shared and
/// immutable (copies share the gate). The run-time fusions' members, and what the spec registry builds.
template <class T>
class AnyFrameGate {
 public:
  using scalar = T;
  using State = detail::StateBox;  ///< the State of the gate it holds

  /// α ≡ 1.
  AnyFrameGate() : AnyFrameGate(UnitAlpha<T>{}) {}
  /// Wraps a frame gate G with scalar T.
  template <class G, class = std::enable_if_t<!std::is_same_v<std::decay_t<G>, AnyFrameGate>>>
  AnyFrameGate(G gate) : impl_(std::make_shared<const Model<std::decay_t<G>>>(std::move(gate))) {
    static_assert(is_frame_gate_v<std::decay_t<G>>, "AnyFrameGate: G must be a frame gate (afg/gate/concepts.hpp)");
    static_assert(std::is_same_v<typename std::decay_t<G>::scalar, T>, "AnyFrameGate: G must have scalar T");
  }

  /// The gate held, if it is a G (else nullptr).
  template <class G>
  const G* target() const noexcept {
    const auto* m = dynamic_cast<const Model<G>*>(impl_.get());
    return m ? &m->gate : nullptr;
  }

  const char* spec_name() const { return impl_->spec_name(); }
  RuleNeeds needs() const { return impl_->needs(); }
  State make_state(const GateShape& shape) const { return impl_->make_state(shape); }
  void check(const GateState<T>& st, const State& s, const FrameSignals<T>& sig) const { impl_->check(st, s, sig); }
  T alpha(const GateState<T>& st, const State& s, const FrameSignals<T>& sig) const { return impl_->alpha(st, s, sig); }
  void commit(const GateState<T>& st, State& s, const FrameSignals<T>& sig) const { impl_->commit(st, s, sig); }
  void print(std::string& out) const { impl_->print(out); }
  /// The held gate's text as a fusion member (detail::print_member_text) and as a whole rule (detail::print_rule_text).
  void print_with(std::string& out, const std::string* weight, double context_tau) const {
    impl_->print_with(out, weight, context_tau);
  }
  void print_rule(std::string& out) const { impl_->print_rule(out); }

 private:
  struct Concept {
    virtual ~Concept() = default;
    virtual const char* spec_name() const = 0;
    virtual RuleNeeds needs() const = 0;
    virtual State make_state(const GateShape&) const = 0;
    virtual void check(const GateState<T>&, const State&, const FrameSignals<T>&) const = 0;
    virtual T alpha(const GateState<T>&, const State&, const FrameSignals<T>&) const = 0;
    virtual void commit(const GateState<T>&, State&, const FrameSignals<T>&) const = 0;
    virtual void print(std::string&) const = 0;
    virtual void print_with(std::string&, const std::string*, double) const = 0;
    virtual void print_rule(std::string&) const = 0;
  };
  template <class G>
  struct Model final : Concept {
    using S = typename G::State;
    explicit Model(G g) : gate(std::move(g)) {}
    const char* spec_name() const override { return gate.spec_name(); }
    RuleNeeds needs() const override { return gate.needs(); }
    State make_state(const GateShape& shape) const override { return State(S(gate.make_state(shape))); }
    void check(const GateState<T>& st, const State& s, const FrameSignals<T>& sig) const override {
      gate.check(st, detail::unbox<S>(s), sig);
    }
    T alpha(const GateState<T>& st, const State& s, const FrameSignals<T>& sig) const override {
      return gate.alpha(st, detail::unbox<S>(s), sig);
    }
    void commit(const GateState<T>& st, State& s, const FrameSignals<T>& sig) const override {
      gate.commit(st, detail::unbox<S>(s), sig);
    }
    void print(std::string& out) const override { gate.print(out); }
    void print_with(std::string& out, const std::string* weight, double context_tau) const override {
      detail::print_member_text(out, gate, weight, context_tau);
    }
    void print_rule(std::string& out) const override { detail::print_rule_text(out, gate); }
    G gate;
  };
  std::shared_ptr<const Concept> impl_;
};

/// Run-time fusion of two or more AnyFrameGate members.
template <class T>
class DynamicFusion {
 public:
  using scalar = T;
  DynamicFusion(FusionKind kind, std::vector<AnyFrameGate<T>> members, std::vector<double> weights = {})
      : kind_(kind), members_(std::move(members)), weights_(std::move(weights)) {
    detail::check_weights(kind_, members_.size(), weights_);
  }
  FusionKind kind() const noexcept { return kind_; }
  const std::vector<AnyFrameGate<T>>& members() const noexcept { return members_; }
  const std::vector<double>& weights() const noexcept { return weights_; }

  using State = std::vector<detail::StateBox>;  ///< the members' States, in order

  const char* spec_name() const noexcept { return to_string(kind_); }
  RuleNeeds needs() const {
    RuleNeeds n;
    for (const auto& m : members_) n |= m.needs();
    return n;
  }
  State make_state(const GateShape& shape) const {
    State s;
    for (const auto& m : members_) s.push_back(m.make_state(shape));
    return s;
  }
  void check(const GateState<T>& st, const State& s, const FrameSignals<T>& sig) const {
    for (std::size_t i = 0; i < members_.size(); ++i) members_[i].check(st, s[i], sig);
  }
  T alpha(const GateState<T>& st, const State& s, const FrameSignals<T>& sig) const {
    T a[16];
    std::vector<T> big;
    T* p = a;
    if (members_.size() > 16) {
      big.resize(members_.size());
      p = big.data();
    }
    for (std::size_t i = 0; i < members_.size(); ++i) p[i] = members_[i].alpha(st, s[i], sig);
    return detail::fuse<T>(kind_, p, weights_.empty() ? nullptr : weights_.data(), members_.size());
  }
  void commit(const GateState<T>& st, State& s, const FrameSignals<T>& sig) const {
    for (std::size_t i = 0; i < members_.size(); ++i) members_[i].commit(st, s[i], sig);
  }
  void print(std::string& out) const {
    out += to_string(kind_);
    out += '(';
    for (std::size_t i = 0; i < members_.size(); ++i) {
      if (i) out += ',';
      detail::print_member(out, members_[i], weights_.empty() ? nullptr : &weights_[i], kind_);
    }
    out += ')';
  }

 private:
  FusionKind kind_;
  std::vector<AnyFrameGate<T>> members_;
  std::vector<double> weights_;
};

}  // namespace afg
