// Depth map files.
//   16-bit PNG: greyscale, bit depth 16, value = round(depth · units_per_metre) clamped to [0, 65535]; 0 = invalid
//     (depth ≤ 0 or not finite). units_per_metre = 1000 (millimetres) for our outputs; TUM RGB-D uses 5000.
//   .npy (NumPy format 1.0): little-endian float32 '<f4', C order, shape (height, width); also read: '<f8'.
// Readers throw FormatError naming the file and what is wrong (not a 16-bit greyscale PNG, a bad .npy header,
// a short payload); writers throw IoError when the file cannot be written completely.
#pragma once

#include <string>

#include "eval/depth_metrics.hpp"

namespace afg::eval {

constexpr double kMillimetresPerMetre = 1000.0;

void write_depth_png16(const std::string& path, const DepthMap& depth, double units_per_metre = kMillimetresPerMetre);
DepthMap read_depth_png16(const std::string& path, double units_per_metre = kMillimetresPerMetre);

void write_npy(const std::string& path, const DepthMap& depth);
DepthMap read_npy(const std::string& path);

// Either format by extension (.png → 16-bit PNG with units_per_metre, .npy → float metres).
DepthMap read_depth(const std::string& path, double png_units_per_metre = kMillimetresPerMetre);

}  // namespace afg::eval
