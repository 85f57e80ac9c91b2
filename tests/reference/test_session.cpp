// The streaming Session: the pose conversion, read-only frames, resets with pose chaining, several sessions
// on one model in parallel threads, seeded random models.
#include <doctest/doctest.h>

#include <cmath>
#include <cstring>
#include <fstream>
#include <limits>
#include <random>
#include <string>
#include <thread>

#include <Eigen/Geometry>

#include "golden.hpp"
#include "model/error.hpp"
#include "model/session.hpp"
#include "model/trace.hpp"

using namespace afg::ref;

namespace {

std::vector<float> synthetic_image(int h, int w, int t) {
  std::vector<float> img(3 * static_cast<std::size_t>(h) * w);
  for (int c = 0; c < 3; ++c)
    for (int y = 0; y < h; ++y)
      for (int x = 0; x < w; ++x)
        img[(static_cast<std::size_t>(c) * h + y) * w + x] =
            std::sin(0.11f * x * (c + 1) + 0.07f * y + 0.3f * t) * std::cos(0.05f * t * (c + 2) + 0.13f * y);
  return img;
}

struct Golden {
  std::shared_ptr<const Model> model;
  SafeTensors inputs;
  std::vector<std::string> frames;
  int h, w;
  explicit Golden(const std::string& set)
      : model(Model::load(afg::test::golden_dir(set))),
        inputs(SafeTensors::open(afg::test::golden_dir(set) + "/inputs.safetensors")),
        frames(input_frames(inputs)) {
    const auto t = inputs.f32(frames[0]);
    h = static_cast<int>(t.shape[1]);
    w = static_cast<int>(t.shape[2]);
  }
  FrameInput frame(std::size_t i, bool update = true) const { return {inputs.f32(frames[i]).data, h, w, update}; }
};

double max_diff(const std::vector<float>& a, const std::vector<float>& b) {
  REQUIRE(a.size() == b.size());
  double m = 0;
  for (std::size_t i = 0; i < a.size(); ++i) m = std::max(m, std::fabs(double(a[i]) - double(b[i])));
  return m;
}

}  // namespace

TEST_CASE("pose_to_matrix: general rotations against Eigen's quaternion conversion") {
  // pose7 = (tx, ty, tz, qw, qx, qy, qz), q not necessarily of unit norm (the conversion scales by 2/|q|^2).
  // Quaternions drawn from a 4-D Gaussian: every axis, every angle, no term of x, y or z left out.
  std::mt19937 g(17);
  std::normal_distribution<double> n(0, 1);
  for (int k = 0; k < 500; ++k) {
    const double w = n(g), x = n(g), y = n(g), z = n(g), scale = std::exp(n(g));
    const float p[7] = {float(n(g)), float(n(g)), float(n(g)), float(scale * w), float(scale * x), float(scale * y),
                        float(scale * z)};
    const Eigen::Matrix3d R = Eigen::Quaterniond(p[3], p[4], p[5], p[6]).normalized().toRotationMatrix();
    const auto m = pose_to_matrix(p);
    CAPTURE(k);
    for (int r = 0; r < 3; ++r) {
      for (int c = 0; c < 3; ++c) CHECK(std::fabs(m[r * 4 + c] - R(r, c)) <= 2e-6);
      CHECK(m[r * 4 + 3] == p[r]);
      CHECK(m[12 + r] == 0.0f);
    }
    CHECK(m[15] == 1.0f);
  }
}

TEST_CASE("session: update=false reads the frame but writes neither state nor memory") {
  Golden g("golden_linear");
  Session s(g.model, "ttt3r");
  s.step(g.frame(0));
  s.step(g.frame(1));
  const auto state = s.state();
  const auto mem = s.memory();
  const FrameResult& r = s.step(g.frame(2, false));
  CHECK(s.state() == state);
  CHECK(s.memory() == mem);
  CHECK(r.state_after == state);
  for (float gj : r.gate) CHECK(gj == 0.0f);
  CHECK(std::isfinite(r.out.conf[0]));
  // the next written frame equals frame 2 of a run that never saw the read-only frame (same state, same memory)
  Session ref(g.model, "ttt3r");
  ref.step(g.frame(0));
  ref.step(g.frame(1));
  const FrameResult& a = s.step(g.frame(3));
  const auto a_state = a.state_after;
  const FrameResult& b = ref.step(g.frame(3));
  CHECK(max_diff(a_state, b.state_after) == 0.0);
}

TEST_CASE("session: a frame holding NaN or Inf is refused before anything changes") {
  Golden g("golden_linear");
  Session s(g.model, "afg-img"), ref(g.model, "afg-img");
  s.step(g.frame(0));
  ref.step(g.frame(0));
  const auto state = s.state();
  const auto mem = s.memory();
  const std::size_t plane = static_cast<std::size_t>(g.h) * g.w;
  std::vector<float> bad(g.inputs.f32(g.frames[1]).data, g.inputs.f32(g.frames[1]).data + 3 * plane);
  bad[plane + 2 * g.w + 5] = std::numeric_limits<float>::quiet_NaN();  // channel 1, row 2, column 5
  try {
    s.step({bad.data(), g.h, g.w, true});
    FAIL("no throw");
  } catch (const afg::NumericError& e) {
    CHECK(std::string(e.what()) ==
          "afg: Session::step: image [3, H, W]: expected finite values, got nan at channel 1, row 2, column 5");
  }
  bad[plane + 2 * g.w + 5] = 0.0f;
  bad.back() = -std::numeric_limits<float>::infinity();
  CHECK_THROWS_AS(s.step({bad.data(), g.h, g.w, true}), afg::NumericError);
  CHECK(s.state() == state);
  CHECK(s.memory() == mem);
  CHECK(s.last().frame == 0);  // the last result is still frame 0's
  // the next frame is frame 1 of a run that never saw the refused ones: the gate's history is kept too
  const FrameResult& a = s.step(g.frame(1));
  const auto a_state = a.state_after;
  const float a_alpha = a.alpha;
  const FrameResult& b = ref.step(g.frame(1));
  CHECK(max_diff(a_state, b.state_after) == 0.0);
  CHECK(a_alpha == b.alpha);
}

TEST_CASE("session: reset every R frames restarts the chunk (overlap frame) and chains the poses") {
  Golden g("golden_linear");
  SessionOptions opt;
  opt.reset_interval = 3;
  Session s(g.model, "ttt3r", opt);
  std::vector<std::array<float, 16>> world;
  std::vector<std::vector<float>> states, local;
  for (std::size_t i = 0; i < 6; ++i) {
    const FrameResult& r = s.step(g.frame(i));
    world.push_back(r.camera_to_world);
    states.push_back(r.state_after);
    local.push_back(r.out.camera_pose);
    CHECK(r.chunk == (i < 3 ? 0 : 1));
  }
  // chunk 1 = [frame 2 (overlap, dropped), frame 3, frame 4, frame 5] from the initial state
  Session fresh(g.model, "ttt3r");
  fresh.step(g.frame(2));
  for (std::size_t i = 3; i < 6; ++i) {
    const FrameResult& r = fresh.step(g.frame(i));
    CHECK(max_diff(r.state_after, states[i]) <= 1e-6);
    CHECK(max_diff(r.out.camera_pose, local[i]) <= 1e-6);
    // camera_to_world = world(frame 2) * local pose
    const auto m = pose_to_matrix(r.out.camera_pose.data());
    for (int a = 0; a < 3; ++a)
      for (int b = 0; b < 4; ++b) {
        double e = 0;
        for (int k = 0; k < 4; ++k) e += double(world[2][a * 4 + k]) * m[k * 4 + b];
        CHECK(world[i][a * 4 + b] == doctest::Approx(e).epsilon(1e-5));
      }
  }
  // without the overlap frame the new chunk starts directly with frame 3
  opt.reset_overlap = false;
  Session s2(g.model, "cut3r", opt);
  for (std::size_t i = 0; i < 4; ++i) s2.step(g.frame(i));
  Session fresh2(g.model, "cut3r");
  CHECK(max_diff(fresh2.step(g.frame(3)).state_after, s2.last().state_after) <= 1e-6);
}

TEST_CASE("session: several sessions share one model across threads") {
  Golden g("golden_dpt");
  const char* rules[3] = {"ttt3r", "afg-img", "ttsa3r"};
  std::vector<std::vector<float>> sequential(3), parallel(3);
  for (int i = 0; i < 3; ++i) {
    Session s(g.model, rules[i]);
    for (std::size_t t = 0; t < g.frames.size(); ++t) s.step(g.frame(t));
    sequential[i] = s.state();
  }
  std::vector<std::thread> threads;
  for (int i = 0; i < 3; ++i)
    threads.emplace_back([&, i] {
      Session s(g.model, rules[i]);
      for (std::size_t t = 0; t < g.frames.size(); ++t) s.step(g.frame(t));
      parallel[i] = s.state();
    });
  for (auto& t : threads) t.join();
  for (int i = 0; i < 3; ++i) CHECK(max_diff(sequential[i], parallel[i]) == 0.0);
}

TEST_CASE("random models: seeded, deterministic, documented ranges") {
  const Weights a = Weights::random(ModelConfig::preset("tiny-dpt"), 11);
  const Weights b = Weights::random(ModelConfig::preset("tiny-dpt"), 11);
  const Weights c = Weights::random(ModelConfig::preset("tiny-dpt"), 12);
  const int n = a.enc_blocks[0].attn.qkv.out * a.enc_blocks[0].attn.qkv.in;
  CHECK(std::memcmp(a.enc_blocks[0].attn.qkv.w, b.enc_blocks[0].attn.qkv.w, sizeof(float) * n) == 0);
  CHECK(std::memcmp(a.enc_blocks[0].attn.qkv.w, c.enc_blocks[0].attn.qkv.w, sizeof(float) * n) != 0);
  const float bound = 1.0f / std::sqrt(32.0f);
  for (int i = 0; i < n; ++i) CHECK(std::fabs(a.enc_blocks[0].attn.qkv.w[i]) <= bound);
  for (int i = 0; i < 32; ++i) CHECK(std::fabs(a.enc_norm.w[i] - 1.0f) <= 0.02f);
  CHECK(a.parameter_count() == b.parameter_count());
  auto model = std::make_shared<const Model>(Weights::random(ModelConfig::preset("tiny-dpt"), 11));
  Session s(model, "ttt3r");
  const auto img = synthetic_image(32, 48, 0);
  const FrameResult& r = s.step({img.data(), 32, 48, true});
  for (float v : r.out.pts3d_self) REQUIRE(std::isfinite(v));
  CHECK(r.out.pts3d_self.size() == 32u * 48u * 3u);
  CHECK_THROWS_AS(s.step({img.data(), 30, 48, true}), ConfigError);  // not a multiple of the patch size
}

TEST_CASE("session: a bad rule spec is refused with the library's error") {
  auto model = Model::random("tiny", 1);
  CHECK_THROWS_AS(Session(model, "afg-pose:tau="), afg::Error);
}
