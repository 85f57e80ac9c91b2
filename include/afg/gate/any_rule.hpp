// afg/gate/any_rule.hpp — AnyRule<T>: a type-erased GateRule (one virtual call per method, none inside the loops).
// make_rule<T>(spec) (afg/gate/spec.hpp) returns one: every spec maps to a concrete GateRule (cut3r -> Cut3rRule,
// ttt3r -> Ttt3rRule, afg-* -> AfgRule, a registered gate F -> GateRule<F, AttentionMeanGate>, ...); only
// run-time fusions use DynamicFusion / AnyFrameGate for their members. Copies share the immutable rule.
#pragma once

#include <functional>
#include <memory>
#include <string>
#include <string_view>
#include <type_traits>

#include "afg/gate/rule.hpp"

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

}  // namespace afg
