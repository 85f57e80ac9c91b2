// Session::query, the state read through a camera (upstream ARCroco3DStereo.inference_step): parity with the golden
// traces of the upstream code (tests/data/golden_raymap_*; max|a - b| <= 1e-4 · max(1, max|b|) on every tensor, both
// heads), the ray map against upstream's get_ray_map, nothing written (S, memory, gate state, last result; a run with
// queries interleaved byte-identical to one without), and the errors for bad cameras.
#include <doctest/doctest.h>

#include <cmath>
#include <cstring>
#include <limits>
#include <string>

#include "golden.hpp"
#include "model/error.hpp"
#include "model/safetensors.hpp"
#include "model/session.hpp"

using namespace afg::ref;

namespace {

constexpr double kBound = 1e-4;
const char* kSets[] = {"golden_raymap_linear", "golden_raymap_dpt"};

struct RaySet {
  std::shared_ptr<const Model> model;
  SafeTensors inputs, trace;
  int h = 0, w = 0, frames = 0;
  std::vector<std::string> queries;  // "queryQQQ"
  explicit RaySet(const std::string& set)
      : model(Model::load(afg::test::golden_dir(set))),
        inputs(SafeTensors::open(afg::test::golden_dir(set) + "/inputs.safetensors")),
        trace(SafeTensors::open(afg::test::golden_dir(set) + "/trace.safetensors")) {
    for (const auto& n : inputs.names()) {
      if (n.size() > 4 && n.compare(n.size() - 4, 4, ".img") == 0) ++frames;
      if (n.rfind("query", 0) == 0 && n.find(".ray_map") != std::string::npos) queries.push_back(n.substr(0, 8));
    }
    const auto t = inputs.f32("frame000.img");
    h = static_cast<int>(t.shape[1]);
    w = static_cast<int>(t.shape[2]);
  }
  FrameInput frame(int t) const {
    char name[32];
    std::snprintf(name, sizeof name, "frame%03d.img", t);
    return {inputs.f32(name).data, h, w, true};
  }
  int after(const std::string& q) const { return static_cast<int>(inputs.i64(q + ".after_frame")[0]); }
  QueryCamera camera(const std::string& q) const {
    QueryCamera c;
    std::memcpy(c.camera_to_world.data(), inputs.f32(q + ".camera_to_first").data, sizeof(float) * 16);
    std::memcpy(c.intrinsics.data(), inputs.f32("camera.intrinsics").data, sizeof(float) * 9);
    c.height = h;
    c.width = w;
    return c;
  }
};

// Every golden tensor of one query against the port's; returns the number compared.
int check_query(const RaySet& s, const std::string& q, const QueryResult& r, double& worst) {
  const std::pair<const char*, const std::vector<float>*> kinds[] = {
      {"ray_feat", &r.feat},          {"g", &r.g},
      {"pose_in", &r.pose_in},        {"pose_out", &r.pose_out},
      {"state_new", &r.state_new},    {"out.pts3d_in_self_view", &r.out.pts3d_self},
      {"out.conf_self", &r.out.conf_self}, {"out.rgb", &r.out.rgb},
      {"out.camera_pose", &r.out.camera_pose}, {"out.pts3d_in_other_view", &r.out.pts3d_other},
      {"out.conf", &r.out.conf}};
  int n = 0;
  for (const auto& [kind, mine] : kinds) {
    const std::string name = q + "." + kind;
    INFO(name);
    REQUIRE(s.trace.contains(name));
    const auto ref = s.trace.f32(name);
    REQUIRE(mine->size() == static_cast<std::size_t>(ref.numel()));
    const auto d = afg::test::compare(mine->data(), ref.data, mine->size());
    CHECK_MESSAGE(d.ok(kBound), name << ": max|diff| " << d.max_abs << " > " << d.bound(kBound));
    worst = std::max(worst, d.max_abs / std::max(1.0, d.max_ref));
    ++n;
  }
  return n;
}

struct Snapshot {  // everything a query must leave as it was
  std::vector<float> state, memory, state_after, mem_after, pts, beta, gate;
  std::array<float, 16> c2w;
  float alpha;
  std::int64_t frame;
  explicit Snapshot(const Session& s)
      : state(s.state()), memory(s.memory()), state_after(s.last().state_after), mem_after(s.last().mem_after),
        pts(s.last().out.pts3d_other), beta(s.last().beta), gate(s.last().gate), c2w(s.last().camera_to_world),
        alpha(s.last().alpha), frame(s.last().frame) {}
  bool operator==(const Snapshot& o) const {
    auto same = [](const auto& a, const auto& b) {
      return a.size() == b.size() && std::memcmp(a.data(), b.data(), sizeof(a[0]) * a.size()) == 0;
    };
    return same(state, o.state) && same(memory, o.memory) && same(state_after, o.state_after) &&
           same(mem_after, o.mem_after) && same(pts, o.pts) && same(beta, o.beta) && same(gate, o.gate) &&
           same(c2w, o.c2w) && std::memcmp(&alpha, &o.alpha, sizeof alpha) == 0 && frame == o.frame;
  }
};

}  // namespace

TEST_CASE("query: parity with the upstream traces, every tensor, both heads") {
  for (const char* set : kSets) {
    CAPTURE(set);
    const RaySet s(set);
    REQUIRE(s.frames == 5);
    REQUIRE(s.queries.size() == 7);
    Session sess(s.model, "cut3r");
    double worst_given = 0, worst_built = 0, worst_frames = 0;
    int compared = 0;
    for (int t = 0; t < s.frames; ++t) {
      char pre[16];
      std::snprintf(pre, sizeof pre, "frame%03d", t);
      const auto before = afg::test::compare(sess.state().data(), s.trace.f32(std::string(pre) + ".state_before").data,
                                             sess.state().size());
      CHECK(before.ok(kBound));
      const FrameResult& r = sess.step(s.frame(t));
      for (const auto& entry : {std::pair{".state_after", &r.state_after}, {".mem_after", &r.mem_after},
                                {".out.pts3d_in_other_view", &r.out.pts3d_other}}) {
        const char* name = entry.first;  // not a structured binding: clang 14 cannot name one inside CHECK_MESSAGE
        const auto* mine = entry.second;
        const auto d = afg::test::compare(mine->data(), s.trace.f32(pre + std::string(name)).data, mine->size());
        CHECK_MESSAGE(d.ok(kBound), pre << name << ": " << d.max_abs);
        worst_frames = std::max(worst_frames, d.max_abs / std::max(1.0, d.max_ref));
      }
      for (const auto& q : s.queries) {
        if (s.after(q) != t) continue;
        // the trace's own ray map (upstream get_ray_map), then the one the port builds from the camera
        compared += check_query(s, q, sess.query_ray_map(s.inputs.f32(q + ".ray_map").data, s.h, s.w), worst_given);
        compared += check_query(s, q, sess.query(s.camera(q)), worst_built);
      }
    }
    MESSAGE(set << ": " << compared << " query tensors; worst max|a-b|/max(1,max|b|): given ray maps " << worst_given
                << ", built ray maps " << worst_built << ", frames " << worst_frames);
    CHECK(compared == 2 * 7 * 11);
  }
}

TEST_CASE("query: ray_map reproduces upstream's get_ray_map") {
  const RaySet s("golden_raymap_linear");
  std::vector<float> rays(6 * static_cast<std::size_t>(s.h) * s.w);
  for (const auto& q : s.queries) {
    CAPTURE(q);
    ray_map(s.camera(q), rays.data());
    const auto d = afg::test::compare(rays.data(), s.inputs.f32(q + ".ray_map").data, rays.size());
    CHECK(d.max_abs <= 1e-6);
  }
}

TEST_CASE("query: writes nothing; a run with queries interleaved is byte-identical to one without") {
  const RaySet s("golden_raymap_linear");
  for (const char* rule : {"ttt3r", "afg-pose", "and(img,pose)"}) {
    CAPTURE(rule);
    SessionOptions opt;
    opt.reset_interval = 3;  // a reset inside the run: queries after it read the new chunk
    Session plain(s.model, rule, opt), probed(s.model, rule, opt);
    const QueryCamera first = s.camera("query000"), unseen = s.camera("query003");
    const QueryResult at_start = probed.query(first);  // before any frame: the initial state
    CHECK(at_start.out.pts3d_other.size() == static_cast<std::size_t>(3 * s.h * s.w));
    for (int t = 0; t < 2 * s.frames; ++t) {
      const FrameResult& a = plain.step(s.frame(t % s.frames));
      probed.step(s.frame(t % s.frames));
      const Snapshot before(probed);
      const QueryResult q1 = probed.query(first), q2 = probed.query(unseen);
      CHECK(Snapshot(probed) == before);
      const QueryResult q3 = probed.query(first);  // a repeated query reads the same state: the same bytes
      CHECK(std::memcmp(q1.out.pts3d_other.data(), q3.out.pts3d_other.data(), sizeof(float) * q1.out.pts3d_other.size()) == 0);
      CHECK(q1.out.pts3d_other != q2.out.pts3d_other);
      const FrameResult& b = probed.last();
      CHECK(std::memcmp(a.out.pts3d_other.data(), b.out.pts3d_other.data(), sizeof(float) * a.out.pts3d_other.size()) == 0);
      CHECK(std::memcmp(a.state_after.data(), b.state_after.data(), sizeof(float) * a.state_after.size()) == 0);
      CHECK(std::memcmp(&a.alpha, &b.alpha, sizeof a.alpha) == 0);
      CHECK(a.gate == b.gate);
    }
    CHECK(plain.state() == probed.state());
    CHECK(plain.memory() == probed.memory());
  }
}

TEST_CASE("query: the camera is the session's world; after a reset it is mapped into the chunk") {
  const RaySet s("golden_raymap_linear");
  SessionOptions opt;
  opt.reset_interval = 2;
  Session sess(s.model, "cut3r", opt);
  sess.step(s.frame(0));
  sess.step(s.frame(1));  // chunk 0 closes: S is the initial state again, B = frame 1's pose
  const FrameResult& last = sess.last();
  QueryCamera cam = s.camera("query000");
  cam.camera_to_world = last.camera_to_world;  // frame 1's camera in the world: the identity in the new chunk
  const QueryResult a = sess.query(cam);
  const QueryResult b = sess.query_ray_map(s.inputs.f32("query000.ray_map").data, s.h, s.w);  // identity's rays
  CHECK(afg::test::compare(a.feat.data(), b.feat.data(), a.feat.size()).max_abs < 1e-4);
  CHECK(afg::test::compare(a.out.pts3d_other.data(), b.out.pts3d_other.data(), a.out.pts3d_other.size()).max_abs < 1e-4);
  const QueryResult world = sess.query(s.camera("query000"));  // the world's identity is frame 1's inverse here
  CHECK(afg::test::compare(world.feat.data(), b.feat.data(), b.feat.size()).max_abs > 1e-2);
}

TEST_CASE("query: bad cameras, sizes and models are refused with a clear error, nothing changed") {
  const RaySet s("golden_raymap_linear");
  Session sess(s.model, "ttt3r");
  sess.step(s.frame(0));
  const Snapshot before(sess);
  auto refuses = [&](QueryCamera c, const char* what) {
    CAPTURE(what);
    bool threw = false;
    try {
      sess.query(c);
    } catch (const ModelError& e) {
      threw = true;
      CHECK_MESSAGE(std::string(e.what()).find(what) != std::string::npos, e.what());
    }
    CHECK(threw);
    CHECK(Snapshot(sess) == before);
  };
  const QueryCamera good = s.camera("query003");
  QueryCamera c = good;
  c.intrinsics[0] = 0;
  refuses(c, "positive focal length fx");
  c = good;
  c.intrinsics[4] = -20;
  refuses(c, "positive focal length fy");
  c = good;
  c.intrinsics[2] = std::numeric_limits<float>::quiet_NaN();
  refuses(c, "intrinsics: expected finite values, got nan at [0][2]");
  c = good;
  c.intrinsics[8] = 2;
  refuses(c, "[fx s cx; 0 fy cy; 0 0 1]");
  c = good;
  for (int i : {0, 1, 2}) c.camera_to_world[i] *= 1.1f;  // a scaled row: not a rotation
  refuses(c, "expected a rotation");
  c = good;
  for (int i : {0, 4, 8}) c.camera_to_world[i] = -c.camera_to_world[i];  // a reflection: det -1
  refuses(c, "det R = 1, got det -1");
  c = good;
  c.camera_to_world[14] = 0.5f;
  refuses(c, "last row 0 0 0 1");
  c = good;
  c.camera_to_world[3] = std::numeric_limits<float>::infinity();
  refuses(c, "pose: expected finite values");
  c = good;
  c.width = s.w + 3;
  refuses(c, "multiples of the patch size 8");
  c = good;
  c.height = 0;
  refuses(c, "positive multiples");
  std::vector<float> rays(6 * static_cast<std::size_t>(s.h) * s.w, 0.5f);
  rays[5 * s.h * s.w + 7] = std::numeric_limits<float>::quiet_NaN();
  CHECK_THROWS_WITH_AS(sess.query_ray_map(rays.data(), s.h, s.w), doctest::Contains("finite values"), afg::NumericError);
  CHECK(Snapshot(sess) == before);
  // a model whose ray encoder cannot run: golden_linear, E = 32 with upstream's 16 heads (head dim 2)
  Session narrow(Model::load(afg::test::golden_dir("golden_linear")), "cut3r");
  QueryCamera n = good;
  n.height = 24;
  n.width = 40;
  CHECK_THROWS_WITH_AS(narrow.query(n),
                       doctest::Contains("ray_enc_num_heads 16 with enc_embed_dim 32: expected a head count that "
                                         "divides it into head dims divisible by 4 (RoPE2D), got head dim 2"),
                       ConfigError);
}
