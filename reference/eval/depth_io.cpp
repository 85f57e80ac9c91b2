#include "eval/depth_io.hpp"

#include <cctype>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <fstream>
#include <vector>

#include "eval/error.hpp"
#include "eval/image.hpp"
#include "eval/stb_bridge.hpp"
#include "eval/text_util.hpp"

namespace afg::eval {
namespace {

std::vector<std::uint8_t> read_bytes(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw IoError("cannot open '" + path + "' for reading");
  std::vector<std::uint8_t> b((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  if (in.bad()) throw IoError("read error in '" + path + "'");
  return b;
}

void write_bytes(const std::string& path, const std::vector<std::uint8_t>& bytes) {
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  if (!out) throw IoError("cannot open '" + path + "' for writing");
  out.write(reinterpret_cast<const char*>(bytes.data()), static_cast<std::streamsize>(bytes.size()));
  out.flush();
  if (!out) throw IoError("could not write '" + path + "' completely (disk full or not writable?)");
}

void check_map(const DepthMap& d, const std::string& path) {
  if (d.width <= 0 || d.height <= 0 || d.data.size() != static_cast<std::size_t>(d.width) * d.height)
    throw FormatError("'" + path + "': depth map buffer of " + std::to_string(d.data.size()) + " values does not match " +
                      std::to_string(d.width) + "x" + std::to_string(d.height));
}

std::uint32_t crc32(const std::uint8_t* p, std::size_t n, std::uint32_t crc = 0) {
  struct Table {
    std::uint32_t v[256];
    Table() {
      for (std::uint32_t i = 0; i < 256; ++i) {
        std::uint32_t c = i;
        for (int k = 0; k < 8; ++k) c = c & 1 ? 0xEDB88320u ^ (c >> 1) : c >> 1;
        v[i] = c;
      }
    }
  };
  static const Table t;  // thread-safe initialisation
  const std::uint32_t* table = t.v;
  crc = ~crc;
  for (std::size_t i = 0; i < n; ++i) crc = table[(crc ^ p[i]) & 0xFF] ^ (crc >> 8);
  return ~crc;
}

void put_be32(std::vector<std::uint8_t>& v, std::uint32_t x) {
  for (int s = 24; s >= 0; s -= 8) v.push_back(static_cast<std::uint8_t>(x >> s));
}

void put_chunk(std::vector<std::uint8_t>& png, const char* type, const std::vector<std::uint8_t>& data) {
  put_be32(png, static_cast<std::uint32_t>(data.size()));
  const std::size_t start = png.size();
  png.insert(png.end(), type, type + 4);
  png.insert(png.end(), data.begin(), data.end());
  put_be32(png, crc32(png.data() + start, png.size() - start));
}

}  // namespace

void write_depth_png16(const std::string& path, const DepthMap& depth, double units) {
  check_map(depth, path);
  if (!(units > 0)) throw FormatError("write_depth_png16 '" + path + "': units per metre must be positive");
  const std::size_t w = static_cast<std::size_t>(depth.width), h = static_cast<std::size_t>(depth.height);
  std::vector<std::uint8_t> raw;
  raw.reserve(h * (1 + 2 * w));
  for (std::size_t y = 0; y < h; ++y) {
    raw.push_back(0);  // filter: none
    for (std::size_t x = 0; x < w; ++x) {
      const double d = depth.data[y * w + x];
      double v = std::isfinite(d) && d > 0 ? std::round(d * units) : 0.0;
      v = v < 0 ? 0 : (v > 65535 ? 65535 : v);
      const auto u = static_cast<std::uint16_t>(v);
      raw.push_back(static_cast<std::uint8_t>(u >> 8));
      raw.push_back(static_cast<std::uint8_t>(u & 0xFF));
    }
  }
  const auto z = detail::zlib_compress(raw.data(), raw.size());
  if (z.empty()) throw IoError("cannot compress PNG data for '" + path + "'");
  std::vector<std::uint8_t> png = {0x89, 'P', 'N', 'G', '\r', '\n', 0x1A, '\n'};
  std::vector<std::uint8_t> ihdr;
  put_be32(ihdr, static_cast<std::uint32_t>(w));
  put_be32(ihdr, static_cast<std::uint32_t>(h));
  ihdr.insert(ihdr.end(), {16, 0, 0, 0, 0});  // bit depth 16, greyscale, deflate, adaptive filter, no interlace
  put_chunk(png, "IHDR", ihdr);
  put_chunk(png, "IDAT", z);
  put_chunk(png, "IEND", {});
  write_bytes(path, png);
}

DepthMap read_depth_png16(const std::string& path, double units) {
  if (!(units > 0)) throw FormatError("read_depth_png16 '" + path + "': units per metre must be positive");
  const auto bytes = read_bytes(path);
  if (bytes.size() < 8 || std::memcmp(bytes.data(), "\x89PNG\r\n\x1a\n", 8) != 0)
    throw FormatError("'" + path + "' is not a PNG file (expected a 16-bit greyscale depth PNG)");
  detail::DecodeInfo info;
  std::string why;
  if (!detail::stb_info(bytes.data(), bytes.size(), info, why)) throw FormatError("corrupt depth PNG '" + path + "': " + why);
  if (!info.is_16_bit || info.channels != 1)
    throw FormatError("depth PNG '" + path + "' has " + std::to_string(info.channels) + " channel(s) of " +
                      (info.is_16_bit ? "16" : "8") + " bits; expected 1 channel of 16 bits");
  if (static_cast<std::size_t>(info.width) * static_cast<std::size_t>(info.height) > kMaxImagePixels)
    throw FormatError("depth PNG '" + path + "' is too large");
  // The same truncation check as colour images.
  {
    bool has_iend = false;
    const std::size_t start = bytes.size() > 64 ? bytes.size() - 64 : 0;
    for (std::size_t i = start; i + 4 <= bytes.size(); ++i)
      if (std::memcmp(bytes.data() + i, "IEND", 4) == 0) has_iend = true;
    if (!has_iend) throw FormatError("truncated depth PNG '" + path + "': no IEND chunk");
  }
  std::vector<std::uint16_t> v;
  DepthMap d;
  if (!detail::stb_decode_gray16(bytes.data(), bytes.size(), d.width, d.height, v, why))
    throw FormatError("corrupt depth PNG '" + path + "': " + why);
  d.data.resize(v.size());
  for (std::size_t i = 0; i < v.size(); ++i) d.data[i] = static_cast<float>(v[i] / units);
  return d;
}

void write_npy(const std::string& path, const DepthMap& depth) {
  check_map(depth, path);
  std::string header = "{'descr': '<f4', 'fortran_order': False, 'shape': (" + std::to_string(depth.height) + ", " +
                       std::to_string(depth.width) + "), }";
  const std::size_t total = 10 + header.size() + 1;
  header.append((64 - total % 64) % 64, ' ');
  header.push_back('\n');
  std::vector<std::uint8_t> out = {0x93, 'N', 'U', 'M', 'P', 'Y', 1, 0};
  out.push_back(static_cast<std::uint8_t>(header.size() & 0xFF));
  out.push_back(static_cast<std::uint8_t>(header.size() >> 8));
  out.insert(out.end(), header.begin(), header.end());
  const std::size_t n = depth.data.size();
  const std::size_t off = out.size();
  out.resize(off + n * 4);
  for (std::size_t i = 0; i < n; ++i) {  // explicit little-endian
    std::uint32_t u;
    std::memcpy(&u, &depth.data[i], 4);
    for (int b = 0; b < 4; ++b) out[off + i * 4 + b] = static_cast<std::uint8_t>(u >> (8 * b));
  }
  write_bytes(path, out);
}

DepthMap read_npy(const std::string& path) {
  const auto b = read_bytes(path);
  auto bad = [&](const std::string& what) -> FormatError { return FormatError("bad .npy file '" + path + "': " + what); };
  if (b.size() < 10 || std::memcmp(b.data(), "\x93NUMPY", 6) != 0) throw bad("missing the \\x93NUMPY magic");
  const int major = b[6];
  std::size_t hlen = 0, hstart = 0;
  if (major == 1) {
    hlen = b[8] | (std::size_t(b[9]) << 8);
    hstart = 10;
  } else if (major == 2 || major == 3) {
    if (b.size() < 12) throw bad("truncated header");
    hlen = b[8] | (std::size_t(b[9]) << 8) | (std::size_t(b[10]) << 16) | (std::size_t(b[11]) << 24);
    hstart = 12;
  } else {
    throw bad("unsupported format version " + std::to_string(major));
  }
  if (hlen > 65536 || hstart + hlen > b.size()) throw bad("header of " + std::to_string(hlen) + " bytes runs past the end");
  const std::string h(reinterpret_cast<const char*>(b.data() + hstart), hlen);
  auto value_of = [&](const std::string& key) -> std::string {
    const auto k = h.find("'" + key + "'");
    if (k == std::string::npos) throw bad("header has no '" + key + "'");
    auto c = h.find(':', k);
    if (c == std::string::npos) throw bad("header key '" + key + "' has no value");
    ++c;
    while (c < h.size() && h[c] == ' ') ++c;
    return h.substr(c);
  };
  const std::string descr = value_of("descr");
  const bool f4 = descr.rfind("'<f4'", 0) == 0, f8 = descr.rfind("'<f8'", 0) == 0;
  if (!f4 && !f8) throw bad("dtype " + descr.substr(0, descr.find(',')) + " (expected '<f4' or '<f8')");
  if (value_of("fortran_order").rfind("False", 0) != 0) throw bad("fortran_order must be False");
  const std::string shape = value_of("shape");
  if (shape.empty() || shape[0] != '(') throw bad("shape is not a tuple");
  const auto close = shape.find(')');
  if (close == std::string::npos) throw bad("shape tuple is not closed");
  std::vector<long long> dims;
  for (const auto& f : detail::split_fields(shape.substr(1, close - 1))) {
    long long v = 0;
    if (!detail::parse_int(f, v) || v < 0) throw bad("shape entry '" + f + "' is not a non-negative integer");
    dims.push_back(v);
  }
  // (H, W), or (1, H, W) / (H, W, 1) squeezed.
  if (dims.size() == 3 && dims[0] == 1) dims.erase(dims.begin());
  if (dims.size() == 3 && dims[2] == 1) dims.pop_back();
  if (dims.size() != 2) throw bad("shape has " + std::to_string(dims.size()) + " dimensions (expected (height, width))");
  if (dims[0] <= 0 || dims[1] <= 0 || static_cast<unsigned long long>(dims[0]) * static_cast<unsigned long long>(dims[1]) > kMaxImagePixels)
    throw bad("unsupported shape (" + std::to_string(dims[0]) + ", " + std::to_string(dims[1]) + ")");
  DepthMap d;
  d.height = static_cast<int>(dims[0]);
  d.width = static_cast<int>(dims[1]);
  const std::size_t n = static_cast<std::size_t>(d.width) * d.height, es = f4 ? 4 : 8;
  const std::size_t off = hstart + hlen;
  if (b.size() - off < n * es)
    throw bad("payload has " + std::to_string(b.size() - off) + " bytes, shape needs " + std::to_string(n * es));
  d.data.resize(n);
  for (std::size_t i = 0; i < n; ++i) {
    std::uint64_t u = 0;
    for (std::size_t k = 0; k < es; ++k) u |= std::uint64_t(b[off + i * es + k]) << (8 * k);
    if (f4) {
      const auto u32 = static_cast<std::uint32_t>(u);
      float f;
      std::memcpy(&f, &u32, 4);
      d.data[i] = f;
    } else {
      double f;
      std::memcpy(&f, &u, 8);
      d.data[i] = static_cast<float>(f);
    }
  }
  return d;
}

DepthMap read_depth(const std::string& path, double png_units) {
  const auto dot = path.rfind('.');
  std::string ext = dot == std::string::npos ? "" : path.substr(dot);
  for (char& c : ext) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  if (ext == ".png") return read_depth_png16(path, png_units);
  if (ext == ".npy") return read_npy(path);
  throw FormatError("'" + path + "': unknown depth file type (expected .png or .npy)");
}

}  // namespace afg::eval
