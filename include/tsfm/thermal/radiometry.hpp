// Radiometry: a thermal camera's raw counts and temperature in °C, through the Planck model
//   raw = R / (exp(B / (°C + 273.15)) - F) + O,     °C = B / ln(R / (raw - O) + F) - 273.15.
// The constants belong to one camera (and its calibration), so they are settable; the default is
// the FLIR A65 of the ViViD dataset. Raw counts are 14-bit values stored in 16-bit PNGs.
#pragma once
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <string>
#include <vector>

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

// A thermal camera's output, what its counts mean (tsfm's --camera; docs/cameras.md):
//   a65             Planck counts with the FLIR A65's constants: ViViD's, and MS2's A65C (the
//                   default)
//   planck:R,B,F,O  Planck counts with other constants (a radiometric camera's calibration)
//   tlinear:S       linear radiometric output, kelvin = counts · S: FLIR Boson and Lepton in
//                   TLinear mode (S = 0.01, or 0.1 in their low-resolution mode)
//   agc8            8-bit automatic gain control: no radiometry. A frame's values are stretched
//                   between its 1st and 99th percentiles in place of the clipped image, so the
//                   consistency of temperatures between frames holds only approximately.
// For agc8, raw() and celsius() are those of the Planck model behind the gain (the synthetic
// world renders through it before it applies the gain).
struct Camera {
  enum class Kind { Planck, TLinear, Agc8 };
  Kind kind = Kind::Planck;
  Planck planck;
  double kelvin_per_count = 0.01;  // TLinear

  Camera() = default;
  Camera(const Planck& p) : planck(p) {}  // NOLINT: a Planck camera converts implicitly

  static Camera a65() { return {}; }
  static Camera tlinear(double s) {
    Camera c;
    c.kind = Kind::TLinear;
    c.kelvin_per_count = s;
    return c;
  }
  static Camera agc8() {
    Camera c;
    c.kind = Kind::Agc8;
    return c;
  }

  bool radiometric() const { return kind != Kind::Agc8; }
  int bits() const { return kind == Kind::Agc8 ? 8 : 16; }
  // The largest count the camera gives: 14 bits for the A65, 16 for TLinear, 8 for agc8.
  double max_count() const {
    return kind == Kind::TLinear ? 65535 : kind == Kind::Agc8 ? 255 : kRawMax;
  }
  double raw(double celsius) const {
    return kind == Kind::TLinear ? (celsius + kKelvin) / kelvin_per_count : planck.raw(celsius);
  }
  double celsius(double raw) const {
    return kind == Kind::TLinear ? raw * kelvin_per_count - kKelvin : planck.celsius(raw);
  }
  double counts_per_kelvin(double celsius) const {
    return kind == Kind::TLinear ? 1 / kelvin_per_count : planck.counts_per_kelvin(celsius);
  }
};

// The stretch of an agc8 frame, its own gain: the 1st and 99th percentiles (nearest rank) of its
// n > 0 values, lo onto 0 and hi onto full scale; hi = lo + 1 where the frame is flat.
struct AgcStretch {
  double lo = 0, hi = 1;
};
template <class T>
AgcStretch agc_stretch(const T* values, std::size_t n) {
  std::vector<T> v(values, values + n);
  const auto at = [&](double q) {
    const auto k = static_cast<std::ptrdiff_t>(q * static_cast<double>(n - 1) + 0.5);
    std::nth_element(v.begin(), v.begin() + k, v.end());
    return static_cast<double>(v[static_cast<std::size_t>(k)]);
  };
  AgcStretch s;
  s.lo = at(0.01);
  s.hi = at(0.99);
  if (s.hi <= s.lo) s.hi = s.lo + 1;
  return s;
}

// "a65", "planck:R,B,F,O", "tlinear:S" or "agc8" (spelled as parse_camera reads it).
inline std::string camera_spec(const Camera& c) {
  char b[160];
  switch (c.kind) {
    case Camera::Kind::TLinear:
      std::snprintf(b, sizeof b, "tlinear:%.17g", c.kelvin_per_count);
      break;
    case Camera::Kind::Agc8: return "agc8";
    case Camera::Kind::Planck: {
      const Planck d;
      if (c.planck.R == d.R && c.planck.B == d.B && c.planck.F == d.F && c.planck.O == d.O)
        return "a65";
      std::snprintf(b, sizeof b, "planck:%.17g,%.17g,%.17g,%.17g", c.planck.R, c.planck.B,
                    c.planck.F, c.planck.O);
      break;
    }
  }
  return b;
}

// What a user of this camera should know before training on it, or nullptr.
inline const char* camera_warning(const Camera& c) {
  return c.kind == Camera::Kind::Agc8
             ? "--camera agc8: 8-bit automatic-gain frames carry no radiometry; each frame is "
               "stretched by its own gain, so the temperature consistency between frames that the "
               "method relies on holds only approximately"
             : nullptr;
}

// A camera from its spec; an error names the spec and the forms it may take.
inline Camera parse_camera(const std::string& spec) {
  const auto fail = [&](const std::string& why) {
    return Error("camera '" + spec + "': " + why +
                 " (expected a65, planck:R,B,F,O, tlinear:0.01, tlinear:0.1 or agc8)");
  };
  const auto numbers = [&](const std::string& text, std::size_t want) {
    std::vector<double> v;
    std::size_t pos = 0;
    while (pos <= text.size()) {
      std::size_t end = text.find(',', pos);
      if (end == std::string::npos) end = text.size();
      const std::string tok = text.substr(pos, end - pos);
      char* stop = nullptr;
      const double x = std::strtod(tok.c_str(), &stop);
      if (tok.empty() || stop != tok.c_str() + tok.size() || !std::isfinite(x))
        throw fail("'" + tok + "' is not a number");
      v.push_back(x);
      pos = end + 1;
    }
    if (v.size() != want)
      throw fail(std::to_string(want) + " numbers expected, found " + std::to_string(v.size()));
    return v;
  };
  if (spec == "a65") return Camera::a65();
  if (spec == "agc8") return Camera::agc8();
  if (spec.rfind("planck:", 0) == 0) {
    const std::vector<double> v = numbers(spec.substr(7), 4);
    if (!(v[0] > 0 && v[1] > 0)) throw fail("R and B must be positive");
    return Camera(Planck{v[0], v[1], v[2], v[3]});
  }
  if (spec.rfind("tlinear:", 0) == 0) {
    const double s = numbers(spec.substr(8), 1)[0];
    if (!(s > 0 && s <= 1)) throw fail("the scale must be in (0, 1] kelvin a count");
    return Camera::tlinear(s);
  }
  throw fail("not a camera");
}

// Element-wise conversions of any tensor.
template <class T>
Tensor<T> raw_from_celsius(const Tensor<T>& celsius, const Camera& p = {}) {
  Tensor<T> out(celsius.shape());
  for (Index i = 0; i < out.numel(); ++i) out[i] = static_cast<T>(p.raw(celsius[i]));
  return out;
}
template <class T>
Tensor<T> celsius_from_raw(const Tensor<T>& raw, const Camera& p = {}) {
  Tensor<T> out(raw.shape());
  for (Index i = 0; i < out.numel(); ++i) out[i] = static_cast<T>(p.celsius(raw[i]));
  return out;
}

}  // namespace tsfm::thermal
