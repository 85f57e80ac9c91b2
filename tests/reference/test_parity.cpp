// Parity with the golden traces of the real PyTorch code: for every rule of each set's rules.json, `run_trace` on
// inputs.safetensors must reproduce every core tensor of every frame within max|a - b| <= bound * max(1, max|b|),
// with a bound per tensor kind: about 3x the worst error measured over both sets and every rule (the test prints
// the worst per kind; re-measure and resize when the model's arithmetic changes). feat and the point maps need the
// most: the encoder's q/k pass through fp16 around RoPE, and a value rounding the other way flips a half ulp.
// Core names (golden README): init.*, frameTTT.{feat, pos, g, pose_in, pose_out, state_new, beta, gate, state_after,
// mem_after, pose_raw, out.*} and frameTTT.alpha where the golden trace has it.
#include <doctest/doctest.h>

#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <sstream>

#include "golden.hpp"
#include "model/trace.hpp"

using namespace afg::ref;

namespace {

bool is_core(const std::string& name) {
  if (name.rfind("init.", 0) == 0) return true;
  const auto dot = name.find('.');
  if (name.rfind("frame", 0) != 0 || dot == std::string::npos) return false;
  const std::string t = name.substr(dot + 1);
  static const char* kCore[] = {"feat",      "pos",         "g",         "pose_in", "pose_out", "state_new", "beta",
                                "gate",      "state_after", "mem_after", "pose_raw", "alpha"};
  for (const char* c : kCore)
    if (t == c) return true;
  return t.rfind("out.", 0) == 0;
}

// max|a - b| / max(1, max|b|) allowed per tensor kind: ~3x the worst measured over both sets, all 15 rules and the
// CPU GEMMs (oneDNN at AVX-512 and capped at AVX2, 1 and 2 threads; Eigen), at least 1e-6; worst in the comment.
// init.mem is a copy of a weight: exact.
const std::map<std::string, double> kBound = {
    {"alpha", 9.8e-5},  // 3.26e-05
    {"beta", 2e-6},  // 6.56e-07
    {"feat", 3e-4},  // 9.8e-05
    {"g", 9.9e-5},  // 3.27e-05
    {"gate", 5.1e-5},  // 1.67e-05
    {"init.mem", 0},  // 0
    {"init.state", 1e-6},  // 1.36e-07
    {"mem_after", 7.8e-5},  // 2.6e-05
    {"out.camera_pose", 1.5e-4},  // 4.88e-05
    {"out.conf", 5.3e-5},  // 1.74e-05
    {"out.conf_self", 3.8e-5},  // 1.26e-05
    {"out.pts3d_in_other_view", 1.6e-4},  // 5.21e-05
    {"out.pts3d_in_self_view", 1.3e-4},  // 4.29e-05
    {"out.rgb", 4.2e-5},  // 1.38e-05
    {"pose_in", 7.1e-5},  // 2.36e-05
    {"pose_out", 1.5e-4},  // 4.9e-05
    {"pose_raw", 5.3e-5},  // 1.75e-05
    {"state_after", 7.1e-5},  // 2.34e-05
    {"state_new", 7.1e-5},  // 2.34e-05
};

// Worst relative error per tensor kind (frame prefix dropped), over all rules of a set.
using Worst = std::map<std::string, double>;

void check_rule(const std::shared_ptr<const Model>& model, const SafeTensors& inputs, const std::string& dir,
                const std::string& tag, const std::string& spec, Worst& worst) {
  TraceOptions opt;
  opt.rule = spec;
  const SafeTensors mine = SafeTensors::from_bytes(run_trace(model, inputs, opt).to_bytes(), "trace(" + spec + ")");
  const SafeTensors gold = SafeTensors::open(dir + "/trace_" + tag + ".safetensors");
  int compared = 0;
  for (const auto& name : gold.names()) {
    if (!is_core(name)) continue;
    INFO(dir << " rule " << spec << " tensor " << name);
    REQUIRE_MESSAGE(mine.contains(name), "the port's trace lacks " << name);
    const TensorInfo& gi = gold.info(name);
    REQUIRE(mine.info(name).shape == gi.shape);
    if (gi.dtype == DType::I64) {
      CHECK(mine.i64(name) == gold.i64(name));
      continue;
    }
    const auto a = mine.f32(name), b = gold.f32(name);
    const auto d = afg::test::compare(a.data, b.data, static_cast<std::size_t>(b.numel()));
    const std::string kind = name.rfind("frame", 0) == 0 ? name.substr(name.find('.') + 1) : name;
    const auto bound = kBound.find(kind);
    REQUIRE_MESSAGE(bound != kBound.end(), "no parity bound for tensor kind " << kind);
    CHECK_MESSAGE(d.ok(bound->second), name << ": max |diff| " << d.max_abs << " > " << d.bound(bound->second));
    worst[kind] = std::max(worst[kind], d.max_abs / std::max(1.0, d.max_ref));
    ++compared;
  }
  CHECK(compared >= 20);  // every core kind of at least one frame
}

void check_set(const std::string& set) {
  const std::string dir = afg::test::golden_dir(set);
  auto model = Model::load(dir);
  const SafeTensors inputs = SafeTensors::open(dir + "/inputs.safetensors");
  std::ifstream f(dir + "/rules.json");
  REQUIRE(f.good());
  const auto rules = nlohmann::json::parse(f);
  Worst worst;
  int n = 0;
  for (auto it = rules.begin(); it != rules.end(); ++it, ++n)
    check_rule(model, inputs, dir, it.key(), it.value().get<std::string>(), worst);
  CHECK(n >= 15);
  std::ostringstream os;
  for (const auto& kv : worst) os << " " << kv.first << "=" << kv.second;
  MESSAGE(set << ": " << n << " rules; worst max|a-b|/max(1,max|b|) per tensor:" << os.str());
}

}  // namespace

TEST_CASE("parity: golden_linear, every rule of rules.json") { check_set("golden_linear"); }
TEST_CASE("parity: golden_dpt, every rule of rules.json") { check_set("golden_dpt"); }
