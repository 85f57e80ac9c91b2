#include "eval/synthetic.hpp"

#include <algorithm>
#include <cmath>
#include <sstream>

#include "eval/error.hpp"
#include "eval/text_util.hpp"

namespace afg::eval {
namespace {

constexpr double kPi = 3.14159265358979323846;
constexpr double kRoom[3] = {3.5, 1.5, 4.0};  // half extents (x, y, z) of the default room; layouts scale from it

std::uint64_t splitmix(std::uint64_t x) {
  x += 0x9E3779B97F4A7C15ull;
  x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ull;
  x = (x ^ (x >> 27)) * 0x94D049BB133111EBull;
  return x ^ (x >> 31);
}

// Deterministic uniform [0, 1) stream.
struct Rng {
  std::uint64_t s;
  double next() { s = splitmix(s); return static_cast<double>(s >> 11) * (1.0 / 9007199254740992.0); }
  double range(double a, double b) { return a + (b - a) * next(); }
};

double hash01(std::int64_t x, std::int64_t y, std::uint64_t seed) {
  const std::uint64_t h = splitmix(seed ^ splitmix(static_cast<std::uint64_t>(x) * 0x632BE59BD9B4E019ull ^
                                                   static_cast<std::uint64_t>(y) * 0x85157AF5ull));
  return static_cast<double>(h >> 11) * (1.0 / 9007199254740992.0);
}

// Smooth value noise in [0, 1).
double value_noise(double x, double y, std::uint64_t seed) {
  const double fx = std::floor(x), fy = std::floor(y);
  const auto ix = static_cast<std::int64_t>(fx), iy = static_cast<std::int64_t>(fy);
  double tx = x - fx, ty = y - fy;
  tx = tx * tx * (3 - 2 * tx);
  ty = ty * ty * (3 - 2 * ty);
  const double a = hash01(ix, iy, seed), b = hash01(ix + 1, iy, seed);
  const double c = hash01(ix, iy + 1, seed), d = hash01(ix + 1, iy + 1, seed);
  return (a + (b - a) * tx) * (1 - ty) + (c + (d - c) * tx) * ty;
}

double fbm(double x, double y, std::uint64_t seed) {
  return 0.55 * value_noise(x, y, seed) + 0.3 * value_noise(2.1 * x, 2.1 * y, seed + 1) +
         0.15 * value_noise(4.3 * x, 4.3 * y, seed + 2);
}

void hue_to_rgb(double h, double s, double v, double out[3]) {
  h = h - std::floor(h);
  const double k[3] = {5.0, 3.0, 1.0};
  for (int i = 0; i < 3; ++i) {
    const double t = std::fmod(k[i] + h * 6.0, 6.0);
    out[i] = v - v * s * std::max(0.0, std::min({t, 4.0 - t, 1.0}));
  }
}

[[noreturn]] void spec_error(const std::string& spec, const std::string& what) {
  throw FormatError("invalid synthetic spec '" + spec + "': " + what);
}

}  // namespace

bool is_synthetic_spec(const std::string& input) { return input.rfind(kSyntheticPrefix, 0) == 0; }

SyntheticSpec parse_synthetic_spec(const std::string& spec) {
  if (!is_synthetic_spec(spec)) spec_error(spec, "expected it to start with 'synthetic:'");
  SyntheticSpec s;
  std::vector<std::string> items;
  {
    std::string cur;
    for (char c : spec.substr(std::string(kSyntheticPrefix).size())) {
      if (c == ',') items.push_back(cur), cur.clear();
      else cur.push_back(c);
    }
    items.push_back(cur);
  }
  auto get_int = [&](const std::string& key, const std::string& v, long long lo, long long hi) {
    long long x = 0;
    if (!detail::parse_int(v, x) || x < lo || x > hi)
      spec_error(spec, key + "='" + v + "' is not an integer in [" + std::to_string(lo) + ", " + std::to_string(hi) + "]");
    return x;
  };
  for (std::size_t i = 0; i < items.size(); ++i) {
    const std::string& it = items[i];
    if (it.empty()) spec_error(spec, "empty item at position " + std::to_string(i + 1));
    const auto eq = it.find('=');
    if (eq == std::string::npos) {
      if (i != 0) spec_error(spec, "item '" + it + "' is not key=value");
      if (it != "room") spec_error(spec, "unknown scene '" + it + "' (available: room)");
      s.scene = it;
      continue;
    }
    const std::string key = it.substr(0, eq), val = it.substr(eq + 1);
    if (key == "frames") {
      s.frames = static_cast<int>(get_int(key, val, 1, 10000000));
    } else if (key == "seed") {
      s.seed = static_cast<std::uint64_t>(get_int(key, val, 0, 9223372036854775807ll));
    } else if (key == "static") {
      std::string part;
      std::vector<std::string> parts;
      for (char c : val + "+") {
        if (c == '+') parts.push_back(part), part.clear();
        else part.push_back(c);
      }
      for (const auto& p : parts) {
        const auto colon = p.find(':');
        if (colon == std::string::npos) spec_error(spec, "static='" + p + "' is not A:B");
        const int a = static_cast<int>(get_int("static start", p.substr(0, colon), 0, 10000000));
        const int b = static_cast<int>(get_int("static end", p.substr(colon + 1), 0, 10000000));
        if (b <= a) spec_error(spec, "static='" + p + "' needs A < B");
        s.static_segments.emplace_back(a, b);
      }
    } else if (key == "size") {
      const auto x = val.find('x');
      if (x == std::string::npos) spec_error(spec, "size='" + val + "' is not WxH");
      s.width = static_cast<int>(get_int("size width", val.substr(0, x), 8, 8192));
      s.height = static_cast<int>(get_int("size height", val.substr(x + 1), 8, 8192));
    } else if (key == "fov" || key == "fps") {
      double v = 0;
      if (!detail::parse_double(val, v)) spec_error(spec, key + "='" + val + "' is not a number");
      if (key == "fov") {
        if (!(v >= 10 && v <= 150)) spec_error(spec, "fov=" + val + " must be in [10, 150] degrees");
        s.fov_deg = v;
      } else {
        if (!(v > 0 && v <= 1000)) spec_error(spec, "fps=" + val + " must be in (0, 1000]");
        s.fps = v;
      }
    } else if (key == "boxes") {
      s.boxes = static_cast<int>(get_int(key, val, 0, 16));
    } else if (key == "spheres") {
      s.spheres = static_cast<int>(get_int(key, val, 0, 16));
    } else if (key == "tables") {
      s.tables = static_cast<int>(get_int(key, val, 0, 8));
    } else if (key == "room") {
      std::vector<std::string> dims;
      std::string cur;
      for (char c : val + "x") {
        if (c == 'x') dims.push_back(cur), cur.clear();
        else cur.push_back(c);
      }
      if (dims.size() != 3) spec_error(spec, "room='" + val + "' is not WxHxD (metres)");
      for (int a = 0; a < 3; ++a) {
        double v = 0;
        if (!detail::parse_double(dims[static_cast<std::size_t>(a)], v) || !(v >= 3 && v <= 30))
          spec_error(spec, "room='" + val + "': each extent must be a number of metres in [3, 30]");
        s.room[a] = v;
      }
    } else if (key == "path") {
      if (val != "orbit" && val != "handheld") spec_error(spec, "path='" + val + "' (expected orbit or handheld)");
      s.path = val;
    } else {
      spec_error(spec, "unknown key '" + key +
                           "' (expected frames, static, seed, size, fov, fps, boxes, spheres, tables, room, path)");
    }
  }
  for (const auto& [a, b] : s.static_segments)
    if (b > s.frames)
      spec_error(spec, "static segment " + std::to_string(a) + ":" + std::to_string(b) + " ends after the last frame (frames=" +
                           std::to_string(s.frames) + ")");
  return s;
}

std::string to_string(const SyntheticSpec& s) {
  std::ostringstream o;
  o << kSyntheticPrefix << s.scene << ",frames=" << s.frames;
  for (const auto& [a, b] : s.static_segments) o << ",static=" << a << ":" << b;
  o << ",seed=" << s.seed << ",size=" << s.width << "x" << s.height;
  if (s.fov_deg != 60.0) o << ",fov=" << s.fov_deg;
  if (s.fps != 30.0) o << ",fps=" << s.fps;
  if (s.boxes != 3) o << ",boxes=" << s.boxes;
  if (s.spheres != 2) o << ",spheres=" << s.spheres;
  if (s.tables != 0) o << ",tables=" << s.tables;
  if (s.room[0] != 7.0 || s.room[1] != 3.0 || s.room[2] != 8.0)
    o << ",room=" << s.room[0] << "x" << s.room[1] << "x" << s.room[2];
  if (s.path != "orbit") o << ",path=" << s.path;
  return o.str();
}

SyntheticScene::SyntheticScene(const SyntheticSpec& spec) : spec_(spec) {
  if (spec.frames < 1 || spec.width < 1 || spec.height < 1) throw FormatError("synthetic scene: empty spec " + to_string(spec));
  if (spec.boxes < 0 || spec.boxes > 16 || spec.spheres < 0 || spec.spheres > 16 || spec.tables < 0 || spec.tables > 8)
    throw FormatError("synthetic scene: boxes and spheres must be in [0, 16], tables in [0, 8], got " +
                      std::to_string(spec.boxes) + ", " + std::to_string(spec.spheres) + " and " + std::to_string(spec.tables));
  for (int a = 0; a < 3; ++a) {
    if (!(spec.room[a] >= 3 && spec.room[a] <= 30))
      throw FormatError("synthetic scene: room extents must be in [3, 30] m, got " + to_string(spec));
    half_[a] = spec.room[a] / 2;
  }
  if (spec.path != "orbit" && spec.path != "handheld") throw FormatError("synthetic scene: unknown path '" + spec.path + "'");
  // horizontal scale against the default room (exactly 1 for it: the default layout is unchanged bit for bit)
  spread_ = std::min(half_[0] / kRoom[0], half_[2] / kRoom[2]);
  const double lift = half_[1] / kRoom[1];
  merged_ = spec.static_segments;
  std::sort(merged_.begin(), merged_.end());
  std::vector<std::pair<int, int>> m;
  for (const auto& seg : merged_) {
    if (!m.empty() && seg.first <= m.back().second) m.back().second = std::max(m.back().second, seg.second);
    else m.push_back(seg);
  }
  merged_ = m;

  Rng rng{spec.seed * 0x2545F4914F6CDD1Dull + 7};
  for (double& p : phase_) p = rng.range(0, 2 * kPi);
  for (double& h : wall_hue_) h = rng.next();
  // Objects stay within radius ~1.3 of the centre; the camera orbits at radius ≥ 1.9.
  for (int i = 0; i < spec.boxes; ++i) {
    const double ang = rng.range(0, 2 * kPi), rad = rng.range(0.2, 1.0) * spread_;
    const double cx = rad * std::cos(ang), cz = rad * std::sin(ang);
    const double sx = rng.range(0.15, 0.35), sz = rng.range(0.15, 0.35), sy = rng.range(0.2, 0.7);
    Box b{{cx - sx, half_[1] - 2 * sy, cz - sz}, {cx + sx, half_[1], cz + sz}, {0, 0, 0}};
    hue_to_rgb(rng.next(), 0.65, 0.9, b.color);
    boxes_.push_back(b);
  }
  for (int i = 0; i < spec.spheres; ++i) {
    const double ang = rng.range(0, 2 * kPi), rad = rng.range(0.3, 1.0) * spread_;
    const double r = rng.range(0.15, 0.3);
    Sphere s{{rad * std::cos(ang), rng.range(-0.6, 0.9) * lift, rad * std::sin(ang)}, r, {0, 0, 0}};
    hue_to_rgb(rng.next(), 0.75, 0.95, s.color);
    spheres_.push_back(s);
  }
  // Tables (drawn after everything the defaults draw): a top 4 cm thick on four 6 cm legs, standing on the floor.
  for (int i = 0; i < spec.tables; ++i) {
    const double ang = rng.range(0, 2 * kPi), rad = rng.range(0.3, 1.1) * spread_;
    const double cx = rad * std::cos(ang), cz = rad * std::sin(ang);
    const double sx = rng.range(0.3, 0.55), sz = rng.range(0.25, 0.45), height = rng.range(0.65, 0.8);
    double color[3];
    hue_to_rgb(rng.next(), 0.5, 0.8, color);
    const double floor = half_[1], top = floor - height, leg = 0.03;
    Box t{{cx - sx, top, cz - sz}, {cx + sx, top + 0.04, cz + sz}, {color[0], color[1], color[2]}};
    boxes_.push_back(t);
    for (int corner = 0; corner < 4; ++corner) {
      const double lx = cx + (corner & 1 ? sx - leg : -sx + leg), lz = cz + (corner & 2 ? sz - leg : -sz + leg);
      boxes_.push_back(Box{{lx - leg, top + 0.04, lz - leg}, {lx + leg, floor, lz + leg}, {color[0], color[1], color[2]}});
    }
  }
  if (spec.path == "handheld") {
    Rng shake{spec.seed * 0x9E3779B97F4A7C15ull + 13};  // a stream of its own: the orbit's draws are unchanged
    for (double& p : shake_) p = shake.range(0, 2 * kPi);
  }
}

Intrinsics SyntheticScene::intrinsics() const {
  Intrinsics k;
  k.width = spec_.width;
  k.height = spec_.height;
  k.fx = k.fy = 0.5 * spec_.width / std::tan(0.5 * spec_.fov_deg * kPi / 180.0);
  k.cx = 0.5 * spec_.width;
  k.cy = 0.5 * spec_.height;
  return k;
}

bool SyntheticScene::is_static(int frame) const {
  for (const auto& [a, b] : merged_)
    if (frame >= a && frame < b) return true;
  return false;
}

double SyntheticScene::motion_time(int frame) const {
  // Index of the moving frame this frame shows: frames inside [A, B) show frame A − 1.
  long long m = frame;
  for (const auto& [a, b] : merged_) {
    if (frame >= b) m -= (b - a);
    else if (frame >= a) m -= (frame - a + 1);
  }
  if (m < 0) m = 0;
  return static_cast<double>(m) / spec_.fps;
}

Pose SyntheticScene::pose(int frame) const {
  if (frame < 0 || frame >= spec_.frames)
    throw EvalError("synthetic scene: frame " + std::to_string(frame) + " out of range [0, " + std::to_string(spec_.frames) + ")");
  const bool handheld = spec_.path == "handheld";
  const double t = motion_time(frame);
  // handheld: speed 1 + 0.225 cos(·) of the orbit's (0.78x .. 1.22x, never backwards)
  const double s = handheld ? t + 0.5 * std::sin(0.45 * t + shake_[0]) : t;
  const double th = phase_[0] + 0.22 * s;
  const double ox = half_[0] / kRoom[0], oy = half_[1] / kRoom[1], oz = half_[2] / kRoom[2];  // 1 in the default room
  Eigen::Vector3d pos(2.1 * ox * std::cos(th), 0.25 * oy * std::sin(phase_[1] + 0.5 * s), 2.5 * oz * std::sin(th));
  Eigen::Vector3d target(0.6 * spread_ * std::sin(phase_[2] + 0.31 * s), (0.15 + 0.2 * std::sin(phase_[3] + 0.43 * s)) * oy,
                         0.6 * spread_ * std::cos(phase_[2] + 0.27 * s));
  if (handheld) {
    for (int a = 0; a < 3; ++a) {
      pos[a] += 0.04 * std::sin((2.3 + 0.4 * a) * t + shake_[1 + a]);
      target[a] += 0.05 * std::sin((5.1 + 0.7 * a) * t + shake_[4 + a]);  // ~2 m away: about ±1.5° of gaze
    }
  }
  const Eigen::Vector3d fwd = (target - pos).normalized();
  const Eigen::Vector3d down_w(0, 1, 0);
  const Eigen::Vector3d right = down_w.cross(fwd).normalized();
  const Eigen::Vector3d down = fwd.cross(right);
  Pose p;
  p.timestamp = timestamp(frame);
  p.rotation.col(0) = right;
  p.rotation.col(1) = down;
  p.rotation.col(2) = fwd;
  p.translation = pos;
  return p;
}

void SyntheticScene::render(int frame, Image& rgb, DepthMap* depth) const { render_pose(pose(frame), rgb, depth); }

void SyntheticScene::render_pose(const Pose& cam, Image& rgb, DepthMap* depth) const {
  const Intrinsics k = intrinsics();
  const int w = k.width, h = k.height;
  if (rgb.width != w || rgb.height != h) rgb = Image(w, h);
  if (depth) {
    depth->width = w;
    depth->height = h;
    depth->data.assign(static_cast<std::size_t>(w) * h, 0.0f);
  }
  const Eigen::Matrix3d& r = cam.rotation;
  const double o[3] = {cam.translation.x(), cam.translation.y(), cam.translation.z()};
  const double light[3] = {0.3 * spread_, -1.35 * (half_[1] / kRoom[1]), 0.2 * spread_};
  const std::uint64_t seed = spec_.seed;
  for (int y = 0; y < h; ++y) {
    for (int x = 0; x < w; ++x) {
      const double dc[3] = {(x + 0.5 - k.cx) / k.fx, (y + 0.5 - k.cy) / k.fy, 1.0};
      double d[3];
      for (int i = 0; i < 3; ++i) d[i] = r(i, 0) * dc[0] + r(i, 1) * dc[1] + r(i, 2) * dc[2];
      // Room: exit face of the box.
      double t_best = 1e30;
      int kind = 0, axis = 0, side = 0, obj = -1;  // kind 0 room, 1 box, 2 sphere
      for (int a = 0; a < 3; ++a) {
        if (d[a] == 0) continue;
        const double bound = d[a] > 0 ? half_[a] : -half_[a];
        const double t = (bound - o[a]) / d[a];
        if (t > 0 && t < t_best) t_best = t, axis = a, side = d[a] > 0 ? 1 : 0;
      }
      for (std::size_t bi = 0; bi < boxes_.size(); ++bi) {
        const Box& b = boxes_[bi];
        double t0 = 1e-9, t1 = t_best;
        int ax = -1, sd = 0;
        bool hit = true;
        for (int a = 0; a < 3 && hit; ++a) {
          if (d[a] == 0) {
            if (o[a] < b.lo[a] || o[a] > b.hi[a]) hit = false;
            continue;
          }
          double ta = (b.lo[a] - o[a]) / d[a], tb = (b.hi[a] - o[a]) / d[a];
          int s = 0;
          if (ta > tb) std::swap(ta, tb), s = 1;
          if (ta > t0) t0 = ta, ax = a, sd = s;
          t1 = std::min(t1, tb);
          if (t0 > t1) hit = false;
        }
        if (hit && ax >= 0 && t0 < t_best) t_best = t0, kind = 1, obj = static_cast<int>(bi), axis = ax, side = sd;
      }
      for (std::size_t si = 0; si < spheres_.size(); ++si) {
        const Sphere& s = spheres_[si];
        const double oc[3] = {o[0] - s.c[0], o[1] - s.c[1], o[2] - s.c[2]};
        const double A = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
        const double B = oc[0] * d[0] + oc[1] * d[1] + oc[2] * d[2];
        const double C = oc[0] * oc[0] + oc[1] * oc[1] + oc[2] * oc[2] - s.r * s.r;
        const double disc = B * B - A * C;
        if (disc < 0) continue;
        const double t = (-B - std::sqrt(disc)) / A;
        if (t > 1e-9 && t < t_best) t_best = t, kind = 2, obj = static_cast<int>(si);
      }
      const double p[3] = {o[0] + t_best * d[0], o[1] + t_best * d[1], o[2] + t_best * d[2]};
      double n[3] = {0, 0, 0}, col[3];
      if (kind == 0) {
        n[axis] = side ? -1.0 : 1.0;  // pointing into the room
        const int face = axis * 2 + side;
        const int u_ax = axis == 0 ? 2 : 0, v_ax = axis == 1 ? 2 : 1;
        const double u = p[u_ax], v = p[v_ax];
        double base[3];
        hue_to_rgb(wall_hue_[face], face == 3 ? 0.25 : 0.45, 0.85, base);
        double shade;
        if (face == 3) {  // floor: tiles with grain
          const bool odd = (static_cast<std::int64_t>(std::floor(u / 0.5)) + static_cast<std::int64_t>(std::floor(v / 0.5))) & 1;
          shade = (odd ? 0.55 : 0.85) * (0.75 + 0.25 * fbm(u * 6.0, v * 1.5, seed + 11));
        } else if (face == 2) {  // ceiling: panels
          const double gu = u / 0.8 - std::floor(u / 0.8), gv = v / 0.8 - std::floor(v / 0.8);
          shade = (gu < 0.04 || gv < 0.04) ? 0.45 : 0.95 - 0.1 * value_noise(u * 3, v * 3, seed + 12);
        } else if (face % 2 == 0) {  // bricks
          const double row = std::floor(v / 0.25);
          const double off = static_cast<std::int64_t>(row) & 1 ? 0.25 : 0.0;
          const double bu = (u + off) / 0.5 - std::floor((u + off) / 0.5), bv = v / 0.25 - row;
          const double mortar = (bu < 0.05 || bv < 0.08) ? 0.5 : 1.0;
          shade = mortar * (0.7 + 0.3 * hash01(static_cast<std::int64_t>(std::floor((u + off) / 0.5)), static_cast<std::int64_t>(row), seed + face));
        } else {  // blotches and stripes
          shade = 0.55 + 0.45 * fbm(u * 1.7, v * 1.7, seed + 20 + face);
          if (std::fmod(std::abs(u) + 10.0, 0.6) < 0.06) shade *= 0.6;
        }
        for (int i = 0; i < 3; ++i) col[i] = base[i] * shade;
      } else if (kind == 1) {
        const Box& b = boxes_[obj];
        n[axis] = side ? 1.0 : -1.0;
        const double chk = ((static_cast<std::int64_t>(std::floor(p[0] * 8)) + static_cast<std::int64_t>(std::floor(p[1] * 8)) +
                             static_cast<std::int64_t>(std::floor(p[2] * 8))) & 1) ? 0.75 : 1.0;
        for (int i = 0; i < 3; ++i) col[i] = b.color[i] * chk;
      } else {
        const Sphere& s = spheres_[obj];
        for (int i = 0; i < 3; ++i) n[i] = (p[i] - s.c[i]) / s.r;
        const double lat = std::atan2(n[1], std::sqrt(n[0] * n[0] + n[2] * n[2])), lon = std::atan2(n[2], n[0]);
        const double band = (static_cast<std::int64_t>(std::floor(lat * 4)) + static_cast<std::int64_t>(std::floor(lon * 4))) & 1 ? 0.7 : 1.0;
        for (int i = 0; i < 3; ++i) col[i] = s.color[i] * band;
      }
      double l[3] = {light[0] - p[0], light[1] - p[1], light[2] - p[2]};
      const double ll = std::sqrt(l[0] * l[0] + l[1] * l[1] + l[2] * l[2]);
      const double lambert = std::max(0.0, (n[0] * l[0] + n[1] * l[1] + n[2] * l[2]) / ll);
      const double light_k = 0.35 + 0.75 * lambert / (1.0 + 0.05 * ll * ll);
      std::uint8_t* px = rgb.pixel(x, y);
      for (int i = 0; i < 3; ++i) {
        const double v = std::sqrt(std::max(0.0, col[i] * light_k)) * 255.0;  // gamma 2
        px[i] = static_cast<std::uint8_t>(std::min(255.0, v + 0.5));
      }
      if (depth) depth->data[static_cast<std::size_t>(y) * w + x] = static_cast<float>(t_best);
    }
  }
}

}  // namespace afg::eval
