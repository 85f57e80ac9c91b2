// Layer-by-layer parity with debug_layers.safetensors (frames 0 and 1 of the cut3r run of each golden set): every tensor
// the golden file holds is recorded by the port under the same name and compared within 1e-4 * max(1, max|b|).
// The encoder's q/k after RoPE are rounded to binary16 (as CUT3R does): a float32 input one ulp away from PyTorch's (any
// GEMM's summation order) can round to the neighbouring binary16 value. There an element may also differ by one
// binary16 step at the tensor's largest magnitude (plus the float32 bound), in at most 1% of the elements.
#include <doctest/doctest.h>

#include <cmath>
#include <cstring>
#include <map>

#include "golden.hpp"
#include "cpu_memory.hpp"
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

// One binary16 step at |v| (the spacing of the binary16 values around v; 2^-24 below the normal range).
double binary16_step(double v) {
  const double a = std::fabs(v);
  if (a < std::ldexp(1.0, -14)) return std::ldexp(1.0, -24);
  return std::ldexp(1.0, std::ilogb(a) - 10);
}

bool is_fp16_rounded(const std::string& name) {  // frameNNN.enc.<layer>.{q,k}_rope
  return name.find(".enc.") != std::string::npos &&
         (name.size() > 7 && (name.compare(name.size() - 7, 7, ".q_rope") == 0 || name.compare(name.size() - 7, 7, ".k_rope") == 0));
}

// Elements of an fp16-rounded tensor off by more than the bound: flips (within one binary16 step at the tensor's
// largest magnitude, `scale`, plus the bound) or not. A flipped input of RoPE's pair (u, v) reaches the other element of
// the pair through the rotation, hence the step at the tensor's scale rather than at the element's own value.
struct FlipCount {
  std::size_t flips = 0, other = 0;
};
FlipCount count_flips(const float* a, const float* b, std::size_t n, double bound, double scale) {
  FlipCount c;
  const double step = binary16_step(scale);
  for (std::size_t i = 0; i < n; ++i) {
    const double e = std::fabs(double(a[i]) - double(b[i]));
    if (e <= bound) continue;
    if (e <= step + bound) ++c.flips;
    else ++c.other;
  }
  return c;
}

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
    net.encode(in.f32(std::string(pre) + "img").data, H, W, rb, cpu_mem(feat.data()), pos.data(), &rec);
    for (int j = 0; j < E; ++j) {
      double s = 0;
      for (int k = 0; k < K; ++k) s += feat[k * E + j];
      g[j] = static_cast<float>(s / K);
    }
    if (f == 0) std::memcpy(pose.data(), w.pose_token, sizeof(float) * D);
    else net.inquire(cpu_mem(g.data()), cpu_mem(mem.data()), rb, cpu_mem(pose.data()), &rec);
    const Decoded dec =
        net.decode(cpu_mem(state.data()), spos.data(), cpu_mem(feat.data()), pos.data(), K, cpu_mem(pose.data()), rb,
                   cpu_mem(state_new.data()), nullptr, &rec);
    net.heads(cpu_mem(feat.data()), pos.data(), H, W, dec, rb, out, &rec);
    net.update_memory(cpu_mem(mem.data()), cpu_mem(g.data()), dec.pose_out.data(), rb, cpu_mem(mem_new.data()), &rec);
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
    if (is_fp16_rounded(name) && !d.ok(1e-4)) {
      const FlipCount c = count_flips(it->second.data(), ref.data, it->second.size(), d.bound(1e-4), d.max_ref);
      CHECK_MESSAGE(c.other == 0, name << ": " << c.other << " elements off by more than one binary16 step");
      CHECK_MESSAGE(c.flips * 100 <= it->second.size(), name << ": " << c.flips << " binary16 flips in " << it->second.size());
      MESSAGE(set << " " << name << ": " << c.flips << " binary16 rounding flip(s) in " << it->second.size() << " elements");
      ++compared;
      continue;
    }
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
