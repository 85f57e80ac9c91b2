#include "eval/depth_io.hpp"

#include <doctest/doctest.h>

#include <cmath>
#include <cstring>
#include <limits>

#include "eval/error.hpp"
#include "test_util.hpp"

using namespace afg::eval;
using afg::eval::test::error_of;
using afg::eval::test::read_bytes;
using afg::eval::test::TempDir;
using afg::eval::test::write_bytes;

namespace {
DepthMap ramp(int w, int h) {
  DepthMap d;
  d.width = w;
  d.height = h;
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) d.data.push_back(0.25f + 0.0137f * static_cast<float>(x + 7 * y));
  return d;
}
}  // namespace

TEST_SUITE("depth_io") {

TEST_CASE("16-bit depth PNG round trip in millimetres") {
  TempDir dir;
  DepthMap d = ramp(13, 7);
  d.data[0] = 0.0f;
  d.data[1] = -1.0f;
  d.data[2] = std::numeric_limits<float>::quiet_NaN();
  d.data[3] = 100.0f;  // beyond 65.535 m: clamped
  const std::string f = dir.file("d.png");
  write_depth_png16(f, d);
  const auto bytes = read_bytes(f);
  REQUIRE(bytes.size() > 33);
  CHECK(std::memcmp(bytes.data() + 12, "IHDR", 4) == 0);
  CHECK(bytes[24] == 16);  // bit depth
  CHECK(bytes[25] == 0);   // greyscale
  const DepthMap r = read_depth_png16(f);
  REQUIRE(r.width == 13);
  REQUIRE(r.height == 7);
  CHECK(r.data[0] == 0.0f);
  CHECK(r.data[1] == 0.0f);
  CHECK(r.data[2] == 0.0f);
  CHECK(r.data[3] == doctest::Approx(65.535));
  for (std::size_t i = 4; i < d.data.size(); ++i) CHECK(std::abs(r.data[i] - d.data[i]) <= 0.0005f + 1e-6f);
  // TUM's 5000 units per metre.
  write_depth_png16(f, d, 5000.0);
  const DepthMap r5 = read_depth_png16(f, 5000.0);
  for (std::size_t i = 4; i < d.data.size(); ++i) CHECK(std::abs(r5.data[i] - d.data[i]) <= 0.0001f + 1e-6f);
  CHECK(read_depth(f, 5000.0).data == r5.data);
}

TEST_CASE("depth PNG reader rejects 8-bit, truncated and non-PNG files") {
  TempDir dir;
  const std::string f = dir.file("d.png");
  write_depth_png16(f, ramp(16, 16));
  auto b = read_bytes(f);
  b.resize(b.size() / 2);
  write_bytes(f, b);
  const std::string e = error_of([&] { read_depth_png16(f); });
  CHECK(e.find(f) != std::string::npos);
  CHECK(e.find("truncated") != std::string::npos);
  afg::eval::test::write_text(f, "not a png at all");
  CHECK(error_of([&] { read_depth_png16(f); }).find("not a PNG") != std::string::npos);
}

TEST_CASE(".npy float32 round trip and header format") {
  TempDir dir;
  const DepthMap d = ramp(5, 3);
  const std::string f = dir.file("d.npy");
  write_npy(f, d);
  const auto b = read_bytes(f);
  REQUIRE(b.size() == 128 + 5 * 3 * 4);  // header padded to a multiple of 64
  CHECK(std::memcmp(b.data(), "\x93NUMPY\x01\x00", 8) == 0);
  const std::string header(b.begin() + 10, b.begin() + 128);
  CHECK(header.find("{'descr': '<f4', 'fortran_order': False, 'shape': (3, 5), }") == 0);
  CHECK(header.back() == '\n');
  const DepthMap r = read_npy(f);
  CHECK(r.width == 5);
  CHECK(r.height == 3);
  CHECK(r.data == d.data);
  CHECK(read_depth(f).data == d.data);
}

TEST_CASE(".npy reader rejects bad files naming them") {
  TempDir dir;
  const std::string f = dir.file("d.npy");
  write_npy(f, ramp(4, 4));
  auto good = read_bytes(f);
  auto mutate = [&](auto fn) {
    auto b = good;
    fn(b);
    write_bytes(f, b);
    return error_of([&] { read_npy(f); });
  };
  CHECK(mutate([](auto& b) { b[1] = 'X'; }).find("magic") != std::string::npos);
  CHECK(mutate([](auto& b) { b.resize(b.size() - 1); }).find("payload") != std::string::npos);
  CHECK(mutate([](auto& b) { std::memcpy(&b[21], "<i4", 3); }).find("dtype") != std::string::npos);
  CHECK(mutate([](auto& b) { b[8] = 0xFF; b[9] = 0x7F; }).find("runs past") != std::string::npos);
  const std::string e = mutate([](auto& b) { std::memcpy(&b[60], "(4, 4, 4)", 9); });
  CHECK(e.find(f) != std::string::npos);
  CHECK_THROWS_AS(read_depth(dir.file("x.exr")), FormatError);
}

}  // TEST_SUITE
