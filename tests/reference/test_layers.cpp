// Layer-by-layer parity with debug_layers.safetensors (frames 0 and 1 of the cut3r run of each golden set): every tensor
// the golden file holds is recorded by the port under the same name and compared within 1e-4 * max(1, max|b|).
#include <doctest/doctest.h>

#include <cmath>
#include <cstring>
#include <map>

#include "golden.hpp"
#include "model/network.hpp"
#include "model/safetensors.hpp"

using namespace afg::ref;

namespace {

struct Recorder : Probe {
  std::map<std::string, std::vector<float>> seen;
  std::map<std::string, std::vector<std::int64_t>> shapes;
  std::string prefix;
  void record(const std::string& name, const float* d, const std::vector<std::int64_t>& s) override {
    std::int64_t n = 1;
    for (auto v : s) n *= v;
    seen[prefix + name].assign(d, d + n);
    shapes[prefix + name] = s;
  }
};

void check_debug_layers(const std::string& set) {
  const std::string dir = afg::test::golden_dir(set);
  const ModelConfig cfg = ModelConfig::from_json_file(dir + "/config.json");
  const Weights w = Weights::load(cfg, dir + "/weights.safetensors");
  const SafeTensors in = SafeTensors::open(dir + "/inputs.safetensors");
  const SafeTensors dbg = SafeTensors::open(dir + "/debug_layers.safetensors");
  const SafeTensors tr = SafeTensors::open(dir + "/trace_cut3r.safetensors");
  const Network net(w, cpu_backend());
  const auto img0 = in.f32("frame000.img");
  const int H = static_cast<int>(img0.shape[1]), W = static_cast<int>(img0.shape[2]);
  int gh, gw;
  net.grid(H, W, gh, gw);
  const int K = gh * gw, E = cfg.enc_embed_dim, D = cfg.dec_embed_dim, N = cfg.state_size;
  std::vector<float> state(N * D), mem(cfg.local_mem_size * cfg.pose_retriever.dim), feat(K * E), g(E), pose(D);
  std::vector<float> state_new(N * D), mem_new(mem.size());
  std::vector<std::int64_t> spos(2 * N), pos(2 * K);
  net.initial_state(state.data(), spos.data(), mem.data());
  RunBuffers rb;
  HeadOutputs out;
  Recorder rec;
  for (int f = 0; f < 2; ++f) {
    char pre[32];
    std::snprintf(pre, sizeof pre, "frame%03d.", f);
    rec.prefix = pre;
    net.encode(in.f32(std::string(pre) + "img").data, H, W, rb, feat.data(), pos.data(), &rec);
    for (int j = 0; j < E; ++j) {
      double s = 0;
      for (int k = 0; k < K; ++k) s += feat[k * E + j];
      g[j] = static_cast<float>(s / K);
    }
    if (f == 0) std::memcpy(pose.data(), w.pose_token, sizeof(float) * D);
    else net.inquire(g.data(), mem.data(), rb, pose.data(), &rec);
    net.decode(state.data(), spos.data(), feat.data(), pos.data(), K, pose.data(), rb, state_new.data(), nullptr, &rec);
    net.heads(feat.data(), pos.data(), H, W, rb, out, &rec);
    net.update_memory(mem.data(), g.data(), rb.dec_last.data(), rb, mem_new.data(), &rec);
    state = state_new;  // cut3r: full write
    mem = mem_new;
    // positions
    CHECK(dbg.i64(std::string(pre) + "patch_embed.pos") == pos);
  }
  int compared = 0;
  double worst = 0;
  std::string worst_name;
  for (const auto& name : dbg.names()) {
    if (dbg.info(name).dtype != DType::F32) continue;
    INFO(set << " " << name);
    auto it = rec.seen.find(name);
    REQUIRE_MESSAGE(it != rec.seen.end(), "the port did not record " << name);
    const auto ref = dbg.f32(name);
    REQUIRE(static_cast<std::int64_t>(it->second.size()) == ref.numel());
    const auto d = afg::test::compare(it->second.data(), ref.data, it->second.size());
    CHECK_MESSAGE(d.ok(1e-4), name << ": max |diff| " << d.max_abs << " > " << d.bound(1e-4));
    if (d.max_abs / std::max(1.0, d.max_ref) > worst) {
      worst = d.max_abs / std::max(1.0, d.max_ref);
      worst_name = name;
    }
    ++compared;
  }
  MESSAGE(set << ": " << compared << " debug tensors compared, worst relative error " << worst << " (" << worst_name << ")");
  (void)tr;
}

}  // namespace

TEST_CASE("debug layers: golden_linear frames 0 and 1") { check_debug_layers("golden_linear"); }
TEST_CASE("debug layers: golden_dpt frames 0 and 1") { check_debug_layers("golden_dpt"); }

TEST_CASE("postprocess_pose by hand: t = raw_t/|raw_t| * expm1(|raw_t|), q normalised with its first component >= 0") {
  const float raw[7] = {3, 4, 0, -1.2f, 0, 1.6f, 0};  // |t| = 5, |q| = 2, q[0] < 0: the sign flips
  float pose[7];
  postprocess_pose(raw, pose);
  const double e = std::expm1(5.0);
  CHECK(pose[0] == doctest::Approx(0.6 * e).epsilon(1e-6));
  CHECK(pose[1] == doctest::Approx(0.8 * e).epsilon(1e-6));
  CHECK(pose[2] == 0.0f);
  CHECK(pose[3] == doctest::Approx(0.6).epsilon(1e-6));
  CHECK(pose[4] == 0.0f);
  CHECK(pose[5] == doctest::Approx(-0.8).epsilon(1e-6));
  CHECK(pose[6] == 0.0f);
  const float positive[7] = {0, 0, 0, 0.6f, 0, 0.8f, 0};  // q[0] > 0 kept; t = 0
  postprocess_pose(positive, pose);
  CHECK(pose[0] == 0.0f);
  CHECK(pose[3] == doctest::Approx(0.6).epsilon(1e-6));
  CHECK(pose[5] == doctest::Approx(0.8).epsilon(1e-6));
}
