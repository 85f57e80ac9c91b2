// afg/gate/registry.hpp — the words of the spec grammar (docs/gate-rules.md) and what each one builds:
//
//   frame gate words   img, pose, fixed, or, and, weighted, and every register_rule'd gate: each parses after its
//                      name into a GateSpec and builds an AnyFrameGate<T> (a fusion member), a GateRule with the
//                      attention-mean β (the gate as a whole rule: fixed:0.3, or(...), cosine-pose; img and pose
//                      are rules only as afg-img / afg-pose) and one with β ≡ 1 (alpha-only:...)
//   rule words         cut3r, ttt3r, ttsa3r, memix, afg-img, afg-pose, alpha-only: a named rule, parsed after
//                      its name into a RuleSpec and built into an AnyRule<T>
//
// A built-in frame gate and a registered one are the same kind of entry, made by the same frame_gate_word<Make>
// and added by the same Registry::add: adding a built-in is its header and one line in detail::add_builtins.
//
// Thread safety: the registry is one function-local static (registry()), built with its built-in words on first
// use (C++ guarantees that this runs once, even when several threads call first). Lookups take a shared lock,
// register_rule an exclusive one; entries are never removed or changed, so a word found stays valid. A spec may
// be parsed on any thread while another registers a rule; a spec naming that rule parses once register_rule
// has returned.
#pragma once

#include <deque>
#include <mutex>
#include <shared_mutex>
#include <string>
#include <string_view>
#include <type_traits>
#include <vector>

#include "afg/gate/any_rule.hpp"
#include "afg/gate/attention_mean.hpp"
#include "afg/gate/bottom_k.hpp"
#include "afg/gate/fixed.hpp"
#include "afg/gate/fusion.hpp"
#include "afg/gate/grammar.hpp"
#include "afg/gate/novelty.hpp"
#include "afg/gate/rule.hpp"
#include "afg/gate/ttsa.hpp"
#include "afg/gate/unit.hpp"

namespace afg {

/// The parameters of a registered frame gate as parsed, by key (RuleParameter::fallback where the spec gives none).
class RuleArguments {
 public:
  explicit RuleArguments(const GateSpec& g) : g_(g) {}
  double operator[](std::string_view key) const { return g_.number(key); }

 private:
  const GateSpec& g_;
};

namespace detail {

/// What a frame gate word builds, in one scalar type.
template <class T>
struct FrameGateBuilds {
  AnyFrameGate<T> (*gate)(const GateSpec&) = nullptr;                    ///< as a fusion member
  AnyRule<T> (*with_beta)(const GateSpec&, const RuleSpec&) = nullptr;   ///< x attention-mean β (+ the spec's mask)
  AnyRule<T> (*alpha_only)(const GateSpec&, const RuleSpec&) = nullptr;  ///< x unit β (+ the spec's mask)
};

/// A frame gate word.
struct FrameGateWord {
  std::string name;                       ///< the word
  std::string shown;                      ///< how error messages list it ("fixed:c", "or(...)"); empty: the name
  bool is_rule = true;                    ///< the word alone is a rule (with the attention-mean β)
  std::vector<RuleParameter> parameters;  ///< for the keyed grammar (parse == nullptr)
  void (*parse)(SpecReader&, GateSpec&, const MemberContext&) = nullptr;  ///< after the name; null: keyed params
  FrameGateBuilds<float> f;
  FrameGateBuilds<double> d;
  template <class T>
  const FrameGateBuilds<T>& builds() const noexcept {
    if constexpr (std::is_same_v<T, float>) return f;
    else return d;
  }
};

/// A rule word (a named rule).
struct RuleWord {
  std::string name;
  std::string shown;
  void (*parse)(SpecReader&, RuleSpec&) = nullptr;  ///< after the name
  AnyRule<float> (*build_float)(const RuleSpec&) = nullptr;
  AnyRule<double> (*build_double)(const RuleSpec&) = nullptr;
  template <class T>
  AnyRule<T> build(const RuleSpec& r) const {
    if constexpr (std::is_same_v<T, float>) return build_float(r);
    else return build_double(r);
  }
};

/// The words, in the order they were added.
class Registry {
 public:
  /// A registry holding what `fill` adds.
  explicit Registry(void (*fill)(Registry&)) { fill(*this); }
  Registry(const Registry&) = delete;
  Registry& operator=(const Registry&) = delete;

  const FrameGateWord* gate(std::string_view name) const {
    std::shared_lock<std::shared_mutex> lock(m_);
    for (const auto& w : gates_)
      if (w.name == name) return &w;
    return nullptr;
  }
  const RuleWord* rule(std::string_view name) const {
    std::shared_lock<std::shared_mutex> lock(m_);
    for (const auto& w : rules_)
      if (w.name == name) return &w;
    return nullptr;
  }
  /// "a rule name (cut3r, ...)": the rule words, then the frame gate words that are rules.
  std::string rule_names() const {
    std::shared_lock<std::shared_mutex> lock(m_);
    std::string s;
    for (const auto& w : rules_) s += (s.empty() ? "" : ", ") + shown(w);
    for (const auto& w : gates_)
      if (w.is_rule) s += (s.empty() ? "" : ", ") + shown(w);
    return "a rule name (" + s + ")";
  }
  /// "a frame gate (img, pose, ...)".
  std::string gate_names() const {
    std::shared_lock<std::shared_mutex> lock(m_);
    std::string s;
    for (const auto& w : gates_) s += (s.empty() ? "" : ", ") + shown(w);
    return "a frame gate (" + s + ")";
  }
  /// Adds a word; throws Error if its name is taken (by a rule word or a frame gate word).
  void add(FrameGateWord w) {
    std::unique_lock<std::shared_mutex> lock(m_);
    require_free(w.name);
    gates_.push_back(std::move(w));
  }
  void add(RuleWord w) {
    std::unique_lock<std::shared_mutex> lock(m_);
    require_free(w.name);
    rules_.push_back(std::move(w));
  }

 private:
  template <class W>
  static std::string shown(const W& w) {
    return w.shown.empty() ? w.name : w.shown;
  }
  void require_free(const std::string& name) const {
    for (const auto& w : gates_)
      if (w.name == name) throw Error(cat("afg: register_rule: '", name, "' is already a frame gate"));
    for (const auto& w : rules_)
      if (w.name == name) throw Error(cat("afg: register_rule: '", name, "' is already a rule name"));
  }

  mutable std::shared_mutex m_;
  std::deque<FrameGateWord> gates_;  // a deque: adding keeps the addresses of the words already found
  std::deque<RuleWord> rules_;
};

Registry& registry();

/// The frame gate word of a parsed GateSpec (throws Error for a name no word has).
inline const FrameGateWord& gate_word(const GateSpec& g) {
  const FrameGateWord* w = registry().gate(g.name);
  if (!w) throw Error(cat("afg: make_rule: no frame gate named '", g.name, "'"));
  return *w;
}

/// One frame gate at the reader's position, by its word's grammar.
inline GateSpec parse_member(SpecReader& p, const MemberContext& context) {
  const std::size_t start = p.pos();
  const std::string_view name = p.ident();
  const FrameGateWord* w = registry().gate(name);
  if (!w) p.fail(start, registry().gate_names(), SpecReader::quote(name));
  GateSpec g;
  g.name = w->name;
  if (w->parse) w->parse(p, g, context);
  else p.keyed_params(g, w->parameters, context.weighted);
  return g;
}

/// GateRule<F, B>, or GateRule<F, B, BottomKMask> when the spec carries +memix.
template <class T, class F, class B>
AnyRule<T> with_mask(F f, B b, const RuleSpec& r) {
  if (r.memix) return GateRule<F, B, BottomKMask<T>>(std::move(f), std::move(b), BottomKMask<T>(r.memix_params));
  return GateRule<F, B>(std::move(f), std::move(b));
}

/// The builds of a frame gate word whose gate is Make::make<T>(const GateSpec&).
template <class Make, class T>
FrameGateBuilds<T> frame_gate_builds() {
  FrameGateBuilds<T> b;
  b.gate = [](const GateSpec& g) { return AnyFrameGate<T>(Make::template make<T>(g)); };
  b.with_beta = [](const GateSpec& g, const RuleSpec& r) {
    return with_mask<T>(Make::template make<T>(g), AttentionMeanGate<T>{}, r);
  };
  b.alpha_only = [](const GateSpec& g, const RuleSpec& r) {
    return with_mask<T>(Make::template make<T>(g), UnitBeta<T>{}, r);
  };
  return b;
}

/// A frame gate word: its name, its grammar (parse, or null and `parameters` for the keyed one) and its gate
/// (Make: a type with `template <class T> static G<T> make(const GateSpec&)`).
template <class Make>
FrameGateWord frame_gate_word(std::string name, std::string shown, bool is_rule,
                              void (*parse)(SpecReader&, GateSpec&, const MemberContext&),
                              std::vector<RuleParameter> parameters = {}) {
  FrameGateWord w;
  w.name = std::move(name);
  w.shown = std::move(shown);
  w.is_rule = is_rule;
  w.parse = parse;
  w.parameters = std::move(parameters);
  w.f = frame_gate_builds<Make, float>();
  w.d = frame_gate_builds<Make, double>();
  return w;
}

/// A rule word building GateRule<F<T>, B<T>> (+ the spec's mask) from policies that take no parameters.
template <template <class> class F, template <class> class B>
RuleWord fixed_rule_word(std::string name, void (*parse)(SpecReader&, RuleSpec&)) {
  RuleWord w;
  w.name = std::move(name);
  w.parse = parse;
  w.build_float = [](const RuleSpec& r) { return with_mask<float>(F<float>{}, B<float>{}, r); };
  w.build_double = [](const RuleSpec& r) { return with_mask<double>(F<double>{}, B<double>{}, r); };
  return w;
}

/// A rule word whose frame gate is the spec's (r.frame, parsed by `parse`), built by its frame gate word:
/// with the attention-mean β (afg-img, afg-pose) or with β ≡ 1 (alpha-only).
template <bool AlphaOnly>
RuleWord frame_rule_word(std::string name, std::string shown, void (*parse)(SpecReader&, RuleSpec&)) {
  RuleWord w;
  w.name = std::move(name);
  w.shown = std::move(shown);
  w.parse = parse;
  w.build_float = [](const RuleSpec& r) {
    const auto& b = gate_word(r.frame).builds<float>();
    return (AlphaOnly ? b.alpha_only : b.with_beta)(r.frame, r);
  };
  w.build_double = [](const RuleSpec& r) {
    const auto& b = gate_word(r.frame).builds<double>();
    return (AlphaOnly ? b.alpha_only : b.with_beta)(r.frame, r);
  };
  return w;
}

// ---- the built-in frame gates: how each is made from its GateSpec ----

template <FeatureSource Source>
struct MakeNovelty {
  template <class T>
  static NoveltyGate<T> make(const GateSpec& g) {
    NoveltyParams p;
    p.tau = g.number("tau");
    p.temperature = g.number("T");
    p.floor = g.number("floor");
    if (!from_string(g.word("norm"), p.norm))
      throw Error(cat("afg: make_rule: expected a novelty norm (raw, l2, relative), got '", g.word("norm"), "'"));
    return NoveltyGate<T>(Source, p);
  }
  /// img / pose [':' params] [',' params]: inside a fusion the items may also follow without ':'.
  static void parse(SpecReader& p, GateSpec& g, const MemberContext& c) {
    SpecReader::novelty_defaults(g, c.tau);
    if (p.at(':')) {
      p.skip();
      p.novelty_params(g, c.weighted, true);
    }
    p.novelty_params(g, c.weighted, false);
  }
};

struct MakeFixed {
  template <class T>
  static FixedAlpha<T> make(const GateSpec& g) {
    return FixedAlpha<T>(g.number("c"));
  }
  static void parse(SpecReader& p, GateSpec& g, const MemberContext& c) {
    p.fixed_gate(g);
    if (c.weighted) p.trailing_weight(g);
  }
};

template <FusionKind Kind>
struct MakeFusion {
  template <class T>
  static DynamicFusion<T> make(const GateSpec& g) {
    std::vector<AnyFrameGate<T>> members;
    std::vector<double> weights;
    for (const auto& m : g.members) {
      members.push_back(gate_word(m).builds<T>().gate(m));
      if (m.weight > 0) weights.push_back(m.weight);
    }
    return DynamicFusion<T>(Kind, std::move(members), std::move(weights));
  }
  static void parse(SpecReader& p, GateSpec& g, const MemberContext& c) {
    p.members(g, to_string(Kind), MemberContext{context_tau(Kind), Kind == FusionKind::weighted},
              [&p](const MemberContext& mc) { return parse_member(p, mc); });
    if (c.weighted) p.trailing_weight(g);
  }
};

/// A registered frame gate F<T>, made from the parsed parameters.
template <template <class> class F>
struct MakeRegistered {
  template <class T>
  static F<T> make(const GateSpec& g) {
    return F<T>(RuleArguments(g));
  }
};

// ---- the built-in words ----

inline void add_builtins(Registry& r) {
  using P = SpecReader;
  const auto none = [](P& p, RuleSpec& s) { p.no_params(s.name); };
  r.add(fixed_rule_word<UnitAlpha, UnitBeta>("cut3r", none));
  r.add(fixed_rule_word<UnitAlpha, AttentionMeanGate>("ttt3r", none));
  r.add(frame_rule_word<false>("afg-img", "", [](P& p, RuleSpec& s) {
    s.frame.name = "img";
    P::novelty_defaults(s.frame, 1.0);
    p.optional_novelty_params(s.frame);
  }));
  r.add(frame_rule_word<false>("afg-pose", "", [](P& p, RuleSpec& s) {
    s.frame.name = "pose";
    P::novelty_defaults(s.frame, 1.0);
    p.optional_novelty_params(s.frame);
  }));
  r.add(frame_rule_word<true>("alpha-only", "alpha-only:...", [](P& p, RuleSpec& s) {
    p.expect(':', cat("':' and a frame gate after '", s.name, "'"));
    s.frame = parse_member(p, MemberContext{});
  }));
  r.add(fixed_rule_word<UnitAlpha, UnitBeta>("memix", [](P& p, RuleSpec& s) {
    s.memix = true;
    p.optional_memix_params(s.memix_params);
  }));
  r.add(fixed_rule_word<UnitAlpha, TtsaGate>("ttsa3r", none));

  r.add(frame_gate_word<MakeNovelty<FeatureSource::image>>("img", "", false, &MakeNovelty<FeatureSource::image>::parse));
  r.add(frame_gate_word<MakeNovelty<FeatureSource::pose>>("pose", "", false, &MakeNovelty<FeatureSource::pose>::parse));
  r.add(frame_gate_word<MakeFixed>("fixed", "fixed:c", true, &MakeFixed::parse));
  r.add(frame_gate_word<MakeFusion<FusionKind::max>>("or", "or(...)", true, &MakeFusion<FusionKind::max>::parse));
  r.add(frame_gate_word<MakeFusion<FusionKind::product>>("and", "and(...)", true,
                                                         &MakeFusion<FusionKind::product>::parse));
  r.add(frame_gate_word<MakeFusion<FusionKind::weighted>>("weighted", "weighted(...)", true,
                                                          &MakeFusion<FusionKind::weighted>::parse));
}

/// The registry, its built-in words added on first use.
inline Registry& registry() {
  static Registry r(&add_builtins);
  return r;
}

}  // namespace detail

/// Adds the frame gate `name`: F<T> built from the parsed parameters (F<T>(const RuleArguments&)), usable wherever
/// a built-in frame gate is: as a rule (`name[:key=value,...]`, with the attention-mean β, `+memix` allowed), as a
/// fusion member (`and(img,name:c=0.1)`, `weighted(name:w=2,pose:w=1)`) and under `alpha-only:`. F<T>::spec_name()
/// must be `name` and F<T>::print() must write `name[:key=value,...]`, so that make_rule(rule.spec()) gives the rule
/// back. Thread-safe (see the top of this file). Returns true; throws Error if the name is taken.
///   afg::register_rule<CosinePoseGate>("cosine-pose", {{"c", 0.02, 1e-6, 2}, {"floor", 0.05, 0, 1}});
template <template <class> class F>
bool register_rule(std::string name, std::vector<RuleParameter> parameters = {}) {
  detail::registry().add(detail::frame_gate_word<detail::MakeRegistered<F>>(std::move(name), "", true, nullptr,
                                                                              std::move(parameters)));
  return true;
}

}  // namespace afg
