// IEEE binary16 and bfloat16 <-> binary32 conversions (round to nearest even), as torch's .to(float16) does.
//   round_to_half(x) = float(half(x)): the value the encoder's q/k hold after CUT3R's fp16 cast.
//   bfloat16 = the top 16 bits of a binary32, rounded to nearest even: (bits + 0x7fff + bit 16) >> 16 (a NaN stays a
//   quiet NaN), as torch's .to(bfloat16) and vcvtneps2bf16 do.
#pragma once

#include <cstddef>
#include <cstdint>
#include <cstring>

#if defined(__F16C__) && !defined(__CUDACC__)
#include <immintrin.h>
#define AFG_REF_F16C 1  // the x86 conversion instructions (vcvtps2ph / vcvtph2ps) are available
#else
#define AFG_REF_F16C 0
#endif

namespace afg::ref {

inline float half_bits_to_float(std::uint16_t h) {
  const std::uint32_t sign = static_cast<std::uint32_t>(h & 0x8000u) << 16;
  std::uint32_t exp = (h >> 10) & 0x1fu;
  std::uint32_t mant = h & 0x3ffu;
  std::uint32_t bits;
  if (exp == 0) {
    if (mant == 0) {
      bits = sign;
    } else {  // subnormal: normalise
      int e = -1;
      do {
        ++e;
        mant <<= 1;
      } while ((mant & 0x400u) == 0);
      mant &= 0x3ffu;
      bits = sign | (static_cast<std::uint32_t>(127 - 15 - e) << 23) | (mant << 13);
    }
  } else if (exp == 31) {
    bits = sign | 0x7f800000u | (mant << 13);
  } else {
    bits = sign | ((exp + 127 - 15) << 23) | (mant << 13);
  }
  float f;
  std::memcpy(&f, &bits, 4);
  return f;
}

inline std::uint16_t float_to_half_bits(float f) {
  std::uint32_t x;
  std::memcpy(&x, &f, 4);
  const std::uint16_t sign = static_cast<std::uint16_t>((x >> 16) & 0x8000u);
  const std::uint32_t absx = x & 0x7fffffffu;
  if (absx >= 0x7f800000u) {  // inf or nan
    return static_cast<std::uint16_t>(sign | 0x7c00u | (absx > 0x7f800000u ? 0x200u : 0u));
  }
  if (absx >= 0x477ff000u) return static_cast<std::uint16_t>(sign | 0x7c00u);  // rounds to >= 65520: overflow to inf
  const int exp = static_cast<int>(absx >> 23) - 127;
  if (exp < -14) {  // subnormal half (or zero)
    if (exp < -25) return sign;  // below half of the smallest subnormal: rounds to zero
    const std::uint32_t mant = (absx & 0x7fffffu) | 0x800000u;
    const int shift = -exp - 14 + 13;  // bits dropped
    std::uint32_t r = mant >> shift;
    const std::uint32_t rem = mant & ((1u << shift) - 1u);
    const std::uint32_t half = 1u << (shift - 1);
    if (rem > half || (rem == half && (r & 1u))) ++r;
    return static_cast<std::uint16_t>(sign | r);
  }
  std::uint32_t r = ((static_cast<std::uint32_t>(exp + 15)) << 10) | ((absx >> 13) & 0x3ffu);
  const std::uint32_t rem = absx & 0x1fffu;
  if (rem > 0x1000u || (rem == 0x1000u && (r & 1u))) ++r;  // carry may bump the exponent: still correct
  return static_cast<std::uint16_t>(sign | r);
}

/// float(half(f)) through the bit routines above.
inline float round_to_half_soft(float f) { return half_bits_to_float(float_to_half_bits(f)); }

/// float(half(f)), round to nearest even. With F16C one vcvtps2ph / vcvtph2ps pair (the encoder rounds every q/k
/// element twice per layer: the bit routines cost ~4% of a CUT3R-512 frame); the same IEEE conversion, checked
/// against round_to_half_soft on 2^24 inputs spread over every exponent (tests/reference/test_safetensors.cpp).
inline float round_to_half(float f) {
#if AFG_REF_F16C
  // the vector forms: Clang's _cvtss_sh is a macro with a compound literal (-Wpedantic: a C99 extension)
  return _mm_cvtss_f32(_mm_cvtph_ps(_mm_cvtps_ph(_mm_set_ss(f), _MM_FROUND_TO_NEAREST_INT)));
#else
  return round_to_half_soft(f);
#endif
}

/// x[i] = round_to_half(x[i]), i < n: eight at a time with F16C (the same conversion, vectorised), the rest one by one.
inline void round_to_half(float* x, int n) {
  int i = 0;
#if AFG_REF_F16C
  for (; i + 8 <= n; i += 8)
    _mm256_storeu_ps(x + i, _mm256_cvtph_ps(_mm256_cvtps_ph(_mm256_loadu_ps(x + i), _MM_FROUND_TO_NEAREST_INT)));
#endif
  for (; i < n; ++i) x[i] = round_to_half(x[i]);
}

inline float bf16_bits_to_float(std::uint16_t h) {
  const std::uint32_t bits = static_cast<std::uint32_t>(h) << 16;
  float f;
  std::memcpy(&f, &bits, 4);
  return f;
}

inline std::uint16_t float_to_bf16_bits(float f) {
  std::uint32_t x;
  std::memcpy(&x, &f, 4);
  if ((x & 0x7fffffffu) > 0x7f800000u) return static_cast<std::uint16_t>((x >> 16) | 0x40u);  // NaN: quiet
  return static_cast<std::uint16_t>((x + 0x7fffu + ((x >> 16) & 1u)) >> 16);
}

/// y[i] = bf16(x[i]), i < n (the compiler vectorises the loop).
inline void floats_to_bf16(const float* x, std::size_t n, std::uint16_t* y) {
  for (std::size_t i = 0; i < n; ++i) y[i] = float_to_bf16_bits(x[i]);
}

}  // namespace afg::ref
