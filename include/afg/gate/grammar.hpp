// afg/gate/grammar.hpp — the parse tree of a spec (RuleSpec, GateSpec) and SpecReader, the lexer and the grammar
// pieces the spec words' parse functions are made of (afg/gate/registry.hpp says which word uses which):
//
//   params   := key '=' value ( ',' key '=' value )*    (an item with '=' belongs to the gate before it)
//   novelty  := [ ':' params ] of tau, T, floor, norm (raw|l2|relative)    τ: the context's default, T = 1,
//               floor = 0, norm = raw; inside a fusion also ',' params without ':', and w= in weighted(...)
//   fixed    := ':' number in [0, 1]
//   memix    := [ ':' params ] of patches, k (integers >= 1; 768, 708)
//   members  := '(' member ( ',' member )+ ')'          each member parsed by the registry (parse_member)
//   keyed    := [ ':' params ] of a registered gate's keys (numbers in their ranges; w= in weighted(...))
//
// The tree names every word by its text and holds each parameter by key, defaults filled in: it lists no kinds.
// A reader fails with SpecError quoting the spec and pointing at the offending character.
#pragma once

#include <charconv>
#include <cmath>
#include <string>
#include <string_view>
#include <vector>

#include "afg/config.hpp"
#include "afg/gate/bottom_k.hpp"
#include "afg/gate/novelty.hpp"
#include "afg/gate/text.hpp"

namespace afg {

/// One parameter as parsed: key=number, or key=word (a novelty gate's norm).
struct SpecParam {
  std::string key;
  double number = 0;
  std::string word;  ///< non-empty for a word-valued parameter
};

/// A frame gate as written in a spec.
struct GateSpec {
  std::string name;               ///< its word (img, pose, fixed, or, and, weighted, a registered name); empty: α ≡ 1
  std::vector<SpecParam> params;  ///< every parameter of its word, defaults filled in
  std::vector<GateSpec> members;  ///< a fusion's members
  double weight = 0;              ///< > 0: explicit weight inside weighted(...)

  const SpecParam* find(std::string_view key) const noexcept {
    for (const auto& p : params)
      if (p.key == key) return &p;
    return nullptr;
  }
  /// The number `key` (throws Error if the gate has no such parameter).
  double number(std::string_view key) const { return get(key).number; }
  /// The word `key` (throws Error if the gate has no such parameter).
  const std::string& word(std::string_view key) const { return get(key).word; }
  /// Sets (or adds) a parameter.
  void set(std::string_view key, double v) { slot(key).number = v; }
  void set_word(std::string_view key, std::string w) { slot(key).word = std::move(w); }

 private:
  const SpecParam& get(std::string_view key) const {
    if (const SpecParam* p = find(key)) return *p;
    throw Error(detail::cat("afg: frame gate '", name, "' has no parameter '", std::string(key), "'"));
  }
  SpecParam& slot(std::string_view key) {
    for (auto& p : params)
      if (p.key == key) return p;
    params.push_back(SpecParam{std::string(key), 0, {}});
    return params.back();
  }
};

/// A whole rule as written in a spec.
struct RuleSpec {
  std::string name;  ///< its first word: a named rule (cut3r, afg-img, alpha-only, ...) or a frame gate's word
  GateSpec frame{};  ///< its frame gate (empty name: α ≡ 1)
  bool memix = false;
  BottomKParams memix_params{};
};

/// A numeric parameter of a registered frame gate: `key=value` after ':', value in [min, max], `fallback` if absent.
struct RuleParameter {
  std::string key;
  double fallback = 0;
  double min = -1e300;
  double max = 1e300;
};

namespace detail {

/// Where a frame gate is read: the τ a novelty gate defaults to (0.5 inside and(...), detail::context_tau) and
/// whether `w=` is allowed (inside weighted(...)).
struct MemberContext {
  double tau = 1.0;
  bool weighted = false;
};

class SpecReader {
 public:
  explicit SpecReader(std::string_view spec) : s_(spec) {}

  // ---- lexing ----
  std::size_t pos() const noexcept { return pos_; }
  bool done() const noexcept { return pos_ == s_.size(); }
  bool empty() const noexcept { return s_.empty(); }
  bool at(char c) const noexcept { return pos_ < s_.size() && s_[pos_] == c; }
  void skip() noexcept { ++pos_; }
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

  // ---- grammar pieces ----

  /// Fails on ':' (a word without parameters).
  void no_params(std::string_view name) {
    if (at(':')) fail(pos_, cat("no parameters after '", name, "'"), here());
  }

  /// A novelty gate's defaults: τ (the context's), T = 1, floor = 0, norm = raw.
  static void novelty_defaults(GateSpec& g, double tau) {
    g.set("tau", tau);
    g.set("T", 1.0);
    g.set("floor", 0.0);
    g.set_word("norm", "raw");
  }

  /// `[':' params]` of a novelty rule (afg-img, afg-pose) into g.
  void optional_novelty_params(GateSpec& g) {
    if (at(':')) {
      ++pos_;
      novelty_params(g, false, true);
    }
  }

  /// key=value items of a novelty gate. `first`: right after ':' (an item is required); otherwise only the
  /// ',' key=value items that follow (a ',' followed by anything else ends the gate).
  void novelty_params(GateSpec& g, bool weighted, bool first) {
    bool seen[5] = {false, false, false, false, false};
    if (first) novelty_item(g, weighted, seen);
    while (next_is_param()) {
      ++pos_;
      novelty_item(g, weighted, seen);
    }
  }

  /// `':' c` of a fixed gate, c in [0, 1].
  void fixed_gate(GateSpec& g) {
    expect(':', "':' and a constant after 'fixed'");
    const std::size_t at_num = pos_;
    const double c = number();
    if (!(c >= 0 && c <= 1)) fail(at_num, "a constant in [0, 1]", number_text(c));
    g.set("c", c);
  }

  /// `,w=number` items after a gate inside weighted(...).
  void trailing_weight(GateSpec& g) {
    bool seen = false;
    while (next_is_param()) {
      ++pos_;
      const std::size_t kpos = pos_;
      const std::string_view key = ident();
      if (key != "w") fail(kpos, "w", quote(key));
      if (seen) fail(kpos, "each parameter once", "'w' a second time");
      seen = true;
      expect('=', "'=' after 'w'");
      const std::size_t vpos = pos_;
      set_weight(g, number(), vpos);
    }
  }

  /// `[':' key=number (',' key=number)*]` of a registered gate: known keys (and w= when weighted), each once,
  /// each within its range; defaults filled in first.
  void keyed_params(GateSpec& g, const std::vector<RuleParameter>& parameters, bool weighted) {
    std::string keys;
    for (const auto& p : parameters) keys += (keys.empty() ? "" : ", ") + p.key;
    if (weighted) keys += keys.empty() ? "w" : ", w";
    for (const auto& p : parameters) g.set(p.key, p.fallback);
    if (!at(':')) return;
    if (parameters.empty() && !weighted) fail(pos_, cat("no parameters after '", g.name, "'"), here());
    std::vector<bool> seen(parameters.size() + 1, false);
    bool first = true;
    while (first || next_is_param()) {
      ++pos_;
      first = false;
      const std::size_t kpos = pos_;
      const std::string_view key = ident();
      std::size_t i = 0;
      while (i < parameters.size() && parameters[i].key != key) ++i;
      if (i == parameters.size() && !(weighted && key == "w"))
        fail(kpos, cat("one of ", keys), key.empty() ? here() : quote(key));
      if (seen[i]) fail(kpos, "each parameter once", cat("'", key, "' a second time"));
      seen[i] = true;
      expect('=', cat("'=' after '", key, "'"));
      const std::size_t vpos = pos_;
      const double v = number();
      if (i == parameters.size()) {
        set_weight(g, v, vpos);
        continue;
      }
      const RuleParameter& p = parameters[i];
      if (!(v >= p.min && v <= p.max))
        fail(vpos, cat(key, " in [", number_text(p.min), ", ", number_text(p.max), "]"), number_text(v));
      g.set(p.key, v);
    }
  }

  /// `patches=..,k=..` of the memix mask (after ':').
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

  /// `[':' patches=..,k=..]`.
  void optional_memix_params(BottomKParams& p) {
    if (at(':')) {
      ++pos_;
      memix_params(p);
    }
  }

  /// `'(' member (',' member)+ ')'` of the fusion `name`, each member read by member(context); then checks that
  /// weights are on every member or on none.
  template <class Member>
  void members(GateSpec& g, std::string_view name, const MemberContext& context, Member&& member) {
    expect('(', cat("'(' after '", name, "'"));
    std::vector<std::size_t> starts;
    starts.push_back(pos_);
    g.members.push_back(member(context));
    while (at(',')) {
      ++pos_;
      starts.push_back(pos_);
      g.members.push_back(member(context));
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
  }

 private:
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
      NoveltyNorm n{};
      if (!from_string(v, n)) fail(vpos, "one of raw, l2, relative", v.empty() ? here() : quote(v));
      g.set_word("norm", std::string(v));
      return;
    }
    const double v = number();
    if (which == 0) g.set("tau", v);
    if (which == 1) {
      if (!(v > 0)) fail(vpos, "a temperature T > 0", number_text(v));
      g.set("T", v);
    }
    if (which == 2) {
      if (!(v >= 0 && v <= 1)) fail(vpos, "a floor in [0, 1]", number_text(v));
      g.set("floor", v);
    }
    if (which == 4) set_weight(g, v, vpos);
  }

  void set_weight(GateSpec& g, double v, std::size_t vpos) {
    if (!(v > 0)) fail(vpos, "a weight w > 0", number_text(v));
    g.weight = v;
  }

  static bool is_ident_char(char c) noexcept {
    return (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9') || c == '-' || c == '_';
  }

  std::string_view s_;
  std::size_t pos_ = 0;
};

}  // namespace detail
}  // namespace afg
