// Tests of afg/config.hpp: the message format of every afg error, and the lazy message parts of the checks
// (a check that passes formats nothing: the per-layer and per-token checks cost a comparison).
#include <doctest/doctest.h>

#include <afg/config.hpp>

#include <ostream>
#include <string>

namespace {

/// Counts how often it is formatted.
struct Counted {
  int* formatted;
};
std::ostream& operator<<(std::ostream& os, const Counted& c) {
  ++*c.formatted;
  return os << "counted";
}

}  // namespace

TEST_CASE("errors read 'afg: <where>: expected <what>, got <what came>'") {
  const afg::ShapeError e("state S", "a 4 x 3 matrix", "a 4 x 2 matrix");
  CHECK(std::string(e.what()) == "afg: state S: expected a 4 x 3 matrix, got a 4 x 2 matrix");
  CHECK(std::string(afg::detail::cat("x = ", 3, ", y = ", 0.5, ", c = ", 'q')) == "x = 3, y = 0.5, c = q");
  CHECK(afg::detail::cat(1.0 / 3.0).str() == "0.333333333");  // nine significant digits
}

TEST_CASE("a check that passes formats nothing; a check that fails formats its message once and throws") {
  int n = 0;
  afg::detail::require_shape(true, "where", afg::detail::cat("expected ", Counted{&n}), afg::detail::cat(Counted{&n}));
  afg::detail::require_numeric(true, afg::detail::cat(Counted{&n}), "finite values", "NaN");
  CHECK(n == 0);
  try {
    afg::detail::require_shape(false, "where", afg::detail::cat("expected ", Counted{&n}), "got");
    FAIL("require_shape(false, ...) did not throw");
  } catch (const afg::ShapeError& e) {
    CHECK(std::string(e.what()) == "afg: where: expected expected counted, got got");
  }
  CHECK(n == 1);
  CHECK_THROWS_AS(afg::detail::require_numeric(false, "gate G", "values in [0, 1]", afg::detail::cat(1.5)),
                  afg::NumericError);
}
