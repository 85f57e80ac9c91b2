#include "eval/svg_plot.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <limits>
#include <sstream>

#include "eval/error.hpp"

namespace afg::eval {
namespace {

std::string esc(const std::string& s) {
  std::string o;
  for (char c : s) {
    switch (c) {
      case '<': o += "&lt;"; break;
      case '>': o += "&gt;"; break;
      case '&': o += "&amp;"; break;
      case '"': o += "&quot;"; break;
      default: o += c;
    }
  }
  return o;
}

std::string num(double v) {
  char b[32];
  std::snprintf(b, sizeof b, "%.2f", v);
  return b;
}

std::string tick_label(double v, double step) {
  char b[32];
  if (v == 0) return "0";
  const double a = std::abs(v);
  if (a >= 1e5 || a < 1e-3) std::snprintf(b, sizeof b, "%.0e", v);
  else {
    const int dec = step >= 1 ? 0 : static_cast<int>(std::ceil(-std::log10(step) - 1e-9));
    std::snprintf(b, sizeof b, "%.*f", std::min(dec, 6), v);
  }
  return b;
}

double nice_step(double range, int target) {
  const double raw = range / std::max(1, target);
  const double mag = std::pow(10.0, std::floor(std::log10(raw)));
  const double f = raw / mag;
  return (f < 1.5 ? 1 : f < 3 ? 2 : f < 7 ? 5 : 10) * mag;
}

struct Range {
  double lo = std::numeric_limits<double>::infinity(), hi = -std::numeric_limits<double>::infinity();
  void add(double v) {
    if (std::isfinite(v)) lo = std::min(lo, v), hi = std::max(hi, v);
  }
  bool valid() const { return lo <= hi; }
};

void render_panel(std::ostringstream& o, const Panel& p, double ox, double oy, double w, double h) {
  const double ml = 62, mr = 14, mt = 26, mb = 40;
  const double px0 = ox + ml, px1 = ox + w - mr, py0 = oy + mt, py1 = oy + h - mb;
  Range xr, yr;
  for (const Series& s : p.series) {
    for (double x : s.x) xr.add(x);
    for (std::size_t i = 0; i < s.y.size(); ++i) {
      if (p.log_y && !(s.y[i] > 0)) continue;
      yr.add(s.y[i]);
      if (i < s.band_low.size() && (!p.log_y || s.band_low[i] > 0)) yr.add(s.band_low[i]);
      if (i < s.band_high.size()) yr.add(s.band_high[i]);
    }
  }
  if (p.shade) xr.add(p.shade->first), xr.add(p.shade->second);
  if (!xr.valid()) xr.lo = 0, xr.hi = 1;
  if (xr.hi == xr.lo) xr.hi = xr.lo + 1;
  if (p.y_range) yr.lo = p.y_range->first, yr.hi = p.y_range->second;
  if (!yr.valid()) yr.lo = p.log_y ? 0.1 : 0, yr.hi = p.log_y ? 1 : 1;
  if (p.log_y) {
    yr.lo = std::pow(10.0, std::floor(std::log10(yr.lo)));
    yr.hi = std::pow(10.0, std::ceil(std::log10(yr.hi)));
    if (yr.hi <= yr.lo) yr.hi = yr.lo * 10;
  } else if (!p.y_range) {
    if (yr.hi == yr.lo) yr.lo -= 0.5, yr.hi += 0.5;
    const double st = nice_step(yr.hi - yr.lo, 5);
    yr.lo = std::floor(yr.lo / st) * st;
    yr.hi = std::ceil(yr.hi / st) * st;
  }
  auto X = [&](double x) { return px0 + (x - xr.lo) / (xr.hi - xr.lo) * (px1 - px0); };
  auto Y = [&](double y) {
    const double t = p.log_y ? (std::log10(y) - std::log10(yr.lo)) / (std::log10(yr.hi) - std::log10(yr.lo))
                             : (y - yr.lo) / (yr.hi - yr.lo);
    return py1 - t * (py1 - py0);
  };
  o << "<g>\n<rect x='" << num(px0) << "' y='" << num(py0) << "' width='" << num(px1 - px0) << "' height='" << num(py1 - py0)
    << "' fill='white' stroke='#444' stroke-width='1'/>\n";
  if (p.shade) {
    const double a = X(std::max(xr.lo, p.shade->first)), b = X(std::min(xr.hi, p.shade->second));
    o << "<rect x='" << num(a) << "' y='" << num(py0) << "' width='" << num(std::max(0.0, b - a)) << "' height='"
      << num(py1 - py0) << "' fill='#000' fill-opacity='0.08'/>\n";
    if (!p.shade_label.empty())
      o << "<text x='" << num(0.5 * (a + b)) << "' y='" << num(py1 - 6) << "' font-size='10' text-anchor='middle' fill='#555'>"
        << esc(p.shade_label) << "</text>\n";
  }
  // x ticks
  const double xs = nice_step(xr.hi - xr.lo, 8);
  for (double t = std::ceil(xr.lo / xs) * xs; t <= xr.hi + 1e-9 * xs; t += xs) {
    const double x = X(t);
    o << "<line x1='" << num(x) << "' y1='" << num(py0) << "' x2='" << num(x) << "' y2='" << num(py1)
      << "' stroke='#ddd' stroke-width='0.6'/><line x1='" << num(x) << "' y1='" << num(py1) << "' x2='" << num(x) << "' y2='"
      << num(py1 + 4) << "' stroke='#444'/><text x='" << num(x) << "' y='" << num(py1 + 15)
      << "' font-size='10' text-anchor='middle'>" << tick_label(t, xs) << "</text>\n";
  }
  // y ticks
  std::vector<std::pair<double, std::string>> yt;
  if (p.log_y) {
    for (double t = yr.lo; t <= yr.hi * 1.0001; t *= 10) {
      char b[32];
      std::snprintf(b, sizeof b, "%g", t);
      yt.emplace_back(t, b);
    }
  } else {
    const double ys = nice_step(yr.hi - yr.lo, 5);
    for (double t = std::ceil(yr.lo / ys - 1e-9) * ys; t <= yr.hi + 1e-9 * ys; t += ys) yt.emplace_back(t, tick_label(t, ys));
  }
  for (const auto& [t, label] : yt) {
    const double y = Y(t);
    o << "<line x1='" << num(px0) << "' y1='" << num(y) << "' x2='" << num(px1) << "' y2='" << num(y)
      << "' stroke='#ddd' stroke-width='0.6'/><line x1='" << num(px0 - 4) << "' y1='" << num(y) << "' x2='" << num(px0)
      << "' y2='" << num(y) << "' stroke='#444'/><text x='" << num(px0 - 6) << "' y='" << num(y + 3.5)
      << "' font-size='10' text-anchor='end'>" << esc(label) << "</text>\n";
  }
  o << "<clipPath id='c" << static_cast<long>(ox) << "_" << static_cast<long>(oy) << "'><rect x='" << num(px0) << "' y='"
    << num(py0) << "' width='" << num(px1 - px0) << "' height='" << num(py1 - py0) << "'/></clipPath>\n";
  o << "<g clip-path='url(#c" << static_cast<long>(ox) << "_" << static_cast<long>(oy) << ")'>\n";
  auto ok = [&](double v) { return std::isfinite(v) && (!p.log_y || v > 0); };
  for (const Series& s : p.series) {
    const std::size_t n = std::min(s.x.size(), s.y.size());
    if (s.band_low.size() >= n && s.band_high.size() >= n && n > 0) {
      std::string pts;
      for (std::size_t i = 0; i < n; ++i)
        if (std::isfinite(s.x[i]) && ok(s.band_high[i])) pts += num(X(s.x[i])) + "," + num(Y(s.band_high[i])) + " ";
      for (std::size_t i = n; i-- > 0;)
        if (std::isfinite(s.x[i]) && ok(s.band_low[i])) pts += num(X(s.x[i])) + "," + num(Y(s.band_low[i])) + " ";
      o << "<polygon points='" << pts << "' fill='" << s.color << "' fill-opacity='0.15' stroke='none'/>\n";
    }
    std::string d;
    bool pen = false;
    for (std::size_t i = 0; i < n; ++i) {
      if (!std::isfinite(s.x[i]) || !ok(s.y[i])) {
        pen = false;
        continue;
      }
      d += pen ? 'L' : 'M';
      d += num(X(s.x[i]));
      d += ' ';
      d += num(Y(s.y[i]));
      d += ' ';
      pen = true;
    }
    if (n == 1 && pen) d += "l0.01 0 ";
    o << "<path d='" << d << "' fill='none' stroke='" << s.color << "' stroke-width='" << num(s.width)
      << "' stroke-linejoin='round'" << (s.dashed ? " stroke-dasharray='5,3'" : "") << "/>\n";
  }
  o << "</g>\n";
  // titles and labels
  o << "<text x='" << num(px0) << "' y='" << num(oy + 17) << "' font-size='12' font-weight='bold'>" << esc(p.title) << "</text>\n";
  o << "<text x='" << num(0.5 * (px0 + px1)) << "' y='" << num(oy + h - 6) << "' font-size='11' text-anchor='middle'>"
    << esc(p.x_label) << "</text>\n";
  o << "<text transform='translate(" << num(ox + 14) << "," << num(0.5 * (py0 + py1)) << ") rotate(-90)' font-size='11' text-anchor='middle'>"
    << esc(p.y_label) << "</text>\n";
  // legend (top right, inside)
  std::size_t shown = 0;
  for (const Series& s : p.series) shown += s.label.empty() ? 0 : 1;
  if (shown) {
    std::size_t longest = 0;
    for (const Series& s : p.series) longest = std::max(longest, s.label.size());
    const double lw = 34 + 6.2 * static_cast<double>(longest), lh = 6 + 14 * static_cast<double>(shown);
    const double lx = px1 - lw - 6, ly = py0 + 6;
    o << "<rect x='" << num(lx) << "' y='" << num(ly) << "' width='" << num(lw) << "' height='" << num(lh)
      << "' fill='white' fill-opacity='0.85' stroke='#bbb'/>\n";
    std::size_t k = 0;
    for (const Series& s : p.series) {
      if (s.label.empty()) continue;
      const double y = ly + 12 + 14 * static_cast<double>(k++);
      o << "<line x1='" << num(lx + 5) << "' y1='" << num(y - 3.5) << "' x2='" << num(lx + 25) << "' y2='" << num(y - 3.5)
        << "' stroke='" << s.color << "' stroke-width='2'" << (s.dashed ? " stroke-dasharray='5,3'" : "") << "/>"
        << "<text x='" << num(lx + 29) << "' y='" << num(y) << "' font-size='10'>" << esc(s.label) << "</text>\n";
    }
  }
  o << "</g>\n";
}

Series make_series(std::string label, std::string color, std::vector<double> x, std::vector<double> y,
                   bool dashed = false, double width = 1.6) {
  Series s;
  s.label = std::move(label);
  s.color = std::move(color);
  s.x = std::move(x);
  s.y = std::move(y);
  s.dashed = dashed;
  s.width = width;
  return s;
}

std::vector<double> iota_x(std::size_t n, double start = 0) {
  std::vector<double> x(n);
  for (std::size_t i = 0; i < n; ++i) x[i] = start + static_cast<double>(i);
  return x;
}

}  // namespace

std::string render_svg(const std::vector<Panel>& panels, const FigureLayout& layout) {
  const int cols = std::max(1, layout.columns);
  const int rows = static_cast<int>((panels.size() + cols - 1) / cols);
  const int top = layout.title.empty() ? 0 : 28;
  const int W = cols * layout.panel_width, H = top + std::max(1, rows) * layout.panel_height;
  std::ostringstream o;
  o << "<?xml version='1.0' encoding='UTF-8'?>\n<svg xmlns='http://www.w3.org/2000/svg' width='" << W << "' height='" << H
    << "' viewBox='0 0 " << W << " " << H << "' font-family='Helvetica, Arial, sans-serif'>\n<rect width='100%' height='100%' fill='white'/>\n";
  if (!layout.title.empty())
    o << "<text x='" << W / 2 << "' y='19' font-size='14' font-weight='bold' text-anchor='middle'>" << esc(layout.title) << "</text>\n";
  for (std::size_t i = 0; i < panels.size(); ++i) {
    const int c = static_cast<int>(i) % cols, r = static_cast<int>(i) / cols;
    render_panel(o, panels[i], c * layout.panel_width, top + r * layout.panel_height, layout.panel_width, layout.panel_height);
  }
  o << "</svg>\n";
  return o.str();
}

void write_text_file(const std::string& path, const std::string& text) {
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  if (!out) throw IoError("cannot open '" + path + "' for writing");
  out << text;
  out.flush();
  if (!out) throw IoError("could not write '" + path + "' completely (disk full or not writable?)");
}

std::string rule_color(const std::string& rule, std::size_t index) {
  std::string r;
  for (char c : rule) r += static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  const auto name = r.substr(0, r.find_first_of(":(,"));
  if (name == "ttt3r") return "#d62728";
  if (name == "afg-img" || name == "img") return "#1f77b4";
  if (name == "afg-pose" || name == "pose") return "#2ca02c";
  static const char* kTab10[] = {"#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#bcbd22", "#7f7f7f"};
  return kTab10[index % 7];
}

std::string gates_svg(const GateTrace& t, std::optional<std::pair<double, double>> shade) {
  Panel gates;
  gates.title = "Gates: frame gate α_t and mean token gate β̄_t" + (t.rule.empty() ? std::string() : " — " + t.rule);
  gates.x_label = "frame";
  gates.y_label = "gate value";
  gates.y_range = std::make_pair(0.0, 1.0);
  gates.shade = shade;
  // x of point i: the middle frame of its bin
  auto frame_x = [&t](std::size_t n) {
    std::vector<double> x = iota_x(n);
    for (double& v : x) v = v * t.frames_per_point + 0.5 * (t.frames_per_point - 1);
    return x;
  };
  if (t.frames_per_point > 1) gates.title += " (means of " + std::to_string(std::lround(t.frames_per_point)) + " frames)";
  Series a = make_series("α_t (frame gate)", "#2ca02c", frame_x(t.alpha.size()), t.alpha);
  Series b = make_series("β̄_t (mean token gate)", "#7f7f7f", frame_x(t.beta_mean.size()), t.beta_mean);
  if (t.beta_std.size() == t.beta_mean.size()) {
    for (std::size_t i = 0; i < t.beta_mean.size(); ++i) {
      b.band_low.push_back(t.beta_mean[i] - t.beta_std[i]);
      b.band_high.push_back(t.beta_mean[i] + t.beta_std[i]);
    }
  }
  gates.series = {b, a};
  Panel upd;
  upd.title = "State update ‖ΔS_t‖";
  upd.x_label = "frame";
  upd.y_label = "‖ΔS_t‖ (log)";
  upd.log_y = true;
  upd.shade = shade;
  upd.series = {make_series("‖ΔS_t‖", "#d62728", frame_x(t.update_norm.size()), t.update_norm)};
  FigureLayout l;
  l.columns = 1;
  l.panel_width = 760;
  l.panel_height = 250;
  return render_svg({gates, upd}, l);
}

std::string probe_svg(const std::vector<ProbeCurve>& curves, std::pair<double, double> seg, const std::string& title) {
  Panel a, b, c, d;
  a.title = "(a) gates: α_t (solid), β̄_t (dashed)";
  a.y_label = "gate value";
  a.y_range = std::make_pair(0.0, 1.0);
  b.title = "(b) state update ‖ΔS_t‖";
  b.y_label = "‖ΔS_t‖ (log)";
  b.log_y = true;
  c.title = "(c) drift inside the injection ‖x̂_t − x̂_start‖";
  c.y_label = "drift";
  d.title = "(d) cumulative ATE RMSE (Sim(3)-aligned)";
  d.y_label = "ATE RMSE";
  for (Panel* p : {&a, &b, &c, &d}) {
    p->x_label = "frame";
    p->shade = seg;
    p->shade_label = "injected";
  }
  for (std::size_t i = 0; i < curves.size(); ++i) {
    const ProbeCurve& k = curves[i];
    const std::string col = rule_color(k.rule, i);
    bool has_alpha = false;
    for (double v : k.alpha) has_alpha = has_alpha || (std::isfinite(v) && v != 1.0);
    if (has_alpha) a.series.push_back(make_series("α " + k.rule, col, iota_x(k.alpha.size()), k.alpha));
    a.series.push_back(make_series("β̄ " + k.rule, col, iota_x(k.beta_mean.size()), k.beta_mean, true, 1.2));
    b.series.push_back(make_series(k.rule, col, iota_x(k.update_norm.size()), k.update_norm));
    c.series.push_back(make_series(k.rule, col, iota_x(k.drift.size(), seg.first), k.drift));
    if (!k.cumulative_ate.empty()) d.series.push_back(make_series(k.rule, col, iota_x(k.cumulative_ate.size()), k.cumulative_ate));
  }
  if (d.series.empty()) d.title += " — no ground truth";
  FigureLayout l;
  l.columns = 2;
  l.panel_width = 560;
  l.panel_height = 300;
  l.title = title;
  return render_svg({a, b, c, d}, l);
}

}  // namespace afg::eval
