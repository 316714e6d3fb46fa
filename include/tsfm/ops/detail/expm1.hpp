// expm1(v) for v <= 0, the negative branch of elu, in straight-line arithmetic that the compiler
// vectorises (the libm call it replaces runs one value at a time, and was 3 % of a DispResNet
// training step). Double keeps std::expm1.
//
// Float: v = n·ln2 + r with n = round(v / ln2), |r| <= ln2 / 2, then
//   expm1(v) = 2ⁿ (1 + expm1(r)) - 1 = 2ⁿ·expm1(r) + (2ⁿ - 1),
// where 2ⁿ - 1 is exact in float for n >= -24 and expm1(r) is its Taylor series to r⁸ (the first
// term left out is below 2e-9 relative). For n = 0 this is expm1(r) itself, so values near 0 keep
// their relative precision. v is clamped to -87, where expm1 is -1 in float, so that 2ⁿ stays
// normal. Measured against the double expm1 over [-100, 0]: at most 2 ulp (test_elementwise).
#pragma once
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>

namespace tsfm::detail {

inline float expm1_nonpositive(float v) {
  v = std::max(v, -87.0f);
  // round(v·log2 e) by the 1.5·2²³ shift: t holds n in its low mantissa bits.
  const float shift = 12582912.0f;
  const float t = v * 1.44269504088896341f + shift;
  const float n = t - shift;
  std::int32_t bits;
  std::memcpy(&bits, &t, sizeof bits);
  const std::int32_t ni = bits - 0x4B400000;  // n as an integer
  // r = v - n·ln2 with ln2 split in two (Cody and Waite), the high part exact in n·ln2_hi.
  float r = std::fma(-n, 0.693145751953125f, v);
  r = std::fma(-n, 1.428606765330187e-6f, r);
  float p = 1.0f / 40320;
  p = std::fma(p, r, 1.0f / 5040);
  p = std::fma(p, r, 1.0f / 720);
  p = std::fma(p, r, 1.0f / 120);
  p = std::fma(p, r, 1.0f / 24);
  p = std::fma(p, r, 1.0f / 6);
  p = std::fma(p, r, 0.5f);
  const float q = std::fma(p * r, r, r);  // expm1(r)
  // Unsigned: for a NaN input ni is garbage, and a signed shift of it would be undefined (the
  // result is NaN either way, through q).
  const std::uint32_t sbits = static_cast<std::uint32_t>(ni + 127) << 23;
  float s;  // 2ⁿ
  std::memcpy(&s, &sbits, sizeof s);
  return std::fma(s, q, s - 1.0f);
}

inline double expm1_nonpositive(double v) { return std::expm1(v); }

// elu(v) = v for v > 0, alpha·expm1(v) otherwise.
template <class T>
inline T elu_value(T v, T alpha) {
  const T e = alpha * expm1_nonpositive(std::min(v, T(0)));
  return v > 0 ? v : e;
}

}  // namespace tsfm::detail
