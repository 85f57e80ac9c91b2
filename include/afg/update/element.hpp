// afg/update/element.hpp — the state update, element by element, written once for every executor:
//
//   s ← s + g · (ŝ − s)        (g = 1 writes ŝ exactly; g = 0 leaves s exactly)
//
// The per-token gate g is constant along a row of S, so executors may skip rows with g = 0 (no memory traffic).
#pragma once

#include "afg/config.hpp"

namespace afg {

template <class T>
AFG_HOST_DEVICE inline T gated_update(T s, T s_hat, T g) {
  return g == T(1) ? s_hat : s + g * (s_hat - s);
}

/// Squared Frobenius norm of the applied update and the sum over tokens of the per-token applied norm:
///   squared = ‖G ⊙ (Ŝ − S)‖_F²,   per_token_sum = Σ_j G_j ‖Ŝ_j − S_j‖₂   (S before the update)
struct UpdateNorms {
  double squared = 0;
  double per_token_sum = 0;
};

}  // namespace afg
