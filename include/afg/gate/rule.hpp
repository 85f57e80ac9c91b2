// afg/gate/rule.hpp — the rule that pairs a frame gate α with a token gate β (and an optional token mask M):
//
//   G_t = u_t · α_t · β_t ⊙ M_t,     S_t = S_{t-1} + G_t ⊙ (Ŝ_t − S_{t-1})   (in place)
//   bypass (first frame, and the first frame after reset()):  α_t · β_t := 1, so G_t = u_t ⊙ M_t
//
// Per frame: begin_frame(st); observe_attention(st, l, h, q, k) for every (layer, head); update(st, S, Ŝ, sig).
// Each policy keeps its own State in the stream's GateState (made by make_state, in the order frame, token, mask;
// then, for a rule whose token gate is not the attention-mean gate, an attention-mean member that only reports β:
// β is accumulated whenever attention is observed, for every rule, and exposed by st.beta()).
// update() checks every input before it writes anything: on a throw, S and st are as before the call.
// The rule is immutable; one rule may drive many streams, each with its own GateState.
#pragma once

#include <algorithm>
#include <cmath>
#include <string>
#include <string_view>
#include <type_traits>

#include "afg/gate/attention_mean.hpp"
#include "afg/gate/bottom_k.hpp"
#include "afg/gate/concepts.hpp"
#include "afg/gate/fixed.hpp"
#include "afg/gate/fusion.hpp"
#include "afg/gate/novelty.hpp"
#include "afg/gate/ttsa.hpp"
#include "afg/gate/unit.hpp"
#include "afg/update/cpu.hpp"

#if AFG_HAS_OPENMP
#include <omp.h>
#endif

namespace afg {

namespace detail {

template <class B, class = void>
struct has_rule_name : std::false_type {};
template <class B>
struct has_rule_name<B, std::void_t<decltype(std::declval<const B&>().rule_name())>> : std::true_type {};

/// How the rule (frame gate f, token gate b) reads as a spec (docs/gate-rules.md):
///   α ≡ 1 (f "unit"):          the rule the token gate names alone (b.rule_name(): cut3r, ttt3r, ttsa3r)
///   β the attention-mean gate: the frame gate's text as a rule (print_rule_text: afg-img:tau=2, fixed:0.3,
///                               or(img,pose), a registered gate's own text)
///   β ≡ 1:                      alpha-only: and the frame gate's text
///   otherwise                   frame*token (outside the grammar)
template <class F, class B>
std::string rule_text(const F& f, const B& b) {
  const std::string_view fk = f.spec_name(), tk = b.spec_name();
  if constexpr (has_rule_name<B>::value)
    if (fk == "unit") return b.rule_name();
  std::string out;
  if (tk == "attention-mean") {
    print_rule_text(out, f);
    return out;
  }
  if (tk == "unit") out += "alpha-only:";
  f.print(out);
  if (tk != "unit") {
    out += '*';
    b.print(out);
  }
  return out;
}

/// A rule's text with its mask's: "base+memix", or the mask alone on the cut3r base.
inline std::string with_mask_text(std::string base, const std::string& mask) {
  return base == "cut3r" ? mask : base + "+" + mask;
}

}  // namespace detail

/// Options of one update() call.
struct UpdateOptions {
  bool check_finite = true;  ///< scan S and Ŝ for NaN/Inf before writing (one extra read of both)
  CpuExecutor executor{};    ///< how the element update runs on the host
};

template <class F, class B, class M = NoMask<typename F::scalar>>
class GateRule {
  static_assert(is_frame_gate_v<F>, "GateRule: F must be a frame gate (see afg/gate/concepts.hpp)");
  static_assert(is_token_gate_v<B>, "GateRule: B must be a token gate (see afg/gate/concepts.hpp)");
  static_assert(is_token_mask_v<M>, "GateRule: M must be a token mask (see afg/gate/concepts.hpp)");

 public:
  using scalar = typename F::scalar;
  using T = scalar;
  static_assert(std::is_same_v<typename B::scalar, T> && std::is_same_v<typename M::scalar, T>,
                "GateRule: the gates must share the scalar type");
  static_assert(std::is_floating_point_v<T>, "GateRule: the scalar must be float or double");

  GateRule() = default;
  explicit GateRule(F frame, B token = {}, M mask = {})
      : frame_(std::move(frame)), token_(std::move(token)), mask_(std::move(mask)) {}

  const F& frame_gate() const noexcept { return frame_; }
  const B& token_gate() const noexcept { return token_; }
  const M& token_mask() const noexcept { return mask_; }

  RuleNeeds needs() const {
    RuleNeeds n = frame_.needs();
    n |= token_.needs();
    n |= mask_.needs();
    return n;
  }

  /// Canonical spec (docs/gate-rules.md), from the policies' texts alone (detail::rule_text);
  /// make_rule<T>(spec()).spec() == spec() for every rule the grammar names.
  std::string spec() const {
    std::string base = detail::rule_text(frame_, token_);
    if constexpr (!M::is_identity) {
      std::string m;
      mask_.print(m);
      return detail::with_mask_text(std::move(base), m);
    }
    return base;
  }

  /// A state sized for this rule and `shape` (throws ShapeError if a size the rule needs is missing).
  GateState<T> make_state(const GateShape& shape) const {
    detail::require_sizes_in_range(shape);
    detail::require_size(shape.tokens, "tokens");
    detail::require_size(shape.channels, "channels");
    GateState<T> st;
    st.shape = shape;
    st.members.emplace_back(frame_.make_state(shape));
    st.members.emplace_back(token_.make_state(shape));
    st.members.emplace_back(mask_.make_state(shape));
    if constexpr (!kTokenIsBeta) st.members.emplace_back(BetaGate::sized_if_known(shape));
    st.beta_values.assign(std::size_t(shape.tokens), T(0));
    st.gate_values.assign(std::size_t(shape.tokens), T(0));
    return st;
  }

  /// Starts a frame: clears the accumulators and fixes whether this frame bypasses α·β.
  void begin_frame(GateState<T>& st) const {
    begin(members(st));
    st.in_frame = true;
    st.bypass_frame = st.fresh;
  }

  /// One (layer, head) of the state cross-attention: q [N x dh] (after RoPE), k [K x dh], K = 1 + P, pose key first.
  void observe_attention(GateState<T>& st, Index l, Index h, MatrixView<const T> q, MatrixView<const T> k) const {
    const Members m = members(st);
    beta_gate().observe(st, m.beta, l, h, q, k);
    if constexpr (!kTokenIsBeta) token_.observe(st, m.token, l, h, q, k);
  }

  /// All heads of layer l at once: q [N x H*dh], k [K x H*dh] (head h = columns h*dh .. (h+1)*dh, as a fused
  /// projection lays them out). One contiguous pass over k and one over q (see layer_contribution_nothrow), on
  /// OpenMP threads when N·H·dh >= exec.parallel_threshold.
  void observe_attention_layer(GateState<T>& st, Index l, MatrixView<const T> q, MatrixView<const T> k,
                               const CpuExecutor& exec = {}) const {
    const Members m = members(st);
    const GateShape& s = st.shape;
    const Index H = s.heads, dh = s.head_dim;
    int nt = 1;
#if AFG_HAS_OPENMP
    nt = exec.threads > 0 ? exec.threads : omp_get_max_threads();
    if (double(s.tokens) * double(H) * double(dh) < double(exec.parallel_threshold)) nt = 1;  // no Index overflow
#endif
    (void)exec;
    beta_gate().observe_layer(st, m.beta, l, q, k, nt);
    if constexpr (!kTokenIsBeta)
      for (Index h = 0; h < H; ++h) token_.observe(st, m.token, l, h, q.middle_cols(h * dh, dh), k.middle_cols(h * dh, dh));
  }

  /// Layers [first, first + count) observed elsewhere (a device, another process), all heads each: x [N] with
  ///   x_j = Σ_{l in the layers} Σ_h ⟨q^{(l)}_{h,j}, k̄^{(l)}_h⟩ / sqrt(dh)   (in double),   K = `keys` keys per layer,
  /// what observe_attention_layer would add for those layers (afg/gate/cuda.cuh's DeviceBetaAccumulator sums exactly
  /// this). For rules whose token gate reads q and k itself (needs().attention_logits, TTSA3R) it throws: the sums
  /// cannot stand in for them. Checks everything before it accumulates anything.
  void observe_attention_sums(GateState<T>& st, Index first, Index count, VectorView<const double> x,
                              Index keys) const {
    if (needs().attention_logits)
      throw Error(detail::cat("afg: observe_attention_sums: rule '", spec(),
                              "' reads the attention's q and k itself; expected observe_attention(_layer), got sums"));
    beta_gate().observe_sums(st, members(st).beta, first, count, x, keys);
  }

  /// The logits form: one (layer, head) of pre-softmax logits [N x K] (pose key first), for models that hold them.
  void observe_logits(GateState<T>& st, Index l, Index h, MatrixView<const T> logits) const {
    const Members m = members(st);
    beta_gate().observe_logits(st, m.beta, l, h, logits);
    if constexpr (!kTokenIsBeta) token_.observe_logits(st, m.token, l, h, logits);
  }

  /// α_t, β_t, G_t, then S += G ⊙ (Ŝ − S) in place. Throws (and changes nothing) on a bad input.
  FrameReport update(GateState<T>& st, MatrixView<T> S, MatrixView<const T> S_hat, const FrameSignals<T>& sig,
                     const UpdateOptions& opts = {}) const {
    const GateShape& s = st.shape;
    const Members m = members(st);
    detail::check_matrix(MatrixView<const T>(S), s.tokens, s.channels, "state S");
    detail::check_matrix(S_hat, s.tokens, s.channels, "candidate state Ŝ");
    if (opts.check_finite && !opts.executor.all_finite(MatrixView<const T>(S), S_hat)) {
      detail::check_finite(MatrixView<const T>(S), "state S");  // names the first bad element
      detail::check_finite(S_hat, "candidate state Ŝ");
    }
    return gate_and_apply(st, m, S_hat, sig, [&](const T* G) { return opts.executor(S, S_hat, G); });
  }

  /// The same frame with S and Ŝ where the caller keeps them (a device): α_t, β_t and G_t [N] are formed here, then
  /// apply(const T* G) -> UpdateNorms performs S ← S + G ⊙ (Ŝ − S) there (G on the host, N values; apply must not
  /// throw once called, and the caller checks S and Ŝ for NaN/Inf before). Rules that read Ŝ on the host
  /// (needs().candidate: TTSA3R, MeMix) throw: use update(). Throws (and changes nothing) on a bad signal.
  template <class Apply>
  FrameReport update_elsewhere(GateState<T>& st, const FrameSignals<T>& sig, Apply&& apply) const {
    const Members m = members(st);
    if (needs().candidate)
      throw Error(detail::cat("afg: update_elsewhere: rule '", spec(),
                              "' reads the candidate state Ŝ on the host; expected update() with host views"));
    return gate_and_apply(st, m, MatrixView<const T>(), sig, apply);
  }

  /// The next frame is the first of a new chunk (bypass). Remembered features are kept.
  void reset(GateState<T>& st) const noexcept {
    st.fresh = true;
    st.in_frame = false;
  }

  /// This rule's policies' States in `st` (throws ShapeError if st was made by another rule).
  typename F::State& frame_state(GateState<T>& st) const { return members(st).frame; }
  typename B::State& token_state(GateState<T>& st) const { return members(st).token; }
  typename M::State& mask_state(GateState<T>& st) const { return members(st).mask; }

 private:
  using BetaGate = AttentionMeanGate<T>;
  static constexpr bool kTokenIsBeta = std::is_same_v<B, BetaGate>;

  /// The policies' States of one stream, looked up once per call.
  struct Members {
    typename F::State& frame;
    typename B::State& token;
    typename M::State& mask;
    typename BetaGate::State& beta;  ///< the token gate's State when the token gate is the attention-mean gate
  };
  static Members members(GateState<T>& st) {
    const std::size_t want = kTokenIsBeta ? 3 : 4;
    if (st.members.size() != want)
      throw ShapeError("gate state", "a state made by make_state of this rule",
                       detail::cat("a state with ", st.members.size(), " member states"));
    auto& token = detail::unbox<typename B::State>(st.members[1]);
    if constexpr (kTokenIsBeta) {
      return {detail::unbox<typename F::State>(st.members[0]), token, detail::unbox<typename M::State>(st.members[2]),
              token};
    } else {
      return {detail::unbox<typename F::State>(st.members[0]), token, detail::unbox<typename M::State>(st.members[2]),
              detail::unbox<typename BetaGate::State>(st.members[3])};
    }
  }
  const BetaGate& beta_gate() const noexcept {
    if constexpr (kTokenIsBeta) return token_;
    else return beta_;
  }
  void begin(const Members& m) const {
    beta_gate().begin_frame(m.beta);
    if constexpr (!kTokenIsBeta) token_.begin_frame(m.token);
  }

  /// The rest of a frame once S and Ŝ are checked: the gates' checks, G_t, apply(G), the commits and the report.
  template <class Apply>
  FrameReport gate_and_apply(GateState<T>& st, const Members& m, MatrixView<const T> S_hat,
                             const FrameSignals<T>& sig, Apply&& apply) const {
    const GateShape& s = st.shape;
    if (!st.in_frame) {  // update() without begin_frame(): a frame with no observations
      begin(m);
      st.bypass_frame = st.fresh;
    }
    frame_.check(st, m.frame, sig);
    token_.check(st, m.token, S_hat, sig);
    mask_.check(st, m.mask, sig);

    // nothing below throws
    const bool bypass = st.bypass_frame;
    beta_gate().finalize(st, m.beta);
    T* G = st.gate_values.data();
    const Index N = s.tokens;
    T alpha = T(1);
    if (!bypass) {
      alpha = frame_.alpha(st, m.frame, sig);
      token_.compute(st, m.token, S_hat, sig, G);
      for (Index j = 0; j < N; ++j) G[j] = alpha * G[j];
    } else {
      std::fill(G, G + N, T(1));
    }
    if (!sig.update) std::fill(G, G + N, T(0));
    if (sig.update) mask_.apply(st, m.mask, S_hat, sig, G);
    const UpdateNorms norms = apply(static_cast<const T*>(G));

    frame_.commit(st, m.frame, sig);
    token_.commit(st, m.token, S_hat, sig);
    st.alpha_value = alpha;
    st.fresh = false;
    st.in_frame = false;

    FrameReport r;
    r.frame = st.frame++;
    r.bypass = bypass;
    r.update = sig.update;
    r.alpha = double(alpha);
    r.has_beta = st.beta_valid;
    if (st.beta_valid) {
      double mean = 0, q = 0;
      for (Index j = 0; j < N; ++j) mean += double(st.beta_values[std::size_t(j)]);
      mean /= double(N);
      for (Index j = 0; j < N; ++j)
        q += (double(st.beta_values[std::size_t(j)]) - mean) * (double(st.beta_values[std::size_t(j)]) - mean);
      r.beta_mean = mean;
      r.beta_std = std::sqrt(q / double(N));
    }
    double gm = 0;
    for (Index j = 0; j < N; ++j) gm += double(G[j]);
    r.gate_mean = gm / double(N);
    r.update_norm = std::sqrt(norms.squared);
    r.update_norm_per_token = norms.per_token_sum / double(N);
    return r;
  }

  F frame_{};
  B token_{};
  M mask_{};
  BetaGate beta_{};  ///< reports β when the token gate is not the attention-mean gate
};

/// Named compositions (docs/gate-rules.md).
template <class T>
using Cut3rRule = GateRule<UnitAlpha<T>, UnitBeta<T>>;
template <class T>
using Ttt3rRule = GateRule<UnitAlpha<T>, AttentionMeanGate<T>>;
template <class T>
using AfgRule = GateRule<NoveltyGate<T>, AttentionMeanGate<T>>;
template <class T>
using FixedRule = GateRule<FixedAlpha<T>, AttentionMeanGate<T>>;
template <class T>
using Ttsa3rRule = GateRule<UnitAlpha<T>, TtsaGate<T>>;
template <class T>
using MemixRule = GateRule<UnitAlpha<T>, UnitBeta<T>, BottomKMask<T>>;
template <class T>
using Ttt3rMemixRule = GateRule<UnitAlpha<T>, AttentionMeanGate<T>, BottomKMask<T>>;

}  // namespace afg
