// Helpers shared by the gate tests: deterministic data, a small stream shape, and signal builders.
#pragma once

#include <afg/afg.hpp>
#include <algorithm>
#include <cmath>
#include <limits>
#include <cstdint>
#include <vector>

namespace afg_test {

/// Deterministic pseudo-random values in [-1, 1) (xorshift), reproducible across platforms.
inline std::vector<double> noise(std::size_t n, std::uint64_t seed) {
  std::vector<double> v(n);
  std::uint64_t x = seed * 0x9E3779B97F4A7C15ull + 1;
  for (auto& e : v) {
    x ^= x << 13;
    x ^= x >> 7;
    x ^= x << 17;
    e = double(x >> 11) / double(1ull << 53) * 2.0 - 1.0;
  }
  return v;
}
template <class T>
std::vector<T> noise_as(std::size_t n, std::uint64_t seed, double scale = 1.0) {
  const auto d = noise(n, seed);
  std::vector<T> v(n);
  for (std::size_t i = 0; i < n; ++i) v[i] = T(d[i] * scale);
  return v;
}

/// |a − b| <= ulps·ε·max(|a|, |b|, tiny): for expressions the compiler may contract into FMAs differently.
template <class T>
bool near(T a, T b, double ulps = 4) {
  const double m = std::max({std::abs(double(a)), std::abs(double(b)), 1e-30});
  return std::abs(double(a) - double(b)) <= ulps * double(std::numeric_limits<T>::epsilon()) * m;
}

template <class T>
afg::MatrixView<const T> cmat(const std::vector<T>& v, afg::Index r, afg::Index c) {
  return afg::host_matrix<const T>(v.data(), r, c);
}
template <class T>
afg::MatrixView<T> mat(std::vector<T>& v, afg::Index r, afg::Index c) {
  return afg::host_matrix<T>(v.data(), r, c);
}
template <class T>
afg::VectorView<const T> cvec(const std::vector<T>& v) {
  return afg::host_vector<const T>(v.data(), afg::Index(v.size()));
}

/// A small stream: N=6 tokens, d=5 channels, E=4, D=3, P=7 patches (K=8), L=2 layers, H=3 heads, dh=4.
inline afg::GateShape small_shape() {
  afg::GateShape s;
  s.tokens = 6;
  s.channels = 5;
  s.image_feature_dim = 4;
  s.pose_feature_dim = 3;
  s.patches = 7;
  s.layers = 2;
  s.heads = 3;
  s.head_dim = 4;
  return s;
}

/// All the inputs of one frame of a small stream, deterministic in `seed`.
template <class T>
struct Frame {
  afg::GateShape shape;
  std::vector<T> S_hat, g, p, f, x;
  std::vector<std::vector<T>> q, k;  // [L*H] each N x dh / K x dh
  Frame(const afg::GateShape& s, std::uint64_t seed) : shape(s) {
    S_hat = noise_as<T>(std::size_t(s.tokens * s.channels), seed * 11 + 1);
    g = noise_as<T>(std::size_t(s.image_feature_dim), seed * 11 + 2, 2.0);
    p = noise_as<T>(std::size_t(s.pose_feature_dim), seed * 11 + 3, 2.0);
    f = noise_as<T>(std::size_t(s.patches * s.image_feature_dim), seed * 11 + 4);
    x = noise_as<T>(std::size_t(s.channels), seed * 11 + 5);
    for (afg::Index i = 0; i < s.layers * s.heads; ++i) {
      q.push_back(noise_as<T>(std::size_t(s.tokens * s.head_dim), seed * 1000 + std::uint64_t(i) * 2 + 7, 1.5));
      k.push_back(noise_as<T>(std::size_t(s.keys() * s.head_dim), seed * 1000 + std::uint64_t(i) * 2 + 8, 1.5));
    }
  }
  afg::FrameSignals<T> signals(bool update = true) const {
    afg::FrameSignals<T> sig;
    sig.image_feature = cvec(g);
    sig.pose_feature = cvec(p);
    sig.patch_features = cmat(f, shape.patches, shape.image_feature_dim);
    sig.routing_query = cvec(x);
    sig.update = update;
    return sig;
  }
  afg::MatrixView<const T> candidate() const { return cmat(S_hat, shape.tokens, shape.channels); }
  /// Runs begin_frame and every observation, then update.
  template <class Rule>
  afg::FrameReport run(const Rule& rule, afg::GateState<T>& st, std::vector<T>& S, bool update = true) const {
    rule.begin_frame(st);
    for (afg::Index l = 0; l < shape.layers; ++l)
      for (afg::Index h = 0; h < shape.heads; ++h) {
        const auto i = std::size_t(l * shape.heads + h);
        rule.observe_attention(st, l, h, cmat(q[i], shape.tokens, shape.head_dim),
                               cmat(k[i], shape.keys(), shape.head_dim));
      }
    return rule.update(st, mat(S, shape.tokens, shape.channels), candidate(), signals(update));
  }
};

}  // namespace afg_test
