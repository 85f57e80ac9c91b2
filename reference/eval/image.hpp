// 8-bit RGB images: loading (PNG, JPEG, BMP via stb), PNG writing, PIL-compatible resampling and the CUT3R demo
// preprocessing (`load_images` in CUT3R/TTT3R src/dust3r/utils/image.py).
//
// Preprocessing for an image of W1 x H1 and model size `size`:
//   size == 224: long side L = round(224 · max(W1/H1, H1/W1)) (so the short side becomes ≈ 224);
//   otherwise:   L = size.
//   Resize so the long side is L: new = round(x · L / max(W1, H1)) per axis (round half to even, as Python),
//     LANCZOS when max(W1, H1) > L, BICUBIC otherwise; no resampling when the size does not change.
//   Centre crop, cx = W//2, cy = H//2:
//     size == 224: square of side 2·min(cx, cy);
//     otherwise:   2·halfw x 2·halfh with halfw = (2cx // 16)·8, halfh = (2cy // 16)·8 (multiples of 16), and for a
//                  square image unless square_ok: halfh = 3·halfw / 4 (a 4:3 crop).
//   Normalise: v = (x / 255 − 0.5) / 0.5 ∈ [−1, 1], float CHW [3 x H x W].
// Resampling follows Pillow's separable resampler (horizontal pass, then vertical, support scaled by the
// downscale factor, coefficients normalised then quantised to 22 fractional bits, 8-bit rounding and clipping
// after each pass), so PNG inputs should give Pillow's pixels. Known differences from PIL: stb's JPEG decoder
// (IDCT, chroma upsampling) may differ from libjpeg by a few levels; EXIF orientation is not applied; 16-bit PNGs
// are reduced to 8 bits by stb (v >> 8).
#pragma once

#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

namespace afg::eval {

// Row-major [height x width x 3] bytes.
struct Image {
  int width = 0, height = 0;
  std::vector<std::uint8_t> rgb;

  Image() = default;
  Image(int w, int h) : width(w), height(h), rgb(static_cast<std::size_t>(w) * h * 3, 0) {}
  std::uint8_t* pixel(int x, int y) { return rgb.data() + (static_cast<std::size_t>(y) * width + x) * 3; }
  const std::uint8_t* pixel(int x, int y) const { return rgb.data() + (static_cast<std::size_t>(y) * width + x) * 3; }
  bool operator==(const Image& o) const { return width == o.width && height == o.height && rgb == o.rgb; }
  bool operator!=(const Image& o) const { return !(*this == o); }
};

// Largest image accepted by the loaders (pixels); larger headers are refused before any allocation.
constexpr std::size_t kMaxImagePixels = std::size_t{1} << 27;

// Throws IoError (cannot read) or FormatError naming the file: unknown format, corrupt data, truncated file
// (a PNG without IEND, a JPEG without its end-of-image marker), or too large.
Image load_image(const std::string& path);
// Same checks on bytes in memory; `name` is used in messages.
Image decode_image(const std::uint8_t* data, std::size_t size, const std::string& name);
// Throws IoError when the file cannot be written completely.
void write_png(const std::string& path, const Image& image);

enum class ResampleFilter { kBicubic, kLanczos };
// Pillow's Image.resize(size, filter) for an RGB image.
Image resize(const Image& image, int width, int height, ResampleFilter filter);

struct PreprocessOptions {
  int size = 512;          // the model's long side (512) or 224
  bool square_ok = false;  // keep square crops of square images (CUT3R's default is false)
};

struct CropPlan {
  int source_width = 0, source_height = 0;
  int resized_width = 0, resized_height = 0;
  ResampleFilter filter = ResampleFilter::kBicubic;
  bool resample = false;  // false when the resize keeps the size
  int crop_x = 0, crop_y = 0, width = 0, height = 0;  // crop box in the resized image; the model's input size
};

// Throws FormatError when the crop would be empty (an image too thin for the model size).
CropPlan plan_preprocess(int width, int height, const PreprocessOptions& options = {});

struct Preprocessed {
  CropPlan plan;
  Image image;             // the resized and cropped 8-bit image (colours for point clouds)
  std::vector<float> chw;  // [3 x plan.height x plan.width], (x/255 − 0.5)/0.5
};
Preprocessed preprocess(const Image& image, const PreprocessOptions& options = {});

// Natural order: digit runs compare by value ("frame2" < "frame10"), the rest byte-wise.
bool natural_less(const std::string& a, const std::string& b);
// The files of a folder with extension .png, .jpg, .jpeg or .bmp (any case), natural-sorted, as full paths.
// Throws IoError when the folder cannot be listed.
std::vector<std::string> list_images(const std::string& folder);

}  // namespace afg::eval
