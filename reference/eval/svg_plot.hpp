// Dependency-free SVG line plots: panels of series with axes, ticks (1-2-5 steps, or decades on a log axis),
// axis labels, a legend and an optional shaded x-range; plus the two figures the runner writes.
//   gates.svg: (top) α_t and β̄_t ∈ [0, 1] over frames, β̄ ± std as a band; (bottom) ‖ΔS_t‖ over frames (log).
//   probe.svg: the redundancy-injection probe (AFG paper, appendix A), injected segment shaded, one colour per rule:
//     (a) α_t (solid) and β̄_t (dashed); (b) ‖ΔS_t‖ (log); (c) drift ‖x̂_t − x̂_start‖ inside the segment;
//     (d) cumulative ATE RMSE (Sim(3)-aligned).
// Non-finite values (and values ≤ 0 on a log axis) break a line instead of being drawn.
#pragma once

#include <optional>
#include <string>
#include <utility>
#include <vector>

namespace afg::eval {

struct Series {
  std::string label;
  std::string color = "#1f77b4";
  std::vector<double> x, y;  // equal lengths
  bool dashed = false;
  double width = 1.6;
  std::vector<double> band_low, band_high;  // optional shaded band (same length as x)
};

struct Panel {
  std::string title, x_label, y_label;
  bool log_y = false;
  std::optional<std::pair<double, double>> y_range;  // fixed range (else from the data)
  std::optional<std::pair<double, double>> shade;    // x-range drawn in grey
  std::string shade_label;
  std::vector<Series> series;
};

struct FigureLayout {
  int columns = 1;
  int panel_width = 640, panel_height = 260;
  std::string title;
};

std::string render_svg(const std::vector<Panel>& panels, const FigureLayout& layout);
// Throws IoError when the file cannot be written completely.
void write_text_file(const std::string& path, const std::string& text);

// The paper's colours: ttt3r red, afg-img blue, afg-pose green; other rules cycle through the tab10 palette.
std::string rule_color(const std::string& rule, std::size_t index);

struct GateTrace {
  std::string rule;
  std::vector<double> alpha, beta_mean, beta_std, update_norm;  // per point (beta_std may be empty)
  double frames_per_point = 1;  // point i covers frames [i·f, (i+1)·f) (bin means of long runs)
};
std::string gates_svg(const GateTrace& trace, std::optional<std::pair<double, double>> shade = std::nullopt);

struct ProbeCurve {
  std::string rule;
  std::vector<double> alpha, beta_mean, update_norm;  // per frame
  std::vector<double> drift;                          // per frame of the injected segment (from its first frame)
  std::vector<double> cumulative_ate;                 // per frame (may be empty: no ground truth)
};
// segment = [first, last] frame of the injection.
std::string probe_svg(const std::vector<ProbeCurve>& curves, std::pair<double, double> segment,
                      const std::string& title = "Redundancy-injection probe");

}  // namespace afg::eval
