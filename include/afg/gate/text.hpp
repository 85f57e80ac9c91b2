// afg/gate/text.hpp — canonical number text for spec printing: the shortest decimal that reads back to the same
// double (std::to_chars), so make_rule(rule.spec()).spec() == rule.spec().
#pragma once

#include <charconv>
#include <string>
#include <system_error>

namespace afg::detail {

inline std::string number_text(double v) {
  char buf[64];
  const auto r = std::to_chars(buf, buf + sizeof buf, v);
  return r.ec == std::errc() ? std::string(buf, r.ptr) : std::string("nan");
}

/// Appends "key=value" to out, preceded by `sep` (':' for the first parameter of a gate, ',' after that).
inline void append_param(std::string& out, bool& first, const char* key, const std::string& value) {
  out += first ? ':' : ',';
  first = false;
  out += key;
  out += '=';
  out += value;
}

}  // namespace afg::detail

namespace afg {

/// Appends ":key=value" (the first parameter) or ",key=value", the value as the shortest text that reads back:
/// for the print() of a registered rule's frame gate.
inline void append_spec_param(std::string& out, bool& first, const char* key, double value) {
  detail::append_param(out, first, key, detail::number_text(value));
}

}  // namespace afg
