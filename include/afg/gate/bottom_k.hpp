// afg/gate/bottom_k.hpp — MeMix's bottom-k token mask (arXiv 2603.15330; dongjiacheng06/MeMix @ 47077bd, as it runs),
// applied at EVERY frame (no bypass at frame 0 or after a reset):
//
//   r_j = ⟨Ŝ_{t,j}, x̄_t⟩                  x̄_t = mean over patches of decoder_embed(f_{t,p})   (routing_query, [d])
//   chunks as torch.chunk(r, min(P_m, N)): contiguous, size c = ⌈N / min(P_m, N)⌉, ⌈N / c⌉ chunks (maybe < P_m)
//   score(chunk) = mean of its r;  #chunks <= 1 or k >= min(P_m, N)  ->  M ≡ 1
//   otherwise M = 1 on the k lowest-scoring chunks (ties: lower index first), 0 elsewhere (those rows keep S_{t-1})
//   G ← G ⊙ M                                   Defaults: P_m = 768, k = 708.
// Scores accumulate in double: the gap between the last written and the first kept chunk can be 1e-3 of |r|.
#pragma once

#include <algorithm>
#include <numeric>
#include <string>
#include <vector>

#include "afg/gate/math.hpp"
#include "afg/gate/state.hpp"
#include "afg/gate/text.hpp"
#include "afg/gate/unit.hpp"

namespace afg {

/// The identity mask (rules without +memix).
template <class T>
struct NoMask : Stateless {
  using scalar = T;
  static constexpr bool is_identity = true;
  const char* spec_name() const noexcept { return "none"; }
  void check(const GateState<T>&, const NoState&, const FrameSignals<T>&) const noexcept {}
  void apply(const GateState<T>&, NoState&, MatrixView<const T>, const FrameSignals<T>&, T*) const noexcept {}
  void print(std::string&) const {}
};

struct BottomKParams {
  Index patches = 768;  ///< P_m: requested number of chunks
  Index k = 708;        ///< chunks written per frame
};

/// What the mask computes per frame: the routing scores r [N] and M [N].
template <class T>
struct BottomKState {
  std::vector<double> score;
  std::vector<T> mask;
};

template <class T>
class BottomKMask {
 public:
  using scalar = T;
  using State = BottomKState<T>;
  static constexpr bool is_identity = false;

  BottomKMask() = default;
  explicit BottomKMask(BottomKParams p) : p_(p) {
    detail::require_numeric(p.patches >= 1, "memix patches", "an integer >= 1", detail::cat(p.patches));
    detail::require_numeric(p.k >= 1, "memix k", "an integer >= 1", detail::cat(p.k));
  }
  const BottomKParams& params() const noexcept { return p_; }

  const char* spec_name() const noexcept { return "memix"; }
  RuleNeeds needs() const noexcept {
    RuleNeeds n;
    n.routing_query = true;
    n.candidate = true;  // scores ⟨Ŝ_j, x̄⟩
    return n;
  }
  State make_state(const GateShape& s) const {
    return State{std::vector<double>(std::size_t(s.tokens), 0.0), std::vector<T>(std::size_t(s.tokens), T(1))};
  }
  void check(const GateState<T>& st, const State&, const FrameSignals<T>& sig) const {
    detail::check_vector(sig.routing_query, st.shape.channels, "routing_query x̄_t");
    detail::check_finite(sig.routing_query, "routing_query x̄_t");
  }

  /// Number of chunks torch.chunk(r, min(P_m, N)) makes, and their size.
  static void chunking(Index N, Index patches, Index& count, Index& size) noexcept {
    const Index want = std::min(patches, N);
    size = (N + want - 1) / want;
    count = (N + size - 1) / size;
  }

  /// M [N] in {0, 1} into `mask` (scores into `score` [N]).
  void mask(MatrixView<const T> S_hat, VectorView<const T> x, double* score, T* mask) const {
    const Index N = S_hat.rows();
    for (Index j = 0; j < N; ++j) {
      score[j] = x.stride() == 1 ? detail::dot_contiguous(S_hat.row(j), x.data(), S_hat.cols())
                                 : detail::dot(row_of(S_hat, j), x);
      mask[j] = T(1);
    }
    Index count = 0, size = 0;
    chunking(N, p_.patches, count, size);
    if (count <= 1 || p_.k >= std::min(p_.patches, N)) return;
    std::vector<double> chunk_score(std::size_t(count), 0.0);
    for (Index c = 0; c < count; ++c) {
      const Index a = c * size, b = std::min(N, a + size);
      double s = 0;
      for (Index j = a; j < b; ++j) s += score[j];
      chunk_score[std::size_t(c)] = s / double(b - a);
    }
    std::vector<Index> order(static_cast<std::size_t>(count));
    std::iota(order.begin(), order.end(), Index(0));
    std::stable_sort(order.begin(), order.end(),
                     [&](Index a, Index b) { return chunk_score[std::size_t(a)] < chunk_score[std::size_t(b)]; });
    for (Index j = 0; j < N; ++j) mask[j] = T(0);
    const Index take = std::min(p_.k, count);
    for (Index i = 0; i < take; ++i) {
      const Index c = order[std::size_t(i)];
      for (Index j = c * size; j < std::min(N, (c + 1) * size); ++j) mask[j] = T(1);
    }
  }

  /// G ← G ⊙ M.
  void apply(const GateState<T>&, State& a, MatrixView<const T> S_hat, const FrameSignals<T>& sig, T* G) const {
    mask(S_hat, sig.routing_query, a.score.data(), a.mask.data());
    for (Index j = 0; j < S_hat.rows(); ++j) G[j] = G[j] * a.mask[std::size_t(j)];
  }

  /// `memix` followed by the parameters that differ from the defaults.
  void print(std::string& out) const {
    out += spec_name();
    bool first = true;
    const BottomKParams d{};
    if (p_.patches != d.patches) detail::append_param(out, first, "patches", std::to_string(p_.patches));
    if (p_.k != d.k) detail::append_param(out, first, "k", std::to_string(p_.k));
  }

 private:
  BottomKParams p_{};
};

}  // namespace afg
