// A check shared by the spec tests (spec_test.cpp, registry_test.cpp): how a bad spec is refused.
#pragma once

#include <doctest/doctest.h>

#include <string>

#include <afg/afg.hpp>

namespace afg_test {

/// make_rule<float>(spec) throws SpecError at `pos`: the message names what was expected and quotes the spec with a
/// caret under that character.
inline void check_spec_error(const std::string& spec, std::size_t pos) {
  CAPTURE(spec);
  try {
    afg::make_rule<float>(spec);
    FAIL("no throw");
  } catch (const afg::SpecError& e) {
    CHECK(e.position() == pos);
    CHECK(e.spec() == spec);
    const std::string msg = e.what();
    CHECK(msg.rfind("afg: bad gate spec: expected ", 0) == 0);
    CHECK(msg.find(std::string("\n  ") + spec + "\n  " + std::string(pos, ' ') + "^") != std::string::npos);
  }
}

}  // namespace afg_test
