// Writes synthetic sequences (eval/synthetic.hpp) as training data: one safetensors file per seed,
//   frames           U8  [T, H, W, 3]  the rendered RGB images
//   depth            F32 [T, H, W]     z in the camera frame (metres) of the first surface hit, 0 where none
//   camera_to_world  F32 [T, 4, 4]     OpenCV camera (x right, y down, z forward) to world
//   intrinsics       F32 [4]           fx, fy, cx, cy (pixels)
//   metadata         spec (the canonical spec string, seed included), frames, width, height
//
//   afg_render_scenes --spec synthetic:room,frames=32,size=128x96 --seeds 0:100 --out DIR
// writes DIR/seed_000000.safetensors ... DIR/seed_000099.safetensors (the spec's own seed is replaced by each seed).
// Exit status: 0 written, 1 a bad spec or an I/O failure (one line on stderr), 2 usage.
#include <cstdio>
#include <exception>
#include <filesystem>
#include <string>
#include <vector>

#include "eval/synthetic.hpp"
#include "model/safetensors.hpp"

namespace {

int usage(const char* why) {
  std::fprintf(stderr,
               "afg_render_scenes: %s\nusage: afg_render_scenes --spec synthetic:room,... --seeds A:B --out DIR\n"
               "  writes DIR/seed_NNNNNN.safetensors for seeds A..B-1 (frames U8 [T,H,W,3], depth F32 [T,H,W],\n"
               "  camera_to_world F32 [T,4,4], intrinsics F32 [4])\n",
               why);
  return 2;
}

bool parse_range(const std::string& s, long long& a, long long& b) {
  const auto colon = s.find(':');
  if (colon == std::string::npos) return false;
  try {
    std::size_t n1 = 0, n2 = 0;
    a = std::stoll(s.substr(0, colon), &n1);
    b = std::stoll(s.substr(colon + 1), &n2);
    return n1 == colon && n2 == s.size() - colon - 1 && a >= 0 && b > a;
  } catch (const std::exception&) {
    return false;
  }
}

void write_sequence(const afg::eval::SyntheticSpec& spec, const std::string& path) {
  const afg::eval::SyntheticScene scene(spec);
  const int T = scene.frames(), W = spec.width, H = spec.height;
  const std::size_t hw = static_cast<std::size_t>(W) * H;
  std::vector<std::uint8_t> frames(static_cast<std::size_t>(T) * hw * 3);
  std::vector<float> depth(static_cast<std::size_t>(T) * hw), poses(static_cast<std::size_t>(T) * 16);
  afg::eval::Image rgb;
  afg::eval::DepthMap d;
  for (int t = 0; t < T; ++t) {
    scene.render(t, rgb, &d);
    std::copy(rgb.rgb.begin(), rgb.rgb.end(), frames.begin() + static_cast<std::ptrdiff_t>(t * hw * 3));
    std::copy(d.data.begin(), d.data.end(), depth.begin() + static_cast<std::ptrdiff_t>(t * hw));
    const Eigen::Matrix4d m = scene.pose(t).matrix();
    for (int r = 0; r < 4; ++r)
      for (int c = 0; c < 4; ++c) poses[static_cast<std::size_t>(t) * 16 + r * 4 + c] = static_cast<float>(m(r, c));
  }
  const afg::eval::Intrinsics k = scene.intrinsics();
  const float intr[4] = {static_cast<float>(k.fx), static_cast<float>(k.fy), static_cast<float>(k.cx),
                         static_cast<float>(k.cy)};
  afg::ref::SafeTensorsWriter w;
  w.add_raw("frames", afg::ref::DType::U8, {T, H, W, 3}, frames.data(), frames.size());
  w.add_f32("depth", {T, H, W}, depth.data());
  w.add_f32("camera_to_world", {T, 4, 4}, poses.data());
  w.add_f32("intrinsics", {4}, intr);
  w.set_metadata("spec", afg::eval::to_string(spec));
  w.set_metadata("frames", std::to_string(T));
  w.set_metadata("width", std::to_string(W));
  w.set_metadata("height", std::to_string(H));
  w.write(path);
}

}  // namespace

int main(int argc, char** argv) {
  std::string spec_text, seeds, out;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    if (i + 1 >= argc) return usage(("option " + a + " needs a value").c_str());
    if (a == "--spec") spec_text = argv[++i];
    else if (a == "--seeds") seeds = argv[++i];
    else if (a == "--out") out = argv[++i];
    else return usage(("unknown option " + a).c_str());
  }
  if (spec_text.empty() || seeds.empty() || out.empty()) return usage("--spec, --seeds and --out are required");
  long long a = 0, b = 0;
  if (!parse_range(seeds, a, b)) return usage(("--seeds '" + seeds + "': expected A:B with 0 <= A < B").c_str());
  try {
    afg::eval::SyntheticSpec spec = afg::eval::parse_synthetic_spec(spec_text);
    std::filesystem::create_directories(out);
    for (long long s = a; s < b; ++s) {
      spec.seed = static_cast<std::uint64_t>(s);
      char name[48];
      std::snprintf(name, sizeof name, "seed_%06lld.safetensors", s);
      write_sequence(spec, (std::filesystem::path(out) / name).string());
    }
  } catch (const std::exception& e) {
    std::fprintf(stderr, "afg_render_scenes: %s\n", e.what());
    return 1;
  }
  return 0;
}
