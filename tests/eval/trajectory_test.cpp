#include "eval/trajectory.hpp"

#include <doctest/doctest.h>

#include <cmath>
#include <random>

#include "eval/error.hpp"
#include "test_util.hpp"

using namespace afg::eval;
using afg::eval::test::error_of;
using afg::eval::test::TempDir;
using afg::eval::test::write_text;

namespace {

Eigen::Matrix3d rot(double angle, Eigen::Vector3d axis) {
  return Eigen::AngleAxisd(angle, axis.normalized()).toRotationMatrix();
}

// A wiggly 3D trajectory with rotating cameras, timestamps 0.1 s apart.
Trajectory make_trajectory(std::size_t n, unsigned seed = 3) {
  std::mt19937 g(seed);
  std::uniform_real_distribution<double> u(-0.2, 0.2);
  Trajectory t;
  for (std::size_t i = 0; i < n; ++i) {
    Pose p;
    p.timestamp = 100.0 + 0.1 * static_cast<double>(i);
    const double s = static_cast<double>(i) * 0.1;
    p.translation = Eigen::Vector3d(std::cos(s) * 2 + u(g), std::sin(1.3 * s) + u(g), 0.3 * s + u(g));
    p.rotation = rot(0.05 * static_cast<double>(i), Eigen::Vector3d(0.2, 1, 0.1));
    t.push_back(p);
  }
  return t;
}

Trajectory transformed(const Trajectory& t, const Sim3& s) {
  Trajectory o;
  for (const Pose& p : t) o.push_back(s.apply(p));
  return o;
}

Sim3 known_sim3() {
  Sim3 s;
  s.scale = 2.5;
  s.rotation = rot(0.7, Eigen::Vector3d(1, -2, 0.5));
  s.translation = Eigen::Vector3d(0.3, -1.2, 4.0);
  return s;
}

}  // namespace

TEST_SUITE("trajectory") {

TEST_CASE("umeyama recovers a known Sim(3) and a known SE(3)") {
  const Trajectory t = make_trajectory(50);
  const Sim3 s = known_sim3();
  std::vector<Eigen::Vector3d> src, dst;
  for (const Pose& p : t) src.push_back(p.translation), dst.push_back(s.apply(p.translation));
  const Sim3 r = umeyama(src, dst, true);
  CHECK(r.scale == doctest::Approx(2.5).epsilon(1e-10));
  CHECK((r.rotation - s.rotation).norm() < 1e-9);
  CHECK((r.translation - s.translation).norm() < 1e-9);

  Sim3 rigid = s;
  rigid.scale = 1.0;
  dst.clear();
  for (const Pose& p : t) dst.push_back(rigid.apply(p.translation));
  const Sim3 r2 = umeyama(src, dst, false);
  CHECK(r2.scale == 1.0);
  CHECK((r2.rotation - s.rotation).norm() < 1e-9);
  CHECK((r2.translation - s.translation).norm() < 1e-9);
  CHECK(r2.rotation.determinant() == doctest::Approx(1.0));
}

TEST_CASE("umeyama on a mirrored copy: the best rotation, not the reflection") {
  // src: ±3 e_x, ±2 e_y, ±1 e_z (centred, covariance diag(3, 4/3, 1/3)); dst = Q · diag(1, 1, −1) · src + t0, a
  // mirror image. The best orthogonal fit is the improper Q·diag(1,1,−1); the best rotation (worked out by hand from
  // Umeyama's theorem: cov = Q·D·Σ, SVD U = Q·D, V = I, det U·det V = −1, so the smallest axis flips) is Q itself,
  // with scale (3 + 4/3 − 1/3) / (3 + 4/3 + 1/3) = 6/7 and translation t0.
  const Eigen::Matrix3d Q = rot(0.9, Eigen::Vector3d(0.3, -1, 2));
  const Eigen::Vector3d t0(1.5, -0.5, 2.0);
  const Eigen::Matrix3d mirror = Q * Eigen::Vector3d(1, 1, -1).asDiagonal();
  std::vector<Eigen::Vector3d> src, dst;
  for (const Eigen::Vector3d& a : {Eigen::Vector3d(3, 0, 0), Eigen::Vector3d(0, 2, 0), Eigen::Vector3d(0, 0, 1)})
    for (double sign : {1.0, -1.0}) src.push_back(sign * a), dst.push_back(mirror * (sign * a) + t0);
  for (bool with_scale : {true, false}) {
    CAPTURE(with_scale);
    const Sim3 r = umeyama(src, dst, with_scale);
    CHECK(r.rotation.determinant() == doctest::Approx(1.0).epsilon(1e-12));
    CHECK((r.rotation - Q).norm() < 1e-12);
    CHECK(r.scale == doctest::Approx(with_scale ? 6.0 / 7.0 : 1.0).epsilon(1e-12));
    CHECK((r.translation - t0).norm() < 1e-12);
    // and no rotation does better: for each of 2000 random rotations R, its own best scale and translation
    auto residual = [&](const Eigen::Matrix3d& R, double s, const Eigen::Vector3d& t) {
      double e = 0;
      for (std::size_t i = 0; i < src.size(); ++i) e += (dst[i] - (s * R * src[i] + t)).squaredNorm();
      return e;
    };
    const double best = residual(r.rotation, r.scale, r.translation);
    std::mt19937 g(11);
    std::normal_distribution<double> n(0, 1);
    double sq = 0;
    for (const auto& a : src) sq += a.squaredNorm();
    for (int k = 0; k < 2000; ++k) {
      const Eigen::Matrix3d R = Eigen::Quaterniond(n(g), n(g), n(g), n(g)).normalized().toRotationMatrix();
      double dot = 0;  // src and dst centroids: 0 and t0
      for (std::size_t i = 0; i < src.size(); ++i) dot += (dst[i] - t0).dot(R * src[i]);
      const double s = with_scale ? std::max(0.0, dot / sq) : 1.0;
      CHECK(best <= residual(R, s, t0) + 1e-9);
    }
  }
}

TEST_CASE("umeyama rejects too few points and an estimate without spread") {
  std::vector<Eigen::Vector3d> a(2, Eigen::Vector3d::Zero()), b(2, Eigen::Vector3d::Ones());
  CHECK_THROWS_AS(umeyama(a, b, true), EvalError);
  a.assign(5, Eigen::Vector3d(1, 2, 3));
  b = {Eigen::Vector3d(0, 0, 0), Eigen::Vector3d(1, 0, 0), Eigen::Vector3d(0, 1, 0), Eigen::Vector3d(0, 0, 1), Eigen::Vector3d(1, 1, 1)};
  CHECK(error_of([&] { umeyama(a, b, true); }).find("no spread") != std::string::npos);
  b.pop_back();
  CHECK_THROWS_AS(umeyama(a, b, false), EvalError);
}

TEST_CASE("ATE is 0 on a transformed copy") {
  const Trajectory gt = make_trajectory(80);
  const Trajectory est = transformed(gt, known_sim3());
  TrajectoryEvalOptions o;
  const auto m = evaluate_trajectory(gt, est, o);
  CHECK(m.matched == 80);
  CHECK(m.ate.rmse < 1e-9);
  CHECK(m.ate.max < 1e-9);
  CHECK(m.alignment.scale == doctest::Approx(1.0 / 2.5));
  CHECK(m.rpe_trans.rmse < 1e-9);
  CHECK(m.rpe_rot_deg.rmse < 1e-6);
  // A rigid copy is exact under se3 too; with no alignment the offset shows.
  Sim3 rigid = known_sim3();
  rigid.scale = 1;
  const Trajectory est2 = transformed(gt, rigid);
  o.alignment = Alignment::kSe3;
  CHECK(evaluate_trajectory(gt, est2, o).ate.rmse < 1e-9);
  o.alignment = Alignment::kNone;
  CHECK(evaluate_trajectory(gt, est2, o).ate.rmse > 1.0);
}

TEST_CASE("ATE equals the known RMSE of added noise") {
  const Trajectory gt = make_trajectory(200);
  Trajectory est = gt;
  std::mt19937 g(11);
  std::normal_distribution<double> n(0, 1);
  // Offsets of known lengths 0.01 and 0.03 (alternating) in random directions: RMSE = sqrt((0.01² + 0.03²)/2).
  for (std::size_t i = 0; i < est.size(); ++i) {
    Eigen::Vector3d d(n(g), n(g), n(g));
    est[i].translation += d.normalized() * (i % 2 ? 0.03 : 0.01);
  }
  TrajectoryEvalOptions o;
  o.alignment = Alignment::kNone;
  const auto m = evaluate_trajectory(gt, est, o);
  const double expected = std::sqrt((0.01 * 0.01 + 0.03 * 0.03) / 2);
  CHECK(m.ate.rmse == doctest::Approx(expected).epsilon(1e-9));
  CHECK(m.ate.mean == doctest::Approx(0.02).epsilon(1e-9));
  CHECK(m.ate.median == doctest::Approx(0.02).epsilon(1e-9));  // 100 of each: mean of the two middle values
  CHECK(m.ate.max == doctest::Approx(0.03).epsilon(1e-9));
  // The Sim(3) fit can only lower it, and barely (the noise is zero-mean and isotropic).
  o.alignment = Alignment::kSim3;
  const auto m2 = evaluate_trajectory(gt, est, o);
  CHECK(m2.ate.rmse <= expected + 1e-12);
  CHECK(m2.ate.rmse > 0.9 * expected);
}

TEST_CASE("RPE on hand-made trajectories") {
  // gt moves 1 m along x per frame; the estimate 1.1 m and yaws 1 degree more per frame.
  Trajectory gt, est;
  for (int i = 0; i < 10; ++i) {
    Pose a, b;
    a.timestamp = b.timestamp = i;
    a.translation = Eigen::Vector3d(i, 0, 0);
    b.translation = Eigen::Vector3d(1.1 * i, 0, 0);
    b.rotation = rot(i * 3.14159265358979323846 / 180.0, Eigen::Vector3d(0, 0, 1));
    gt.push_back(a);
    est.push_back(b);
  }
  TrajectoryEvalOptions o;
  o.alignment = Alignment::kNone;
  auto m = evaluate_trajectory(gt, est, o);
  CHECK(m.rpe_trans.count == 9);
  CHECK(m.rpe_rot_deg.rmse == doctest::Approx(1.0).epsilon(1e-9));
  CHECK(m.rpe_rot_deg.max == doctest::Approx(1.0).epsilon(1e-9));
  // Relative motion of the estimate in its own frame: R_i^T (1.1, 0, 0) has length 1.1 at angle −i° to x̂.
  std::vector<double> expect;
  for (int i = 0; i < 9; ++i) {
    const double th = -i * 3.14159265358979323846 / 180.0;
    expect.push_back(std::hypot(1.1 * std::cos(th) - 1.0, 1.1 * std::sin(th)));
  }
  double sq = 0;
  for (double e : expect) sq += e * e;
  CHECK(m.rpe_trans.rmse == doctest::Approx(std::sqrt(sq / 9)).epsilon(1e-9));
  CHECK(m.rpe_trans.min == doctest::Approx(0.1).epsilon(1e-9));

  // delta = 3: three frames of motion per pair, 3° of rotation error each.
  o.rpe_delta = 3;
  m = evaluate_trajectory(gt, est, o);
  CHECK(m.rpe_trans.count == 7);
  CHECK(m.rpe_rot_deg.mean == doctest::Approx(3.0).epsilon(1e-9));

  // A half-scale straight copy: Sim(3) alignment removes the scale, RPE becomes 0; without it, 0.5 m per step.
  Trajectory half;
  for (const Pose& p : gt) {
    Pose q = p;
    q.translation *= 0.5;
    half.push_back(q);
  }
  o.rpe_delta = 1;
  o.alignment = Alignment::kNone;
  CHECK(evaluate_trajectory(gt, half, o).rpe_trans.rmse == doctest::Approx(0.5));
  o.alignment = Alignment::kSim3;
  CHECK(evaluate_trajectory(gt, half, o).rpe_trans.rmse < 1e-9);
}

TEST_CASE("association follows TUM associate.py") {
  // Greedy by difference, each timestamp once, tolerance strict (<).
  const std::vector<double> a = {1.00, 1.10, 1.20, 1.30, 2.00};
  const std::vector<double> b = {1.005, 1.19, 1.21, 1.5, 2.0199, 1.301};
  const auto p = associate(a, b, 0.02);
  REQUIRE(p.size() == 4);
  CHECK(p[0] == std::make_pair(std::size_t{0}, std::size_t{0}));
  CHECK(p[1].first == 2);
  CHECK((p[1].second == 1 || p[1].second == 2));  // 1.19 and 1.21 tie at 0.01 (within rounding)
  CHECK(p[2] == std::make_pair(std::size_t{3}, std::size_t{5}));
  CHECK(p[3] == std::make_pair(std::size_t{4}, std::size_t{4}));
  CHECK(associate(a, b, 0.0195).size() == 3);  // drops 2.00 <-> 2.0199
  // Two candidates for one slot: the closer wins.
  const auto q = associate({1.0, 1.008}, {1.006}, 0.02);
  REQUIRE(q.size() == 1);
  CHECK(q[0].first == 1);
  // An offset shifts the second list.
  CHECK(associate({5.0, 6.0}, {4.5, 5.5}, 0.02, 0.5).size() == 2);
}

TEST_CASE("evaluation associates by timestamp within the tolerance") {
  const Trajectory gt = make_trajectory(40);
  Trajectory est = gt;
  for (Pose& p : est) p.timestamp += 0.015;
  CHECK(evaluate_trajectory(gt, est).matched == 40);
  for (Pose& p : est) p.timestamp += 0.01;
  CHECK(error_of([&] { evaluate_trajectory(gt, est); }).find("associate") != std::string::npos);
  TrajectoryEvalOptions o;
  o.max_time_difference = 0.03;
  CHECK(evaluate_trajectory(gt, est, o).matched == 40);
}

TEST_CASE("TUM, KITTI and list files are written and re-read") {
  TempDir dir;
  Trajectory t = make_trajectory(25);
  write_tum(dir.file("t.txt"), t);
  const Trajectory r = read_tum(dir.file("t.txt"));
  REQUIRE(r.size() == t.size());
  for (std::size_t i = 0; i < t.size(); ++i) {
    CHECK(std::abs(r[i].timestamp - t[i].timestamp) <= 1e-6);  // absolute seconds (a 1.3e9 s stamp: relative 1e-12 is 1.3 ms)
    CHECK((r[i].translation - t[i].translation).norm() < 1e-7);
    CHECK((r[i].rotation - t[i].rotation).norm() < 1e-7);
  }
  write_kitti(dir.file("k.txt"), t);
  const Trajectory k = read_kitti(dir.file("k.txt"));
  REQUIRE(k.size() == t.size());
  for (std::size_t i = 0; i < t.size(); ++i) {
    CHECK(k[i].timestamp == static_cast<double>(i));
    CHECK((k[i].translation - t[i].translation).norm() < 1e-7);
    CHECK((k[i].rotation - t[i].rotation).norm() < 1e-7);
  }
  write_text(dir.file("rgb.txt"), "# color images\n# file: 'x.bag'\n1305031102.175304 rgb/1305031102.175304.png\n\n"
                                  "1305031102.211214\trgb/1305031102.211214.png\r\n");
  const auto l = read_tum_list(dir.file("rgb.txt"));
  REQUIRE(l.size() == 2);
  CHECK(l[0].timestamp == 1305031102.175304);  // the same decimal text: the same double (Approx would allow ±15,500 s)
  CHECK(l[1].timestamp == 1305031102.211214);
  CHECK(l[1].file == "rgb/1305031102.211214.png");
  // TUM files with commas (as associate.py accepts) and a non-unit quaternion (normalised).
  write_text(dir.file("c.txt"), "1.0,1,2,3,0,0,0,2\n");
  const Trajectory c = read_tum(dir.file("c.txt"));
  REQUIRE(c.size() == 1);
  CHECK((c[0].rotation - Eigen::Matrix3d::Identity()).norm() < 1e-12);
}

TEST_CASE("parsers reject malformed lines with the file and line number") {
  TempDir dir;
  const std::string f = dir.file("gt.txt");
  auto tum_error = [&](const std::string& bad_line) {
    write_text(f, "# header\n1.0 0 0 0 0 0 0 1\n" + bad_line + "\n");
    return error_of([&] { read_tum(f); });
  };
  for (const std::string bad : {"2.0 0 0 0 0 0 1", "2.0 0 0 0 0 0 0 1 9", "2.0 0 x 0 0 0 0 1", "2.0 0 0 0 0 0 0 nan",
                                "2.0 0 0 0 0 0 0 0", "2.0 0 0 0 0 0 0 1e999", "2.0 0 0 0 0 0 0 1abc"}) {
    const std::string e = tum_error(bad);
    CAPTURE(bad);
    CHECK(e.find(f + ":3:") != std::string::npos);
  }
  write_text(f, "1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1\n");
  CHECK(error_of([&] { read_kitti(f); }).find(f + ":2: expected 12 numbers") != std::string::npos);
  write_text(f, "2 0 0 0 0 1 0 0 0 0 1 0\n");
  CHECK(error_of([&] { read_kitti(f); }).find(f + ":1: expected a rotation") != std::string::npos);
  write_text(f, "1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1 zz\n");
  CHECK(error_of([&] { read_kitti(f); }).find(f + ":2:") != std::string::npos);
  write_text(f, "# list\n1.0 a.png\n2.0\n");
  CHECK(error_of([&] { read_tum_list(f); }).find(f + ":3: expected 2 fields") != std::string::npos);
  write_text(f, "1.0 a.png\nabc b.png\n");
  CHECK(error_of([&] { read_tum_list(f); }).find(f + ":2: expected a finite timestamp") != std::string::npos);
  CHECK_THROWS_AS(read_tum(dir.file("missing.txt")), IoError);
  CHECK(error_of([&] { read_tum(dir.file("missing.txt")); }).find("missing.txt") != std::string::npos);
}

TEST_CASE("cumulative ATE") {
  const Trajectory gt = make_trajectory(30);
  const auto z = cumulative_ate_rmse(gt, transformed(gt, known_sim3()), Alignment::kSim3);
  REQUIRE(z.size() == 30);
  for (double v : z) CHECK(v < 1e-9);
  Trajectory est = gt;
  for (std::size_t i = 20; i < est.size(); ++i) est[i].translation += Eigen::Vector3d(0.05 * (i - 19.0), 0, 0);
  const auto c = cumulative_ate_rmse(gt, est, Alignment::kNone);
  CHECK(c[19] == 0.0);
  CHECK(c[25] > c[21]);
  CHECK(c[29] == doctest::Approx(error_stats(ate_errors(gt, est, Sim3{})).rmse));
}

TEST_CASE("rotation angle and error statistics") {
  // relative (scale 0): Approx's default scale 1 would make this 1e-6 absolute, and an angle of 0 would pass
  CHECK(rotation_angle(rot(1e-8, Eigen::Vector3d(1, 0, 0))) == doctest::Approx(1e-8).epsilon(1e-6).scale(0));
  CHECK(rotation_angle(rot(1e-4, Eigen::Vector3d(0, 0, 1))) == doctest::Approx(1e-4).epsilon(1e-9).scale(0));
  CHECK(rotation_angle(rot(3.0, Eigen::Vector3d(1, 1, 0))) == doctest::Approx(3.0).epsilon(1e-12));
  const ErrorStats s = error_stats({3, 1, 2});
  CHECK(s.median == 2);
  CHECK(s.min == 1);
  CHECK(s.max == 3);
  CHECK(s.rmse == doctest::Approx(std::sqrt(14.0 / 3)));
  CHECK(parse_alignment("se3") == Alignment::kSe3);
  CHECK_THROWS_AS(parse_alignment("sim2"), FormatError);
}

}  // TEST_SUITE
