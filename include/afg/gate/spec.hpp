// afg/gate/spec.hpp — the spec grammar of docs/gate-rules.md, parsed once at the edge (CLI, config):
//
//   spec    := rule ( '+' 'memix' [ ':' params ] )?
//   rule    := 'cut3r' | 'ttt3r' | 'ttsa3r' | 'memix' [ ':' params ]
//            | 'afg-img' [ ':' params ] | 'afg-pose' [ ':' params ]          -> novelty gate x attention-mean
//            | 'fixed:' number                                               -> fixed α x attention-mean
//            | 'alpha-only:' member                                          -> frame gate x unit β
//            | fusion                                                        -> fusion x attention-mean
//   fusion  := ( 'or' | 'and' | 'weighted' ) '(' member ( ',' member )+ ')'
//   member  := gate | fusion | 'fixed:' number          (in weighted(...): each member may carry w=, all or none)
//   gate    := ( 'img' | 'pose' ) [ ':' params ]
//   params  := key '=' value ( ',' key '=' value )*     (an item with '=' belongs to the gate before it)
//   (a registered rule: its name [ ':' params ], numbers in the ranges its row gives; afg/gate/registry.hpp)
//
// Novelty keys: tau, T, floor, norm (raw|l2|relative); memix keys: patches (P_m), k. Defaults: τ = 1, or 0.5 for
// the members of and(...); T = 1; floor = 0; norm = raw; patches = 768; k = 708. A spec that does not parse throws
// SpecError quoting it and pointing at the offending character. The rule table (afg/gate/registry.hpp) says which
// names exist and how each continues; the parse result is a plain tree (RuleSpec) that the table's build turns
// into a rule (make_rule, afg/gate/any_rule.hpp).
#pragma once

#include <charconv>
#include <cmath>
#include <string>
#include <string_view>
#include <vector>

#include "afg/gate/bottom_k.hpp"
#include "afg/gate/fusion.hpp"
#include "afg/gate/novelty.hpp"
#include "afg/gate/registry.hpp"

namespace afg {

/// A frame gate as written in a spec.
struct GateSpec {
  enum class Kind { unit, fixed, novelty, fusion };
  Kind kind = Kind::unit;
  double fixed = 1.0;                          ///< Kind::fixed: c
  FeatureSource source = FeatureSource::image; ///< Kind::novelty
  NoveltyParams novelty{};                     ///< Kind::novelty
  FusionKind fusion = FusionKind::max;         ///< Kind::fusion
  std::vector<GateSpec> members;               ///< Kind::fusion
  double weight = 0;                           ///< > 0: explicit weight inside weighted(...)
};

/// A whole rule as written in a spec.
struct RuleSpec {
  enum class Token { unit, attention_mean, ttsa };
  std::string name;             ///< the row of the rule table (empty: built from the fields below)
  std::vector<double> values;   ///< a registered rule's parameters, in the order of its row
  GateSpec frame{};
  Token token = Token::unit;
  bool memix = false;
  BottomKParams memix_params{};
};

namespace detail {

class SpecParser {
 public:
  explicit SpecParser(std::string_view spec) : s_(spec) {}

  RuleSpec parse() {
    if (s_.empty()) fail(0, rule_names(), "an empty spec");
    RuleSpec r = rule();
    if (at('+')) {
      ++pos_;
      const std::size_t start = pos_;
      const std::string_view w = ident();
      if (w != "memix") fail(start, "'memix' after '+'", quote(w));
      if (r.memix) fail(start, "at most one memix", "a second one");
      r.memix = true;
      if (at(':')) {
        ++pos_;
        memix_params(r.memix_params);
      }
    }
    if (pos_ != s_.size()) fail(pos_, r.memix ? "the end of the spec" : "'+memix' or the end of the spec", here());
    return r;
  }

  // ---- the grammar pieces the rule table's parse functions use (afg/gate/any_rule.hpp) ----

  /// Where the rule's name starts.
  std::size_t name_start() const noexcept { return name_start_; }

  /// Fails on ':' (a rule without parameters).
  void no_params(std::string_view name) {
    if (at(':')) fail(pos_, cat("no parameters after '", name, "'"), here());
  }

  /// `[':' params]` of a novelty rule into g.
  void optional_novelty_params(GateSpec& g) {
    if (at(':')) {
      ++pos_;
      novelty_params(g, false, true);
    }
  }

  /// `[':' patches=..,k=..]`.
  void optional_memix_params(BottomKParams& p) {
    if (at(':')) {
      ++pos_;
      memix_params(p);
    }
  }

  /// `':' member` (alpha-only).
  GateSpec colon_member(std::string_view name) {
    expect(':', cat("':' and a frame gate after '", name, "'"));
    return member(1.0, false);
  }

 private:
  /// "a rule name (cut3r, ttt3r, ...)" from the table.
  static std::string rule_names() {
    std::string s = "a rule name (";
    bool first = true;
    for (const auto& e : rule_table()) {
      s += first ? "" : ", ";
      s += e.shown.empty() ? e.name : e.shown;
      first = false;
    }
    return s + ")";
  }

  RuleSpec rule() {
    RuleSpec r;
    name_start_ = pos_;
    const std::string_view name = ident();
    const RuleEntry* e = find_rule(name);
    if (!e) fail(name_start_, rule_names(), quote(name));
    r.name = e->name;
    if (e->parse) {
      e->parse(*this, r);
    } else {
      registered_params(*e, r);
    }
    return r;
  }

  /// `[':' key=number (',' key=number)*]` of a registered rule: known keys, each once, within the row's range.
  void registered_params(const RuleEntry& e, RuleSpec& r) {
    std::string keys;
    for (const auto& p : e.parameters) keys += (keys.empty() ? "" : ", ") + p.key;
    std::vector<bool> seen(e.parameters.size(), false);
    for (const auto& p : e.parameters) r.values.push_back(p.fallback);
    if (!at(':')) return;
    if (e.parameters.empty()) fail(pos_, cat("no parameters after '", e.name, "'"), here());
    bool first = true;
    while (first || next_is_param()) {
      ++pos_;
      first = false;
      const std::size_t kpos = pos_;
      const std::string_view key = ident();
      std::size_t i = 0;
      while (i < e.parameters.size() && e.parameters[i].key != key) ++i;
      if (i == e.parameters.size()) fail(kpos, cat("one of ", keys), key.empty() ? here() : quote(key));
      if (seen[i]) fail(kpos, "each parameter once", cat("'", key, "' a second time"));
      seen[i] = true;
      expect('=', cat("'=' after '", key, "'"));
      const std::size_t vpos = pos_;
      const double v = number();
      const RuleParameter& p = e.parameters[i];
      if (!(v >= p.min && v <= p.max))
        fail(vpos, cat(key, " in [", number_text(p.min), ", ", number_text(p.max), "]"), number_text(v));
      r.values[i] = v;
    }
  }

 public:
  GateSpec member(double default_tau, bool weighted) {
    const std::size_t start = pos_;
    const std::string_view name = ident();
    GateSpec g;
    if (name == "img" || name == "pose") {
      g.kind = GateSpec::Kind::novelty;
      g.source = name == "img" ? FeatureSource::image : FeatureSource::pose;
      g.novelty.tau = default_tau;
      if (at(':')) {
        ++pos_;
        novelty_params(g, weighted, true);
      }
      novelty_params(g, weighted, false);
    } else if (name == "fixed") {
      g = fixed_gate();
      trailing_weight(g, weighted);
    } else if (name == "or" || name == "and" || name == "weighted") {
      g = fusion(name, start);
      trailing_weight(g, weighted);
    } else {
      fail(start, "a frame gate (img, pose, fixed:c, or(...), and(...), weighted(...))", quote(name));
    }
    return g;
  }

  GateSpec fusion(std::string_view name, std::size_t start) {
    GateSpec g;
    g.kind = GateSpec::Kind::fusion;
    g.fusion = name == "or" ? FusionKind::max : name == "and" ? FusionKind::product : FusionKind::weighted;
    const double tau = g.fusion == FusionKind::product ? 0.5 : 1.0;
    const bool weighted = g.fusion == FusionKind::weighted;
    expect('(', cat("'(' after '", name, "'"));
    std::vector<std::size_t> starts;
    starts.push_back(pos_);
    g.members.push_back(member(tau, weighted));
    while (at(',')) {
      ++pos_;
      starts.push_back(pos_);
      g.members.push_back(member(tau, weighted));
    }
    if (!at(')')) fail(pos_, "',' and another member, or ')'", here());
    if (g.members.size() < 2) fail(pos_, cat("two or more members in ", name, "(...)"), "one");
    ++pos_;
    std::size_t with = 0;
    for (const auto& m : g.members) with += m.weight > 0;
    if (with != 0 && with != g.members.size())
      for (std::size_t i = 0; i < g.members.size(); ++i)
        if (!(g.members[i].weight > 0)) fail(starts[i], "a weight w= on every member of weighted(...) or on none",
                                             "a member without one");
    (void)start;
    return g;
  }

  GateSpec fixed_gate() {
    expect(':', "':' and a constant after 'fixed'");
    GateSpec g;
    g.kind = GateSpec::Kind::fixed;
    const std::size_t at_num = pos_;
    g.fixed = number();
    if (!(g.fixed >= 0 && g.fixed <= 1)) fail(at_num, "a constant in [0, 1]", number_text(g.fixed));
    return g;
  }

  /// key=value items of a novelty gate. `first`: right after ':' (an item is required); otherwise only the
  /// ',' key=value items that follow (a ',' followed by anything else ends the gate).
  void novelty_params(GateSpec& g, bool weighted, bool first) {
    bool seen[5] = {false, false, false, false, false};
    if (first) {
      novelty_item(g, weighted, seen);
    }
    while (next_is_param()) {
      ++pos_;
      novelty_item(g, weighted, seen);
    }
  }

  void novelty_item(GateSpec& g, bool weighted, bool* seen) {
    const std::size_t kpos = pos_;
    const std::string_view key = ident();
    const char* expected = weighted ? "one of tau, T, floor, norm, w" : "one of tau, T, floor, norm";
    int which = key == "tau" ? 0 : key == "T" ? 1 : key == "floor" ? 2 : key == "norm" ? 3
              : (key == "w" && weighted) ? 4 : -1;
    if (which < 0) fail(kpos, expected, key.empty() ? here() : quote(key));
    if (seen[which]) fail(kpos, cat("each parameter once"), cat("'", key, "' a second time"));
    seen[which] = true;
    expect('=', cat("'=' after '", key, "'"));
    const std::size_t vpos = pos_;
    if (which == 3) {
      const std::string_view v = ident();
      if (v == "raw") g.novelty.norm = NoveltyNorm::raw;
      else if (v == "l2") g.novelty.norm = NoveltyNorm::l2;
      else if (v == "relative") g.novelty.norm = NoveltyNorm::relative;
      else fail(vpos, "one of raw, l2, relative", v.empty() ? here() : quote(v));
      return;
    }
    const double v = number();
    if (which == 0) g.novelty.tau = v;
    if (which == 1) {
      if (!(v > 0)) fail(vpos, "a temperature T > 0", number_text(v));
      g.novelty.temperature = v;
    }
    if (which == 2) {
      if (!(v >= 0 && v <= 1)) fail(vpos, "a floor in [0, 1]", number_text(v));
      g.novelty.floor = v;
    }
    if (which == 4) set_weight(g, v, vpos);
  }

  void trailing_weight(GateSpec& g, bool weighted) {
    bool seen = false;
    while (next_is_param()) {
      ++pos_;
      const std::size_t kpos = pos_;
      const std::string_view key = ident();
      if (!weighted || key != "w") fail(kpos, weighted ? "w" : "a frame gate", quote(key));
      if (seen) fail(kpos, "each parameter once", "'w' a second time");
      seen = true;
      expect('=', "'=' after 'w'");
      const std::size_t vpos = pos_;
      set_weight(g, number(), vpos);
    }
  }

  void set_weight(GateSpec& g, double v, std::size_t vpos) {
    if (!(v > 0)) fail(vpos, "a weight w > 0", number_text(v));
    g.weight = v;
  }

  void memix_params(BottomKParams& p) {
    bool seen[2] = {false, false};
    bool first = true;
    while (first || next_is_param()) {
      if (!first) ++pos_;
      first = false;
      const std::size_t kpos = pos_;
      const std::string_view key = ident();
      const int which = key == "patches" ? 0 : key == "k" ? 1 : -1;
      if (which < 0) fail(kpos, "one of patches, k", key.empty() ? here() : quote(key));
      if (seen[which]) fail(kpos, "each parameter once", cat("'", key, "' a second time"));
      seen[which] = true;
      expect('=', cat("'=' after '", key, "'"));
      const std::size_t vpos = pos_;
      const double v = number();
      if (!(v >= 1 && v == std::floor(v) && v < 1e15)) fail(vpos, cat("an integer ", key, " >= 1"), number_text(v));
      (which == 0 ? p.patches : p.k) = Index(v);
    }
  }

  // ---- lexing ----
 private:
  bool at(char c) const noexcept { return pos_ < s_.size() && s_[pos_] == c; }
  void expect(char c, const std::string& expected) {
    if (!at(c)) fail(pos_, expected, here());
    ++pos_;
  }
  /// At ',' followed by key '='?
  bool next_is_param() const noexcept {
    if (!at(',')) return false;
    std::size_t p = pos_ + 1;
    while (p < s_.size() && is_ident_char(s_[p])) ++p;
    return p > pos_ + 1 && p < s_.size() && s_[p] == '=';
  }
  static bool is_ident_char(char c) noexcept {
    return (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9') || c == '-' || c == '_';
  }
  std::string_view ident() {
    const std::size_t start = pos_;
    if (pos_ < s_.size() && ((s_[pos_] >= 'a' && s_[pos_] <= 'z') || (s_[pos_] >= 'A' && s_[pos_] <= 'Z')))
      while (pos_ < s_.size() && is_ident_char(s_[pos_])) ++pos_;
    return s_.substr(start, pos_ - start);
  }
  double number() {
    double v = 0;
    const char* b = s_.data() + pos_;
    const char* e = s_.data() + s_.size();
    const auto r = std::from_chars(b, e, v);
    if (r.ec != std::errc() || r.ptr == b) fail(pos_, "a number", here());
    if (!std::isfinite(v)) fail(pos_, "a finite number", quote(std::string_view(b, std::size_t(r.ptr - b))));
    pos_ += std::size_t(r.ptr - b);
    return v;
  }
  std::string here() const {
    if (pos_ >= s_.size()) return "the end of the spec";
    return cat("'", s_[pos_], "'");
  }
  static std::string quote(std::string_view w) { return cat("'", std::string(w), "'"); }
  [[noreturn]] void fail(std::size_t pos, const std::string& expected, const std::string& got) const {
    throw SpecError(std::string(s_), pos, expected, got);
  }

  std::string_view s_;
  std::size_t pos_ = 0;
  std::size_t name_start_ = 0;
};

}  // namespace detail

/// Parses a spec into its tree (throws SpecError).
inline RuleSpec parse_spec(std::string_view spec) { return detail::SpecParser(spec).parse(); }

}  // namespace afg

#include "afg/gate/any_rule.hpp"  // the rule table's rows
