// Errors of the reference model: every failure says what was expected and what came.
//   ModelError   (std::runtime_error)  -- base of everything thrown under afg::ref
//   FormatError  : a file does not hold what its format promises (file, tensor, byte offset in the message)
//   ConfigError  : the model description is missing a value or holds an unsupported one
#pragma once

#include <stdexcept>
#include <string>

namespace afg::ref {

class ModelError : public std::runtime_error {
 public:
  explicit ModelError(const std::string& what) : std::runtime_error(what) {}
};

class FormatError : public ModelError {
 public:
  explicit FormatError(const std::string& what) : ModelError(what) {}
};

class ConfigError : public ModelError {
 public:
  explicit ConfigError(const std::string& what) : ModelError(what) {}
};

}  // namespace afg::ref
