// Tests of afg/gate/spec.hpp: every named rule parses, canonical round trips, defaults, and bad specs pointing at
// the offending character.
#include <doctest/doctest.h>

#include "../common.hpp"
#include "spec_errors.hpp"

TEST_CASE("canonical round trips: make_rule(spec).spec() is canonical and stable") {
  const std::pair<const char*, const char*> cases[] = {
      {"cut3r", "cut3r"},
      {"ttt3r", "ttt3r"},
      {"ttsa3r", "ttsa3r"},
      {"memix", "memix"},
      {"ttt3r+memix", "ttt3r+memix"},
      {"memix:patches=26,k=24", "memix:patches=26,k=24"},
      {"ttt3r+memix:patches=26,k=24", "ttt3r+memix:patches=26,k=24"},
      {"cut3r+memix:k=3", "memix:k=3"},
      {"afg-img", "afg-img"},
      {"afg-pose", "afg-pose"},
      {"afg-pose:tau=1.25", "afg-pose:tau=1.25"},
      {"afg-pose:tau=1", "afg-pose"},
      {"afg-img:tau=0.2,T=0.1,norm=l2,floor=0.15", "afg-img:tau=0.2,T=0.1,floor=0.15,norm=l2"},
      {"afg-img:norm=raw", "afg-img"},
      {"afg-pose:tau=0.05,T=0.02", "afg-pose:tau=0.05,T=0.02"},
      {"fixed:0.3", "fixed:0.3"},
      {"fixed:0.30", "fixed:0.3"},
      {"fixed:1e-1", "fixed:0.1"},
      {"alpha-only:pose", "alpha-only:pose"},
      {"alpha-only:img:tau=0.5", "alpha-only:img:tau=0.5"},
      {"alpha-only:and(img,pose)", "alpha-only:and(img,pose)"},
      {"or(img,pose)", "or(img,pose)"},
      {"and(img,pose)", "and(img,pose)"},
      {"and(img:tau=0.5,pose:tau=0.5)", "and(img,pose)"},
      {"and(img:tau=1,pose)", "and(img:tau=1,pose)"},
      {"weighted(img,pose)", "weighted(img,pose)"},
      {"weighted(img:w=2,pose:w=1)", "weighted(img:w=2,pose:w=1)"},
      {"weighted(img:tau=0.5,w=2,pose:w=1)", "weighted(img:tau=0.5,w=2,pose:w=1)"},
      {"weighted(fixed:0.3,w=2,img:w=1)", "weighted(fixed:0.3,w=2,img:w=1)"},
      {"img:tau=0.5,T=0.5,norm=l2", nullptr},  // a gate, not a rule
      {"or(img,and(pose,img:T=2),fixed:0.5)", "or(img,and(pose,img:T=2),fixed:0.5)"},
      {"and(or(img,pose),pose:norm=relative)", "and(or(img,pose),pose:norm=relative)"},
      {"afg-pose+memix", "afg-pose+memix"},
      {"ttsa3r+memix:patches=4", "ttsa3r+memix:patches=4"},
  };
  for (const auto& c : cases) {
    const auto& in = c.first;  // not a structured binding: Clang 14 cannot capture those in CAPTURE's lambda
    const auto& canon = c.second;
    CAPTURE(in);
    if (!canon) {
      CHECK_THROWS_AS(afg::make_rule<float>(in), afg::SpecError);
      continue;
    }
    const auto r = afg::make_rule<float>(in);
    CHECK(r.spec() == canon);
    CHECK(afg::make_rule<double>(canon).spec() == canon);
  }
}

TEST_CASE("boundaries parse: fixed:0, fixed:1, floor=0, floor=1, patches=1, k=1, a tiny T") {
  CHECK(afg::parse_spec("fixed:1").frame.number("c") == 1.0);
  CHECK(afg::parse_spec("fixed:0").frame.number("c") == 0.0);
  CHECK(afg::parse_spec("afg-img:floor=1").frame.number("floor") == 1.0);
  CHECK(afg::parse_spec("afg-img:floor=0").frame.number("floor") == 0.0);
  CHECK(afg::parse_spec("afg-img:T=1e-9").frame.number("T") == 1e-9);
  const auto m = afg::parse_spec("memix:patches=1,k=1");
  CHECK(m.memix_params.patches == 1);
  CHECK(m.memix_params.k == 1);
  CHECK(afg::make_rule<float>("fixed:1").spec() == "fixed:1");
  CHECK(afg::make_rule<float>("fixed:0").spec() == "fixed:0");
  CHECK(afg::make_rule<float>("afg-img:floor=1").spec() == "afg-img:floor=1");
}

TEST_CASE("defaults: τ = 1, τ = 0.5 inside and(...), T = 1, floor 0, raw; P_m = 768, k = 708") {
  const auto a = afg::parse_spec("and(img,pose)");
  REQUIRE(a.frame.members.size() == 2);
  CHECK(a.frame.members[0].number("tau") == 0.5);
  CHECK(a.frame.members[1].number("tau") == 0.5);
  CHECK(a.name == "and");
  const auto o = afg::parse_spec("or(img,and(pose,img))");
  CHECK(o.frame.members[0].number("tau") == 1.0);
  CHECK(o.frame.members[1].members[0].number("tau") == 0.5);
  const auto p = afg::parse_spec("afg-pose");
  CHECK(p.frame.number("tau") == 1.0);
  CHECK(p.frame.number("T") == 1.0);
  CHECK(p.frame.number("floor") == 0.0);
  CHECK(p.frame.word("norm") == "raw");
  const auto m = afg::parse_spec("ttt3r+memix");
  CHECK(m.memix);
  CHECK(m.memix_params.patches == 768);
  CHECK(m.memix_params.k == 708);
  CHECK(afg::parse_spec("alpha-only:img").frame.name == "img");
  CHECK(afg::parse_spec("memix").frame.name.empty());
}

TEST_CASE("bad specs: SpecError quotes the spec and points at the offending character") {
  const std::pair<const char*, std::size_t> cases[] = {
      {"", 0},
      {"ttt4r", 0},
      {"afg-img:tua=1", 8},
      {"afg-img:tau=", 12},
      {"afg-img:tau=x", 12},
      {"afg-img:tau=1,tau=2", 14},
      {"afg-img:T=0", 10},
      {"afg-img:T=-1", 10},
      {"afg-img:floor=1.5", 14},
      {"afg-img:norm=l3", 13},
      {"afg-img:", 8},
      {"afg-img:tau=1,", 13},
      {"fixed", 5},
      {"fixed:", 6},
      {"fixed:1.5", 6},
      {"fixed:1.000001", 6},  // just outside [0, 1]
      {"fixed:-0.000001", 6},
      {"afg-img:floor=1.000001", 14},
      {"afg-img:floor=-0.01", 14},
      {"afg-img:T=0", 10},
      {"afg-img:T=-1", 10},
      {"memix:patches=0", 14},
      {"fixed:nan", 6},
      {"cut3r:tau=1", 5},
      {"ttt3r+", 6},
      {"ttt3r+memx", 6},
      {"memix+memix", 6},
      {"memix:k=2.5", 8},
      {"memix:k=0", 8},
      {"memix:q=1", 6},
      {"and(img)", 7},
      {"and(img,", 8},
      {"and(img,pose", 12},
      {"and(img pose)", 7},
      {"and(img,pose))", 13},
      {"or(img,cam)", 7},
      {"or(img:w=2,pose)", 7},
      {"weighted(img:w=1,pose)", 17},
      {"weighted(img:w=0,pose:w=1)", 15},
      {"weighted(img:w=1,w=2,pose:w=1)", 17},
      {"alpha-only", 10},
      {"alpha-only:ttt3r", 11},
      {" ttt3r", 0},
      {"ttt3r ", 5},
      {"afg-img:tau=1.0+", 16},
  };
  for (const auto& c : cases) afg_test::check_spec_error(c.first, c.second);
}

TEST_CASE("the error message names what was expected and what came") {
  try {
    afg::make_rule<float>("afg-img:tua=1");
    FAIL("no throw");
  } catch (const afg::SpecError& e) {
    CHECK(std::string(e.what()) ==
          "afg: bad gate spec: expected one of tau, T, floor, norm, got 'tua'\n  afg-img:tua=1\n          ^");
  }
  try {
    afg::make_rule<float>("memix:k=0");
    FAIL("no throw");
  } catch (const afg::SpecError& e) {
    CHECK(std::string(e.what()).find("expected an integer k >= 1, got 0") != std::string::npos);
  }
  // SpecError is an afg::Error is a std::invalid_argument
  CHECK_THROWS_AS(afg::make_rule<float>("x"), afg::Error);
  CHECK_THROWS_AS(afg::make_rule<float>("x"), std::invalid_argument);
}
