#include "eval/svg_plot.hpp"

#include <doctest/doctest.h>

#include <cmath>
#include <limits>

#include "test_util.hpp"

using namespace afg::eval;

namespace {
std::size_t count(const std::string& s, const std::string& what) {
  std::size_t n = 0;
  for (auto p = s.find(what); p != std::string::npos; p = s.find(what, p + 1)) ++n;
  return n;
}
}  // namespace

TEST_SUITE("svg_plot") {

TEST_CASE("gates.svg has two panels, both series, a legend and no NaN text") {
  GateTrace t;
  t.rule = "afg-pose";
  for (int i = 0; i < 60; ++i) {
    t.alpha.push_back(i < 40 ? 0.6 + 0.3 * std::sin(i * 0.3) : 0.05);
    t.beta_mean.push_back(0.35);
    t.beta_std.push_back(0.02);
    t.update_norm.push_back(i == 0 ? 0.0 : 1.0 / (1 + i));  // 0 on a log axis: dropped
  }
  t.alpha[5] = std::numeric_limits<double>::quiet_NaN();
  const std::string svg = gates_svg(t, std::make_pair(40.0, 59.0));
  CHECK(svg.rfind("<?xml", 0) == 0);
  CHECK(count(svg, "<svg") == 1);
  CHECK(count(svg, "</svg>") == 1);
  CHECK(count(svg, "<path d='M") == 3);
  CHECK(svg.find("α_t (frame gate)") != std::string::npos);
  CHECK(svg.find("nan") == std::string::npos);
  CHECK(svg.find("inf") == std::string::npos);
  CHECK(count(svg, "fill-opacity='0.08'") == 2);  // shaded segment in both panels
  CHECK(svg.find(">0.01<") != std::string::npos);  // decade ticks on the log axis (data 0.0164 .. 0.5)
  CHECK(svg.find(">0.1<") != std::string::npos);
  afg::eval::test::TempDir dir;
  write_text_file(dir.file("gates.svg"), svg);
  CHECK(afg::eval::test::read_bytes(dir.file("gates.svg")).size() == svg.size());
}

TEST_CASE("probe.svg: four panels, one colour per rule") {
  std::vector<ProbeCurve> c(3);
  c[0].rule = "ttt3r";
  c[1].rule = "afg-img";
  c[2].rule = "afg-pose";
  for (auto& k : c) {
    for (int i = 0; i < 30; ++i) {
      k.alpha.push_back(k.rule == "ttt3r" ? 1.0 : (i < 20 ? 0.8 : 0.1));
      k.beta_mean.push_back(0.35);
      k.update_norm.push_back(0.3);
      k.cumulative_ate.push_back(0.01 * i);
    }
    for (int i = 0; i < 10; ++i) k.drift.push_back(0.001 * i);
  }
  const std::string svg = probe_svg(c, {20, 29});
  CHECK(count(svg, "<clipPath") == 4);
  CHECK(svg.find("#d62728") != std::string::npos);
  CHECK(svg.find("#1f77b4") != std::string::npos);
  CHECK(svg.find("#2ca02c") != std::string::npos);
  CHECK(svg.find("α ttt3r") == std::string::npos);  // ttt3r has no frame gate (α ≡ 1)
  CHECK(svg.find("α afg-pose") != std::string::npos);
  CHECK(count(svg, "injected") == 4);
  CHECK(rule_color("custom", 0) != rule_color("custom", 1));
}

TEST_CASE("labels are escaped") {
  Panel p;
  p.title = "a<b & c>d";
  const std::string svg = render_svg({p}, FigureLayout{});
  CHECK(svg.find("a&lt;b &amp; c&gt;d") != std::string::npos);
}

}  // TEST_SUITE
