#include "eval/image.hpp"

#include <doctest/doctest.h>

#include <algorithm>
#include <cmath>
#include <filesystem>

#include "eval/error.hpp"
#include "eval/stb_bridge.hpp"
#include "test_util.hpp"

using namespace afg::eval;
using afg::eval::test::error_of;
using afg::eval::test::read_bytes;
using afg::eval::test::TempDir;
using afg::eval::test::write_bytes;

namespace {
Image pattern(int w, int h) {
  Image im(w, h);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      std::uint8_t* p = im.pixel(x, y);
      p[0] = static_cast<std::uint8_t>((x * 37 + y * 11) & 255);
      p[1] = static_cast<std::uint8_t>((x * x + 3 * y) & 255);
      p[2] = static_cast<std::uint8_t>(((x / 4 + y / 4) & 1) * 200 + 20);
    }
  return im;
}
}  // namespace

TEST_SUITE("image") {

TEST_CASE("PNG write and load round trip") {
  TempDir dir;
  const Image im = pattern(37, 21);
  write_png(dir.file("a.png"), im);
  CHECK(load_image(dir.file("a.png")) == im);
}

TEST_CASE("corrupt, truncated and missing images give a clear error naming the file") {
  TempDir dir;
  const Image im = pattern(64, 48);
  write_png(dir.file("a.png"), im);
  auto png = read_bytes(dir.file("a.png"));

  const std::string trunc = dir.file("truncated.png");
  write_bytes(trunc, std::vector<unsigned char>(png.begin(), png.begin() + static_cast<long>(png.size() / 2)));
  std::string e = error_of([&] { load_image(trunc); });
  CHECK(e.find(trunc) != std::string::npos);
  CHECK(e.find("truncated PNG") != std::string::npos);

  const std::string garbage = dir.file("garbage.png");
  afg::eval::test::write_text(garbage, "this is not an image, only text pretending to be one");
  e = error_of([&] { load_image(garbage); });
  CHECK(e.find("cannot decode image '" + garbage + "'") != std::string::npos);
  CHECK_THROWS_AS(load_image(garbage), FormatError);

  // Corrupt IDAT payload (IEND intact): stb's zlib decoder fails.
  auto bad = png;
  for (std::size_t i = 41; i < bad.size() - 20; ++i) bad[i] = static_cast<unsigned char>(bad[i] ^ 0x5A);
  const std::string corrupt = dir.file("corrupt.png");
  write_bytes(corrupt, bad);
  e = error_of([&] { load_image(corrupt); });
  CHECK(e.find(corrupt) != std::string::npos);
  CHECK_THROWS_AS(load_image(corrupt), FormatError);

  std::vector<std::uint8_t> jpg;
  REQUIRE(detail::stb_encode_jpg_rgb8(im.rgb.data(), im.width, im.height, 90, jpg));
  const std::string jf = dir.file("a.jpg");
  write_bytes(jf, std::vector<unsigned char>(jpg.begin(), jpg.end()));
  const Image j = load_image(jf);
  CHECK(j.width == 64);
  CHECK(j.height == 48);
  const std::string jt = dir.file("truncated.jpg");
  write_bytes(jt, std::vector<unsigned char>(jpg.begin(), jpg.begin() + static_cast<long>(jpg.size() * 2 / 3)));
  e = error_of([&] { load_image(jt); });
  CHECK(e.find(jt) != std::string::npos);
  CHECK(e.find("truncated JPEG") != std::string::npos);

  const std::string empty = dir.file("empty.png");
  afg::eval::test::write_text(empty, "");
  CHECK(error_of([&] { load_image(empty); }).find("empty image file '" + empty + "'") != std::string::npos);
  CHECK_THROWS_AS(load_image(dir.file("nope.png")), IoError);
  CHECK(error_of([&] { load_image(dir.file("nope.png")); }).find("nope.png") != std::string::npos);
}

TEST_CASE("resize follows Pillow's separable filters") {
  // Constant images stay constant under both filters (weights are normalised).
  Image c(30, 20);
  std::fill(c.rgb.begin(), c.rgb.end(), std::uint8_t{200});
  for (auto f : {ResampleFilter::kBicubic, ResampleFilter::kLanczos})
    for (auto [w, h] : {std::pair{11, 7}, std::pair{64, 45}, std::pair{30, 9}}) {
      const Image r = resize(c, w, h, f);
      CHECK(r.width == w);
      CHECK(r.height == h);
      CHECK(std::all_of(r.rgb.begin(), r.rgb.end(), [](std::uint8_t v) { return v == 200; }));
    }
  // Same size: a copy.
  const Image p = pattern(16, 8);
  CHECK(resize(p, 16, 8, ResampleFilter::kLanczos) == p);
  // Hand-computed: row [0, 0, 255, 255] -> 2 samples with bicubic (a = -0.5), support 2·2 = 4 input samples:
  // weights at offsets (x − 1 + 0.5)/2 = −0.25, 0.25, 0.75, 1.25 -> 0.8671875, 0.8671875, 0.2265625, −0.0703125;
  // out0 = 255 · (0.2265625 − 0.0703125) / 1.890625 = 21.07 -> 21, and by symmetry out1 = 255 − 21 = 234.
  Image step(4, 1);
  for (int x = 0; x < 4; ++x) std::fill(step.pixel(x, 0), step.pixel(x, 0) + 3, std::uint8_t(x < 2 ? 0 : 255));
  const Image s2 = resize(step, 2, 1, ResampleFilter::kBicubic);
  CHECK(int(s2.pixel(0, 0)[0]) == 21);
  CHECK(int(s2.pixel(1, 0)[0]) == 234);
  // Upscaling by 2 with bicubic on [0, 255]: outputs at centres 0.25, 0.75 (clamped taps) and symmetric.
  Image two(2, 1);
  std::fill(two.pixel(1, 0), two.pixel(1, 0) + 3, std::uint8_t{255});
  const Image u = resize(two, 4, 1, ResampleFilter::kBicubic);
  CHECK(int(u.pixel(0, 0)[0]) + int(u.pixel(3, 0)[0]) == 255);
  CHECK(int(u.pixel(1, 0)[0]) + int(u.pixel(2, 0)[0]) == 255);
  CHECK(u.pixel(0, 0)[0] < u.pixel(1, 0)[0]);
}

// The largest per-channel difference between two images of the same size (-1 if the sizes differ).
static int max_difference(const Image& a, const Image& b) {
  if (a.width != b.width || a.height != b.height) return -1;
  int d = 0;
  for (std::size_t i = 0; i < a.rgb.size(); ++i) d = std::max(d, std::abs(int(a.rgb[i]) - int(b.rgb[i])));
  return d;
}

TEST_CASE("resize and preprocess give Pillow's pixels (tests/data/pillow_resize, made by Pillow 9.4)") {
  // Pillow's own outputs of a 101 x 67 pattern with sharp edges and noise (make.py there). The resampler is
  // Pillow's algorithm in the same fixed-point arithmetic, so the stated tolerance is 0 levels on PNG inputs.
  const std::string d = std::string(AFG_TEST_DATA_DIR) + "/pillow_resize/";
  const Image in = load_image(d + "input.png");
  REQUIRE(in.width == 101);
  REQUIRE(in.height == 67);
  struct Case {
    const char* file;
    int w, h;
    ResampleFilter filter;
  };
  for (const Case& c : {Case{"lanczos_64x42.png", 64, 42, ResampleFilter::kLanczos},
                        Case{"lanczos_23x15.png", 23, 15, ResampleFilter::kLanczos},
                        Case{"bicubic_131x87.png", 131, 87, ResampleFilter::kBicubic},
                        Case{"bicubic_50x34.png", 50, 34, ResampleFilter::kBicubic}}) {
    CAPTURE(c.file);
    CHECK(max_difference(resize(in, c.w, c.h, c.filter), load_image(d + c.file)) == 0);
  }
  // CUT3R's load_images at size 64, cropped in make.py by its own Python: LANCZOS to 64 x 42, then 64 x 32
  PreprocessOptions o;
  o.size = 64;
  const Preprocessed p = preprocess(in, o);
  CHECK(p.plan.filter == ResampleFilter::kLanczos);
  CHECK(max_difference(p.image, load_image(d + "preprocess_64.png")) == 0);
}

TEST_CASE("CUT3R preprocessing sizes") {
  struct Case { int w, h, size; bool square_ok; int rw, rh, cw, ch; ResampleFilter f; };
  const Case cases[] = {
      {640, 480, 512, false, 512, 384, 512, 384, ResampleFilter::kLanczos},    // TUM
      {1920, 1080, 512, false, 512, 288, 512, 288, ResampleFilter::kLanczos},
      {480, 640, 512, false, 384, 512, 384, 512, ResampleFilter::kLanczos},    // portrait
      {500, 500, 512, false, 512, 512, 512, 384, ResampleFilter::kBicubic},    // square -> 4:3
      {500, 500, 512, true, 512, 512, 512, 512, ResampleFilter::kBicubic},
      {1242, 375, 512, false, 512, 155, 512, 144, ResampleFilter::kLanczos},   // KITTI
      {40, 24, 512, false, 512, 307, 512, 304, ResampleFilter::kBicubic},      // tiny, upscaled
      {512, 384, 512, false, 512, 384, 512, 384, ResampleFilter::kBicubic},    // already the size
      {640, 480, 224, false, 299, 224, 224, 224, ResampleFilter::kLanczos},    // 224: short side, square crop
      {480, 640, 224, false, 224, 299, 224, 224, ResampleFilter::kLanczos},
  };
  for (const Case& c : cases) {
    CAPTURE(c.w);
    CAPTURE(c.h);
    CAPTURE(c.size);
    PreprocessOptions o;
    o.size = c.size;
    o.square_ok = c.square_ok;
    const CropPlan p = plan_preprocess(c.w, c.h, o);
    CHECK(p.resized_width == c.rw);
    CHECK(p.resized_height == c.rh);
    CHECK(p.width == c.cw);
    CHECK(p.height == c.ch);
    CHECK(p.filter == c.f);
    if (c.size != 224) {
      CHECK(p.width % 16 == 0);
      CHECK(p.height % 16 == 0);
    }
    CHECK(p.crop_x == p.resized_width / 2 - p.width / 2);
    CHECK(p.crop_y == p.resized_height / 2 - p.height / 2);
  }
  CHECK(plan_preprocess(640, 480).resample);
  CHECK_FALSE(plan_preprocess(512, 384).resample);
  CHECK_THROWS_AS(plan_preprocess(512, 10), FormatError);  // 512x10 -> a 0-row crop
  // a resize past the loaders' largest image is refused before anything is allocated: a model size far above the
  // image's (100000 on 64x48 would resize to 7.5e9 pixels) and 224's short-side rule on a 1-pixel-high strip
  PreprocessOptions huge;
  huge.size = 100000;
  try {
    (void)plan_preprocess(64, 48, huge);
    FAIL("no throw");
  } catch (const FormatError& e) {
    CHECK(std::string(e.what()) == "preprocess: a 64x48 image at model size 100000 resizes to 7500000000 pixels: "
                                   "expected at most 134217728 (the largest image the loaders accept)");
  }
  PreprocessOptions square;
  square.size = 224;
  CHECK_THROWS_AS(plan_preprocess(1 << 20, 1, square), FormatError);
  huge.size = 16384;  // 16384x12288: 1.5 times the limit
  CHECK_THROWS_AS(plan_preprocess(64, 48, huge), FormatError);
  huge.size = 4096;  // the CLI's largest size on a small image stays accepted
  CHECK(plan_preprocess(64, 48, huge).width == 4096);
}

TEST_CASE("preprocess produces a normalised CHW tensor") {
  Image im = pattern(96, 64);
  const Preprocessed p = preprocess(im, {});
  CHECK(p.plan.width == 512);
  CHECK(p.plan.height == 336);  // 512x341 -> (2·170 // 16)·8 = 168 -> 336
  REQUIRE(p.chw.size() == std::size_t{3} * 512 * 336);
  CHECK(p.image.width == 512);
  for (std::size_t i = 0; i < 512 * 336; i += 997)
    for (int c = 0; c < 3; ++c) CHECK(p.chw[c * 512 * 336 + i] == (p.image.rgb[i * 3 + c] / 255.0f - 0.5f) / 0.5f);
  Image white(512, 384);
  std::fill(white.rgb.begin(), white.rgb.end(), std::uint8_t{255});
  const Preprocessed w = preprocess(white, {});
  CHECK(std::all_of(w.chw.begin(), w.chw.end(), [](float v) { return v == 1.0f; }));
  Image black(640, 480);
  const Preprocessed b = preprocess(black, {});
  CHECK(std::all_of(b.chw.begin(), b.chw.end(), [](float v) { return v == -1.0f; }));
  // No resampling needed: the crop is an exact copy of the centre.
  const Image e = pattern(512, 392);  // stays 512x392, cropped to 512x384 from row 196 − 192 = 4
  const Preprocessed pe = preprocess(e, {});
  CHECK_FALSE(pe.plan.resample);
  REQUIRE(pe.plan.height == 384);
  CHECK(std::equal(pe.image.pixel(0, 0), pe.image.pixel(0, 0) + 512 * 384 * 3, e.pixel(0, 4)));
}

TEST_CASE("natural sort and folder listing") {
  CHECK(natural_less("frame2.png", "frame10.png"));
  CHECK_FALSE(natural_less("frame10.png", "frame2.png"));
  CHECK(natural_less("a.png", "b.png"));
  CHECK(natural_less("img_0001_b", "img_1_c"));
  CHECK(natural_less("x9", "x09"));  // equal value, equal rest: fewer leading zeros first
  CHECK_FALSE(natural_less("x09", "x9"));
  CHECK_FALSE(natural_less("same", "same"));
  TempDir dir;
  const Image im = pattern(8, 8);
  for (const char* n : {"frame10.png", "frame2.JPG", "frame1.png", "notes.txt", "frame3.jpeg"}) {
    if (std::string(n).find(".txt") != std::string::npos) afg::eval::test::write_text(dir.file(n), "x");
    else write_png(dir.file(n), im);
  }
  std::filesystem::create_directory(dir.file("sub.png"));
  const auto l = list_images(dir.path().string());
  REQUIRE(l.size() == 4);
  CHECK(std::filesystem::path(l[0]).filename() == "frame1.png");
  CHECK(std::filesystem::path(l[1]).filename() == "frame2.JPG");
  CHECK(std::filesystem::path(l[2]).filename() == "frame3.jpeg");
  CHECK(std::filesystem::path(l[3]).filename() == "frame10.png");
  CHECK_THROWS_AS(list_images(dir.file("missing")), IoError);
}

}  // TEST_SUITE
