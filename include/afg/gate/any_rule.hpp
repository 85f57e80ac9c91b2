// afg/gate/any_rule.hpp — AnyRule<T>: a type-erased GateRule (one virtual call per method, none inside the loops),
// and make_rule<T>(spec), the runtime factory that turns a spec string into one.
//
//   afg::AnyRule<float> rule = afg::make_rule<float>("afg-pose:tau=1.25");
//   rule.spec() == "afg-pose:tau=1.25";  make_rule<float>(rule.spec()).spec() == rule.spec()
//
// Every named rule maps to a concrete GateRule (cut3r -> Cut3rRule, ttt3r -> Ttt3rRule, afg-* -> AfgRule, ...);
// only run-time fusions use DynamicFusion / AnyFrameGate for their members. Copies share the immutable rule.
// The names come from the rule table (afg/gate/registry.hpp): its built-in rows are defined here, and
// register_rule adds one.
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

/// GateRule<F, B>, or GateRule<F, B, BottomKMask> when the spec carries +memix.
template <class T, class F, class B>
AnyRule<T> with_mask(F f, B b, const RuleSpec& r) {
  if (r.memix) return GateRule<F, B, BottomKMask<T>>(std::move(f), std::move(b), BottomKMask<T>(r.memix_params));
  return GateRule<F, B>(std::move(f), std::move(b));
}

/// The concrete GateRule of the spec's frame gate (unit, fixed, novelty or a fusion) with token gate B<T>.
template <class T, template <class> class B>
AnyRule<T> build_with_frame(const RuleSpec& r) {
  const GateSpec& g = r.frame;
  switch (g.kind) {
    case GateSpec::Kind::unit: return with_mask<T>(UnitAlpha<T>{}, B<T>{}, r);
    case GateSpec::Kind::fixed: return with_mask<T>(FixedAlpha<T>(g.fixed), B<T>{}, r);
    case GateSpec::Kind::novelty: return with_mask<T>(NoveltyGate<T>(g.source, g.novelty), B<T>{}, r);
    case GateSpec::Kind::fusion: {
      AnyFrameGate<T> any = build_frame_gate<T>(g);
      return with_mask<T>(*std::get<std::shared_ptr<const DynamicFusion<T>>>(any.variant()), B<T>{}, r);
    }
  }
  return with_mask<T>(UnitAlpha<T>{}, B<T>{}, r);
}

/// The rules of a built-in row: the spec's frame gate with the token gate its RuleSpec::Token names.
template <class T>
AnyRule<T> build_builtin(const RuleSpec& r) {
  switch (r.token) {
    case RuleSpec::Token::unit: return build_with_frame<T, UnitBeta>(r);
    case RuleSpec::Token::attention_mean: return build_with_frame<T, AttentionMeanGate>(r);
    case RuleSpec::Token::ttsa: return with_mask<T>(UnitAlpha<T>{}, TtsaGate<T>{}, r);
  }
  return Cut3rRule<T>{};
}

/// A row whose parse function and build are the built-in ones.
inline RuleEntry builtin_row(std::string name, std::string shown, void (*parse)(SpecParser&, RuleSpec&),
                             std::string frame, std::string token, RuleEntry::Print print) {
  RuleEntry e;
  e.name = std::move(name);
  e.shown = std::move(shown);
  e.parse = parse;
  e.build_float = &build_builtin<float>;
  e.build_double = &build_builtin<double>;
  e.frame = std::move(frame);
  e.token = std::move(token);
  e.print = print;
  return e;
}

inline std::vector<RuleEntry> builtin_rules() {
  using P = RuleEntry::Print;
  using Tk = RuleSpec::Token;
  const auto novelty = [](SpecParser& p, RuleSpec& r) {
    r.token = Tk::attention_mean;
    r.frame.kind = GateSpec::Kind::novelty;
    r.frame.source = r.name == "afg-img" ? FeatureSource::image : FeatureSource::pose;
    p.optional_novelty_params(r.frame);
  };
  const auto fusion = [](SpecParser& p, RuleSpec& r) {
    r.token = Tk::attention_mean;
    r.frame = p.fusion(r.name, p.name_start());
  };
  // the order of the error message's list; printing takes the first row naming a pair (cut3r before alpha-only)
  return {
      builtin_row("cut3r", "", [](SpecParser& p, RuleSpec& r) { p.no_params(r.name); }, "unit", "unit", P::name),
      builtin_row("ttt3r", "",
                  [](SpecParser& p, RuleSpec& r) {
                    r.token = Tk::attention_mean;
                    p.no_params(r.name);
                  },
                  "unit", "attention-mean", P::name),
      builtin_row("afg-img", "", novelty, "img", "attention-mean", P::name_params),
      builtin_row("afg-pose", "", novelty, "pose", "attention-mean", P::name_params),
      builtin_row("fixed", "fixed:c",
                  [](SpecParser& p, RuleSpec& r) {
                    r.token = Tk::attention_mean;
                    r.frame = p.fixed_gate();
                  },
                  "fixed", "attention-mean", P::frame),
      builtin_row("alpha-only", "alpha-only:...",
                  [](SpecParser& p, RuleSpec& r) { r.frame = p.colon_member(r.name); }, "*", "unit", P::name_frame),
      builtin_row("or", "or(...)", fusion, "or", "attention-mean", P::frame),
      builtin_row("and", "and(...)", fusion, "and", "attention-mean", P::frame),
      builtin_row("weighted", "weighted(...)", fusion, "weighted", "attention-mean", P::frame),
      builtin_row("memix", "",
                  [](SpecParser& p, RuleSpec& r) {
                    r.memix = true;
                    p.optional_memix_params(r.memix_params);
                  },
                  "", "", P::name),
      builtin_row("ttsa3r", "",
                  [](SpecParser& p, RuleSpec& r) {
                    r.token = Tk::ttsa;
                    p.no_params(r.name);
                  },
                  "unit", "ttsa", P::name),
  };
}

template <class T>
AnyRule<T> build_row(const RuleEntry& e, const RuleSpec& r) {
  if constexpr (std::is_same_v<T, float>) return e.build_float(r);
  else return e.build_double(r);
}

}  // namespace detail

/// The parameters of a registered rule as parsed, by key (RuleParameter::fallback where the spec gives none).
class RuleArguments {
 public:
  RuleArguments(const RuleEntry& e, const RuleSpec& r) : e_(e), r_(r) {}
  double operator[](std::string_view key) const {
    for (std::size_t i = 0; i < e_.parameters.size(); ++i)
      if (e_.parameters[i].key == key) return i < r_.values.size() ? r_.values[i] : e_.parameters[i].fallback;
    throw Error(detail::cat("afg: rule '", e_.name, "' has no parameter '", std::string(key), "'"));
  }

 private:
  const RuleEntry& e_;
  const RuleSpec& r_;
};

/// Adds the rule `name` to the table: GateRule<F<T>, B<T>> (with +memix: and BottomKMask<T>), F<T> built from
/// the parsed parameters (F<T>(const RuleArguments&)). F<T>::spec_name() must be `name` and F<T>::print() must write
/// `name[:key=value,...]`, so that make_rule(rule.spec()) gives the rule back. Returns true (for a static
/// registrar); throws Error if the name is taken.
///   afg::register_rule<CosinePoseGate>("cosine-pose", {{"c", 0.02, 1e-6, 2}, {"floor", 0.05, 0, 1}});
template <template <class> class F, template <class> class B = AttentionMeanGate>
bool register_rule(std::string name, std::vector<RuleParameter> parameters = {}) {
  if (detail::find_rule(name)) throw Error(detail::cat("afg: register_rule: '", name, "' is already a rule name"));
  RuleEntry e;
  e.name = std::move(name);
  e.parameters = std::move(parameters);
  e.build_float = [](const RuleSpec& r) {
    return detail::with_mask<float>(F<float>(RuleArguments(*detail::find_rule(r.name), r)), B<float>{}, r);
  };
  e.build_double = [](const RuleSpec& r) {
    return detail::with_mask<double>(F<double>(RuleArguments(*detail::find_rule(r.name), r)), B<double>{}, r);
  };
  e.frame = e.name;
  e.token = B<float>{}.spec_name();
  e.print = RuleEntry::Print::frame;
  detail::rule_table().push_back(std::move(e));
  return true;
}

/// Builds the rule a parsed spec names (its row's build; a RuleSpec without a name: the built-in build).
template <class T>
AnyRule<T> make_rule(const RuleSpec& r) {
  if (r.name.empty()) return detail::build_builtin<T>(r);
  const RuleEntry* e = detail::find_rule(r.name);
  if (!e) throw Error(detail::cat("afg: make_rule: no rule named '", r.name, "'"));
  return detail::build_row<T>(*e, r);
}

/// Parses `spec` (docs/gate-rules.md) and builds its rule. Throws SpecError (quoting the spec, pointing at the
/// fault) or NumericError (a parameter out of its domain).
template <class T>
AnyRule<T> make_rule(std::string_view spec) {
  return make_rule<T>(parse_spec(spec));
}

}  // namespace afg
