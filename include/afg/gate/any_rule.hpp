// afg/gate/any_rule.hpp — AnyRule<T>: a type-erased GateRule (one virtual call per method, none inside the loops),
// and make_rule<T>(spec), the runtime factory that turns a spec string into one.
//
//   afg::AnyRule<float> rule = afg::make_rule<float>("afg-pose:tau=1.25");
//   rule.spec() == "afg-pose:tau=1.25";  make_rule<float>(rule.spec()).spec() == rule.spec()
//
// Every named rule maps to a concrete GateRule (cut3r -> Cut3rRule, ttt3r -> Ttt3rRule, afg-* -> AfgRule, ...);
// only run-time fusions use DynamicFusion / AnyFrameGate for their members. Copies share the immutable rule.
#pragma once

#include <functional>
#include <memory>
#include <string>
#include <string_view>
#include <type_traits>

#include "afg/gate/rule.hpp"
#include "afg/gate/spec.hpp"

namespace afg {

template <class T>
class AnyRule {
 public:
  using scalar = T;

  /// The cut3r rule.
  AnyRule() : AnyRule(Cut3rRule<T>{}) {}

  /// Wraps a concrete GateRule<F, B, M>.
  template <class R, class = std::enable_if_t<!std::is_same_v<std::decay_t<R>, AnyRule> &&
                                              std::is_same_v<typename std::decay_t<R>::scalar, T>>>
  AnyRule(R rule) : impl_(std::make_shared<const Model<std::decay_t<R>>>(std::move(rule))) {}

  std::string spec() const { return impl_->spec(); }
  RuleNeeds needs() const { return impl_->needs(); }
  GateState<T> make_state(const GateShape& shape) const { return impl_->make_state(shape); }
  void begin_frame(GateState<T>& st) const { impl_->begin_frame(st); }
  void observe_attention(GateState<T>& st, Index l, Index h, MatrixView<const T> q, MatrixView<const T> k) const {
    impl_->observe_attention(st, l, h, q, k);
  }
  void observe_attention_layer(GateState<T>& st, Index l, MatrixView<const T> q, MatrixView<const T> k,
                               const CpuExecutor& exec = {}) const {
    impl_->observe_attention_layer(st, l, q, k, exec);
  }
  void observe_attention_sums(GateState<T>& st, Index first, Index count, VectorView<const double> x,
                              Index keys) const {
    impl_->observe_attention_sums(st, first, count, x, keys);
  }
  void observe_logits(GateState<T>& st, Index l, Index h, MatrixView<const T> logits) const {
    impl_->observe_logits(st, l, h, logits);
  }
  FrameReport update(GateState<T>& st, MatrixView<T> S, MatrixView<const T> S_hat, const FrameSignals<T>& sig,
                     const UpdateOptions& opts = {}) const {
    return impl_->update(st, S, S_hat, sig, opts);
  }
  /// GateRule::update_elsewhere: G_t here, apply(G) performs the update where S lives (one call per frame).
  FrameReport update_elsewhere(GateState<T>& st, const FrameSignals<T>& sig,
                               const std::function<UpdateNorms(const T*)>& apply) const {
    return impl_->update_elsewhere(st, sig, apply);
  }
  void reset(GateState<T>& st) const { impl_->reset(st); }

  /// The concrete rule, if it is an R (else nullptr).
  template <class R>
  const R* target() const noexcept {
    const auto* m = dynamic_cast<const Model<R>*>(impl_.get());
    return m ? &m->rule : nullptr;
  }

 private:
  struct Concept {
    virtual ~Concept() = default;
    virtual std::string spec() const = 0;
    virtual RuleNeeds needs() const = 0;
    virtual GateState<T> make_state(const GateShape&) const = 0;
    virtual void begin_frame(GateState<T>&) const = 0;
    virtual void observe_attention(GateState<T>&, Index, Index, MatrixView<const T>, MatrixView<const T>) const = 0;
    virtual void observe_attention_layer(GateState<T>&, Index, MatrixView<const T>, MatrixView<const T>,
                                         const CpuExecutor&) const = 0;
    virtual void observe_attention_sums(GateState<T>&, Index, Index, VectorView<const double>, Index) const = 0;
    virtual void observe_logits(GateState<T>&, Index, Index, MatrixView<const T>) const = 0;
    virtual FrameReport update(GateState<T>&, MatrixView<T>, MatrixView<const T>, const FrameSignals<T>&,
                               const UpdateOptions&) const = 0;
    virtual FrameReport update_elsewhere(GateState<T>&, const FrameSignals<T>&,
                                         const std::function<UpdateNorms(const T*)>&) const = 0;
    virtual void reset(GateState<T>&) const = 0;
  };
  template <class R>
  struct Model final : Concept {
    explicit Model(R r) : rule(std::move(r)) {}
    std::string spec() const override { return rule.spec(); }
    RuleNeeds needs() const override { return rule.needs(); }
    GateState<T> make_state(const GateShape& s) const override { return rule.make_state(s); }
    void begin_frame(GateState<T>& st) const override { rule.begin_frame(st); }
    void observe_attention(GateState<T>& st, Index l, Index h, MatrixView<const T> q,
                           MatrixView<const T> k) const override {
      rule.observe_attention(st, l, h, q, k);
    }
    void observe_attention_layer(GateState<T>& st, Index l, MatrixView<const T> q, MatrixView<const T> k,
                                 const CpuExecutor& e) const override {
      rule.observe_attention_layer(st, l, q, k, e);
    }
    void observe_attention_sums(GateState<T>& st, Index first, Index count, VectorView<const double> x,
                                Index keys) const override {
      rule.observe_attention_sums(st, first, count, x, keys);
    }
    void observe_logits(GateState<T>& st, Index l, Index h, MatrixView<const T> lg) const override {
      rule.observe_logits(st, l, h, lg);
    }
    FrameReport update(GateState<T>& st, MatrixView<T> S, MatrixView<const T> S_hat, const FrameSignals<T>& sig,
                       const UpdateOptions& o) const override {
      return rule.update(st, S, S_hat, sig, o);
    }
    FrameReport update_elsewhere(GateState<T>& st, const FrameSignals<T>& sig,
                                 const std::function<UpdateNorms(const T*)>& apply) const override {
      return rule.update_elsewhere(st, sig, apply);
    }
    void reset(GateState<T>& st) const override { rule.reset(st); }
    R rule;
  };
  std::shared_ptr<const Concept> impl_;
};

namespace detail {

template <class T>
AnyFrameGate<T> build_frame_gate(const GateSpec& g) {
  switch (g.kind) {
    case GateSpec::Kind::unit: return UnitAlpha<T>{};
    case GateSpec::Kind::fixed: return FixedAlpha<T>(g.fixed);
    case GateSpec::Kind::novelty: return NoveltyGate<T>(g.source, g.novelty);
    case GateSpec::Kind::fusion: {
      std::vector<AnyFrameGate<T>> members;
      std::vector<double> weights;
      for (const auto& m : g.members) {
        members.push_back(build_frame_gate<T>(m));
        if (m.weight > 0) weights.push_back(m.weight);
      }
      return DynamicFusion<T>(g.fusion, std::move(members), std::move(weights));
    }
  }
  return UnitAlpha<T>{};
}

template <class T, class F, class B>
AnyRule<T> with_mask(F f, B b, const RuleSpec& r) {
  if (r.memix) return GateRule<F, B, BottomKMask<T>>(std::move(f), std::move(b), BottomKMask<T>(r.memix_params));
  return GateRule<F, B>(std::move(f), std::move(b));
}

template <class T, class B>
AnyRule<T> with_frame(B b, const RuleSpec& r) {
  const GateSpec& g = r.frame;
  switch (g.kind) {
    case GateSpec::Kind::unit: return with_mask<T>(UnitAlpha<T>{}, std::move(b), r);
    case GateSpec::Kind::fixed: return with_mask<T>(FixedAlpha<T>(g.fixed), std::move(b), r);
    case GateSpec::Kind::novelty:
      return with_mask<T>(NoveltyGate<T>(g.source, g.novelty), std::move(b), r);
    case GateSpec::Kind::fusion: {
      AnyFrameGate<T> any = build_frame_gate<T>(g);
      return with_mask<T>(*std::get<std::shared_ptr<const DynamicFusion<T>>>(any.variant()), std::move(b), r);
    }
  }
  return with_mask<T>(UnitAlpha<T>{}, std::move(b), r);
}

}  // namespace detail

/// Builds the rule a parsed spec names.
template <class T>
AnyRule<T> make_rule(const RuleSpec& r) {
  switch (r.token) {
    case RuleSpec::Token::unit: return detail::with_frame<T>(UnitBeta<T>{}, r);
    case RuleSpec::Token::attention_mean: return detail::with_frame<T>(AttentionMeanGate<T>{}, r);
    case RuleSpec::Token::ttsa: return detail::with_mask<T>(UnitAlpha<T>{}, TtsaGate<T>{}, r);
  }
  return Cut3rRule<T>{};
}

/// Parses `spec` (docs/gate-rules.md) and builds its rule. Throws SpecError (quoting the spec, pointing at the
/// fault) or NumericError (a parameter out of its domain).
template <class T>
AnyRule<T> make_rule(std::string_view spec) {
  return make_rule<T>(parse_spec(spec));
}

}  // namespace afg
