// afg/update/element.hpp — the state update, element by element, written once for every executor:
//
//   s ← s + g · (ŝ − s)        (g = 1 writes ŝ exactly; g = 0 leaves s exactly)
//
// The per-token gate g is constant along a row of S, so executors decide per row: g = 0 skips the row (no memory
// traffic), g = 1 copies ŝ, otherwise blend() — the select then never sits inside the vectorised loop.
#pragma once

#include "afg/config.hpp"

namespace afg {

/// s + g·(ŝ − s): the formula, for 0 <= g < 1.
template <class T>
AFG_HOST_DEVICE inline T blend(T s, T s_hat, T g) {
  return s + g * (s_hat - s);
}

/// The element update for any g in [0, 1]: exact at g = 1.
template <class T>
AFG_HOST_DEVICE inline T gated_update(T s, T s_hat, T g) {
  return g == T(1) ? s_hat : blend(s, s_hat, g);
}

/// Squared Frobenius norm of the applied update and the sum over tokens of the per-token applied norm:
///   squared = ‖G ⊙ (Ŝ − S)‖_F²,   per_token_sum = Σ_j G_j ‖Ŝ_j − S_j‖₂   (S before the update)
struct UpdateNorms {
  double squared = 0;
  double per_token_sum = 0;
};

}  // namespace afg
