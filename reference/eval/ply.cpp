#include "eval/ply.hpp"

#include <cmath>
#include <cstring>
#include <fstream>
#include <limits>
#include <sstream>

#include "eval/error.hpp"
#include "eval/text_util.hpp"

namespace afg::eval {

std::size_t PointCloudBuilder::KeyHash::operator()(const Key& k) const {
  std::uint64_t h = static_cast<std::uint64_t>(k.x) * 0x9E3779B97F4A7C15ull;
  h ^= static_cast<std::uint64_t>(k.y) * 0xC2B2AE3D27D4EB4Full + (h << 6) + (h >> 2);
  h ^= static_cast<std::uint64_t>(k.z) * 0x165667B19E3779F9ull + (h << 6) + (h >> 2);
  return static_cast<std::size_t>(h);
}

PointCloudBuilder::PointCloudBuilder(double voxel_size, std::size_t max_points) : voxel_(voxel_size), max_points_(max_points) {
  if (!(voxel_size >= 0) || !std::isfinite(voxel_size))
    throw FormatError("voxel size must be a finite non-negative number, got " + std::to_string(voxel_size));
}

void PointCloudBuilder::add(const float* xyz, const std::uint8_t* rgb, const float* conf, std::size_t n, float min_conf) {
  offered_ += n;
  has_confidence_ = has_confidence_ || conf != nullptr;
  for (std::size_t i = 0; i < n; ++i) {
    if (conf && !(conf[i] >= min_conf)) continue;
    const float* p = xyz + 3 * i;
    if (!std::isfinite(p[0]) || !std::isfinite(p[1]) || !std::isfinite(p[2])) continue;
    const std::uint8_t* c = rgb + 3 * i;
    const float q = conf ? conf[i] : std::numeric_limits<float>::quiet_NaN();
    if (voxel_ <= 0) {
      if (accepted_++ % keep_every_ != 0) continue;
      points_.xyz.push_back({p[0], p[1], p[2]});
      points_.rgb.push_back({c[0], c[1], c[2]});
      points_.confidence.push_back(q);
      if (max_points_ > 0 && points_.size() > max_points_) {
        std::size_t k = 0;
        for (std::size_t j = 0; j < points_.size(); j += 2, ++k) {
          points_.xyz[k] = points_.xyz[j];
          points_.rgb[k] = points_.rgb[j];
          points_.confidence[k] = points_.confidence[j];
        }
        points_.xyz.resize(k);
        points_.rgb.resize(k);
        points_.confidence.resize(k);
        keep_every_ *= 2;
      }
      continue;
    }
    const double fx = std::floor(p[0] / voxel_), fy = std::floor(p[1] / voxel_), fz = std::floor(p[2] / voxel_);
    if (std::abs(fx) > 9e15 || std::abs(fy) > 9e15 || std::abs(fz) > 9e15) continue;  // beyond int64 voxel indices
    const Key k{static_cast<std::int64_t>(fx), static_cast<std::int64_t>(fy), static_cast<std::int64_t>(fz)};
    auto found = index_.find(k);
    if (found == index_.end()) {
      if (max_points_ > 0 && voxels_.size() >= max_points_) continue;
      found = index_.emplace(k, voxels_.size()).first;
      voxels_.emplace_back();
    }
    auto it = found;
    Accumulator& a = voxels_[it->second];
    a.sx += p[0], a.sy += p[1], a.sz += p[2];
    a.r += c[0], a.g += c[1], a.b += c[2];
    a.conf += q;
    ++a.count;
  }
}

std::size_t PointCloudBuilder::size() const { return voxel_ > 0 ? voxels_.size() : points_.size(); }

PointCloud PointCloudBuilder::cloud() const {
  if (voxel_ <= 0) {
    PointCloud out = points_;
    if (!has_confidence_) out.confidence.clear();
    return out;
  }
  PointCloud out;
  out.xyz.reserve(voxels_.size());
  out.rgb.reserve(voxels_.size());
  for (const Accumulator& a : voxels_) {
    const double n = static_cast<double>(a.count);
    out.xyz.push_back({static_cast<float>(a.sx / n), static_cast<float>(a.sy / n), static_cast<float>(a.sz / n)});
    auto avg = [&](std::uint64_t s) { return static_cast<std::uint8_t>((s + a.count / 2) / a.count); };
    out.rgb.push_back({avg(a.r), avg(a.g), avg(a.b)});
    if (has_confidence_) out.confidence.push_back(static_cast<float>(a.conf / n));
  }
  return out;
}

void write_ply(const std::string& path, const PointCloud& cloud) {
  if (cloud.rgb.size() != cloud.xyz.size())
    throw FormatError("write_ply '" + path + "': " + std::to_string(cloud.xyz.size()) + " positions but " +
                      std::to_string(cloud.rgb.size()) + " colours");
  const bool conf = !cloud.confidence.empty();
  if (conf && cloud.confidence.size() != cloud.xyz.size())
    throw FormatError("write_ply '" + path + "': " + std::to_string(cloud.xyz.size()) + " positions but " +
                      std::to_string(cloud.confidence.size()) + " confidences");
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  if (!out) throw IoError("cannot open '" + path + "' for writing");
  out << "ply\nformat binary_little_endian 1.0\ncomment written by afg\nelement vertex " << cloud.size()
      << "\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nproperty uchar green\n"
         "property uchar blue\n"
      << (conf ? "property float confidence\n" : "") << "end_header\n";
  std::vector<char> buf;
  constexpr std::size_t kBatch = 1 << 16;
  buf.reserve(kBatch * 19);
  auto f32 = [&](float v) {
    std::uint32_t u;
    std::memcpy(&u, &v, 4);
    for (int b = 0; b < 4; ++b) buf.push_back(static_cast<char>(u >> (8 * b)));
  };
  for (std::size_t i = 0; i < cloud.size(); ++i) {
    for (int k = 0; k < 3; ++k) f32(cloud.xyz[i][k]);
    for (int k = 0; k < 3; ++k) buf.push_back(static_cast<char>(cloud.rgb[i][k]));
    if (conf) f32(cloud.confidence[i]);
    if (buf.size() >= kBatch * 15) out.write(buf.data(), static_cast<std::streamsize>(buf.size())), buf.clear();
  }
  out.write(buf.data(), static_cast<std::streamsize>(buf.size()));
  out.flush();
  if (!out) throw IoError("could not write '" + path + "' completely (disk full or not writable?)");
}

PointCloud read_ply(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw IoError("cannot open '" + path + "' for reading");
  auto bad = [&](std::size_t line, const std::string& what) {
    return FormatError(path + ":" + std::to_string(line) + ": " + what);
  };
  std::string line;
  std::size_t line_no = 0;
  auto next_line = [&]() -> bool {
    if (!std::getline(in, line)) return false;
    ++line_no;
    if (!line.empty() && line.back() == '\r') line.pop_back();
    return true;
  };
  if (!next_line() || line != "ply") throw bad(1, "expected the magic line 'ply'");
  bool format_ok = false, in_vertex = false, after_vertex = false;
  long long vertices = -1;
  struct Prop { std::string name; int size; };
  std::vector<Prop> props;
  bool done = false;
  while (next_line()) {
    const auto f = detail::split_fields(line);
    if (f.empty() || f[0] == "comment" || f[0] == "obj_info") continue;
    if (f[0] == "end_header") { done = true; break; }
    if (f[0] == "format") {
      if (f.size() != 3 || f[1] != "binary_little_endian") throw bad(line_no, "only 'format binary_little_endian 1.0' is supported, got " + detail::quote_line(line));
      format_ok = true;
    } else if (f[0] == "element") {
      if (f.size() != 3) throw bad(line_no, "expected 'element NAME COUNT', got " + detail::quote_line(line));
      if (in_vertex) after_vertex = true;
      in_vertex = f[1] == "vertex";
      if (in_vertex) {
        if (vertices >= 0) throw bad(line_no, "a second vertex element");
        if (!detail::parse_int(f[2], vertices) || vertices < 0 || vertices > (1ll << 32))
          throw bad(line_no, "bad vertex count '" + f[2] + "'");
      } else if (vertices < 0) {
        throw bad(line_no, "element '" + f[1] + "' before the vertex element is not supported");
      }
    } else if (f[0] == "property") {
      if (!in_vertex) continue;  // properties of later elements: ignored (their data is never read)
      if (f.size() != 3) throw bad(line_no, "expected 'property TYPE NAME' (lists are not supported), got " + detail::quote_line(line));
      const std::string& t = f[1];
      int size = 0;
      if (t == "char" || t == "uchar" || t == "int8" || t == "uint8") size = 1;
      else if (t == "short" || t == "ushort" || t == "int16" || t == "uint16") size = 2;
      else if (t == "int" || t == "uint" || t == "float" || t == "int32" || t == "uint32" || t == "float32") size = 4;
      else if (t == "double" || t == "float64") size = 8;
      else throw bad(line_no, "unknown property type '" + t + "'");
      const std::string& n = f[2];
      if ((n == "x" || n == "y" || n == "z") && size != 4) throw bad(line_no, "property " + n + " must be float");
      if ((n == "red" || n == "green" || n == "blue") && size != 1) throw bad(line_no, "property " + n + " must be uchar");
      if (n == "confidence" && t != "float" && t != "float32") throw bad(line_no, "property confidence must be float");
      props.push_back({n, size});
    } else {
      throw bad(line_no, "unexpected header line " + detail::quote_line(line));
    }
    if (line_no > 10000) throw bad(line_no, "header too long");
  }
  (void)after_vertex;
  if (!done) throw bad(line_no, "missing 'end_header'");
  if (!format_ok) throw bad(line_no, "missing the format line");
  if (vertices < 0) throw bad(line_no, "no vertex element");
  int off[6] = {-1, -1, -1, -1, -1, -1};
  const char* names[6] = {"x", "y", "z", "red", "green", "blue"};
  int record = 0, conf_off = -1;
  for (const Prop& p : props) {
    for (int k = 0; k < 6; ++k)
      if (p.name == names[k]) off[k] = record;
    if (p.name == "confidence") conf_off = record;
    record += p.size;
  }
  for (int k = 0; k < 6; ++k)
    if (off[k] < 0) throw bad(line_no, std::string("the vertex element has no property '") + names[k] + "'");
  PointCloud cloud;
  const auto n = static_cast<std::size_t>(vertices);
  std::vector<char> rec(static_cast<std::size_t>(record));
  for (std::size_t i = 0; i < n; ++i) {
    if (!in.read(rec.data(), record))
      throw FormatError("truncated PLY '" + path + "': vertex " + std::to_string(i) + " of " + std::to_string(n) + " is missing");
    auto f32 = [&](int at) {
      std::uint32_t u = 0;
      for (int b = 0; b < 4; ++b) u |= std::uint32_t(static_cast<unsigned char>(rec[at + b])) << (8 * b);
      float v;
      std::memcpy(&v, &u, 4);
      return v;
    };
    cloud.xyz.push_back({f32(off[0]), f32(off[1]), f32(off[2])});
    if (conf_off >= 0) cloud.confidence.push_back(f32(conf_off));
    cloud.rgb.push_back({static_cast<std::uint8_t>(rec[off[3]]), static_cast<std::uint8_t>(rec[off[4]]),
                         static_cast<std::uint8_t>(rec[off[5]])});
  }
  return cloud;
}

}  // namespace afg::eval
