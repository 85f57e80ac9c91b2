#include "cli/run_view.hpp"

#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>

#include "cli/view_page.hpp"
#include "eval/ply.hpp"
#include "eval/svg_plot.hpp"
#include "eval/trajectory.hpp"

namespace afg::cli {
namespace {

namespace ev = afg::eval;
namespace fs = std::filesystem;

std::string slurp(const fs::path& path, const std::string& what) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw ViewError("cannot read " + what + " '" + path.string() + "'");
  std::ostringstream s;
  s << in.rdbuf();
  return s.str();
}

// A file the page needs: its path, or a ViewError naming it.
fs::path required(const fs::path& dir, const std::string& name) {
  const fs::path p = dir / name;
  if (!fs::is_regular_file(p))
    throw ViewError("'" + dir.string() + "' has no " + name + " (expected the output folder of `afg run`)");
  return p;
}

std::string base64(const void* data, std::size_t bytes) {
  static const char* k = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
  const auto* p = static_cast<const unsigned char*>(data);
  std::string out;
  out.reserve((bytes + 2) / 3 * 4);
  for (std::size_t i = 0; i < bytes; i += 3) {
    const std::uint32_t v = std::uint32_t(p[i]) << 16 | (i + 1 < bytes ? std::uint32_t(p[i + 1]) << 8 : 0) |
                            (i + 2 < bytes ? std::uint32_t(p[i + 2]) : 0);
    out += k[v >> 18 & 63];
    out += k[v >> 12 & 63];
    out += i + 1 < bytes ? k[v >> 6 & 63] : '=';
    out += i + 2 < bytes ? k[v & 63] : '=';
  }
  return out;
}

// float32 little-endian (every platform this builds on) as base64.
std::string f32_base64(const std::vector<float>& v) { return base64(v.data(), v.size() * sizeof(float)); }

struct GateRows {
  std::vector<float> alpha, beta, beta_std;
};

// gates.csv: frame,timestamp,alpha,beta_mean,beta_std,update_norm,bypass
GateRows read_gates(const fs::path& path) {
  std::ifstream in(path);
  if (!in) throw ViewError("cannot read '" + path.string() + "'");
  GateRows g;
  std::string line;
  std::size_t no = 0;
  while (std::getline(in, line)) {
    ++no;
    if (line.empty() || !(std::isdigit(static_cast<unsigned char>(line[0])))) continue;  // the header
    std::vector<double> f;
    std::stringstream s(line);
    std::string cell;
    while (std::getline(s, cell, ',')) {
      char* end = nullptr;
      const double v = std::strtod(cell.c_str(), &end);
      if (end == cell.c_str() || *end != '\0')
        throw ViewError(path.string() + ":" + std::to_string(no) + ": expected a number, got '" + cell + "'");
      f.push_back(v);
    }
    if (f.size() != 7)
      throw ViewError(path.string() + ":" + std::to_string(no) +
                      ": expected 7 fields (frame,timestamp,alpha,beta_mean,beta_std,update_norm,bypass), got " +
                      std::to_string(f.size()));
    g.alpha.push_back(float(f[2])), g.beta.push_back(float(f[3])), g.beta_std.push_back(float(f[4]));
  }
  return g;
}

// focal.txt: "frame focal_px" per frame.
std::vector<float> read_focal(const fs::path& path) {
  std::ifstream in(path);
  if (!in) throw ViewError("cannot read '" + path.string() + "'");
  std::vector<float> focal;
  std::string line;
  std::size_t no = 0;
  while (std::getline(in, line)) {
    ++no;
    if (line.empty() || line[0] == '#') continue;
    std::istringstream s(line);
    double frame = 0, f = 0;
    if (!(s >> frame >> f))
      throw ViewError(path.string() + ":" + std::to_string(no) + ": expected 'frame focal_px', got '" + line + "'");
    focal.push_back(float(f));
  }
  return focal;
}

void json_escape_script(std::string& s) {  // inside <script>: "</" would end the element
  for (std::size_t i = s.find("</"); i != std::string::npos; i = s.find("</", i + 3)) s.replace(i, 2, "<\\/");
}

// The template with three.js and the data in place of its two markers (found in the template, never in what fills
// them).
std::string fill_page(std::string_view t, const std::string& js, const std::string& data) {
  const std::string_view k_js = "/*AFG_THREE_JS*/", k_data = "/*AFG_DATA*/";
  const std::size_t a = t.find(k_js), b = t.find(k_data);
  if (a == std::string_view::npos || b == std::string_view::npos || b < a)
    throw ViewError("the page template lacks its markers");  // a build fault
  std::string page;
  page.reserve(t.size() + js.size() + data.size());
  page.append(t.substr(0, a)).append(js).append(t.substr(a + k_js.size(), b - a - k_js.size())).append(data);
  page.append(t.substr(b + k_data.size()));
  return page;
}

}  // namespace

std::vector<std::size_t> decimate(std::size_t n, std::size_t cap) {
  const std::size_t m = cap == 0 ? n : std::min(n, cap);
  std::vector<std::size_t> idx(m);
  if (m == 0) return idx;
  const std::size_t q = n / m, r = n % m;  // floor(k·n/m) = k·q + floor(k·r/m), with k·r < m² (no overflow of k·n)
  for (std::size_t k = 0; k < m; ++k) idx[k] = k * q + k * r / m;
  return idx;
}

std::string run_view_html(const std::string& run_dir, const ViewOptions& opt) {
  const fs::path dir(run_dir);
  if (!fs::is_directory(dir)) throw ViewError("run folder '" + run_dir + "' does not exist");

  nlohmann::json summary;
  {
    const fs::path p = required(dir, "summary.json");
    try {
      summary = nlohmann::json::parse(slurp(p, "summary.json"));
    } catch (const nlohmann::json::exception& e) {
      throw ViewError(p.string() + ": not valid JSON (" + e.what() + ")");
    }
    if (!summary.is_object()) throw ViewError(p.string() + ": expected a JSON object");
  }
  auto text = [&](const char* key) {
    return summary.contains(key) && summary[key].is_string() ? summary[key].get<std::string>() : std::string();
  };
  int width = 0, height = 0;
  if (summary.contains("image_size") && summary["image_size"].is_array() && summary["image_size"].size() == 2 &&
      summary["image_size"][0].is_number() && summary["image_size"][1].is_number())
    width = summary["image_size"][0].get<int>(), height = summary["image_size"][1].get<int>();

  ev::Trajectory est;
  const fs::path traj_path = required(dir, "trajectory.txt");
  try {
    est = ev::read_tum(traj_path.string());
  } catch (const std::exception& e) {
    throw ViewError(e.what());
  }
  const GateRows gates = read_gates(required(dir, "gates.csv"));
  std::vector<float> focal = read_focal(required(dir, "focal.txt"));
  const std::size_t frames = est.size();
  if (gates.alpha.size() != frames)
    throw ViewError("gates.csv has " + std::to_string(gates.alpha.size()) + " frames but trajectory.txt " +
                    std::to_string(frames) + " (expected one row per pose)");
  if (focal.size() != frames)
    throw ViewError("focal.txt has " + std::to_string(focal.size()) + " frames but trajectory.txt " +
                    std::to_string(frames) + " (expected one line per pose)");
  if (width <= 0 || height <= 0) {
    if (frames > 0) throw ViewError((dir / "summary.json").string() + ": no \"image_size\": [width, height]");
    width = 4, height = 3;
  }

  std::vector<float> poses;  // camera-to-world 3x4 rows per frame
  poses.reserve(12 * frames);
  for (const ev::Pose& p : est)
    for (int r = 0; r < 3; ++r) {
      for (int c = 0; c < 3; ++c) poses.push_back(float(p.rotation(r, c)));
      poses.push_back(float(p.translation(r)));
    }

  // Ground truth: frames with an equal timestamp, aligned onto the estimate.
  std::vector<float> gt_xyz;
  std::vector<std::uint32_t> gt_frames;
  std::string gt_note;
  if (fs::is_regular_file(dir / "groundtruth.txt")) {
    try {
      const ev::Trajectory gt = ev::read_tum((dir / "groundtruth.txt").string());
      std::vector<Eigen::Vector3d> src, dst;
      std::size_t e = 0;
      for (const ev::Pose& g : gt) {
        while (e < frames && est[e].timestamp < g.timestamp) ++e;
        if (e < frames && est[e].timestamp == g.timestamp) {
          src.push_back(g.translation), dst.push_back(est[e].translation);
          gt_frames.push_back(static_cast<std::uint32_t>(e));
        }
      }
      const ev::Sim3 s = ev::umeyama(src, dst, true);
      for (const Eigen::Vector3d& x : src) {
        const Eigen::Vector3d y = s.apply(x);
        gt_xyz.insert(gt_xyz.end(), {float(y.x()), float(y.y()), float(y.z())});
      }
      gt_note = "ground truth Sim(3)-aligned onto the estimate";
    } catch (const std::exception& ex) {  // too few frames, no spread: the page shows the estimate alone
      gt_xyz.clear(), gt_frames.clear();
      gt_note = std::string("ground truth not shown: ") + ex.what();
    }
  }

  // The cloud.
  std::vector<float> xyz, conf;
  std::vector<std::uint8_t> rgb;
  std::size_t total_points = 0;
  const bool has_cloud = summary.contains("points");
  bool has_conf = false;
  if (has_cloud) {
    const fs::path p = required(dir, "points.ply");
    ev::PointCloud cloud;
    try {
      cloud = ev::read_ply(p.string());
    } catch (const std::exception& e) {
      throw ViewError(e.what());
    }
    total_points = cloud.size();
    has_conf = cloud.confidence.size() == cloud.size() && cloud.size() > 0;
    const std::vector<std::size_t> keep = decimate(cloud.size(), opt.max_points);
    xyz.reserve(3 * keep.size()), rgb.reserve(3 * keep.size());
    for (std::size_t i : keep) {
      xyz.insert(xyz.end(), cloud.xyz[i].begin(), cloud.xyz[i].end());
      rgb.insert(rgb.end(), cloud.rgb[i].begin(), cloud.rgb[i].end());
      if (has_conf) conf.push_back(cloud.confidence[i]);
    }
  }

  const fs::path three = fs::path(opt.three_js_dir) / "three.min.js";
  const fs::path orbit = fs::path(opt.three_js_dir) / "examples/js/controls/OrbitControls.js";
  for (const fs::path& p : {three, orbit})
    if (!fs::is_regular_file(p))
      throw ViewError("three.js is not installed: no '" + p.string() + "' (apt-get install libjs-three)");
  std::string js = slurp(three, "three.js") + "\n" + slurp(orbit, "three.js OrbitControls");
  if (js.find("</script") != std::string::npos) throw ViewError("'" + three.string() + "' contains '</script'");

  nlohmann::ordered_json d;
  d["run"] = fs::absolute(dir).lexically_normal().string();
  d["rule"] = text("rule");
  d["model"] = text("model");
  d["input"] = text("input");
  d["frames"] = frames;
  d["image_size"] = {width, height};
  d["poses"] = f32_base64(poses);
  d["focal"] = f32_base64(focal);
  d["alpha"] = f32_base64(gates.alpha);
  d["beta"] = f32_base64(gates.beta);
  d["beta_std"] = f32_base64(gates.beta_std);
  d["gt_xyz"] = f32_base64(gt_xyz);
  d["gt_frames"] = gt_frames;
  d["gt_note"] = gt_note;
  d["has_cloud"] = has_cloud;
  d["points_total"] = total_points;
  d["points_shown"] = xyz.size() / 3;
  d["xyz"] = f32_base64(xyz);
  d["rgb"] = base64(rgb.data(), rgb.size());
  d["conf"] = f32_base64(conf);
  std::string data = d.dump();
  json_escape_script(data);

  return fill_page(view_page_template(), js, data);
}

std::string write_run_view(const std::string& run_dir, const ViewOptions& opt) {
  const std::string page = run_view_html(run_dir, opt);
  const std::string path = (fs::path(run_dir) / "view.html").string();
  try {
    ev::write_text_file(path, page);
  } catch (const std::exception& e) {
    throw ViewError(e.what());
  }
  return path;
}

}  // namespace afg::cli
