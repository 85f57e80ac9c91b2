// afg/gate/math.hpp — the scalar formulas every gate shares, each written once.
//
//   σ(x) = 1 / (1 + e^{−x});  ‖a‖₂, ‖a − b‖₂, ⟨a, b⟩ accumulated in double (features are short, scores must be
//   accurate: a MeMix routing gap can be 1e-3 of |r|); checks that a view is finite.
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
/// out[r] = Σ_i a_r[i] b_i in double for four contiguous rows a_0..a_3 at once (each b_i loaded once for four
/// rows; 16 partial sums per row, eight independent vector chains in all).
template <class A, class B>
inline void dot4_contiguous(const A* a0, const A* a1, const A* a2, const A* a3, const B* b, Index n, double* out) {
  double s0[16] = {}, s1[16] = {}, s2[16] = {}, s3[16] = {};
  Index i = 0;
  for (; i + 16 <= n; i += 16)
    for (int k = 0; k < 16; ++k) {
      const double bk = double(b[i + k]);
      s0[k] += double(a0[i + k]) * bk;
      s1[k] += double(a1[i + k]) * bk;
      s2[k] += double(a2[i + k]) * bk;
      s3[k] += double(a3[i + k]) * bk;
    }
  double* s[4] = {s0, s1, s2, s3};
  const A* a[4] = {a0, a1, a2, a3};
  for (int r = 0; r < 4; ++r) {
    double* p = s[r];
    for (int k = 0; k < 8; ++k) p[k] += p[k + 8];
    double t = ((p[0] + p[1]) + (p[2] + p[3])) + ((p[4] + p[5]) + (p[6] + p[7]));
    for (Index j = i; j < n; ++j) t += double(a[r][j]) * double(b[j]);
    out[r] = t;
  }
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
  require_shape(!m.empty(), what, cat("a ", rows, " x ", cols, " matrix"), "an empty view");
  require_shape(m.rows() == rows && m.cols() == cols, what, cat("a ", rows, " x ", cols, " matrix"),
                cat("a ", m.rows(), " x ", m.cols(), " matrix"));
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
