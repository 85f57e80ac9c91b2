// Concurrency: N sessions on N threads over one loaded model (golden_linear, one rule per thread, rules covering every
// gate family) produce bitwise the same per-frame outputs as the same N sessions run one after the other. Built under
// ThreadSanitizer by `scripts/test --tsan` (CI), which also catches data races on the shared Model.
#include <doctest/doctest.h>

#include <cstdint>
#include <cstring>
#include <string>
#include <thread>
#include <vector>

#include "model/session.hpp"
#include "model/trace.hpp"

using namespace afg::ref;

namespace {

const std::string kSet = std::string(AFG_TEST_DATA_DIR) + "/golden_linear";

// FNV-1a over the bytes of every output of a frame (state, memory, gate, heads, poses).
struct Digest {
  std::uint64_t h = 1469598103934665603ull;
  void add(const void* p, std::size_t n) {
    const auto* b = static_cast<const unsigned char*>(p);
    for (std::size_t i = 0; i < n; ++i) h = (h ^ b[i]) * 1099511628211ull;
  }
  template <class T>
  void add(const std::vector<T>& v) {
    add(v.data(), v.size() * sizeof(T));
  }
};

std::uint64_t digest(const FrameResult& r) {
  Digest d;
  d.add(r.feat);
  d.add(r.pose_out);
  d.add(r.state_new);
  d.add(r.beta);
  d.add(r.gate);
  d.add(&r.alpha, sizeof r.alpha);
  d.add(r.state_after);
  d.add(r.mem_after);
  d.add(r.out.pts3d_self);
  d.add(r.out.conf_self);
  d.add(r.out.rgb);
  d.add(r.out.pts3d_other);
  d.add(r.out.conf);
  d.add(r.out.camera_pose);
  d.add(r.camera_to_world.data(), sizeof r.camera_to_world);
  return d.h;
}

// One stream: every frame of the inputs file (twice, with a reset every 5 frames) through `rule`.
std::vector<std::uint64_t> run_stream(const std::shared_ptr<const Model>& model, const SafeTensors& inputs,
                                      const std::vector<std::string>& frames, const std::string& rule) {
  SessionOptions opt;
  opt.reset_interval = 5;
  Session s(model, rule, opt);
  std::vector<std::uint64_t> out;
  for (int pass = 0; pass < 2; ++pass)
    for (const auto& name : frames) {
      const auto t = inputs.f32(name);
      out.push_back(digest(s.step({t.data, static_cast<int>(t.shape[1]), static_cast<int>(t.shape[2]), true})));
    }
  return out;
}

}  // namespace

TEST_CASE("concurrency: N threads over one model equal N sequential runs, bitwise") {
  const auto model = Model::load(kSet);
  const auto inputs = SafeTensors::open(kSet + "/inputs.safetensors");
  const auto frames = input_frames(inputs);
  REQUIRE(frames.size() >= 3);
  // Two threads share a rule (same stream twice), the others cover the token gates and fusions.
  const std::vector<std::string> rules = {"ttt3r", "ttt3r", "afg-pose:tau=1.25", "and(img,pose)",
                                          "ttsa3r", "ttt3r+memix:patches=16,k=15"};
  std::vector<std::vector<std::uint64_t>> sequential, parallel(rules.size());
  for (const auto& r : rules) sequential.push_back(run_stream(model, inputs, frames, r));
  CHECK(sequential[0] == sequential[1]);
  CHECK(sequential[0] != sequential[2]);  // the rules really differ

  std::vector<std::thread> threads;
  std::vector<std::string> errors(rules.size());
  for (std::size_t i = 0; i < rules.size(); ++i)
    threads.emplace_back([&, i] {
      try {
        parallel[i] = run_stream(model, inputs, frames, rules[i]);
      } catch (const std::exception& e) {
        errors[i] = e.what();
      }
    });
  for (auto& t : threads) t.join();
  for (std::size_t i = 0; i < rules.size(); ++i) {
    INFO("rule " << rules[i]);
    CHECK(errors[i].empty());
    REQUIRE(parallel[i].size() == sequential[i].size());
    for (std::size_t f = 0; f < parallel[i].size(); ++f) {
      INFO("frame " << f);
      CHECK(parallel[i][f] == sequential[i][f]);
    }
  }
}

namespace {

// The digest of the last of `frames` frames of `img` through a Session of `rule` on `model`, on `n` threads at once.
std::vector<std::uint64_t> last_frames_on_threads(const std::shared_ptr<const Model>& model, const std::string& rule,
                                                  const std::vector<float>& img, int h, int w, int frames, int n) {
  std::vector<std::uint64_t> got(static_cast<std::size_t>(n));
  std::vector<std::thread> threads;
  for (int i = 0; i < n; ++i)
    threads.emplace_back([&, i] {
      Session s(model, rule);
      for (int t = 0; t < frames; ++t) got[std::size_t(i)] = digest(s.step({img.data(), h, w, true}));
    });
  for (auto& t : threads) t.join();
  return got;
}

}  // namespace

TEST_CASE("concurrency: sessions created and destroyed on many threads over one random model") {
  const auto model = Model::random("tiny", 11);
  const int h = 24, w = 40;
  std::vector<float> img(3 * h * w);
  for (std::size_t i = 0; i < img.size(); ++i) img[i] = static_cast<float>((i * 7919 % 255) / 127.5 - 1.0);
  std::uint64_t reference = 0;
  {
    Session s(model, "afg-img");
    for (int t = 0; t < 3; ++t) reference = digest(s.step({img.data(), h, w, true}));
  }
  for (std::uint64_t got : last_frames_on_threads(model, "afg-img", img, h, w, 3, 8)) CHECK(got == reference);
}

TEST_CASE("concurrency: the DPT head's first frames on many threads at once (convolution weights prepared once)") {
  // The reference comes from a second model of the same seed, so that the shared model's convolutions meet their
  // weights for the first time on the eight threads together.
  const auto model = Model::random("tiny-dpt", 5), twin = Model::random("tiny-dpt", 5);
  const int h = 32, w = 48;
  std::vector<float> img(3 * h * w);
  for (std::size_t i = 0; i < img.size(); ++i) img[i] = static_cast<float>((i * 7907 % 255) / 127.5 - 1.0);
  std::uint64_t reference = 0;
  {
    Session s(twin, "ttt3r");
    for (int t = 0; t < 2; ++t) reference = digest(s.step({img.data(), h, w, true}));
  }
  for (std::uint64_t got : last_frames_on_threads(model, "ttt3r", img, h, w, 2, 8)) CHECK(got == reference);
}
