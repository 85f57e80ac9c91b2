// afg/gate/registry.hpp — the rule table: one row per rule name, read by the parser (parse_spec), the factory
// (make_rule, AnyRule) and the printer (GateRule::spec()).
//
//   row = { name, parameters, parse, build, print }
//   parse:  the grammar after the name (built-in rows), or key=number items checked against `parameters`
//   build:  RuleSpec -> AnyRule<float> / AnyRule<double>
//   print:  the (frame gate, token gate) kinds the row names, and how its text is formed from the frame gate's
//
// Built-in rows: afg/gate/any_rule.hpp. A rule of one's own adds a row with register_rule (one line, see there and
// examples/04_custom_rule.cpp) before the first spec is parsed; the table is not guarded against concurrent writes.
// Include it through spec.hpp, rule.hpp or any_rule.hpp (which bring the built-in rows).
#pragma once

#include <cstring>
#include <string>
#include <string_view>
#include <vector>

namespace afg {

template <class T>
class AnyRule;
struct RuleSpec;
namespace detail {
class SpecParser;
}

/// A numeric parameter of a registered rule: `key=value` after ':', value in [min, max], `fallback` if absent.
struct RuleParameter {
  std::string key;
  double fallback = 0;
  double min = -1e300;
  double max = 1e300;
};

struct RuleEntry {
  enum class Print {
    name,         ///< the row's name                                   (cut3r, ttt3r, ttsa3r)
    frame,        ///< the frame gate's text                            (fixed:0.3, or(img,pose), cosine-pose:c=0.1)
    name_params,  ///< the name, then the frame gate's parameters       (afg-img:tau=2)
    name_frame,   ///< the name, ':', then the frame gate's text        (alpha-only:img)
  };

  std::string name;                      ///< the spec's first word
  std::string shown;                     ///< how error messages list it ("fixed:c", "or(...)"); empty: the name
  std::vector<RuleParameter> parameters; ///< rows without `parse`: the key=number items allowed after ':'
  void (*parse)(detail::SpecParser&, RuleSpec&) = nullptr;  ///< the grammar after the name (null: parameters)
  AnyRule<float> (*build_float)(const RuleSpec&) = nullptr;
  AnyRule<double> (*build_double)(const RuleSpec&) = nullptr;
  std::string frame;                     ///< print: the frame gate's spec_name() the row names ("*": any)
  std::string token;                     ///< print: the token gate's spec_name() the row names
  Print print = Print::name;
};

namespace detail {

inline std::vector<RuleEntry> builtin_rules();  // defined in afg/gate/any_rule.hpp

/// The table: the built-in rows, then the registered ones.
inline std::vector<RuleEntry>& rule_table() {
  static std::vector<RuleEntry> table = builtin_rules();
  return table;
}

inline const RuleEntry* find_rule(std::string_view name) {
  for (const auto& e : rule_table())
    if (e.name == name) return &e;
  return nullptr;
}

/// The rule text of a frame gate (spec_name fk, text f) with a token gate (spec_name tk, text b): the first row that names
/// the pair; otherwise the frame gate's text with the attention-mean gate, and f*b (outside the grammar) else.
inline std::string rule_text(std::string_view fk, const std::string& f, std::string_view tk, const std::string& b) {
  for (const auto& e : rule_table()) {
    if (e.token != tk || (e.frame != "*" && e.frame != fk)) continue;
    switch (e.print) {
      case RuleEntry::Print::name: return e.name;
      case RuleEntry::Print::frame: return f;
      case RuleEntry::Print::name_params: return e.name + f.substr(fk.size());
      case RuleEntry::Print::name_frame: return e.name + ":" + f;
    }
  }
  return tk == "attention-mean" ? f : f + "*" + b;
}

/// A rule's text with its mask's: "base+memix", or the mask alone on the cut3r base.
inline std::string with_mask_text(std::string base, const std::string& mask) {
  return base == "cut3r" ? mask : base + "+" + mask;
}

}  // namespace detail
}  // namespace afg
