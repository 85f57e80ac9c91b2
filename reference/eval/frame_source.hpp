// Sequence sources: one small interface over image folders, TUM RGB-D sequences, KITTI odometry sequences and
// synthetic scenes.
//
//   auto src = afg::eval::open_source("synthetic:room,frames=30", {});
//   while (auto f = src->next()) { use(f->image, f->timestamp, f->pose); }
//
// Input forms (open_source):
//   "synthetic:..."        synthetic scene (see synthetic.hpp): GT pose and depth per frame
//   folder with rgb.txt    TUM RGB-D: images listed in rgb.txt; GT pose from groundtruth.txt when present,
//                          associated to each image timestamp within 0.02 s (frames without a match have none)
//   folder with image_2/   KITTI odometry: image_2/*.png natural-sorted; timestamps from times.txt (else the frame
//                          index); GT poses (camera 0) from poses.txt in the folder, or ../../poses/<name>.txt
//   any other folder       its PNG/JPEG/BMP images, natural-sorted, timestamp = frame index
// stride N keeps frames 0, N, 2N, ...; max_frames > 0 stops after that many delivered frames.
// next() decodes lazily and throws FormatError/IoError naming the file on a corrupt or missing image.
#pragma once

#include <cstddef>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "eval/depth_metrics.hpp"
#include "eval/image.hpp"
#include "eval/synthetic.hpp"
#include "eval/trajectory.hpp"

namespace afg::eval {

struct Frame {
  std::size_t index = 0;      // position in the delivered stream (0, 1, 2, ...)
  std::size_t source_index = 0;  // position in the underlying sequence (before stride)
  double timestamp = 0.0;
  std::string name;           // file path, or "synthetic:<frame>"
  Image image;
  std::optional<Pose> gt_pose;       // camera-to-world
  std::optional<DepthMap> gt_depth;  // metres
};

class FrameSource {
 public:
  virtual ~FrameSource() = default;
  // The next frame, or nullopt at the end.
  virtual std::optional<Frame> next() = 0;
  // Frames this source will deliver in total (after stride and max_frames).
  virtual std::size_t size() const = 0;
  virtual std::string describe() const = 0;
  // Intrinsics when the source knows them (synthetic scenes).
  virtual std::optional<Intrinsics> intrinsics() const { return std::nullopt; }
};

struct SourceOptions {
  std::size_t stride = 1;
  std::size_t max_frames = 0;  // 0: all
  bool load_depth = true;      // synthetic: render GT depth too
};

// Throws FormatError/IoError naming the path when the input cannot be opened or holds no frame.
std::unique_ptr<FrameSource> open_source(const std::string& input, const SourceOptions& options = {});

// Wraps another source and appends `copies` pixel-identical copies of its last frame (the redundancy probe):
// timestamps continue at the last frame interval (1 when unknown); the GT pose and depth of the last frame are held.
std::unique_ptr<FrameSource> append_copies(std::unique_ptr<FrameSource> inner, std::size_t copies);

}  // namespace afg::eval
