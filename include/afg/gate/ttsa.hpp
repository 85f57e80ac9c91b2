// afg/gate/ttsa.hpp — TTSA3R's token gate (arXiv 2601.22615; anonus2357/ttsa3r @ 642a91c, as it runs), t >= 1:
//
//   D_j  = ‖Ŝ_{t,j} − Ŝ_{t-1,j}‖₂                      (against the previous *candidate*)
//   T_j  = σ( D_j / max(mean_i D_i, ε) − 1.5 )
//   c_p  = 1 − ⟨f_{t,p}/max(‖f_{t,p}‖, ε), f_{t-1,p}/max(‖f_{t-1,p}‖, ε)⟩      (patch tokens after enc_norm)
//   Sp_j = σ( max_p |mean_{l,h} ℓ_{h,j,1+p}| · c_p )                            (patch keys only, pose key excluded)
//   G_j  = u · T_j · Sp_j                                                        (no β), ε = 1e-12
//
// Frame 0 and the first frame after a reset: full write. Ŝ_{t-1} and f_{t-1} are kept at every frame (TtsaState).
// This is the only rule that forms q·kᵀ (N x P per (layer, head)), and only on frames that use it.
#pragma once

#include <algorithm>
#include <limits>
#include <vector>
#include <cmath>
#include <string>

#include "afg/gate/math.hpp"
#include "afg/gate/state.hpp"

namespace afg {
namespace detail {

/// sum[j*P + p] += scale · ⟨q_j, k_p⟩ for q [N x dh], k [P x dh]; kt: scratch of dh*P.
/// Register-blocked: 4 queries x 32 keys per tile, keys transposed once so the inner loop is contiguous.
template <class T>
void accumulate_qk(MatrixView<const T> q, MatrixView<const T> k, T scale, T* sum, T* kt) {
  const Index N = q.rows(), P = k.rows(), dh = q.cols();
  for (Index p = 0; p < P; ++p)
    for (Index c = 0; c < dh; ++c) kt[c * P + p] = k(p, c);
  constexpr Index JB = 4, PB = 32;
  for (Index j0 = 0; j0 < N; j0 += JB) {
    const Index jn = std::min(JB, N - j0);
    for (Index p0 = 0; p0 < P; p0 += PB) {
      const Index pn = std::min(PB, P - p0);
      T acc[JB][PB] = {};
      if (jn == JB && pn == PB) {
        for (Index c = 0; c < dh; ++c) {
          const T* kr = kt + c * P + p0;
          for (Index r = 0; r < JB; ++r) {
            const T qv = q(j0 + r, c);
            for (Index w = 0; w < PB; ++w) acc[r][w] += qv * kr[w];
          }
        }
      } else {
        for (Index c = 0; c < dh; ++c) {
          const T* kr = kt + c * P + p0;
          for (Index r = 0; r < jn; ++r) {
            const T qv = q(j0 + r, c);
            for (Index w = 0; w < pn; ++w) acc[r][w] += qv * kr[w];
          }
        }
      }
      for (Index r = 0; r < jn; ++r) {
        T* out = sum + (j0 + r) * P + p0;
        for (Index w = 0; w < pn; ++w) out[w] += scale * acc[r][w];
      }
    }
  }
}

}  // namespace detail

/// What TTSA3R remembers across frames (Ŝ_{t-1}, f_{t-1}) and accumulates over one (the patch logits), and its
/// scratch.
template <class T>
struct TtsaState {
  std::vector<T> previous_candidate;  ///< Ŝ_{t-1} [N x d]
  std::vector<T> previous_patches;    ///< f_{t-1} [P x E]
  bool valid = false;                 ///< Ŝ_{t-1}, f_{t-1} hold a frame
  std::vector<T> logit_sum;           ///< [N x P] Σ over observed (l,h) of ℓ_{h,j,1+p}
  Index observed = 0;                 ///< (l,h) accumulated this frame (0 on bypass frames: nothing is formed)
  std::vector<T> keys_t;              ///< [dh x P] transposed patch keys
  std::vector<double> distance;       ///< [N] D_j
  std::vector<T> dissimilarity;       ///< [P] c_p
};

template <class T>
struct TtsaGate {
  using scalar = T;
  using State = TtsaState<T>;
  static constexpr bool applies_attention = false;
  static constexpr double kEpsilon = 1e-12;
  static constexpr double kTemporalShift = 1.5;

  const char* spec_name() const noexcept { return "ttsa"; }
  /// The rule this token gate forms with α ≡ 1.
  const char* rule_name() const noexcept { return "ttsa3r"; }
  RuleNeeds needs() const noexcept {
    RuleNeeds n;
    n.attention_logits = true;
    n.patch_features = true;
    n.previous_candidate = true;
    n.candidate = true;
    return n;
  }

  State make_state(const GateShape& s) const {
    detail::require_attention_sizes(s);
    detail::require_size(s.patches, "patches");
    detail::require_size(s.image_feature_dim, "image_feature_dim");
    const auto N = std::size_t(s.tokens), P = std::size_t(s.patches);
    State st;
    st.previous_candidate.assign(N * std::size_t(s.channels), T(0));
    st.previous_patches.assign(P * std::size_t(s.image_feature_dim), T(0));
    st.logit_sum.assign(N * P, T(0));
    st.keys_t.assign(std::size_t(s.head_dim) * P, T(0));
    st.distance.assign(N, 0.0);
    st.dissimilarity.assign(P, T(0));
    return st;
  }

  void begin_frame(State& a) const noexcept {
    std::fill(a.logit_sum.begin(), a.logit_sum.end(), T(0));
    a.observed = 0;
  }

  /// Forms this (layer, head)'s logits over the patch keys (skipped on bypass frames, which do not use them).
  void observe(const GateState<T>& st, State& a, Index, Index, MatrixView<const T> q, MatrixView<const T> k) const {
    if (st.bypass_frame) return;
    const Index P = st.shape.patches;
    detail::accumulate_qk(q, k.middle_rows(1, P), T(1.0 / std::sqrt(double(q.cols()))), a.logit_sum.data(),
                          a.keys_t.data());
    ++a.observed;
  }
  void observe_logits(const GateState<T>& st, State& a, Index, Index, MatrixView<const T> logits) const {
    if (st.bypass_frame) return;
    const Index P = st.shape.patches;
    T* sum = a.logit_sum.data();
    for (Index j = 0; j < logits.rows(); ++j)
      for (Index p = 0; p < P; ++p) sum[j * P + p] += logits(j, 1 + p);
    ++a.observed;
  }

  void check(const GateState<T>& st, const State& a, MatrixView<const T>, const FrameSignals<T>& sig) const {
    const GateShape& s = st.shape;
    detail::check_matrix(sig.patch_features, s.patches, s.image_feature_dim, "patch_features f_t");
    detail::check_finite(sig.patch_features, "patch_features f_t");
    if (st.bypass_frame) return;
    const Index want = s.layers * s.heads;
    detail::require_shape(a.observed == want, "ttsa spatial gate",
                          detail::cat("observations of all L x H = ", want, " (layer, head) pairs this frame"),
                          detail::cat(a.observed));
    detail::require_shape(a.valid, "ttsa temporal gate", "a previous candidate", "none");
    // the logits sum is the only input not yet checked for NaN/Inf
    for (const T& v : a.logit_sum)
      detail::require_numeric(std::isfinite(v), "ttsa patch logits", "finite values", detail::cat(v));
  }

  void compute(const GateState<T>& st, State& a, MatrixView<const T> S_hat, const FrameSignals<T>& sig,
               T* out) const {
    const GateShape& s = st.shape;
    const Index N = s.tokens, d = s.channels, P = s.patches, E = s.image_feature_dim;
    // temporal: D_j against the previous candidate
    double* D = a.distance.data();
    double mean_d = 0;
    for (Index j = 0; j < N; ++j) {
      const T* prev = a.previous_candidate.data() + j * d;
      double acc = 0;
      for (Index c = 0; c < d; ++c) {
        const double e = double(S_hat(j, c)) - double(prev[c]);
        acc += e * e;
      }
      D[j] = double(T(std::sqrt(acc)));
      mean_d += D[j];
    }
    const T mean_t = T(std::max(mean_d / double(N), kEpsilon));
    // spatial: feature dissimilarity per patch, then the max over patches per token
    T* c_p = a.dissimilarity.data();
    for (Index p = 0; p < P; ++p) {
      const T* f = sig.patch_features.row(p);
      const T* g = a.previous_patches.data() + p * E;
      const double nf = std::max(double(T(dot_self(f, E))), kEpsilon), ng = std::max(double(T(dot_self(g, E))), kEpsilon);
      c_p[p] = T(1.0 - detail::dot_contiguous(f, g, E) / (nf * ng));
    }
    const T inv_obs = T(1.0 / double(a.observed));
    for (Index j = 0; j < N; ++j) {
      const T* m = a.logit_sum.data() + j * P;
      T best = -std::numeric_limits<T>::infinity();
      for (Index p = 0; p < P; ++p) best = std::max(best, std::abs(m[p] * inv_obs) * c_p[p]);
      const T temporal = detail::sigmoid<T>(T(D[j]) / mean_t - T(kTemporalShift));
      const T spatial = detail::sigmoid<T>(best);
      out[j] = temporal * spatial;
    }
  }

  void commit(const GateState<T>& st, State& a, MatrixView<const T> S_hat, const FrameSignals<T>& sig) const {
    const GateShape& s = st.shape;
    for (Index j = 0; j < s.tokens; ++j)
      std::copy(S_hat.row(j), S_hat.row(j) + s.channels, a.previous_candidate.data() + j * s.channels);
    for (Index p = 0; p < s.patches; ++p)
      std::copy(sig.patch_features.row(p), sig.patch_features.row(p) + s.image_feature_dim,
                a.previous_patches.data() + p * s.image_feature_dim);
    a.valid = true;
  }

  void print(std::string& out) const { out += spec_name(); }

 private:
  static double dot_self(const T* a, Index n) { return std::sqrt(detail::dot_contiguous(a, a, n)); }
};

}  // namespace afg
