// afg/gate/attention_mean.hpp — TTT3R's token gate: it accumulates β itself (its State, AttentionAccumulator).
//
//   β_j = σ( (1/(L·H·K)) Σ_{l,h,k} ℓ^{(l)}_{h,j,k} ),   ℓ_{h,j,k} = ⟨q_{h,j}, k_{h,k}⟩ / sqrt(dh),  pose key included.
//
// The mean over keys commutes with the dot product: mean_k ℓ_{h,j,k} = ⟨q_{h,j}, k̄_h⟩ / sqrt(dh), k̄_h = mean_k k_{h,k}.
// The mean-key form (observe_attention) therefore costs O((N + K)·dh) per (layer, head) and never forms the N x K
// logits; the logits form (observe_logits) takes logits a model already holds. k̄ is summed in T over blocks of
// eight keys and in double across blocks, the row dots multiply in T lanes added in double (per head, or for all
// heads of a layer at once: the fast path) — both forms agree with the logits form to T rounding. NaN/Inf in q or k always
// reach k̄ or ⟨q_j, k̄⟩, so checking those N + dh values catches them. GateRule reports β for every rule: through
// its token gate when that is this gate, otherwise through an attention-mean member of its own (not applied).
#pragma once

#include <algorithm>
#include <cmath>
#include <string>
#include <utility>
#include <vector>

#include "afg/gate/math.hpp"
#include "afg/gate/state.hpp"

#if AFG_HAS_OPENMP
#include <omp.h>
#endif

namespace afg {

/// What the attention-mean gate accumulates over one frame, and its scratch.
template <class T>
struct AttentionAccumulator {
  std::vector<double> logit_mean_sum;  ///< [N] Σ over observed (l,h) of mean_k ℓ_{h,j,k}
  std::vector<unsigned char> seen;     ///< [L*H] which (l,h) were observed this frame
  Index observed = 0;                  ///< number of (l,h) observed this frame
  Index keys = 0;                      ///< K of this frame's observations (all must agree)
  std::vector<double> contribution;    ///< [N] the terms of one head or layer
  std::vector<double> key_sum;         ///< [H * dh] per-head mean keys, in double
  std::vector<T> key_mean;             ///< [H * dh] the mean keys rounded to T (the row dots of the layer form)
};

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

}  // namespace detail

/// TTT3R's token gate: G_j = α · β_j (β from every (layer, head) of the frame; all L·H must be observed).
template <class T>
struct AttentionMeanGate {
  using scalar = T;
  using State = AttentionAccumulator<T>;
  static constexpr bool applies_attention = true;

  const char* spec_name() const noexcept { return "attention-mean"; }
  /// The rule this token gate forms with α ≡ 1.
  const char* rule_name() const noexcept { return "ttt3r"; }
  RuleNeeds needs() const noexcept {
    RuleNeeds n;
    n.attention = true;
    return n;
  }

  /// The accumulator for L x H observations of N tokens (throws ShapeError on a missing size).
  State make_state(const GateShape& s) const {
    detail::require_attention_sizes(s);
    return sized_if_known(s);
  }
  /// As make_state, for β as a report: sized when L and H are known, empty otherwise (observations then throw).
  static State sized_if_known(const GateShape& s) {
    State a;
    a.contribution.assign(std::size_t(s.tokens), 0.0);
    if (s.layers > 0 && s.heads > 0) {
      a.logit_mean_sum.assign(std::size_t(s.tokens), 0.0);
      a.seen.assign(std::size_t(s.layers * s.heads), 0);
      if (s.head_dim > 0) {
        a.key_sum.assign(std::size_t(s.heads * s.head_dim), 0.0);
        a.key_mean.assign(std::size_t(s.heads * s.head_dim), T(0));
      }
    }
    return a;
  }

  /// Clears the frame's sums.
  void begin_frame(State& a) const noexcept {
    std::fill(a.logit_mean_sum.begin(), a.logit_mean_sum.end(), 0.0);
    std::fill(a.seen.begin(), a.seen.end(), 0);
    a.observed = 0;
    a.keys = 0;
  }

  /// Mean-key form, one (layer, head): q [N x dh], k [K x dh].
  void observe(const GateState<T>& st, State& a, Index l, Index h, MatrixView<const T> q,
               MatrixView<const T> k) const {
    const GateShape& s = st.shape;
    check_observation(st, a, l, h, "observe_attention");
    detail::check_matrix(q, s.tokens, s.head_dim, "attention queries q");
    detail::require_shape(!k.empty(), "attention keys k", detail::cat("a K x ", s.head_dim, " matrix"), "an empty view");
    detail::require_shape(k.cols() == s.head_dim, "attention keys k", detail::cat("K x ", s.head_dim),
                          detail::cat(k.rows(), " x ", k.cols()));
    check_keys(st, a, k.rows(), "attention keys k");
    detail::mean_key_contribution(q, k, a.key_sum.data(), a.key_mean.data(), a.contribution.data(), l, h);
    add(a, a.contribution.data(), s.tokens);
    mark(a, l, 1, s.heads, k.rows(), h);
  }

  /// All heads of layer l at once: q [N x H*dh], k [K x H*dh], on `threads` threads (GateRule::observe_attention_layer).
  void observe_layer(const GateState<T>& st, State& a, Index l, MatrixView<const T> q, MatrixView<const T> k,
                     int threads) const {
    const GateShape& s = st.shape;
    const Index H = s.heads, dh = s.head_dim, N = s.tokens;
    detail::check_matrix(q, N, H * dh, "attention queries q (all heads)");
    if (k.empty() || k.cols() != H * dh)
      throw ShapeError("attention keys k (all heads)", detail::cat("K x ", H * dh), detail::cat(k.rows(), " x ", k.cols()));
    for (Index h = 0; h < H; ++h) check_observation(st, a, l, h, "observe_attention_layer");
    check_keys(st, a, k.rows(), "attention keys k (all heads)");
    double* contrib = a.contribution.data();
    double* kbar = a.key_sum.data();
    if (!detail::layer_contribution_nothrow(q, k, dh, kbar, a.key_mean.data(), contrib, threads))
      for (Index h = 0; h < H; ++h) {  // name the head (nothing has been accumulated yet)
        const auto qh = q.middle_cols(h * dh, dh), kh = k.middle_cols(h * dh, dh);
        if (!detail::mean_key_contribution_nothrow(qh, kh, kbar, a.key_mean.data(), contrib))
          detail::throw_non_finite_attention(qh, kh, l, h);
        if (h + 1 == H)
          throw NumericError(detail::cat("attention logits of layer ", l, " (sum over heads)"), "finite values",
                             "an overflow");
      }
    add(a, contrib, N);
    mark(a, l, 1, H, k.rows());
  }

  /// Sums x [N] of layers [first, first + count), all heads, formed elsewhere (GateRule::observe_attention_sums).
  void observe_sums(const GateState<T>& st, State& a, Index first, Index count, VectorView<const double> x,
                    Index keys) const {
    const GateShape& s = st.shape;
    detail::require_shape(count >= 1, "observe_attention_sums", "at least one layer", detail::cat(count));
    detail::require_shape(x.size() == s.tokens, "attention sums x", detail::cat("N = ", s.tokens, " values"),
                          detail::cat(x.size()));
    for (Index l = first; l < first + count; ++l)
      for (Index h = 0; h < s.heads; ++h) check_observation(st, a, l, h, "observe_attention_sums");
    check_keys(st, a, keys, "attention sums (keys per layer)");
    for (Index j = 0; j < s.tokens; ++j)
      if (!std::isfinite(x[j]))
        throw NumericError(detail::cat("attention sums x of layers ", first, "..", first + count - 1),
                           "finite values", detail::cat(x[j], " at token ", j));
    double* sum = a.logit_mean_sum.data();
    for (Index j = 0; j < s.tokens; ++j) sum[j] += x[j];
    mark(a, first, count, s.heads, keys);
  }

  /// Logits form, one (layer, head): logits [N x K], pose key first.
  void observe_logits(const GateState<T>& st, State& a, Index l, Index h, MatrixView<const T> logits) const {
    const GateShape& s = st.shape;
    check_observation(st, a, l, h, "observe_logits");
    detail::require_shape(!logits.empty() && logits.rows() == s.tokens, "attention logits",
                          detail::cat("an N x K matrix, N = ", s.tokens), detail::cat(logits.rows(), " x ", logits.cols()));
    check_keys(st, a, logits.cols(), "attention logits");
    detail::row_means(logits, a.contribution.data());
    for (Index j = 0; j < s.tokens; ++j)
      if (!std::isfinite(a.contribution[std::size_t(j)])) detail::check_finite(logits, "attention logits");
    add(a, a.contribution.data(), s.tokens);
    mark(a, l, 1, s.heads, logits.cols(), h);
  }

  /// β_j = σ(x_j / #observed) into st.beta_values (st.beta_valid: the frame observed attention).
  void finalize(GateState<T>& st, const State& a) const {
    st.beta_valid = a.observed > 0;
    if (!st.beta_valid) return;
    const double inv = 1.0 / double(a.observed);
    for (Index j = 0; j < st.shape.tokens; ++j)
      st.beta_values[std::size_t(j)] = T(detail::sigmoid(a.logit_mean_sum[std::size_t(j)] * inv));
  }

  void check(const GateState<T>& st, const State& a, MatrixView<const T>, const FrameSignals<T>&) const {
    if (st.bypass_frame) return;
    const Index want = st.shape.layers * st.shape.heads;
    detail::require_shape(a.observed == want, "attention-mean β",
                          detail::cat("observations of all L x H = ", want, " (layer, head) pairs this frame"),
                          detail::cat(a.observed));
  }
  void compute(const GateState<T>& st, State&, MatrixView<const T>, const FrameSignals<T>&, T* out) const noexcept {
    for (Index j = 0; j < st.shape.tokens; ++j) out[j] = st.beta_values[std::size_t(j)];
  }
  void commit(const GateState<T>&, State&, MatrixView<const T>, const FrameSignals<T>&) const noexcept {}
  void print(std::string& out) const { out += spec_name(); }

 private:
  /// Checks an observation's (layer, head). Throws before anything is accumulated. (These checks run per head:
  /// the messages are formatted only on failure.)
  static void check_observation(const GateState<T>& st, const State& a, Index l, Index h, const char* what) {
    const GateShape& s = st.shape;
    if (!st.in_frame)
      throw Error(detail::cat("afg: ", what, ": expected begin_frame() before the frame's observations, got none"));
    if (a.seen.empty())
      throw ShapeError(what, "a state made with GateShape layers and heads > 0",
                       detail::cat("layers = ", s.layers, ", heads = ", s.heads));
    if (l < 0 || l >= s.layers || h < 0 || h >= s.heads)
      throw ShapeError(what, detail::cat("layer in [0, ", s.layers, ") and head in [0, ", s.heads, ")"),
                       detail::cat("layer ", l, ", head ", h));
    if (a.seen[std::size_t(l * s.heads + h)])
      throw ShapeError(what, "each (layer, head) once per frame",
                       detail::cat("layer ", l, ", head ", h, " a second time"));
  }
  static void check_keys(const GateState<T>& st, const State& a, Index keys, const char* what) {
    const GateShape& s = st.shape;
    if (s.patches > 0 && keys != 1 + s.patches)
      throw ShapeError(what, detail::cat("K = 1 + P = ", 1 + s.patches, " keys (pose key first)"), detail::cat(keys, " keys"));
    if (keys < 1) throw ShapeError(what, "at least one key", "none");
    if (a.observed != 0 && keys != a.keys)
      throw ShapeError(what, detail::cat("the same K as earlier this frame (", a.keys, ")"), detail::cat(keys));
  }
  static void add(State& a, const double* x, Index N) noexcept {
    double* sum = a.logit_mean_sum.data();
    for (Index j = 0; j < N; ++j) sum[j] += x[j];
  }
  /// Marks layers [first, first + count) seen: all H heads, or only `head` when it is given.
  static void mark(State& a, Index first, Index count, Index H, Index keys, Index head = -1) noexcept {
    for (Index l = first; l < first + count; ++l)
      for (Index h = 0; h < H; ++h)
        if (head < 0 || h == head) {
          a.seen[std::size_t(l * H + h)] = 1;
          ++a.observed;
        }
    a.keys = keys;
  }
};

namespace detail {

/// β of the observations so far into st.beta_values, as update() forms it (for tools comparing β without an update).
template <class T>
void finalize_beta(GateState<T>& st) {
  AttentionMeanGate<T>{}.finalize(st, member_state<AttentionAccumulator<T>>(st));
}

}  // namespace detail
}  // namespace afg
