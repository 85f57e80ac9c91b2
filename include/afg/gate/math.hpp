// afg/gate/math.hpp — the scalar formulas every gate shares, each written once.
//
//   σ(x) = 1 / (1 + e^{−x});  ‖a‖₂, ‖a − b‖₂, ⟨a, b⟩ accumulated in double (features are short, scores must be
//   accurate: a MeMix routing gap can be 1e-3 of |r|); the lane dots of the β row pass (products and lane sums in T,
//   for the N x H·dh queries of every layer); checks that a view is finite.
#pragma once

#include <cmath>
#include <cstdint>
#include <cstring>
#include <string>
#include <type_traits>

#include "afg/tensor/view.hpp"

namespace afg::detail {

/// Logistic sigmoid in T arithmetic.
template <class T>
AFG_HOST_DEVICE inline T sigmoid(T x) {
  return T(1) / (T(1) + std::exp(-x));
}

/// Σ a_i b_i in double (strided vectors).
template <class A, class B>
inline double dot(const VectorView<A>& a, const VectorView<B>& b) {
  double s = 0;
  for (Index i = 0; i < a.size(); ++i) s += double(a[i]) * double(b[i]);
  return s;
}
/// Σ a_i b_i in double, contiguous, eight partial sums (vectorises without reassociation flags).
template <class A, class B>
inline double dot_contiguous(const A* a, const B* b, Index n) {
  double acc[8] = {0, 0, 0, 0, 0, 0, 0, 0};
  Index i = 0;
  for (; i + 8 <= n; i += 8)
    for (int k = 0; k < 8; ++k) acc[k] += double(a[i + k]) * double(b[i + k]);
  double s = ((acc[0] + acc[1]) + (acc[2] + acc[3])) + ((acc[4] + acc[5]) + (acc[6] + acc[7]));
  for (; i < n; ++i) s += double(a[i]) * double(b[i]);
  return s;
}
/// acc[0] = Σ_w acc[w] over 2H lanes, folded as a tree in T (unrolled at compile time: log2(2H) roundings).
template <Index H, class T>
inline void fold_lanes(T* acc) noexcept {
  if constexpr (H > 0) {
    for (Index w = 0; w < H; ++w) acc[w] += acc[w + H];
    fold_lanes<H / 2>(acc);
  }
}
/// Σ_i a_i b_i with the products and W = 64 / sizeof(T) lane sums in T (lane w sums the products i ≡ w mod W:
/// n / W of them, 48 for a 768-wide float row), the lanes folded as a tree in T, the tail added in double.
/// dot4_lanes is the same arithmetic for four rows at once (each b_i loaded once), so a row's value does not
/// depend on how rows are batched.
template <class T>
inline double finish_lanes(T* acc, const T* a, const T* b, Index from, Index n) {
  constexpr Index W = 64 / Index(sizeof(T));
  fold_lanes<W / 2>(acc);
  double t = double(acc[0]);
  for (Index i = from; i < n; ++i) t += double(a[i]) * double(b[i]);
  return t;
}
template <class T>
inline double dot_lanes(const T* a, const T* b, Index n) {
  constexpr Index W = 64 / Index(sizeof(T));
  T s[W] = {};
  const Index full = n - n % W;
  for (Index i = 0; i < full; i += W)
    for (Index w = 0; w < W; ++w) s[w] += a[i + w] * b[i + w];
  return finish_lanes(s, a, b, full, n);
}
template <class T>
inline void dot4_lanes(const T* a0, const T* a1, const T* a2, const T* a3, const T* b, Index n, double* out) {
  constexpr Index W = 64 / Index(sizeof(T));
  T s0[W] = {}, s1[W] = {}, s2[W] = {}, s3[W] = {};
  const Index full = n - n % W;
  for (Index i = 0; i < full; i += W)
    for (Index w = 0; w < W; ++w) {
      const T bw = b[i + w];
      s0[w] += a0[i + w] * bw;
      s1[w] += a1[i + w] * bw;
      s2[w] += a2[i + w] * bw;
      s3[w] += a3[i + w] * bw;
    }
  out[0] = finish_lanes(s0, a0, b, full, n);
  out[1] = finish_lanes(s1, a1, b, full, n);
  out[2] = finish_lanes(s2, a2, b, full, n);
  out[3] = finish_lanes(s3, a3, b, full, n);
}
/// ‖a‖₂ in double.
template <class A>
inline double norm2(const VectorView<A>& a) {
  return std::sqrt(dot(a, a));
}
/// ‖a − b‖₂ in double.
template <class A, class B>
inline double distance2(const VectorView<A>& a, const VectorView<B>& b) {
  double s = 0;
  for (Index i = 0; i < a.size(); ++i) {
    const double e = double(a[i]) - double(b[i]);
    s += e * e;
  }
  return std::sqrt(s);
}

template <class T>
inline bool all_finite(const VectorView<T>& v) {
  for (Index i = 0; i < v.size(); ++i)
    if (!std::isfinite(v[i])) return false;
  return true;
}
/// True when a row of n values holds NaN/Inf (min over (exponent bits XOR all-ones): 0 iff one is non-finite).
template <class T>
inline bool row_has_non_finite(const T* r, Index n) noexcept {
  using U = std::conditional_t<std::is_same_v<T, float>, std::uint32_t, std::uint64_t>;
  constexpr U kExp = std::is_same_v<T, float> ? U(0x7f800000u) : U(0x7ff0000000000000ull);
  U acc = ~U(0);
  for (Index j = 0; j < n; ++j) {
    U u;
    std::memcpy(&u, r + j, sizeof u);
    const U e = (u & kExp) ^ kExp;
    acc = e < acc ? e : acc;
  }
  return acc == 0;
}

/// Index of the first non-finite element in row-major order, or -1.
template <class T>
inline Index first_non_finite(const MatrixView<T>& m) {
  using V = std::remove_cv_t<T>;
  for (Index i = 0; i < m.rows(); ++i) {
    const T* r = m.row(i);
    const bool ok = !row_has_non_finite<V>(r, m.cols());
    if (!ok)
      for (Index j = 0; j < m.cols(); ++j)
        if (!std::isfinite(r[j])) return i * m.cols() + j;
  }
  return -1;
}

/// Throws ShapeError unless v has exactly n elements (and is non-empty).
template <class T>
inline void check_vector(const VectorView<T>& v, Index n, const char* what) {
  require_shape(!v.empty() || n == 0, what, cat("a vector of ", n, " elements"), "an empty view");
  require_shape(v.size() == n, what, cat("a vector of ", n, " elements"), cat(v.size(), " elements"));
}
/// Throws ShapeError unless m is rows x cols (and non-empty).
template <class T>
inline void check_matrix(const MatrixView<T>& m, Index rows, Index cols, const char* what) {
  // on the per-layer path: the messages are formatted only on failure
  if (m.empty()) throw ShapeError(what, cat("a ", rows, " x ", cols, " matrix"), "an empty view");
  if (m.rows() != rows || m.cols() != cols)
    throw ShapeError(what, cat("a ", rows, " x ", cols, " matrix"), cat("a ", m.rows(), " x ", m.cols(), " matrix"));
}
/// Throws NumericError if v holds NaN/Inf.
template <class T>
inline void check_finite(const VectorView<T>& v, const char* what) {
  for (Index i = 0; i < v.size(); ++i)
    if (!std::isfinite(v[i])) throw NumericError(what, "finite values", cat(v[i], " at element ", i));
}
template <class T>
inline void check_finite(const MatrixView<T>& m, const char* what) {
  const Index at = first_non_finite(m);
  if (at >= 0) {
    const Index i = at / m.cols(), j = at % m.cols();
    throw NumericError(what, "finite values", cat(m(i, j), " at (", i, ", ", j, ")"));
  }
}

}  // namespace afg::detail
