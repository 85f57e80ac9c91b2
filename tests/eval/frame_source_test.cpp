#include "eval/frame_source.hpp"

#include <doctest/doctest.h>

#include <filesystem>

#include "eval/error.hpp"
#include "test_util.hpp"

using namespace afg::eval;
using afg::eval::test::error_of;
using afg::eval::test::TempDir;
using afg::eval::test::write_text;

namespace {
Image solid(int w, int h, std::uint8_t v) {
  Image im(w, h);
  std::fill(im.rgb.begin(), im.rgb.end(), v);
  return im;
}
}  // namespace

TEST_SUITE("frame_source") {

TEST_CASE("synthetic source with stride and max_frames") {
  SourceOptions o;
  o.stride = 3;
  auto src = open_source("synthetic:room,frames=10,size=40x24", o);
  CHECK(src->size() == 4);  // 0, 3, 6, 9
  REQUIRE(src->intrinsics());
  std::vector<std::size_t> idx;
  while (auto f = src->next()) {
    idx.push_back(f->source_index);
    CHECK(f->gt_pose);
    CHECK(f->gt_depth);
    CHECK(f->image.width == 40);
    CHECK(f->timestamp == doctest::Approx(f->source_index / 30.0));
  }
  CHECK(idx == std::vector<std::size_t>{0, 3, 6, 9});
  o.stride = 1;
  o.max_frames = 2;
  CHECK(open_source("synthetic:room,frames=10,size=40x24", o)->size() == 2);
}

TEST_CASE("append_copies adds pixel-identical copies with the pose held") {
  auto src = append_copies(open_source("synthetic:room,frames=4,size=40x24"), 3);
  CHECK(src->size() == 7);
  std::vector<Frame> f;
  while (auto x = src->next()) f.push_back(std::move(*x));
  REQUIRE(f.size() == 7);
  for (int i = 4; i < 7; ++i) {
    CHECK(f[i].image == f[3].image);
    CHECK(f[i].index == static_cast<std::size_t>(i));
    CHECK(f[i].gt_pose->translation == f[3].gt_pose->translation);
    CHECK(f[i].gt_pose->rotation == f[3].gt_pose->rotation);
    CHECK(f[i].timestamp == doctest::Approx(f[3].timestamp + (i - 3) / 30.0));
  }
  CHECK(f[2].image != f[3].image);
}

TEST_CASE("image folder, TUM RGB-D and KITTI folders") {
  TempDir dir;
  // Plain folder.
  std::filesystem::create_directories(dir.file("plain"));
  for (int i : {10, 2, 1}) write_png(dir.file("plain/f" + std::to_string(i) + ".png"), solid(8, 6, static_cast<std::uint8_t>(i)));
  auto plain = open_source(dir.file("plain"));
  CHECK(plain->size() == 3);
  std::vector<int> v;
  while (auto f = plain->next()) {
    v.push_back(f->image.rgb[0]);
    CHECK_FALSE(f->gt_pose);
  }
  CHECK(v == std::vector<int>{1, 2, 10});

  // TUM: rgb.txt + groundtruth.txt (the middle image has no GT within 0.02 s).
  std::filesystem::create_directories(dir.file("tum/rgb"));
  write_text(dir.file("tum/rgb.txt"), "# color images\n1.00 rgb/a.png\n1.50 rgb/b.png\n2.00 rgb/c.png\n");
  for (const char* n : {"a", "b", "c"}) write_png(dir.file(std::string("tum/rgb/") + n + ".png"), solid(8, 6, 50));
  write_text(dir.file("tum/groundtruth.txt"), "# gt\n0.99 1 2 3 0 0 0 1\n1.45 0 0 0 0 0 0 1\n2.01 4 5 6 0 0 0 1\n");
  auto tum = open_source(dir.file("tum"));
  CHECK(tum->size() == 3);
  auto a = tum->next();
  REQUIRE(a->gt_pose);
  CHECK(a->gt_pose->translation == Eigen::Vector3d(1, 2, 3));
  CHECK(a->timestamp == 1.0);
  CHECK_FALSE(tum->next()->gt_pose);
  CHECK(tum->next()->gt_pose->translation == Eigen::Vector3d(4, 5, 6));
  CHECK_FALSE(tum->next());

  // KITTI: image_2/ + poses.txt + times.txt.
  std::filesystem::create_directories(dir.file("kitti/image_2"));
  for (const char* n : {"000000", "000001"}) write_png(dir.file(std::string("kitti/image_2/") + n + ".png"), solid(8, 6, 9));
  write_text(dir.file("kitti/poses.txt"), "1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0.5 0 1 0 0 0 0 1 1.5\n");
  write_text(dir.file("kitti/times.txt"), "0.0\n0.1\n");
  auto kitti = open_source(dir.file("kitti"));
  CHECK(kitti->size() == 2);
  kitti->next();
  auto k1 = kitti->next();
  CHECK(k1->timestamp == doctest::Approx(0.1));
  CHECK(k1->gt_pose->translation == Eigen::Vector3d(0.5, 0, 1.5));
  write_text(dir.file("kitti/poses.txt"), "1 0 0 0 0 1 0 0 0 0 1 0\n");
  CHECK(error_of([&] { open_source(dir.file("kitti")); }).find("1 poses for 2 images") != std::string::npos);
}

TEST_CASE("bad inputs name the path") {
  TempDir dir;
  CHECK_THROWS_AS(open_source(dir.file("missing")), IoError);
  CHECK(error_of([&] { open_source(dir.path().string()); }).find("holds no PNG") != std::string::npos);
  write_png(dir.file("0.png"), solid(8, 6, 1));
  write_text(dir.file("1.png"), "garbage");
  auto src = open_source(dir.path().string());
  CHECK(src->next());
  const std::string e = error_of([&] { src->next(); });
  CHECK(e.find(dir.file("1.png")) != std::string::npos);
  write_text(dir.file("rgb.txt"), "1.0 0.png\nbroken\n");
  CHECK(error_of([&] { open_source(dir.path().string()); }).find("rgb.txt:2:") != std::string::npos);
  CHECK(error_of([&] { open_source("synthetic:room,frames=x"); }).find("synthetic:room,frames=x") != std::string::npos);
}

}  // TEST_SUITE
