// afg/gate/attention_mean.hpp — TTT3R's token gate and the β accumulation every rule runs.
//
//   β_j = σ( (1/(L·H·K)) Σ_{l,h,k} ℓ^{(l)}_{h,j,k} ),   ℓ_{h,j,k} = ⟨q_{h,j}, k_{h,k}⟩ / sqrt(dh),  pose key included.
//
// The mean over keys commutes with the dot product: mean_k ℓ_{h,j,k} = ⟨q_{h,j}, k̄_h⟩ / sqrt(dh), k̄_h = mean_k k_{h,k}.
// The mean-key form (observe_attention) therefore costs O((N + K)·dh) per (layer, head) and never forms the N x K
// logits; the logits form (observe_logits) takes logits a model already holds. k̄ is summed in T over blocks of
// eight keys and in double across blocks, the row dots multiply in T lanes added in double (per head, or for all
// heads of a layer at once: the fast path) — both forms agree with the logits form to T rounding. NaN/Inf in q or k always
// reach k̄ or ⟨q_j, k̄⟩, so checking those N + dh values catches them.
#pragma once

#include <algorithm>
#include <cmath>
#include <string>
#include <utility>

#include "afg/gate/math.hpp"
#include "afg/gate/state.hpp"

#if AFG_HAS_OPENMP
#include <omp.h>
#endif

namespace afg {
namespace detail {

/// kbar[c] = (1/K) Σ_k k(k, c): eight rows at a time summed in T (a pairwise tree, ~3 ulp of the eight), the
/// eight-row sums accumulated in double — one conversion and one double add per eight inputs.
template <class T>
void mean_rows(MatrixView<const T> k, double* kbar) {
  const Index dh = k.cols();
  for (Index c = 0; c < dh; ++c) kbar[c] = 0;
  Index r = 0;
  for (; r + 8 <= k.rows(); r += 8) {
    const T *k0 = k.row(r), *k1 = k.row(r + 1), *k2 = k.row(r + 2), *k3 = k.row(r + 3);
    const T *k4 = k.row(r + 4), *k5 = k.row(r + 5), *k6 = k.row(r + 6), *k7 = k.row(r + 7);
    for (Index c = 0; c < dh; ++c)
      kbar[c] += double(((k0[c] + k1[c]) + (k2[c] + k3[c])) + ((k4[c] + k5[c]) + (k6[c] + k7[c])));
  }
  for (; r < k.rows(); ++r) {
    const T* kr = k.row(r);
    for (Index c = 0; c < dh; ++c) kbar[c] += double(kr[c]);
  }
  const double inv = 1.0 / double(k.rows());
  for (Index c = 0; c < dh; ++c) kbar[c] *= inv;
}

/// out[j] = scale · ⟨q_j, kbar⟩ for rows [j0, j1) against k̄ rounded to T: four rows per pass (dot4_lanes, the
/// products in T lanes added in double). Returns false when a result is not finite.
template <class T>
bool rows_dot(MatrixView<const T> q, const T* kbar, double scale, Index j0, Index j1, double* out) noexcept {
  const Index C = q.cols();
  Index j = j0;
  for (; j + 4 <= j1; j += 4) dot4_lanes(q.row(j), q.row(j + 1), q.row(j + 2), q.row(j + 3), kbar, C, out + j);
  for (; j < j1; ++j) out[j] = dot_lanes(q.row(j), kbar, C);
  bool good = true;
  for (j = j0; j < j1; ++j) {
    out[j] *= scale;
    good &= bool(std::isfinite(out[j]));
  }
  return good;
}

/// out[j] = mean_k logits(j, k), in double.
template <class T>
void row_means(MatrixView<const T> logits, double* out) {
  const double inv = 1.0 / double(logits.cols());
  for (Index j = 0; j < logits.rows(); ++j) {
    const T* r = logits.row(j);
    double acc[8] = {0, 0, 0, 0, 0, 0, 0, 0};
    Index c = 0;
    for (; c + 8 <= logits.cols(); c += 8)
      for (int w = 0; w < 8; ++w) acc[w] += double(r[c + w]);
    double s = ((acc[0] + acc[1]) + (acc[2] + acc[3])) + ((acc[4] + acc[5]) + (acc[6] + acc[7]));
    for (; c < logits.cols(); ++c) s += double(r[c]);
    out[j] = s * inv;
  }
}

/// Checks an observation's (layer, head) and marks it seen. Throws before anything is accumulated. (These checks
/// run per head: the messages are formatted only on failure.)
template <class T>
void check_observation(const GateState<T>& st, Index l, Index h, const char* what) {
  const GateShape& s = st.shape;
  if (!st.in_frame) throw Error(cat("afg: ", what, ": expected begin_frame() before the frame's observations, got none"));
  if (st.attention.seen.empty())
    throw ShapeError(what, "a state made with GateShape layers and heads > 0",
                     cat("layers = ", s.layers, ", heads = ", s.heads));
  if (l < 0 || l >= s.layers || h < 0 || h >= s.heads)
    throw ShapeError(what, cat("layer in [0, ", s.layers, ") and head in [0, ", s.heads, ")"),
                     cat("layer ", l, ", head ", h));
  if (st.attention.seen[std::size_t(l * s.heads + h)])
    throw ShapeError(what, "each (layer, head) once per frame", cat("layer ", l, ", head ", h, " a second time"));
}

template <class T>
void check_keys(const GateState<T>& st, Index keys, const char* what) {
  const GateShape& s = st.shape;
  if (s.patches > 0 && keys != 1 + s.patches)
    throw ShapeError(what, cat("K = 1 + P = ", 1 + s.patches, " keys (pose key first)"), cat(keys, " keys"));
  if (keys < 1) throw ShapeError(what, "at least one key", "none");
  if (st.attention.observed != 0 && keys != st.attention.keys)
    throw ShapeError(what, cat("the same K as earlier this frame (", st.attention.keys, ")"), cat(keys));
}

/// The mean-key contribution of one (layer, head): kbar [dh] in double, kbar_t [dh] = T(kbar), out [N].
/// Returns false on NaN/Inf (never throws: safe inside an OpenMP region).
template <class T>
bool mean_key_contribution_nothrow(MatrixView<const T> q, MatrixView<const T> k, double* kbar, T* kbar_t,
                                   double* out) noexcept {
  mean_rows(k, kbar);
  bool ok = true;
  for (Index c = 0; c < k.cols(); ++c) {
    kbar_t[c] = T(kbar[c]);
    ok &= bool(std::isfinite(kbar[c]));
  }
  return rows_dot(q, kbar_t, 1.0 / std::sqrt(double(q.cols())), 0, q.rows(), out) && ok;
}

/// All heads of one layer at once, q [N x H·dh], k [K x H·dh] (fused heads): Σ_h ⟨q_{h,j}, k̄_h⟩ = ⟨q_j, k̄⟩ over
/// the H·dh columns, so the layer is one contiguous pass over k (column means, mean_rows) and one over q (row
/// dots in T lanes against k̄ rounded to T, rows_dot), whatever the head count. Columns of k and rows of q
/// are split over `threads`; each value is computed by one thread in a fixed order, so the result does not
/// depend on the thread count. out [N] = Σ_h contribution, kbar [H·dh] in double, kbar_t [H·dh] = T(kbar).
/// Returns false on NaN/Inf (never throws: safe inside an OpenMP region).
template <class T>
bool layer_contribution_nothrow(MatrixView<const T> q, MatrixView<const T> k, Index head_dim, double* kbar,
                                T* kbar_t, double* out, int threads) noexcept {
  const double scale = 1.0 / std::sqrt(double(head_dim));
  const Index C = q.cols(), N = q.rows();
  bool ok = true;
  auto part = [&](int t, int nt) {
    // column block of k̄ (whole cache lines of 16 floats), then row block of q
    const Index cb = (C + 16 * nt - 1) / (16 * nt) * 16, c0 = std::min(C, cb * t), c1 = std::min(C, c0 + cb);
    if (c1 > c0) mean_rows(k.middle_cols(c0, c1 - c0), kbar + c0);
    for (Index c = c0; c < c1; ++c) kbar_t[c] = T(kbar[c]);
    const Index blocks = (N + 3) / 4;  // rows split on multiples of 4
    return std::pair<Index, Index>{std::min(N, 4 * (blocks * t / nt)), std::min(N, 4 * (blocks * (t + 1) / nt))};
  };
  auto dots = [&](std::pair<Index, Index> rows) { return rows_dot(q, kbar_t, scale, rows.first, rows.second, out); };
#if AFG_HAS_OPENMP
  if (threads > 1) {
#pragma omp parallel num_threads(threads) reduction(&& : ok)
    {
      const int t = omp_get_thread_num(), nt = omp_get_num_threads();
      const auto rows = part(t, nt);
#pragma omp barrier
      ok = dots(rows) && ok;
    }
  } else
#endif
  {
    (void)threads;
    ok = dots(part(0, 1));
  }
  for (Index c = 0; c < C; ++c) ok &= bool(std::isfinite(kbar[c]));
  return ok;
}

/// Throws the NumericError that names the non-finite input of a failed contribution.
template <class T>
[[noreturn]] void throw_non_finite_attention(MatrixView<const T> q, MatrixView<const T> k, Index l, Index h) {
  check_finite(k, "attention keys k");
  check_finite(q, "attention queries q");
  throw NumericError(cat("attention logits of layer ", l, ", head ", h), "finite values", "an overflow");
}

template <class T>
void mean_key_contribution(MatrixView<const T> q, MatrixView<const T> k, double* kbar, T* kbar_t, double* out,
                           Index l, Index h) {
  if (!mean_key_contribution_nothrow(q, k, kbar, kbar_t, out)) {
    throw_non_finite_attention(q, k, l, h);
  }
}

/// β accumulation, mean-key form, one (layer, head): q [N x dh], k [K x dh].
template <class T>
void accumulate_attention(GateState<T>& st, Index l, Index h, MatrixView<const T> q, MatrixView<const T> k) {
  const GateShape& s = st.shape;
  check_observation(st, l, h, "observe_attention");
  check_matrix(q, s.tokens, s.head_dim, "attention queries q");
  require_shape(!k.empty(), "attention keys k", cat("a K x ", s.head_dim, " matrix"), "an empty view");
  require_shape(k.cols() == s.head_dim, "attention keys k", cat("K x ", s.head_dim), cat(k.rows(), " x ", k.cols()));
  check_keys(st, k.rows(), "attention keys k");
  mean_key_contribution(q, k, st.key_scratch.data(), st.key_mean.data(), st.scratch.data(), l, h);
  for (Index j = 0; j < s.tokens; ++j) st.attention.logit_mean_sum[std::size_t(j)] += st.scratch[std::size_t(j)];
  st.attention.seen[std::size_t(l * s.heads + h)] = 1;
  st.attention.keys = k.rows();
  ++st.attention.observed;
}

/// β accumulation, logits form, one (layer, head): logits [N x K], pose key first.
template <class T>
void accumulate_logits(GateState<T>& st, Index l, Index h, MatrixView<const T> logits) {
  const GateShape& s = st.shape;
  check_observation(st, l, h, "observe_logits");
  require_shape(!logits.empty() && logits.rows() == s.tokens, "attention logits", cat("an N x K matrix, N = ", s.tokens),
                cat(logits.rows(), " x ", logits.cols()));
  check_keys(st, logits.cols(), "attention logits");
  row_means(logits, st.scratch.data());
  for (Index j = 0; j < s.tokens; ++j)
    if (!std::isfinite(st.scratch[std::size_t(j)])) check_finite(logits, "attention logits");
  for (Index j = 0; j < s.tokens; ++j) st.attention.logit_mean_sum[std::size_t(j)] += st.scratch[std::size_t(j)];
  st.attention.seen[std::size_t(l * s.heads + h)] = 1;
  st.attention.keys = logits.cols();
  ++st.attention.observed;
}

/// β_j = σ(x_j / #observed), stored in st.beta_values (no-op without observations).
template <class T>
void finalize_beta(GateState<T>& st) {
  st.beta_valid = st.attention.observed > 0;
  if (!st.beta_valid) return;
  const double inv = 1.0 / double(st.attention.observed);
  for (Index j = 0; j < st.shape.tokens; ++j)
    st.beta_values[std::size_t(j)] = T(sigmoid(st.attention.logit_mean_sum[std::size_t(j)] * inv));
}

/// Clears the per-frame accumulators.
template <class T>
void clear_accumulators(GateState<T>& st) {
  std::fill(st.attention.logit_mean_sum.begin(), st.attention.logit_mean_sum.end(), 0.0);
  std::fill(st.attention.seen.begin(), st.attention.seen.end(), 0);
  st.attention.observed = 0;
  st.attention.keys = 0;
  std::fill(st.patch_logits.sum.begin(), st.patch_logits.sum.end(), T(0));
  st.patch_logits.observed = 0;
}

}  // namespace detail

/// TTT3R's token gate: G_j = α · β_j (β from every (layer, head) of the frame; all L·H must be observed).
template <class T>
struct AttentionMeanGate {
  using scalar = T;
  static constexpr bool applies_attention = true;
  RuleNeeds needs() const noexcept {
    RuleNeeds n;
    n.attention = true;
    return n;
  }
  void observe(GateState<T>&, Index, Index, MatrixView<const T>, MatrixView<const T>) const noexcept {}
  void observe_logits(GateState<T>&, Index, Index, MatrixView<const T>) const noexcept {}
  void check(const GateState<T>& st, MatrixView<const T>, const FrameSignals<T>&) const {
    if (st.bypass_frame) return;
    const Index want = st.shape.layers * st.shape.heads;
    detail::require_shape(st.attention.observed == want, "attention-mean β",
                          detail::cat("observations of all L x H = ", want, " (layer, head) pairs this frame"),
                          detail::cat(st.attention.observed));
  }
  void compute(GateState<T>& st, MatrixView<const T>, const FrameSignals<T>&, T* out) const noexcept {
    for (Index j = 0; j < st.shape.tokens; ++j) out[j] = st.beta_values[std::size_t(j)];
  }
  void commit(GateState<T>&, MatrixView<const T>, const FrameSignals<T>&) const noexcept {}
  void print(std::string& out) const { out += "attention-mean"; }
};

}  // namespace afg
