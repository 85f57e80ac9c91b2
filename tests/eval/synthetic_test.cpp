#include "eval/synthetic.hpp"

#include <doctest/doctest.h>

#include <cmath>

#include "eval/error.hpp"
#include "test_util.hpp"

using namespace afg::eval;
using afg::eval::test::error_of;

TEST_SUITE("synthetic") {

TEST_CASE("spec parsing: defaults, keys and errors quoting the spec") {
  const SyntheticSpec d = parse_synthetic_spec("synthetic:room");
  CHECK(d.frames == 120);
  CHECK(d.width == 512);
  CHECK(d.height == 384);
  CHECK(d.seed == 1);
  CHECK(d.static_segments.empty());
  const SyntheticSpec s = parse_synthetic_spec("synthetic:room,frames=600,static=500:600,seed=7,size=48x32");
  CHECK(s.frames == 600);
  REQUIRE(s.static_segments.size() == 1);
  CHECK(s.static_segments[0] == std::make_pair(500, 600));
  CHECK(s.seed == 7);
  CHECK(s.width == 48);
  CHECK(s.height == 32);
  CHECK(parse_synthetic_spec(to_string(s)).static_segments == s.static_segments);
  CHECK(parse_synthetic_spec("synthetic:frames=10,static=2:4+6:8").static_segments.size() == 2);
  CHECK(is_synthetic_spec("synthetic:room"));
  CHECK_FALSE(is_synthetic_spec("/data/tum"));
  for (const std::string bad : {"synthetic:room,frames=0", "synthetic:room,frames=ten", "synthetic:room,static=5",
                                "synthetic:room,static=5:3", "synthetic:room,frames=10,static=5:11", "synthetic:kitchen",
                                "synthetic:room,colour=red", "synthetic:room,size=64", "synthetic:room,,seed=1",
                                "synthetic:room,fov=500", "synthetic:room,room", "room,frames=3",
                                "synthetic:room,boxes=17", "synthetic:room,spheres=-1", "synthetic:room,boxes=two",
                                "synthetic:room,tables=9", "synthetic:room,room=7x3", "synthetic:room,room=2x3x8",
                                "synthetic:room,room=7x3x31", "synthetic:room,room=7xhighx8", "synthetic:room,path=fly"}) {
    CAPTURE(bad);
    const std::string e = error_of([&] { parse_synthetic_spec(bad); });
    CHECK(e.find("invalid synthetic spec '" + bad + "'") != std::string::npos);
  }
  CHECK_THROWS_AS(parse_synthetic_spec("synthetic:room,frames=-1"), FormatError);
  const SyntheticSpec r = parse_synthetic_spec("synthetic:room,room=12x3.5x6,path=handheld,tables=2");
  CHECK(r.room[0] == 12.0);
  CHECK(r.room[1] == 3.5);
  CHECK(r.room[2] == 6.0);
  CHECK(r.path == "handheld");
  CHECK(r.tables == 2);
  CHECK(to_string(r).find(",tables=2,room=12x3.5x6,path=handheld") != std::string::npos);
  const SyntheticSpec back = parse_synthetic_spec(to_string(r));
  CHECK(back.room[0] == 12.0);
  CHECK(back.path == "handheld");
  CHECK(to_string(d) == "synthetic:room,frames=120,seed=1,size=512x384");  // the defaults print nothing new
}

TEST_CASE("room=: the camera stays inside every room size, and a larger room is seen farther away") {
  double mean_depth[2] = {0, 0};
  int which = 0;
  for (const char* room : {"7x3x8", "14x4x16", "4x3x12"}) {
    CAPTURE(room);
    const SyntheticScene scene(parse_synthetic_spec(std::string("synthetic:room,frames=300,size=32x24,room=") + room));
    const double* full = scene.spec().room;
    for (int f = 0; f < scene.frames(); f += 7) {
      const auto t = scene.pose(f).translation;
      CHECK(std::abs(t.x()) < full[0] / 2 - 0.3);
      CHECK(std::abs(t.y()) < full[1] / 2 - 0.3);
      CHECK(std::abs(t.z()) < full[2] / 2 - 0.3);
    }
    Image img;
    DepthMap depth;
    double sum = 0, far = 0;
    for (int f : {0, 150}) {
      scene.render(f, img, &depth);
      for (float z : depth.data) sum += z, far = std::max(far, double(z));
    }
    CHECK(far <= std::sqrt(full[0] * full[0] + full[1] * full[1] + full[2] * full[2]));  // never beyond the room
    if (which < 2) mean_depth[which] = sum / (2.0 * depth.data.size());
    ++which;
  }
  CHECK(mean_depth[1] > 1.5 * mean_depth[0]);  // twice the room in x and z
}

TEST_CASE("tables= only adds surfaces: depth never grows, and shrinks where a table stands") {
  const SyntheticScene bare(parse_synthetic_spec("synthetic:room,frames=60,size=64x48,seed=5"));
  const SyntheticScene furnished(parse_synthetic_spec("synthetic:room,frames=60,size=64x48,seed=5,tables=3"));
  Image ia, ib;
  DepthMap da, db;
  int closer = 0;
  for (int f : {0, 20, 40, 59}) {
    CHECK(bare.pose(f).translation == furnished.pose(f).translation);  // the tables draw after everything else
    bare.render(f, ia, &da);
    furnished.render(f, ib, &db);
    for (std::size_t i = 0; i < da.data.size(); ++i) {
      CHECK(db.data[i] <= da.data[i]);
      closer += db.data[i] < da.data[i] - 1e-3f;
    }
  }
  CHECK(closer > 50);
}

TEST_CASE("path=handheld: the orbit with a varying speed that never reverses, and a shake; deterministic") {
  const SyntheticScene orbit(parse_synthetic_spec("synthetic:room,frames=900,size=32x24,seed=2"));
  const SyntheticScene hand(parse_synthetic_spec("synthetic:room,frames=900,size=32x24,seed=2,path=handheld"));
  const SyntheticScene again(parse_synthetic_spec("synthetic:room,frames=900,size=32x24,seed=2,path=handheld"));
  double min_step = 1e9, max_step = 0, orbit_min = 1e9, orbit_max = 0, largest_gap = 0;
  auto angle = [](const Eigen::Vector3d& t) { return std::atan2(t.z() / 2.5, t.x() / 2.1); };
  auto step = [&](const SyntheticScene& s, int f) {
    double a = angle(s.pose(f).translation) - angle(s.pose(f - 1).translation);
    if (a < -3.14159) a += 2 * 3.14159265358979;  // the wrap of atan2
    return a;
  };
  for (int f = 1; f < 900; ++f) {
    const double h = step(hand, f), o = step(orbit, f);
    CHECK(h > 0);  // never backwards
    min_step = std::min(min_step, h), max_step = std::max(max_step, h);
    orbit_min = std::min(orbit_min, o), orbit_max = std::max(orbit_max, o);
    largest_gap = std::max(largest_gap, (hand.pose(f).translation - orbit.pose(f).translation).norm());
    CHECK(hand.pose(f).translation == again.pose(f).translation);
    const Eigen::Matrix3d R = hand.pose(f).rotation;
    CHECK((R.transpose() * R - Eigen::Matrix3d::Identity()).norm() < 1e-12);
  }
  CHECK(max_step / min_step > orbit_max / orbit_min);
  CHECK(largest_gap > 0.05);  // not the orbit
  // the speed over 2-second windows (the shake, ±4 cm over a 2.3 m radius, moves a window's angle by < 0.04 rad):
  // the orbit's is constant, the hand-held one's varies 0.78x .. 1.22x
  auto window_ratio = [&](const SyntheticScene& s) {
    double lo = 1e9, hi = 0;
    for (int f = 60; f < 900; f += 60) {
      double a = 0;
      for (int g = f - 59; g <= f; ++g) a += step(s, g);
      lo = std::min(lo, a), hi = std::max(hi, a);
    }
    return hi / lo;
  };
  MESSAGE("2-second windows, fastest / slowest: orbit " << window_ratio(orbit) << ", hand-held " << window_ratio(hand));
  CHECK(window_ratio(orbit) < 1.01);
  CHECK(window_ratio(hand) > 1.3);
}

TEST_CASE("rendering is deterministic for a seed and differs across seeds") {
  const SyntheticScene a(parse_synthetic_spec("synthetic:room,frames=20,size=40x24,seed=3"));
  const SyntheticScene b(parse_synthetic_spec("synthetic:room,frames=20,size=40x24,seed=3"));
  const SyntheticScene c(parse_synthetic_spec("synthetic:room,frames=20,size=40x24,seed=4"));
  Image ia, ib, ic;
  DepthMap da, db;
  for (int f : {0, 7, 19}) {
    a.render(f, ia, &da);
    b.render(f, ib, &db);
    c.render(f, ic, nullptr);
    CHECK(ia == ib);
    CHECK(da.data == db.data);
    CHECK(ia != ic);
    CHECK(a.pose(f).translation == b.pose(f).translation);
    CHECK(a.pose(f).rotation == b.pose(f).rotation);
  }
  CHECK(ia.width == 40);
  CHECK(ia.height == 24);
}

TEST_CASE("layout families: boxes= and spheres= change the objects, the defaults are boxes=3,spheres=2") {
  const SyntheticSpec held_out = parse_synthetic_spec("synthetic:room,frames=4,size=40x24,boxes=8,spheres=0");
  CHECK(held_out.boxes == 8);
  CHECK(held_out.spheres == 0);
  CHECK(to_string(held_out) == "synthetic:room,frames=4,seed=1,size=40x24,boxes=8,spheres=0");
  CHECK(parse_synthetic_spec("synthetic:room").boxes == 3);
  CHECK(parse_synthetic_spec("synthetic:room").spheres == 2);
  const SyntheticScene plain(parse_synthetic_spec("synthetic:room,frames=4,size=40x24"));
  const SyntheticScene spelled(parse_synthetic_spec("synthetic:room,frames=4,size=40x24,boxes=3,spheres=2"));
  const SyntheticScene empty(parse_synthetic_spec("synthetic:room,frames=4,size=40x24,boxes=0,spheres=0"));
  const SyntheticScene crowded(held_out);
  Image a, b, c, d;
  DepthMap da, dc, dd;
  plain.render(0, a, &da);
  spelled.render(0, b, nullptr);
  empty.render(0, c, &dc);
  crowded.render(0, d, &dd);
  CHECK(a == b);
  CHECK(a != c);
  CHECK(c != d);
  // Objects stand in front of the walls: removing them can only push the first hit further away.
  int nearer = 0;
  for (std::size_t i = 0; i < da.data.size(); ++i) {
    CHECK(dc.data[i] >= da.data[i] - 1e-6f);
    nearer += da.data[i] < dc.data[i] - 1e-3f;
  }
  CHECK(nearer > 0);
  SyntheticSpec bad = held_out;
  bad.boxes = 17;
  CHECK_THROWS_AS(SyntheticScene{bad}, FormatError);
}

TEST_CASE("static segments are pixel-identical and pose-identical; motion resumes smoothly") {
  const SyntheticScene s(parse_synthetic_spec("synthetic:room,frames=30,static=10:20,size=48x32"));
  Image ref, im;
  DepthMap dref, d;
  s.render(9, ref, &dref);
  for (int f = 10; f < 20; ++f) {
    CHECK(s.is_static(f));
    s.render(f, im, &d);
    CHECK(im == ref);
    CHECK(d.data == dref.data);
    CHECK(s.pose(f).translation == s.pose(9).translation);
    CHECK(s.pose(f).rotation == s.pose(9).rotation);
    CHECK(s.pose(f).timestamp == doctest::Approx(f / 30.0));
  }
  CHECK_FALSE(s.is_static(9));
  CHECK_FALSE(s.is_static(20));
  // Moving frames differ from their neighbours; the step after the segment is as small as a normal step.
  Image i8, i9;
  s.render(8, i8, nullptr);
  s.render(9, i9, nullptr);
  CHECK(i8 != i9);
  const double step_before = (s.pose(9).translation - s.pose(8).translation).norm();
  const double step_after = (s.pose(20).translation - s.pose(19).translation).norm();
  CHECK(step_before > 1e-4);
  CHECK(step_after == doctest::Approx(step_before).epsilon(0.2));
  // Same moving content as the unpaused path: frame 20 shows what frame 10 shows without the pause.
  const SyntheticScene plain(parse_synthetic_spec("synthetic:room,frames=30,size=48x32"));
  CHECK((s.pose(20).translation - plain.pose(10).translation).norm() < 1e-12);
}

TEST_CASE("depth and poses are consistent with the camera model") {
  const SyntheticScene s(parse_synthetic_spec("synthetic:room,frames=5,size=64x48"));
  const Intrinsics k = s.intrinsics();
  CHECK(k.fx == doctest::Approx(32.0 / std::tan(3.14159265358979323846 / 6)));
  CHECK(k.cx == 32.0);
  Image im;
  DepthMap d;
  s.render(2, im, &d);
  REQUIRE(d.data.size() == 64u * 48u);
  for (float v : d.data) {
    CHECK(std::isfinite(v));
    CHECK(v > 0.05f);
    CHECK(v < 12.0f);
  }
  const Pose p = s.pose(2);
  CHECK((p.rotation.transpose() * p.rotation - Eigen::Matrix3d::Identity()).norm() < 1e-12);
  CHECK(p.rotation.determinant() == doctest::Approx(1.0));
  // Every back-projected pixel lies inside the room (|x| ≤ 3.5, |y| ≤ 1.5, |z| ≤ 4).
  for (int y = 0; y < 48; y += 5)
    for (int x = 0; x < 64; x += 5) {
      const double z = d.at(x, y);
      const Eigen::Vector3d pc((x + 0.5 - k.cx) / k.fx * z, (y + 0.5 - k.cy) / k.fy * z, z);
      const Eigen::Vector3d pw = p.rotation * pc + p.translation;
      CHECK(std::abs(pw.x()) <= 3.5 + 1e-6);
      CHECK(std::abs(pw.y()) <= 1.5 + 1e-6);
      CHECK(std::abs(pw.z()) <= 4.0 + 1e-6);
    }
  // The image has texture (not flat).
  int lo = 255, hi = 0;
  for (std::uint8_t v : im.rgb) lo = std::min<int>(lo, v), hi = std::max<int>(hi, v);
  CHECK(hi - lo > 60);
}

}  // TEST_SUITE
