// afg::eval errors.
//
// Contract: every reader, writer and metric in afg::eval reports a fault by throwing one of these types, with a
// message that names the file (and line or byte offset where it applies), what was expected and what came.
//   FormatError  — malformed input data (a trajectory line, an image, a .npy header, a PLY header, a spec string)
//   IoError      — the file system refused (missing file, unwritable folder, short write)
//   EvalError    — inputs that parse but cannot be evaluated (too few associated poses, size mismatch, ...)
// All derive from afg::eval::Error, itself an afg::Error (include/afg/config.hpp), so a caller can catch the family.
#pragma once

#include <string>

#include "afg/config.hpp"

namespace afg::eval {

class Error : public afg::Error {
 public:
  explicit Error(const std::string& message) : afg::Error(message) {}
};

class FormatError : public Error {
 public:
  using Error::Error;
};

class IoError : public Error {
 public:
  using Error::Error;
};

class EvalError : public Error {
 public:
  using Error::Error;
};

}  // namespace afg::eval
