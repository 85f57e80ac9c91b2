// afg/gate/spec.hpp — the spec grammar of docs/gate-rules.md, parsed once at the edge (CLI, config):
//
//   spec    := rule ( '+' 'memix' [ ':' params ] )?
//   rule    := 'cut3r' | 'ttt3r' | 'ttsa3r' | 'memix' [ ':' params ]
//            | 'afg-img' [ ':' params ] | 'afg-pose' [ ':' params ]          -> novelty gate x attention-mean
//            | 'alpha-only:' member                                          -> frame gate x unit β
//            | gate                                                          -> frame gate x attention-mean
//   member  := 'img' [ ':' params ] | 'pose' [ ':' params ] | gate          (in weighted(...): each member may
//   gate    := 'fixed:' number | fusion | registered                         carry w=, all or none)
//   fusion  := ( 'or' | 'and' | 'weighted' ) '(' member ( ',' member )+ ')'
//   registered := its name [ ':' key=number ( ',' key=number )* ]            (register_rule, afg/gate/registry.hpp)
//   params  := key '=' value ( ',' key '=' value )*     (an item with '=' belongs to the gate before it)
//
// Novelty keys: tau, T, floor, norm (raw|l2|relative); memix keys: patches (P_m), k. Defaults: τ = 1, or 0.5 for
// the members of and(...); T = 1; floor = 0; norm = raw; patches = 768; k = 708. A spec that does not parse throws
// SpecError quoting it and pointing at the offending character. Which words exist and how each continues is the
// registry's (afg/gate/registry.hpp); the pieces of the grammar are afg/gate/grammar.hpp's; the parse result is a
// plain tree (RuleSpec) that make_rule turns into a rule.
#pragma once

#include <string_view>

#include "afg/gate/grammar.hpp"
#include "afg/gate/registry.hpp"

namespace afg {

/// Parses a spec into its tree (throws SpecError).
inline RuleSpec parse_spec(std::string_view spec) {
  detail::SpecReader p(spec);
  const detail::Registry& words = detail::registry();
  if (p.empty()) p.fail(0, words.rule_names(), "an empty spec");
  RuleSpec r;
  const std::size_t start = p.pos();
  const std::string_view name = p.ident();
  if (const detail::RuleWord* w = words.rule(name)) {
    r.name = w->name;
    w->parse(p, r);
  } else if (const detail::FrameGateWord* g = words.gate(name); g && g->is_rule) {
    r.name = g->name;
    r.frame.name = g->name;
    if (g->parse) g->parse(p, r.frame, detail::MemberContext{});
    else p.keyed_params(r.frame, g->parameters, false);
  } else {
    p.fail(start, words.rule_names(), detail::SpecReader::quote(name));
  }
  if (p.at('+')) {
    p.skip();
    const std::size_t at = p.pos();
    const std::string_view w = p.ident();
    if (w != "memix") p.fail(at, "'memix' after '+'", detail::SpecReader::quote(w));
    if (r.memix) p.fail(at, "at most one memix", "a second one");
    r.memix = true;
    p.optional_memix_params(r.memix_params);
  }
  if (!p.done()) p.fail(p.pos(), r.memix ? "the end of the spec" : "'+memix' or the end of the spec", p.here());
  return r;
}

/// Builds the rule a parsed spec names: its rule word's build, or its frame gate word's with the attention-mean β.
template <class T>
AnyRule<T> make_rule(const RuleSpec& r) {
  const detail::Registry& words = detail::registry();
  if (const detail::RuleWord* w = words.rule(r.name)) return w->build<T>(r);
  if (const detail::FrameGateWord* g = words.gate(r.name); g && g->is_rule)
    return g->builds<T>().with_beta(r.frame, r);
  throw Error(detail::cat("afg: make_rule: no rule named '", r.name, "'"));
}

/// Parses `spec` (docs/gate-rules.md) and builds its rule. Throws SpecError (quoting the spec, pointing at the
/// fault) or NumericError (a parameter out of its domain).
template <class T>
AnyRule<T> make_rule(std::string_view spec) {
  return make_rule<T>(parse_spec(spec));
}

}  // namespace afg
