#include "eval/ply.hpp"

#include <doctest/doctest.h>

#include <cmath>
#include <limits>

#include "eval/error.hpp"
#include "test_util.hpp"

using namespace afg::eval;
using afg::eval::test::error_of;
using afg::eval::test::read_bytes;
using afg::eval::test::TempDir;
using afg::eval::test::write_bytes;

TEST_SUITE("ply") {

TEST_CASE("confidence filter, write and re-read") {
  const float xyz[] = {0, 0, 0, 1, 2, 3, -1.5f, 0.25f, 8, 4, 4, 4, std::numeric_limits<float>::infinity(), 0, 0};
  const std::uint8_t rgb[] = {10, 20, 30, 40, 50, 60, 70, 80, 90, 100, 110, 120, 1, 2, 3};
  const float conf[] = {1.0f, 3.0f, 2.0f, 0.5f, 5.0f};
  PointCloudBuilder b;
  b.add(xyz, rgb, conf, 5, 1.0f);  // keeps 0, 1, 2; drops 3 (low conf) and 4 (not finite)
  CHECK(b.offered() == 5);
  REQUIRE(b.size() == 3);
  TempDir dir;
  const std::string f = dir.file("points.ply");
  write_ply(f, b.cloud());
  const auto bytes = read_bytes(f);
  const std::string text(bytes.begin(), bytes.end());
  CHECK(text.rfind("ply\nformat binary_little_endian 1.0\n", 0) == 0);
  CHECK(text.find("element vertex 3\n") != std::string::npos);
  const auto header_end = text.find("end_header\n") + 11;
  CHECK(text.find("property uchar blue\nproperty float confidence\nend_header\n") != std::string::npos);
  CHECK(bytes.size() - header_end == 3 * 19);  // 3 float + 3 uchar + the confidence
  const PointCloud r = read_ply(f);
  REQUIRE(r.size() == 3);
  CHECK(r.xyz[1] == std::array<float, 3>{1, 2, 3});
  CHECK(r.xyz[2] == std::array<float, 3>{-1.5f, 0.25f, 8});
  CHECK(r.rgb[2] == std::array<std::uint8_t, 3>{70, 80, 90});
  CHECK(r.confidence == std::vector<float>{1.0f, 3.0f, 2.0f});
}

TEST_CASE("a cloud without confidence keeps the 15-byte records; voxels average the confidence") {
  const float xyz[] = {0, 0, 0, 5, 5, 5};
  const std::uint8_t rgb[] = {1, 2, 3, 4, 5, 6};
  PointCloudBuilder plain;
  plain.add(xyz, rgb, nullptr, 2, 0.0f);
  CHECK(plain.cloud().confidence.empty());
  TempDir dir;
  const std::string f = dir.file("plain.ply");
  write_ply(f, plain.cloud());
  const auto bytes = read_bytes(f);
  const std::string text(bytes.begin(), bytes.end());
  CHECK(text.find("confidence") == std::string::npos);
  CHECK(bytes.size() - (text.find("end_header\n") + 11) == 2 * 15);
  CHECK(read_ply(f).confidence.empty());
  const float near[] = {0.01f, 0, 0, 0.02f, 0, 0, 0.5f, 0, 0};
  const std::uint8_t grey[] = {9, 9, 9, 9, 9, 9, 9, 9, 9};
  const float conf[] = {2.0f, 4.0f, 7.0f};
  PointCloudBuilder v(0.1);
  v.add(near, grey, conf, 3, 0.0f);
  CHECK(v.cloud().confidence == std::vector<float>{3.0f, 7.0f});
  PointCloud bad = v.cloud();
  bad.confidence.pop_back();
  CHECK(error_of([&] { write_ply(dir.file("bad.ply"), bad); }).find("2 positions but 1 confidences") != std::string::npos);
}

TEST_CASE("voxel downsampling averages positions and colours per voxel") {
  const float xyz[] = {0.01f, 0.01f, 0.01f, 0.09f, 0.05f, 0.02f, 0.15f, 0.0f, 0.0f, -0.01f, 0.0f, 0.0f};
  const std::uint8_t rgb[] = {0, 0, 0, 100, 200, 255, 9, 9, 9, 50, 50, 50};
  PointCloudBuilder b(0.1);
  b.add(xyz, rgb, nullptr, 4, 0.0f);
  const PointCloud c = b.cloud();
  REQUIRE(c.size() == 3);  // voxels (0,0,0), (1,0,0), (-1,0,0) in order of first occupation
  CHECK(c.xyz[0][0] == doctest::Approx(0.05));
  CHECK(c.xyz[0][1] == doctest::Approx(0.03));
  CHECK(c.rgb[0] == std::array<std::uint8_t, 3>{50, 100, 128});
  CHECK(c.xyz[2][0] == doctest::Approx(-0.01));
  CHECK_THROWS_AS(PointCloudBuilder(-1.0), FormatError);
}

TEST_CASE("max_points bounds memory with a uniform decimation") {
  PointCloudBuilder b(0.0, 100);
  std::vector<float> xyz;
  std::vector<std::uint8_t> rgb;
  for (int i = 0; i < 1000; ++i) xyz.insert(xyz.end(), {float(i), 0, 0}), rgb.insert(rgb.end(), {1, 2, 3});
  for (int chunk = 0; chunk < 10; ++chunk) {
    b.add(xyz.data() + chunk * 300, rgb.data() + chunk * 300, nullptr, 100, 0.0f);
    CHECK(b.size() <= 100);
  }
  const PointCloud c = b.cloud();
  CHECK(c.size() > 50);
  // Kept points lie on one lattice: point #i (in offer order) kept iff i % 16 == 0.
  for (std::size_t k = 0; k < c.size(); ++k) CHECK(static_cast<int>(c.xyz[k][0]) % 16 == 0);
  PointCloudBuilder v(1.0, 3);
  v.add(xyz.data(), rgb.data(), nullptr, 10, 0.0f);
  CHECK(v.size() == 3);
}

TEST_CASE("PLY reader rejects truncated and foreign files") {
  TempDir dir;
  PointCloud c;
  for (int i = 0; i < 10; ++i) c.xyz.push_back({float(i), 0, 0}), c.rgb.push_back({1, 2, 3});
  const std::string f = dir.file("p.ply");
  write_ply(f, c);
  auto b = read_bytes(f);
  b.resize(b.size() - 7);
  write_bytes(f, b);
  const std::string e = error_of([&] { read_ply(f); });
  CHECK(e.find("truncated PLY '" + f + "'") != std::string::npos);
  afg::eval::test::write_text(f, "ply\nformat ascii 1.0\nelement vertex 1\nend_header\n0 0 0\n");
  CHECK(error_of([&] { read_ply(f); }).find(f + ":2:") != std::string::npos);
  afg::eval::test::write_text(f, "ply\nformat binary_little_endian 1.0\nelement vertex 1\nproperty float x\nend_header\n");
  CHECK(error_of([&] { read_ply(f); }).find("no property 'y'") != std::string::npos);
  afg::eval::test::write_text(f, "PLY\n");
  CHECK_THROWS_AS(read_ply(f), FormatError);
}

}  // TEST_SUITE
