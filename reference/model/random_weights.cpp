// Seeded random weights for work without a checkpoint (demos, benchmarks, memory tests).
// Distribution (documented, deterministic for a given seed, independent of the thread count): each tensor draws from its own
// stream, splitmix64(seed ^ fnv1a(name)) per 65536-element chunk, as uniform values:
//   Linear / Conv weight  U(-a, a), a = 1 / sqrt(fan_in), fan_in = product of the dims after the first
//   bias                  U(-0.02, 0.02)
//   LayerNorm weight      1 + U(-0.02, 0.02);   LayerNorm bias U(-0.02, 0.02)
//   other parameters      U(-0.35, 0.35) (std 0.2: pose_token, register_tokens, pose_retriever.mem / masked_token)
#include <cmath>
#include <deque>

#include "model/weights.hpp"

namespace afg::ref {

namespace {

std::uint64_t splitmix64(std::uint64_t& s) {
  std::uint64_t z = (s += 0x9e3779b97f4a7c15ull);
  z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
  z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
  return z ^ (z >> 31);
}

std::uint64_t fnv1a(const std::string& s) {
  std::uint64_t h = 1469598103934665603ull;
  for (unsigned char c : s) h = (h ^ c) * 1099511628211ull;
  return h;
}

class RandomSource : public WeightSource {
 public:
  explicit RandomSource(std::uint64_t seed) : seed_(seed), storage_(std::make_shared<std::deque<std::vector<float>>>()) {}

  const float* get(const std::string& name, const std::vector<std::int64_t>& shape, Kind kind) override {
    std::int64_t n = 1;
    for (auto d : shape) n *= d;
    std::int64_t fan_in = 1;
    for (std::size_t i = 1; i < shape.size(); ++i) fan_in *= shape[i];
    float lo = -0.02f, hi = 0.02f;
    switch (kind) {
      case Kind::LinearWeight:
      case Kind::ConvWeight: {
        const float a = 1.0f / std::sqrt(static_cast<float>(fan_in));
        lo = -a;
        hi = a;
        break;
      }
      case Kind::NormWeight: lo = 0.98f; hi = 1.02f; break;
      case Kind::Parameter: lo = -0.35f; hi = 0.35f; break;
      default: break;
    }
    storage_->emplace_back(static_cast<std::size_t>(n));
    float* out = storage_->back().data();
    const std::uint64_t base = seed_ ^ fnv1a(name);
    constexpr std::int64_t kChunk = 65536;
    const std::int64_t chunks = (n + kChunk - 1) / kChunk;
#pragma omp parallel for schedule(static) if (n > 4 * kChunk)
    for (std::int64_t c = 0; c < chunks; ++c) {
      std::uint64_t s = base + 0x632be59bd9b4e019ull * static_cast<std::uint64_t>(c + 1);
      const std::int64_t end = std::min(n, (c + 1) * kChunk);
      for (std::int64_t i = c * kChunk; i < end; ++i) {
        const double u = static_cast<double>(splitmix64(s) >> 11) * (1.0 / 9007199254740992.0);
        out[i] = static_cast<float>(lo + (hi - lo) * u);
      }
    }
    return out;
  }

  // the tensor just generated (bf16 weights keep their own copy): its memory goes back
  void release(const float* p, std::size_t) override {
    if (!storage_->empty() && storage_->back().data() == p) std::vector<float>().swap(storage_->back());
  }

  std::shared_ptr<const void> keepalive() const { return storage_; }

 private:
  std::uint64_t seed_;
  std::shared_ptr<std::deque<std::vector<float>>> storage_;
};

}  // namespace

Weights Weights::random(const ModelConfig& config, std::uint64_t seed, WeightFormat format) {
  RandomSource src(seed);
  return bind(config, src, src.keepalive(), format);
}

}  // namespace afg::ref
