// Float math written so that the compiler vectorises it and every element gets the same result on the vector
// and the scalar path (explicit multiply-adds, no table, no branch): results never depend on where a buffer starts.
// The multiply-adds are fused where the target has the instruction (x86 FMA, every aarch64); elsewhere (x86-64-v2)
// they are a multiply and an add, since std::fma there is a libm call that leaves the loop scalar and ~40x slower.
//
//   exp(x) = 2^n · e^r,   n = round(x / ln 2),   r = x − n·ln 2 (two-part ln 2),   e^r by a degree-6 polynomial
//   (Cephes' expf coefficients), 2^n built from its exponent bits. Max error ~1.3 ulp on [-87.3, 88.7] (fused or not);
//   x below that range gives ~1e-38 (softmax uses only x <= 0), NaN stays NaN.
#pragma once

#include <cmath>
#include <cstdint>
#include <cstring>

#include <Eigen/Core>

namespace afg::ref {

/// a·b + c, fused when the target has the instruction.
inline float mul_add(float a, float b, float c) {
#if defined(__FMA__) || defined(__aarch64__)
  return std::fma(a, b, c);
#else
  return a * b + c;
#endif
}

inline float exp_f32(float x) {
  constexpr float kLog2e = 1.44269504088896341f, kLn2Hi = 0.693359375f, kLn2Lo = -2.12194440e-4f;
  constexpr float kMagic = 12582912.0f;  // 1.5 · 2^23: adding it rounds to an integer held in the low mantissa bits
  const float xc = x > 88.7f ? 88.7f : (x < -87.3f ? -87.3f : x);  // NaN passes through (comparisons false)
  const float t = mul_add(xc, kLog2e, kMagic);
  const float n = t - kMagic;
  float r = mul_add(n, -kLn2Hi, xc);
  r = mul_add(n, -kLn2Lo, r);
  float p = 1.9875691500e-4f;
  p = mul_add(p, r, 1.3981999507e-3f);
  p = mul_add(p, r, 8.3334519073e-3f);
  p = mul_add(p, r, 4.1665795894e-2f);
  p = mul_add(p, r, 1.6666665459e-1f);
  p = mul_add(p, r, 5.0000001201e-1f);
  p = mul_add(p, r * r, r + 1.0f);
  std::int32_t tb, mb;
  std::memcpy(&tb, &t, 4);
  std::memcpy(&mb, &kMagic, 4);
  const std::int32_t bits = (tb - mb + 127) << 23;  // 2^n, n in [-126, 128)
  float scale;
  std::memcpy(&scale, &bits, 4);
  return p * scale;
}

/// Mean and variance (1/n Σ (x − mean)²) of a row in double, eight partial sums folded as a tree for each: the
/// compilers vectorise it without reassociation flags (a single running double sum is a chain of dependent adds,
/// ~5x slower at n = 1024).
inline void row_moments(const float* x, int n, double& mean, double& var) {
  auto fold = [](const double* a) { return ((a[0] + a[1]) + (a[2] + a[3])) + ((a[4] + a[5]) + (a[6] + a[7])); };
  double s[8] = {}, q[8] = {};
  const int full = n - n % 8;
  for (int j = 0; j < full; j += 8)
    for (int k = 0; k < 8; ++k) s[k] += double(x[j + k]);
  double sum = fold(s);
  for (int j = full; j < n; ++j) sum += double(x[j]);
  mean = sum / n;
  for (int j = 0; j < full; j += 8)
    for (int k = 0; k < 8; ++k) {
      const double c = double(x[j + k]) - mean;
      q[k] += c * c;
    }
  double sq = fold(q);
  for (int j = full; j < n; ++j) sq += (double(x[j]) - mean) * (double(x[j]) - mean);
  var = sq / n;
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
