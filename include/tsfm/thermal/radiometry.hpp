// Radiometry: a thermal camera's raw counts and temperature in °C, through the Planck model
//   raw = R / (exp(B / (°C + 273.15)) - F) + O,     °C = B / ln(R / (raw - O) + F) - 273.15.
// The constants belong to one camera (and its calibration), so they are settable; the default is
// the FLIR A65 of the ViViD dataset. Raw counts are 14-bit values stored in 16-bit PNGs.
#pragma once
#include <cmath>

#include "../core/error.hpp"
#include "../core/tensor.hpp"

namespace tsfm::thermal {

inline constexpr double kKelvin = 273.15;
inline constexpr double kRawMax = 16383;  // 14-bit counts

struct Planck {
  double R = 380747, B = 1428, F = 1, O = -88.539;

  static Planck flir_a65() { return {}; }

  double raw(double celsius) const { return R / (std::exp(B / (celsius + kKelvin)) - F) + O; }
  // Counts at or below O have no temperature; they are taken as O + 1e-6 (very cold).
  double celsius(double raw) const {
    const double r = std::max(raw - O, 1e-6);
    return B / std::log(R / r + F) - kKelvin;
  }
  // d raw / d °C at that temperature: converts a temperature noise (NETD) to counts.
  double counts_per_kelvin(double celsius) const {
    const double T = celsius + kKelvin, e = std::exp(B / T);
    return R * B * e / (T * T * (e - F) * (e - F));
  }
};

// Element-wise conversions of any tensor.
template <class T>
Tensor<T> raw_from_celsius(const Tensor<T>& celsius, const Planck& p = {}) {
  Tensor<T> out(celsius.shape());
  for (Index i = 0; i < out.numel(); ++i) out[i] = static_cast<T>(p.raw(celsius[i]));
  return out;
}
template <class T>
Tensor<T> celsius_from_raw(const Tensor<T>& raw, const Planck& p = {}) {
  Tensor<T> out(raw.shape());
  for (Index i = 0; i < out.numel(); ++i) out[i] = static_cast<T>(p.celsius(raw[i]));
  return out;
}

}  // namespace tsfm::thermal
