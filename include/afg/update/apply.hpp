// afg/update/apply.hpp — the checked free function S ← S + G ⊙ (Ŝ − S) on host views, for callers that compute G
// themselves (no rule, no state): throws ShapeError / NumericError before writing anything.
#pragma once

#include "afg/gate/math.hpp"
#include "afg/update/cpu.hpp"

namespace afg {

template <class T>
UpdateNorms apply_gated_update(MatrixView<T, Host> S, MatrixView<const T, Host> S_hat, VectorView<const T, Host> G,
                               const CpuExecutor& exec = {}) {
  detail::require_shape(!S.empty(), "state S", "a non-empty matrix", "an empty view");
  detail::check_matrix(S_hat, S.rows(), S.cols(), "candidate state Ŝ");
  detail::check_vector(G, S.rows(), "gate G");
  if (!exec.all_finite(MatrixView<const T>(S), S_hat)) {
    detail::check_finite(MatrixView<const T>(S), "state S");  // names the first bad element
    detail::check_finite(S_hat, "candidate state Ŝ");
  }
  for (Index j = 0; j < G.size(); ++j)
    detail::require_numeric(G[j] >= T(0) && G[j] <= T(1), "gate G", "values in [0, 1]",
                            detail::cat(G[j], " at token ", j));
  if (G.stride() == 1) return exec(S, S_hat, G.data());
  std::vector<T> g(std::size_t(G.size()));
  for (Index j = 0; j < G.size(); ++j) g[std::size_t(j)] = G[j];
  return exec(S, S_hat, g.data());
}

}  // namespace afg
