#include "eval/image.hpp"

#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>

#include "eval/error.hpp"
#include "eval/stb_bridge.hpp"

namespace afg::eval {
namespace {

std::vector<std::uint8_t> read_file(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw IoError("cannot open image '" + path + "' for reading");
  in.seekg(0, std::ios::end);
  const std::streamoff n = in.tellg();
  if (n < 0) throw IoError("cannot read image '" + path + "'");
  in.seekg(0, std::ios::beg);
  std::vector<std::uint8_t> bytes(static_cast<std::size_t>(n));
  if (n > 0 && !in.read(reinterpret_cast<char*>(bytes.data()), n)) throw IoError("read error in image '" + path + "'");
  return bytes;
}

bool tail_contains(const std::uint8_t* data, std::size_t size, const char* needle, std::size_t needle_len,
                   std::size_t window) {
  const std::size_t start = size > window ? size - window : 0;
  for (std::size_t i = start; i + needle_len <= size; ++i)
    if (std::memcmp(data + i, needle, needle_len) == 0) return true;
  return false;
}

std::uint32_t le32(const std::uint8_t* p) {
  return std::uint32_t(p[0]) | std::uint32_t(p[1]) << 8 | std::uint32_t(p[2]) << 16 | std::uint32_t(p[3]) << 24;
}

// Truncation checks stb does not make (it pads missing data with zeros).
void check_complete(const std::uint8_t* d, std::size_t n, const std::string& name) {
  if (n >= 8 && std::memcmp(d, "\x89PNG\r\n\x1a\n", 8) == 0) {
    if (!tail_contains(d, n, "IEND", 4, 64))
      throw FormatError("truncated PNG '" + name + "': no IEND chunk at the end of its " + std::to_string(n) + " bytes");
  } else if (n >= 3 && d[0] == 0xFF && d[1] == 0xD8 && d[2] == 0xFF) {
    if (!tail_contains(d, n, "\xFF\xD9", 2, 64))
      throw FormatError("truncated JPEG '" + name + "': no end-of-image marker (FF D9) at the end of its " +
                        std::to_string(n) + " bytes");
  } else if (n >= 2 && d[0] == 'B' && d[1] == 'M') {
    if (n < 34) throw FormatError("truncated BMP '" + name + "': " + std::to_string(n) + " bytes");
    const std::uint32_t file_size = le32(d + 2), offset = le32(d + 10);
    const std::int32_t w = static_cast<std::int32_t>(le32(d + 18)), h = static_cast<std::int32_t>(le32(d + 22));
    const unsigned bpp = unsigned(d[28]) | unsigned(d[29]) << 8;
    const std::uint32_t compression = le32(d + 30);
    if (file_size > n)
      throw FormatError("truncated BMP '" + name + "': header says " + std::to_string(file_size) + " bytes, file has " +
                        std::to_string(n));
    if (compression == 0 && w > 0 && h != 0 && bpp > 0) {
      const std::uint64_t row = (std::uint64_t(w) * bpp + 31) / 32 * 4;
      const std::uint64_t need = std::uint64_t(offset) + row * std::uint64_t(h < 0 ? -std::int64_t(h) : h);
      if (need > n)
        throw FormatError("truncated BMP '" + name + "': pixel data needs " + std::to_string(need) + " bytes, file has " +
                          std::to_string(n));
    }
  }
}

// ---- Pillow-compatible separable resampling ------------------------------------------------------------------

constexpr int kPrecisionBits = 32 - 8 - 2;

double bicubic(double x) {
  constexpr double a = -0.5;
  x = std::abs(x);
  if (x < 1.0) return ((a + 2.0) * x - (a + 3.0)) * x * x + 1.0;
  if (x < 2.0) return (((x - 5.0) * x + 8.0) * x - 4.0) * a;
  return 0.0;
}

double sinc(double x) {
  if (x == 0.0) return 1.0;
  x *= 3.14159265358979323846;
  return std::sin(x) / x;
}

double lanczos3(double x) { return (-3.0 <= x && x < 3.0) ? sinc(x) * sinc(x / 3.0) : 0.0; }

struct Coefficients {
  int ksize = 0;
  std::vector<int> first, count;     // per output sample: first input sample and number of taps
  std::vector<std::int32_t> weight;  // [out x ksize], fixed point
};

Coefficients precompute(int in_size, int out_size, ResampleFilter filter) {
  const double filter_support = filter == ResampleFilter::kLanczos ? 3.0 : 2.0;
  const double scale = static_cast<double>(in_size) / out_size;
  const double filterscale = std::max(scale, 1.0);
  const double support = filter_support * filterscale;
  Coefficients c;
  c.ksize = static_cast<int>(std::ceil(support)) * 2 + 1;
  c.first.resize(out_size);
  c.count.resize(out_size);
  c.weight.assign(static_cast<std::size_t>(out_size) * c.ksize, 0);
  std::vector<double> k(c.ksize);
  for (int xx = 0; xx < out_size; ++xx) {
    const double center = (xx + 0.5) * scale;
    const double ss = 1.0 / filterscale;
    int xmin = static_cast<int>(center - support + 0.5);
    if (xmin < 0) xmin = 0;
    int xmax = static_cast<int>(center + support + 0.5);
    if (xmax > in_size) xmax = in_size;
    xmax -= xmin;
    double ww = 0.0;
    for (int x = 0; x < xmax; ++x) {
      const double w = filter == ResampleFilter::kLanczos ? lanczos3((x + xmin - center + 0.5) * ss)
                                                          : bicubic((x + xmin - center + 0.5) * ss);
      k[x] = w;
      ww += w;
    }
    for (int x = 0; x < xmax; ++x) {
      const double v = ww != 0.0 ? k[x] / ww : k[x];
      c.weight[static_cast<std::size_t>(xx) * c.ksize + x] =
          static_cast<std::int32_t>(v < 0 ? -0.5 + v * (1 << kPrecisionBits) : 0.5 + v * (1 << kPrecisionBits));
    }
    c.first[xx] = xmin;
    c.count[xx] = xmax;
  }
  return c;
}

std::uint8_t clip8(std::int64_t v) {
  v >>= kPrecisionBits;
  return static_cast<std::uint8_t>(v < 0 ? 0 : (v > 255 ? 255 : v));
}

Image resample_horizontal(const Image& in, int out_w, ResampleFilter filter) {
  const Coefficients c = precompute(in.width, out_w, filter);
  Image out(out_w, in.height);
  for (int y = 0; y < in.height; ++y) {
    for (int x = 0; x < out_w; ++x) {
      const std::int32_t* w = &c.weight[static_cast<std::size_t>(x) * c.ksize];
      std::int64_t s[3] = {1 << (kPrecisionBits - 1), 1 << (kPrecisionBits - 1), 1 << (kPrecisionBits - 1)};
      for (int k = 0; k < c.count[x]; ++k) {
        const std::uint8_t* p = in.pixel(c.first[x] + k, y);
        for (int ch = 0; ch < 3; ++ch) s[ch] += std::int64_t(p[ch]) * w[k];
      }
      std::uint8_t* o = out.pixel(x, y);
      for (int ch = 0; ch < 3; ++ch) o[ch] = clip8(s[ch]);
    }
  }
  return out;
}

Image resample_vertical(const Image& in, int out_h, ResampleFilter filter) {
  const Coefficients c = precompute(in.height, out_h, filter);
  Image out(in.width, out_h);
  for (int y = 0; y < out_h; ++y) {
    const std::int32_t* w = &c.weight[static_cast<std::size_t>(y) * c.ksize];
    for (int x = 0; x < in.width; ++x) {
      std::int64_t s[3] = {1 << (kPrecisionBits - 1), 1 << (kPrecisionBits - 1), 1 << (kPrecisionBits - 1)};
      for (int k = 0; k < c.count[y]; ++k) {
        const std::uint8_t* p = in.pixel(x, c.first[y] + k);
        for (int ch = 0; ch < 3; ++ch) s[ch] += std::int64_t(p[ch]) * w[k];
      }
      std::uint8_t* o = out.pixel(x, y);
      for (int ch = 0; ch < 3; ++ch) o[ch] = clip8(s[ch]);
    }
  }
  return out;
}

// Python's round() for the non-negative values used here: round half to even.
int py_round(double v) { return static_cast<int>(std::nearbyint(v)); }

std::string lower(std::string s) {
  for (char& c : s) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return s;
}

}  // namespace

Image decode_image(const std::uint8_t* data, std::size_t size, const std::string& name) {
  if (size == 0) throw FormatError("empty image file '" + name + "'");
  std::string why;
  if (!detail::stb_precheck(data, size, why)) throw FormatError("corrupt image '" + name + "': " + why);
  detail::DecodeInfo info;
  if (!detail::stb_info(data, size, info, why))
    throw FormatError("cannot decode image '" + name + "': " + why + " (expected PNG, JPEG or BMP)");
  if (info.width <= 0 || info.height <= 0 ||
      static_cast<std::size_t>(info.width) * static_cast<std::size_t>(info.height) > kMaxImagePixels)
    throw FormatError("image '" + name + "' has an unsupported size " + std::to_string(info.width) + "x" +
                      std::to_string(info.height) + " (at most " + std::to_string(kMaxImagePixels) + " pixels)");
  check_complete(data, size, name);
  Image img;
  if (!detail::stb_decode_rgb8(data, size, img.width, img.height, img.rgb, why))
    throw FormatError("corrupt image '" + name + "': " + why);
  return img;
}

Image load_image(const std::string& path) {
  const auto bytes = read_file(path);
  return decode_image(bytes.data(), bytes.size(), path);
}

void write_png(const std::string& path, const Image& image) {
  std::vector<std::uint8_t> png;
  if (image.width <= 0 || image.height <= 0 || image.rgb.size() != static_cast<std::size_t>(image.width) * image.height * 3)
    throw FormatError("write_png '" + path + "': image buffer does not match " + std::to_string(image.width) + "x" +
                      std::to_string(image.height) + "x3");
  if (!detail::stb_encode_png_rgb8(image.rgb.data(), image.width, image.height, png))
    throw IoError("cannot encode PNG '" + path + "'");
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  if (!out) throw IoError("cannot open '" + path + "' for writing");
  out.write(reinterpret_cast<const char*>(png.data()), static_cast<std::streamsize>(png.size()));
  out.flush();
  if (!out) throw IoError("could not write '" + path + "' completely (disk full or not writable?)");
}

Image resize(const Image& image, int width, int height, ResampleFilter filter) {
  if (width <= 0 || height <= 0) throw FormatError("resize: target size " + std::to_string(width) + "x" + std::to_string(height) + " is empty");
  if (image.width <= 0 || image.height <= 0) throw FormatError("resize: source image is empty");
  Image out = image;
  if (width != image.width) out = resample_horizontal(out, width, filter);
  if (height != image.height) out = resample_vertical(out, height, filter);
  return out;
}

CropPlan plan_preprocess(int width, int height, const PreprocessOptions& opt) {
  if (width <= 0 || height <= 0) throw FormatError("preprocess: empty image " + std::to_string(width) + "x" + std::to_string(height));
  if (opt.size <= 0) throw FormatError("preprocess: model size must be positive, got " + std::to_string(opt.size));
  CropPlan p;
  p.source_width = width;
  p.source_height = height;
  const double aspect = std::max(static_cast<double>(width) / height, static_cast<double>(height) / width);
  const int s = std::max(width, height);
  // the resized image must be one the loaders would accept (and its long side an int)
  const double long_edge_d = opt.size == 224 ? 224.0 * aspect : opt.size;
  const double resized_pixels = (long_edge_d / s) * width * ((long_edge_d / s) * height);
  if (!(resized_pixels <= static_cast<double>(kMaxImagePixels)))
    throw FormatError("preprocess: a " + std::to_string(width) + "x" + std::to_string(height) + " image at model size " +
                      std::to_string(opt.size) + " resizes to " + std::to_string(static_cast<long long>(resized_pixels)) +
                      " pixels: expected at most " + std::to_string(kMaxImagePixels) + " (the largest image the loaders accept)");
  const int long_edge = opt.size == 224 ? py_round(long_edge_d) : opt.size;
  p.filter = s > long_edge ? ResampleFilter::kLanczos : ResampleFilter::kBicubic;
  p.resized_width = py_round(static_cast<double>(width) * long_edge / s);
  p.resized_height = py_round(static_cast<double>(height) * long_edge / s);
  p.resample = p.resized_width != width || p.resized_height != height;
  const int cx = p.resized_width / 2, cy = p.resized_height / 2;
  int halfw, halfh;
  if (opt.size == 224) {
    halfw = halfh = std::min(cx, cy);
  } else {
    halfw = ((2 * cx) / 16) * 8;
    halfh = ((2 * cy) / 16) * 8;
    if (!opt.square_ok && p.resized_width == p.resized_height) halfh = py_round(3.0 * halfw / 4.0);
  }
  p.crop_x = cx - halfw;
  p.crop_y = cy - halfh;
  p.width = 2 * halfw;
  p.height = 2 * halfh;
  if (p.width <= 0 || p.height <= 0 || p.resized_width <= 0 || p.resized_height <= 0)
    throw FormatError("preprocess: a " + std::to_string(width) + "x" + std::to_string(height) + " image gives an empty " +
                      std::to_string(p.width) + "x" + std::to_string(p.height) + " crop at model size " + std::to_string(opt.size));
  return p;
}

Preprocessed preprocess(const Image& image, const PreprocessOptions& opt) {
  Preprocessed out;
  out.plan = plan_preprocess(image.width, image.height, opt);
  const CropPlan& p = out.plan;
  const Image resized = p.resample ? resize(image, p.resized_width, p.resized_height, p.filter) : image;
  out.image = Image(p.width, p.height);
  for (int y = 0; y < p.height; ++y)
    std::memcpy(out.image.pixel(0, y), resized.pixel(p.crop_x, p.crop_y + y), static_cast<std::size_t>(p.width) * 3);
  const std::size_t plane = static_cast<std::size_t>(p.width) * p.height;
  out.chw.resize(plane * 3);
  for (std::size_t i = 0; i < plane; ++i)
    for (int c = 0; c < 3; ++c)
      out.chw[c * plane + i] = (static_cast<float>(out.image.rgb[i * 3 + c]) / 255.0f - 0.5f) / 0.5f;
  return out;
}

bool natural_less(const std::string& a, const std::string& b) {
  std::size_t i = 0, j = 0;
  int zeros_tiebreak = 0;  // first difference in leading zeros of equal numbers: fewer zeros first
  auto digit = [](char c) { return c >= '0' && c <= '9'; };
  while (i < a.size() && j < b.size()) {
    if (digit(a[i]) && digit(b[j])) {
      std::size_t ie = i, je = j;
      while (ie < a.size() && digit(a[ie])) ++ie;
      while (je < b.size() && digit(b[je])) ++je;
      std::size_t iz = i, jz = j;  // skip leading zeros
      while (iz + 1 < ie && a[iz] == '0') ++iz;
      while (jz + 1 < je && b[jz] == '0') ++jz;
      const std::size_t la = ie - iz, lb = je - jz;
      if (la != lb) return la < lb;
      const int c = a.compare(iz, la, b, jz, lb);
      if (c != 0) return c < 0;
      if (zeros_tiebreak == 0 && ie - i != je - j) zeros_tiebreak = ie - i < je - j ? -1 : 1;
      i = ie;
      j = je;
    } else {
      if (a[i] != b[j]) return static_cast<unsigned char>(a[i]) < static_cast<unsigned char>(b[j]);
      ++i;
      ++j;
    }
  }
  if (a.size() - i != b.size() - j) return a.size() - i < b.size() - j;
  return zeros_tiebreak < 0;
}

std::vector<std::string> list_images(const std::string& folder) {
  namespace fs = std::filesystem;
  std::error_code ec;
  if (!fs::is_directory(folder, ec)) throw IoError("'" + folder + "' is not a readable folder");
  std::vector<std::string> names;
  for (fs::directory_iterator it(folder, ec), end; !ec && it != end; it.increment(ec)) {
    if (!it->is_regular_file(ec)) continue;
    const std::string ext = lower(it->path().extension().string());
    if (ext == ".png" || ext == ".jpg" || ext == ".jpeg" || ext == ".bmp") names.push_back(it->path().filename().string());
  }
  if (ec) throw IoError("cannot list folder '" + folder + "': " + ec.message());
  std::sort(names.begin(), names.end(), natural_less);
  std::vector<std::string> out;
  out.reserve(names.size());
  for (const auto& n : names) out.push_back((fs::path(folder) / n).string());
  return out;
}

}  // namespace afg::eval
