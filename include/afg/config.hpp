// afg/config.hpp — build configuration, the host/device macro, the error hierarchy and the checks.
//
// Contract: user and shape errors throw afg::Error (derived from std::invalid_argument) whose message says what
// was expected and what came; device code never throws and reports an afg::Status instead.
#pragma once

#include <cmath>
#include <cstddef>
#include <sstream>
#include <stdexcept>
#include <string>
#include <tuple>
#include <type_traits>
#include <utility>

#if defined(__CUDACC__) || defined(__HIPCC__)
#define AFG_HOST_DEVICE __host__ __device__
#define AFG_DEVICE_COMPILER 1
#else
#define AFG_HOST_DEVICE
#define AFG_DEVICE_COMPILER 0
#endif

#if defined(__cpp_concepts) && __cpp_concepts >= 201907L && defined(__cpp_lib_concepts)
#define AFG_HAS_CONCEPTS 1
#elif defined(__cpp_concepts) && __cpp_concepts >= 201907L && __has_include(<concepts>)
#include <concepts>
#if defined(__cpp_lib_concepts)
#define AFG_HAS_CONCEPTS 1
#else
#define AFG_HAS_CONCEPTS 0
#endif
#else
#define AFG_HAS_CONCEPTS 0
#endif

#if defined(_OPENMP)
#define AFG_HAS_OPENMP 1
#else
#define AFG_HAS_OPENMP 0
#endif

namespace afg {

/// Signed index type of every view and shape (rows, columns, strides).
using Index = std::ptrdiff_t;

/// Result of device-side entry points (device code never throws).
enum class Status : int {
  ok = 0,
  shape_mismatch,   ///< a view's extent differs from what the call expects
  empty_view,       ///< a view has no elements or a null pointer
  non_finite,       ///< NaN or Inf found in an input
  invalid_argument, ///< any other bad argument
  device_error,     ///< the device runtime reported an error
};

/// Human-readable name of a Status.
inline const char* to_string(Status s) noexcept {
  switch (s) {
    case Status::ok: return "ok";
    case Status::shape_mismatch: return "shape mismatch";
    case Status::empty_view: return "empty view";
    case Status::non_finite: return "non-finite value";
    case Status::invalid_argument: return "invalid argument";
    case Status::device_error: return "device error";
  }
  return "unknown status";
}

/// Base of every exception afg throws. The message reads "afg: <where>: expected <what>, got <what came>".
class Error : public std::invalid_argument {
 public:
  explicit Error(const std::string& message) : std::invalid_argument(message) {}
  Error(const std::string& where, const std::string& expected, const std::string& got)
      : std::invalid_argument("afg: " + where + ": expected " + expected + ", got " + got) {}
};

/// A view's extent or a shape field does not match what the call expects.
class ShapeError : public Error {
 public:
  using Error::Error;
};

/// NaN/Inf in an input, or a numeric parameter out of its domain.
class NumericError : public Error {
 public:
  using Error::Error;
};

/// A spec string that does not parse. what() quotes the spec and points at the offending character:
///   afg: bad gate spec: expected one of tau, T, floor, norm, got 'tua'
///     afg-img:tua=1
///             ^
class SpecError : public Error {
 public:
  SpecError(std::string spec, std::size_t position, const std::string& expected, const std::string& got)
      : Error(format(spec, position, expected, got)), spec_(std::move(spec)), position_(position) {}
  /// The spec as given.
  const std::string& spec() const noexcept { return spec_; }
  /// 0-based offset of the offending character (== spec().size() when the spec ended too early).
  std::size_t position() const noexcept { return position_; }

 private:
  static std::string format(const std::string& spec, std::size_t pos, const std::string& expected,
                            const std::string& got) {
    std::string msg = "afg: bad gate spec: expected " + expected + ", got " + got + "\n  " + spec + "\n  ";
    msg.append(pos, ' ');
    msg += '^';
    return msg;
  }
  std::string spec_;
  std::size_t position_;
};

namespace detail {

/// The parts of a message, kept by value and stream-formatted only when read as a string: the checks on the
/// per-layer and per-token paths cost a comparison unless they fail.
template <class... Parts>
class Text {
 public:
  explicit Text(const Parts&... parts) : parts_(parts...) {}
  std::string str() const {
    std::ostringstream os;
    os.precision(9);
    std::apply([&os](const auto&... p) { (os << ... << p); }, parts_);
    return os.str();
  }
  operator std::string() const { return str(); }  // NOLINT: a Text is read wherever a message string is
 private:
  std::tuple<Parts...> parts_;
};

/// A message made of its arguments (formatted when read; see Text).
template <class... Args>
Text<std::decay_t<const Args&>...> cat(const Args&... args) {
  return Text<std::decay_t<const Args&>...>(args...);
}

/// Throws ShapeError unless `ok` (the message parts are formatted only then).
template <class Where, class Expected, class Got>
void require_shape(bool ok, const Where& where, const Expected& expected, const Got& got) {
  if (!ok) throw ShapeError(std::string(where), std::string(expected), std::string(got));
}

/// Throws NumericError unless `ok` (the message parts are formatted only then).
template <class Where, class Expected, class Got>
void require_numeric(bool ok, const Where& where, const Expected& expected, const Got& got) {
  if (!ok) throw NumericError(std::string(where), std::string(expected), std::string(got));
}

}  // namespace detail
}  // namespace afg
