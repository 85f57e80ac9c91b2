#include "eval/frame_source.hpp"

#include <filesystem>
#include <fstream>

#include "eval/error.hpp"
#include "eval/text_util.hpp"

namespace afg::eval {
namespace {

namespace fs = std::filesystem;

struct Entry {
  std::string path;
  double timestamp = 0;
  std::optional<Pose> pose;
};

std::size_t delivered_count(std::size_t n, const SourceOptions& o) {
  const std::size_t stride = o.stride == 0 ? 1 : o.stride;
  std::size_t k = n == 0 ? 0 : (n - 1) / stride + 1;
  if (o.max_frames > 0 && k > o.max_frames) k = o.max_frames;
  return k;
}

class ListSource final : public FrameSource {
 public:
  ListSource(std::vector<Entry> entries, SourceOptions opt, std::string what)
      : entries_(std::move(entries)), opt_(opt), what_(std::move(what)) {
    if (opt_.stride == 0) opt_.stride = 1;
  }
  std::optional<Frame> next() override {
    if (delivered_ >= size()) return std::nullopt;
    const std::size_t i = delivered_ * opt_.stride;
    const Entry& e = entries_[i];
    Frame f;
    f.index = delivered_;
    f.source_index = i;
    f.timestamp = e.timestamp;
    f.name = e.path;
    f.image = load_image(e.path);
    f.gt_pose = e.pose;
    ++delivered_;
    return f;
  }
  std::size_t size() const override { return delivered_count(entries_.size(), opt_); }
  std::string describe() const override { return what_; }

 private:
  std::vector<Entry> entries_;
  SourceOptions opt_;
  std::string what_;
  std::size_t delivered_ = 0;
};

class SyntheticSource final : public FrameSource {
 public:
  SyntheticSource(const SyntheticSpec& spec, SourceOptions opt) : scene_(spec), opt_(opt) {
    if (opt_.stride == 0) opt_.stride = 1;
  }
  std::optional<Frame> next() override {
    if (delivered_ >= size()) return std::nullopt;
    const int i = static_cast<int>(delivered_ * opt_.stride);
    Frame f;
    f.index = delivered_;
    f.source_index = static_cast<std::size_t>(i);
    f.timestamp = scene_.timestamp(i);
    f.name = "synthetic:" + std::to_string(i);
    f.gt_pose = scene_.pose(i);
    DepthMap depth;
    scene_.render(i, f.image, opt_.load_depth ? &depth : nullptr);
    if (opt_.load_depth) f.gt_depth = std::move(depth);
    ++delivered_;
    return f;
  }
  std::size_t size() const override { return delivered_count(static_cast<std::size_t>(scene_.frames()), opt_); }
  std::string describe() const override { return to_string(scene_.spec()); }
  std::optional<Intrinsics> intrinsics() const override { return scene_.intrinsics(); }

 private:
  SyntheticScene scene_;
  SourceOptions opt_;
  std::size_t delivered_ = 0;
};

class CopiesSource final : public FrameSource {
 public:
  CopiesSource(std::unique_ptr<FrameSource> inner, std::size_t copies) : inner_(std::move(inner)), copies_(copies) {}
  std::optional<Frame> next() override {
    if (!inner_done_) {
      if (auto f = inner_->next()) {
        if (last_) interval_ = f->timestamp - last_->timestamp;
        last_ = *f;
        return f;
      }
      inner_done_ = true;
    }
    if (!last_ || emitted_ >= copies_) return std::nullopt;
    Frame f = *last_;
    ++emitted_;
    f.index = last_->index + emitted_;
    f.timestamp = last_->timestamp + interval_ * static_cast<double>(emitted_);
    if (f.gt_pose) f.gt_pose->timestamp = f.timestamp;
    f.name = last_->name + " (copy " + std::to_string(emitted_) + ")";
    return f;
  }
  std::size_t size() const override { return inner_->size() + copies_; }
  std::string describe() const override { return inner_->describe() + " + " + std::to_string(copies_) + " copies of its last frame"; }
  std::optional<Intrinsics> intrinsics() const override { return inner_->intrinsics(); }

 private:
  std::unique_ptr<FrameSource> inner_;
  std::size_t copies_;
  std::optional<Frame> last_;
  double interval_ = 1.0;
  bool inner_done_ = false;
  std::size_t emitted_ = 0;
};

std::vector<double> read_times(const std::string& path) {
  std::vector<double> t;
  detail::for_each_data_line(path, [&](const std::string& line, std::size_t line_no) {
    const auto f = detail::split_fields(line);
    double v = 0;
    if (f.size() != 1 || !detail::parse_double(f[0], v))
      throw FormatError(path + ":" + std::to_string(line_no) + ": expected one timestamp per line, got " + detail::quote_line(line));
    t.push_back(v);
  });
  return t;
}

std::unique_ptr<FrameSource> open_tum(const fs::path& dir, const SourceOptions& opt) {
  const auto list = read_tum_list((dir / "rgb.txt").string());
  if (list.empty()) throw FormatError("'" + (dir / "rgb.txt").string() + "' lists no image");
  std::vector<Entry> entries;
  for (const auto& e : list) entries.push_back({(dir / e.file).string(), e.timestamp, std::nullopt});
  const fs::path gt_path = dir / "groundtruth.txt";
  std::string what = "TUM RGB-D sequence " + dir.string() + " (" + std::to_string(list.size()) + " images";
  if (fs::exists(gt_path)) {
    const Trajectory gt = read_tum(gt_path.string());
    std::vector<double> ti, tg;
    for (const auto& e : entries) ti.push_back(e.timestamp);
    for (const auto& p : gt) tg.push_back(p.timestamp);
    const auto pairs = associate(ti, tg);
    for (const auto& [i, g] : pairs) {
      entries[i].pose = gt[g];
      entries[i].pose->timestamp = entries[i].timestamp;
    }
    what += ", " + std::to_string(pairs.size()) + " with ground truth";
  }
  return std::make_unique<ListSource>(std::move(entries), opt, what + ")");
}

std::unique_ptr<FrameSource> open_kitti(const fs::path& dir, const SourceOptions& opt) {
  const auto images = list_images((dir / "image_2").string());
  if (images.empty()) throw FormatError("KITTI folder '" + (dir / "image_2").string() + "' holds no image");
  std::vector<Entry> entries;
  for (std::size_t i = 0; i < images.size(); ++i) entries.push_back({images[i], static_cast<double>(i), std::nullopt});
  if (fs::exists(dir / "times.txt")) {
    const auto t = read_times((dir / "times.txt").string());
    if (t.size() != entries.size())
      throw FormatError("'" + (dir / "times.txt").string() + "' has " + std::to_string(t.size()) + " timestamps for " +
                        std::to_string(entries.size()) + " images");
    for (std::size_t i = 0; i < t.size(); ++i) entries[i].timestamp = t[i];
  }
  fs::path poses = dir / "poses.txt";
  if (!fs::exists(poses)) poses = dir.parent_path().parent_path() / "poses" / (dir.filename().string() + ".txt");
  std::string what = "KITTI sequence " + dir.string() + " (" + std::to_string(images.size()) + " images";
  if (fs::exists(poses)) {
    const Trajectory gt = read_kitti(poses.string());
    if (gt.size() != entries.size())
      throw FormatError("'" + poses.string() + "' has " + std::to_string(gt.size()) + " poses for " +
                        std::to_string(entries.size()) + " images");
    for (std::size_t i = 0; i < gt.size(); ++i) {
      entries[i].pose = gt[i];
      entries[i].pose->timestamp = entries[i].timestamp;
    }
    what += ", poses " + poses.string();
  }
  return std::make_unique<ListSource>(std::move(entries), opt, what + ")");
}

}  // namespace

std::unique_ptr<FrameSource> open_source(const std::string& input, const SourceOptions& opt) {
  if (is_synthetic_spec(input)) return std::make_unique<SyntheticSource>(parse_synthetic_spec(input), opt);
  std::error_code ec;
  const fs::path dir(input);
  if (!fs::is_directory(dir, ec))
    throw IoError("input '" + input + "' is neither a folder nor a synthetic spec (synthetic:room,frames=N,...)");
  if (fs::exists(dir / "rgb.txt")) return open_tum(dir, opt);
  if (fs::is_directory(dir / "image_2")) return open_kitti(dir, opt);
  const auto images = list_images(input);
  if (images.empty()) throw FormatError("folder '" + input + "' holds no PNG, JPEG or BMP image");
  std::vector<Entry> entries;
  for (std::size_t i = 0; i < images.size(); ++i) entries.push_back({images[i], static_cast<double>(i), std::nullopt});
  return std::make_unique<ListSource>(std::move(entries), opt,
                                      "image folder " + input + " (" + std::to_string(images.size()) + " images)");
}

std::unique_ptr<FrameSource> append_copies(std::unique_ptr<FrameSource> inner, std::size_t copies) {
  return std::make_unique<CopiesSource>(std::move(inner), copies);
}

}  // namespace afg::eval
