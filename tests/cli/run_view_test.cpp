// view.html (reference/cli/run_view.hpp): the decimation, what the page carries of a hand-made run folder, and the
// errors for missing and malformed files. The page in a browser: view_page_test.py.
#include "cli/run_view.hpp"

#include <doctest/doctest.h>

#include <cstring>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <string>
#include <vector>

#include "eval/ply.hpp"

namespace fs = std::filesystem;
using afg::cli::decimate;
using afg::cli::run_view_html;
using afg::cli::ViewError;
using afg::cli::ViewOptions;

namespace {

struct TempDir {
  fs::path path;
  TempDir() {
    char tmpl[] = "/tmp/afg_run_view_XXXXXX";
    path = mkdtemp(tmpl);
  }
  ~TempDir() { fs::remove_all(path); }
};

void write(const fs::path& p, const std::string& text) {
  fs::create_directories(p.parent_path());
  std::ofstream(p, std::ios::binary) << text;
}

std::vector<unsigned char> unbase64(const std::string& s) {
  std::vector<unsigned char> out;
  std::uint32_t acc = 0;
  int bits = 0;
  for (char c : s) {
    const char* k = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    const char* at = std::strchr(k, c);
    if (c == '=' || at == nullptr) break;
    acc = acc << 6 | std::uint32_t(at - k), bits += 6;
    if (bits >= 8) bits -= 8, out.push_back(static_cast<unsigned char>(acc >> bits & 255));
  }
  return out;
}

std::vector<float> floats(const nlohmann::json& j) {
  const auto b = unbase64(j.get<std::string>());
  std::vector<float> f(b.size() / 4);
  std::memcpy(f.data(), b.data(), f.size() * 4);
  return f;
}

// The JSON block of a page.
nlohmann::json page_data(const std::string& page) {
  const std::string open = "<script id=\"afg-data\" type=\"application/json\">";
  const std::size_t a = page.find(open);
  REQUIRE(a != std::string::npos);
  const std::size_t b = page.find("</script>", a);
  REQUIRE(b != std::string::npos);
  return nlohmann::json::parse(page.substr(a + open.size(), b - a - open.size()));
}

// A run folder as `afg run` writes it: 3 frames, 10 points with confidence, ground truth; and a stand-in three.js.
struct Run {
  TempDir dir;
  ViewOptions opt;
  fs::path f(const char* name) const { return dir.path / "run" / name; }
  std::string run() const { return (dir.path / "run").string(); }
  Run() {
    write(f("summary.json"), R"({"rule": "afg-pose", "model": "m", "input": "synthetic:room</script>", "frames": 3,
                               "image_size": [64, 48], "points": 10})");
    write(f("trajectory.txt"), "# timestamp tx ty tz qx qy qz qw\n0 0 0 0 0 0 0 1\n1 1 0 0 0 0 0 1\n2 2 0.5 0 0 0 0 1\n");
    write(f("groundtruth.txt"), "# timestamp tx ty tz qx qy qz qw\n0 5 5 5 0 0 0 1\n1 7 5 5 0 0 0 1\n2 9 6 5 0 0 0 1\n");
    write(f("gates.csv"), "frame,timestamp,alpha,beta_mean,beta_std,update_norm,bypass\n0,0,1,0.5,0.1,2,0\n"
                          "1,1,0.25,0.4,0.1,1,0\n2,2,0.125,0.3,0.1,1,0\n");
    write(f("focal.txt"), "# frame focal_px\n0 50\n1 51\n2 52\n");
    afg::eval::PointCloud c;
    for (int i = 0; i < 10; ++i)
      c.xyz.push_back({float(i), 0, 1}), c.rgb.push_back({1, 2, 3}), c.confidence.push_back(1.0f + float(i));
    afg::eval::write_ply(f("points.ply").string(), c);
    opt.three_js_dir = (dir.path / "three").string();
    write(dir.path / "three/three.min.js", "var THREE = {}; /* stand-in */");
    write(dir.path / "three/examples/js/controls/OrbitControls.js", "THREE.OrbitControls = function () {};");
  }
};

std::string error_of(const Run& r) {
  try {
    run_view_html(r.run(), r.opt);
  } catch (const ViewError& e) {
    return e.what();
  }
  return "(no error)";
}

}  // namespace

TEST_SUITE("run_view") {

TEST_CASE("decimate: evenly spaced indices, exactly the cap") {
  CHECK(decimate(5, 10) == std::vector<std::size_t>{0, 1, 2, 3, 4});
  CHECK(decimate(5, 0) == std::vector<std::size_t>{0, 1, 2, 3, 4});
  CHECK(decimate(10, 3) == std::vector<std::size_t>{0, 3, 6});
  CHECK(decimate(0, 3).empty());
  const std::size_t n = 1000007, cap = 300000;
  const auto idx = decimate(n, cap);
  REQUIRE(idx.size() == cap);
  CHECK(idx.front() == 0);
  CHECK(idx.back() >= n - 4);
  bool gaps_ok = true;
  for (std::size_t k = 1; k < idx.size(); ++k) gaps_ok = gaps_ok && (idx[k] - idx[k - 1] == 3 || idx[k] - idx[k - 1] == 4);
  CHECK(gaps_ok);
  // No overflow of k·n: floor(k · 10^18 / 4).
  CHECK(decimate(1000000000000000000ull, 4) ==
        std::vector<std::size_t>{0, 250000000000000000ull, 500000000000000000ull, 750000000000000000ull});
}

TEST_CASE("the page carries the run's frames, the capped cloud and the aligned ground truth") {
  Run r;
  r.opt.max_points = 4;
  const std::string page = run_view_html(r.run(), r.opt);
  CHECK(page.find("var THREE = {}; /* stand-in */") != std::string::npos);
  CHECK(page.find("THREE.OrbitControls = function") != std::string::npos);
  CHECK(page.find("src=") == std::string::npos);  // nothing loaded from elsewhere
  CHECK(page.find("href=") == std::string::npos);
  CHECK(page.find("synthetic:room</script>") == std::string::npos);  // a string of the run cannot end the script
  const nlohmann::json d = page_data(page);
  CHECK(d["input"] == "synthetic:room</script>");
  CHECK(d["frames"] == 3);
  CHECK(d["points_total"] == 10);
  CHECK(d["points_shown"] == 4);
  const auto xyz = floats(d["xyz"]), conf = floats(d["conf"]);
  REQUIRE(xyz.size() == 12);
  CHECK(std::vector<float>{xyz[0], xyz[3], xyz[6], xyz[9]} == std::vector<float>{0, 2, 5, 7});  // floor(k·10/4)
  CHECK(conf == std::vector<float>{1, 3, 6, 8});
  const auto poses = floats(d["poses"]);
  REQUIRE(poses.size() == 36);
  CHECK(poses[12 * 2 + 3] == 2.0f);   // frame 2: t = (2, 0.5, 0)
  CHECK(poses[12 * 2 + 7] == 0.5f);
  CHECK(floats(d["alpha"]) == std::vector<float>{1, 0.25f, 0.125f});
  CHECK(floats(d["focal"]) == std::vector<float>{50, 51, 52});
  // groundtruth.txt is the estimate scaled by 2 and shifted: aligned, it lands on the estimate.
  const auto gt = floats(d["gt_xyz"]);
  REQUIRE(gt.size() == 9);
  CHECK(gt[6] == doctest::Approx(2.0).epsilon(1e-5));
  CHECK(gt[7] == doctest::Approx(0.5).epsilon(1e-5));
  CHECK(d["gt_frames"] == nlohmann::json::array({0, 1, 2}));
  r.opt.max_points = 0;
  CHECK(page_data(run_view_html(r.run(), r.opt))["points_shown"] == 10);
}

TEST_CASE("a run without points.ply (--no-ply) gets a page without a cloud") {
  Run r;
  write(r.f("summary.json"), R"({"rule": "cut3r", "frames": 3, "image_size": [64, 48]})");
  fs::remove(r.f("points.ply"));
  const nlohmann::json d = page_data(run_view_html(r.run(), r.opt));
  CHECK(d["has_cloud"] == false);
  CHECK(d["points_shown"] == 0);
}

TEST_CASE("missing and malformed files are named") {
  for (const char* name : {"summary.json", "trajectory.txt", "gates.csv", "focal.txt", "points.ply"}) {
    CAPTURE(name);
    Run r;
    fs::remove(r.f(name));
    const std::string e = error_of(r);
    CHECK(e.find(std::string("has no ") + name) != std::string::npos);
  }
  {
    Run r;  // a truncated points.ply is refused
    fs::resize_file(r.f("points.ply"), fs::file_size(r.f("points.ply")) - 5);
    CHECK(error_of(r).find("truncated PLY") != std::string::npos);
  }
  {
    Run r;
    write(r.f("gates.csv"), "frame,timestamp,alpha,beta_mean,beta_std,update_norm,bypass\n0,0,1,0.5,0.1,2,0\n");
    CHECK(error_of(r).find("gates.csv has 1 frames but trajectory.txt 3") != std::string::npos);
  }
  {
    Run r;
    write(r.f("gates.csv"), "frame,timestamp,alpha\n0,0,x\n");
    CHECK(error_of(r).find("gates.csv:2: expected a number, got 'x'") != std::string::npos);
  }
  {
    Run r;
    write(r.f("summary.json"), "{\"rule\": ");
    CHECK(error_of(r).find("summary.json: not valid JSON") != std::string::npos);
  }
  {
    Run r;
    r.opt.three_js_dir = (r.dir.path / "nowhere").string();
    CHECK(error_of(r).find("apt-get install libjs-three") != std::string::npos);
  }
  Run r;
  CHECK_THROWS_AS(run_view_html((r.dir.path / "absent").string(), r.opt), ViewError);
}

}  // TEST_SUITE
