// Coloured point clouds and binary PLY files.
//
// File layout written: "ply / format binary_little_endian 1.0 / element vertex N / property float x|y|z /
// property uchar red|green|blue [/ property float confidence] / end_header", then N records of 15 bytes
// (3 float32 LE + 3 uint8), 19 with the confidence (+ 1 float32 LE), written when the cloud has one.
// PointCloudBuilder keeps a point when its confidence ≥ min_confidence and its position is finite; with
// voxel_size v > 0 it keeps one point per occupied voxel floor(p / v): the mean position, mean colour and mean
// confidence of the points that fell in it, in order of first occupation (deterministic). The cloud carries a
// confidence when add() was given one (NaN for the points of calls without).
// Memory bound: with max_points > 0 the builder never holds more than max_points points: when full it drops every
// other point held and from then on keeps only every 2^k-th offered point (a uniform, deterministic decimation);
// in voxel mode, new voxels are no longer opened once max_points voxels exist.
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>
#include <string>
#include <unordered_map>
#include <vector>

namespace afg::eval {

struct PointCloud {
  std::vector<std::array<float, 3>> xyz;
  std::vector<std::array<std::uint8_t, 3>> rgb;  // same length as xyz
  std::vector<float> confidence;                  // same length as xyz, or empty: no confidence
  std::size_t size() const { return xyz.size(); }
};

class PointCloudBuilder {
 public:
  explicit PointCloudBuilder(double voxel_size = 0.0, std::size_t max_points = 0);

  // xyz [n x 3] world coordinates, rgb [n x 3], confidence [n] (nullptr: keep all).
  void add(const float* xyz, const std::uint8_t* rgb, const float* confidence, std::size_t n, float min_confidence);
  std::size_t size() const;        // points (or voxels) held
  std::size_t offered() const { return offered_; }  // points passed to add()
  PointCloud cloud() const;

 private:
  struct Key {
    std::int64_t x, y, z;
    bool operator==(const Key& o) const { return x == o.x && y == o.y && z == o.z; }
  };
  struct KeyHash {
    std::size_t operator()(const Key& k) const;
  };
  struct Accumulator {
    double sx = 0, sy = 0, sz = 0;
    std::uint64_t r = 0, g = 0, b = 0, count = 0;
    double conf = 0;
  };
  double voxel_ = 0.0;
  std::size_t max_points_ = 0;
  std::size_t offered_ = 0;
  bool has_confidence_ = false;  // some add() was given a confidence
  std::size_t keep_every_ = 1, accepted_ = 0;  // keep accepted point #i iff i % keep_every_ == 0 (voxel_ == 0)
  PointCloud points_;                                 // voxel_ == 0
  std::vector<Accumulator> voxels_;                   // voxel_ > 0, in order of first occupation
  std::unordered_map<Key, std::size_t, KeyHash> index_;
};

// Throws IoError when the file cannot be written completely.
void write_ply(const std::string& path, const PointCloud& cloud);
// Reads binary little-endian PLY with a vertex element holding float x, y, z and uchar red, green, blue, and float
// confidence when the element has it (other vertex properties of fixed size are skipped; other elements must come
// after the vertices). Throws FormatError
// naming the file on anything else.
PointCloud read_ply(const std::string& path);

}  // namespace afg::eval
