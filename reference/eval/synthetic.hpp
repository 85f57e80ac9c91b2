// Synthetic scenes for demos and end-to-end tests: a procedurally textured room with boxes and spheres, seen by a
// pinhole camera moving smoothly, with segments where it holds still. Rendered by a small ray caster.
//
// Spec: "synthetic:room[,frames=N][,static=A:B]...[,seed=S][,size=WxH][,fov=DEG][,fps=F][,boxes=B][,spheres=K]
//        [,tables=T][,room=WxHxD][,path=orbit|handheld]"
//   defaults: frames=120, no static segment, seed=1, size=512x384, fov=60 (horizontal), fps=30, boxes=3, spheres=2,
//   tables=0, room=7x3x8, path=orbit. The defaults render exactly as before these keys existed.
//   boxes / spheres / tables (0..16, 0..16, 0..8): how many of each stand in the room; a table is a top on four legs.
//   Layout families the defaults never produce (boxes=8,spheres=0; tables=3; another room=) are held-out tests of a
//   model trained on the defaults.
//   room=WxHxD (metres, each in [3, 30]): the room's width (x), height (y) and depth (z); the camera's orbit, its
//   height swing, the objects' spread and the light scale with it.
//   path=orbit: a smooth orbit around the room's centre at constant speed, looking at a wandering target (it comes
//   back to the same places every 2π/0.22 s: revisits). path=handheld: the same orbit with a varying speed
//   (0.78x..1.22x), a small positional shake (±4 cm) and a rotational shake of the gaze (about ±1.5°).
//   static=A:B (0 ≤ A < B ≤ frames; may repeat, or A:B+C:D): frames A..B−1 repeat frame A−1 exactly (frame 0 when
//   A = 0): same pose, pixel-identical image and depth. The motion resumes after B without a jump.
// Camera: OpenCV convention (x right, y down, z forward), intrinsics fx = fy = (W/2)/tan(fov/2), cx = W/2,
//   cy = H/2; the pose is camera-to-world. World: y points down, floor at y = +1.5, ceiling at y = −1.5.
// Depth: z in the camera frame (metres) of the first surface hit through the pixel centre.
// Deterministic for a given spec on a given platform (libm's sin/cos may differ in the last bit elsewhere).
#pragma once

#include <cstdint>
#include <string>
#include <utility>
#include <vector>

#include "eval/depth_metrics.hpp"
#include "eval/image.hpp"
#include "eval/trajectory.hpp"

namespace afg::eval {

struct SyntheticSpec {
  std::string scene = "room";
  int frames = 120;
  std::vector<std::pair<int, int>> static_segments;  // [A, B)
  std::uint64_t seed = 1;
  int width = 512, height = 384;
  double fov_deg = 60.0;
  double fps = 30.0;
  int boxes = 3, spheres = 2, tables = 0;
  double room[3] = {7.0, 3.0, 8.0};  // width, height, depth (metres)
  std::string path = "orbit";        // orbit | handheld
};

constexpr const char* kSyntheticPrefix = "synthetic:";
bool is_synthetic_spec(const std::string& input);
// Throws FormatError quoting the spec and naming the offending item.
SyntheticSpec parse_synthetic_spec(const std::string& spec);
std::string to_string(const SyntheticSpec& spec);  // canonical spec string

struct Intrinsics {
  double fx = 0, fy = 0, cx = 0, cy = 0;
  int width = 0, height = 0;
};

class SyntheticScene {
 public:
  explicit SyntheticScene(const SyntheticSpec& spec);

  const SyntheticSpec& spec() const { return spec_; }
  int frames() const { return spec_.frames; }
  Intrinsics intrinsics() const;
  double timestamp(int frame) const { return frame / spec_.fps; }
  bool is_static(int frame) const;  // inside a static segment
  Pose pose(int frame) const;       // camera-to-world, timestamp set
  // Renders frame `frame` (0 ≤ frame < frames()); depth may be null.
  void render(int frame, Image& rgb, DepthMap* depth) const;
  void render_pose(const Pose& camera_to_world, Image& rgb, DepthMap* depth) const;

 private:
  struct Box { double lo[3], hi[3]; double color[3]; };
  struct Sphere { double c[3], r; double color[3]; };
  double motion_time(int frame) const;
  SyntheticSpec spec_;
  std::vector<Box> boxes_;
  std::vector<Sphere> spheres_;
  double half_[3] = {0, 0, 0};  // the room's half extents
  double spread_ = 1;            // horizontal scale of the layout against the default room
  double phase_[4] = {0, 0, 0, 0};
  double shake_[8] = {0, 0, 0, 0, 0, 0, 0, 0};  // path=handheld: phases of the speed and shake terms
  double wall_hue_[6] = {0, 0, 0, 0, 0, 0};
  std::vector<std::pair<int, int>> merged_;  // static segments, sorted and merged
};

}  // namespace afg::eval
