// Small text helpers shared by the afg::eval parsers (not part of the public interface).
//
// Contract: parse_double accepts one whole token that strtod reads completely and that is finite; anything else
// (empty, trailing garbage, nan, inf, out of range) returns false. split_fields splits on spaces, tabs and commas,
// as the TUM benchmark tools do.
#pragma once

#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include "eval/error.hpp"

namespace afg::eval::detail {

inline bool parse_double(const std::string& token, double& out) {
  if (token.empty()) return false;
  const char* begin = token.c_str();
  char* end = nullptr;
  errno = 0;
  const double v = std::strtod(begin, &end);
  if (end != begin + token.size() || errno == ERANGE || !std::isfinite(v)) return false;
  out = v;
  return true;
}

inline bool parse_int(const std::string& token, long long& out) {
  if (token.empty()) return false;
  const char* begin = token.c_str();
  char* end = nullptr;
  errno = 0;
  const long long v = std::strtoll(begin, &end, 10);
  if (end != begin + token.size() || errno == ERANGE) return false;
  out = v;
  return true;
}

inline std::vector<std::string> split_fields(const std::string& line) {
  std::vector<std::string> out;
  std::string cur;
  for (char c : line) {
    if (c == ' ' || c == '\t' || c == ',' || c == '\r' || c == '\n') {
      if (!cur.empty()) out.push_back(std::move(cur)), cur.clear();
    } else {
      cur.push_back(c);
    }
  }
  if (!cur.empty()) out.push_back(std::move(cur));
  return out;
}

// First non-blank character of a line, or '\0' for a blank line.
inline char first_non_blank(const std::string& line) {
  for (char c : line)
    if (c != ' ' && c != '\t' && c != '\r') return c;
  return '\0';
}

inline std::ifstream open_text(const std::string& path) {
  std::ifstream in(path);
  if (!in) throw IoError("cannot open '" + path + "' for reading");
  return in;
}

// Calls fn(line, line_no) for every line of a text file that is neither blank nor a '#' comment (line_no is 1-based);
// a file that cannot be opened or read throws IoError naming it.
template <class Fn>
void for_each_data_line(const std::string& path, Fn&& fn) {
  auto in = open_text(path);
  std::string line;
  std::size_t line_no = 0;
  while (std::getline(in, line)) {
    ++line_no;
    const char c = first_non_blank(line);
    if (c == '\0' || c == '#') continue;
    fn(line, line_no);
  }
  if (in.bad()) throw IoError("read error in '" + path + "'");
}

// Shortens a line for quoting in an error message.
inline std::string quote_line(const std::string& line) {
  std::string s = line.size() > 80 ? line.substr(0, 77) + "..." : line;
  for (char& c : s)
    if (static_cast<unsigned char>(c) < 0x20 && c != '\t') c = '?';
  return "'" + s + "'";
}

}  // namespace afg::eval::detail
