// Float math written so that the compiler vectorises it and every element gets the same result on the vector
// and the scalar path (explicit fma, no table, no branch): results never depend on where a buffer starts.
//
//   exp(x) = 2^n · e^r,   n = round(x / ln 2),   r = x − n·ln 2 (two-part ln 2),   e^r by a degree-6 polynomial
//   (Cephes' expf coefficients), 2^n built from its exponent bits. Max relative error ~2 ulp on [-87.3, 88.7];
//   x below that range gives ~1e-38 (softmax uses only x <= 0), NaN stays NaN.
#pragma once

#include <cmath>
#include <cstdint>
#include <cstring>

#include <Eigen/Core>

namespace afg::ref {

inline float exp_f32(float x) {
  constexpr float kLog2e = 1.44269504088896341f, kLn2Hi = 0.693359375f, kLn2Lo = -2.12194440e-4f;
  constexpr float kMagic = 12582912.0f;  // 1.5 · 2^23: adding it rounds to an integer held in the low mantissa bits
  const float xc = x > 88.7f ? 88.7f : (x < -87.3f ? -87.3f : x);  // NaN passes through (comparisons false)
  const float t = std::fma(xc, kLog2e, kMagic);
  const float n = t - kMagic;
  float r = std::fma(n, -kLn2Hi, xc);
  r = std::fma(n, -kLn2Lo, r);
  float p = 1.9875691500e-4f;
  p = std::fma(p, r, 1.3981999507e-3f);
  p = std::fma(p, r, 8.3334519073e-3f);
  p = std::fma(p, r, 4.1665795894e-2f);
  p = std::fma(p, r, 1.6666665459e-1f);
  p = std::fma(p, r, 5.0000001201e-1f);
  p = std::fma(p, r * r, r + 1.0f);
  std::int32_t tb, mb;
  std::memcpy(&tb, &t, 4);
  std::memcpy(&mb, &kMagic, 4);
  const std::int32_t bits = (tb - mb + 127) << 23;  // 2^n, n in [-126, 128)
  float scale;
  std::memcpy(&scale, &bits, 4);
  return p * scale;
}

/// Softmax of one row in place, the order PyTorch uses: max, exp(x − max), sum, scale. Sixteen partial sums: the
/// same result on any alignment and at any vector width.
inline void softmax_row(float* r, int n) {
  // the maximum does not depend on the order it is taken in (Eigen's vectorised reduction; g++ 12 misreads
  // the _mm512_undefined_ps() pass-through operand of _mm512_max_ps as uninitialised when n is a constant)
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#endif
  const float m = Eigen::Map<const Eigen::ArrayXf>(r, n).maxCoeff();
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC diagnostic pop
#endif
  for (int j = 0; j < n; ++j) r[j] = exp_f32(r[j] - m);
  float acc[16] = {};
  int j = 0;
  for (; j + 16 <= n; j += 16)
    for (int k = 0; k < 16; ++k) acc[k] += r[j + k];
  float sum = 0.0f;
  for (int k = 0; k < 16; ++k) sum += acc[k];
  for (; j < n; ++j) sum += r[j];
  const float inv = 1.0f / sum;
  for (int i = 0; i < n; ++i) r[i] *= inv;
}

}  // namespace afg::ref
