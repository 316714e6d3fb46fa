// The thermal image representations of the paper's ablation, from raw counts to [0, 1]:
//   Whole       N_whole  raw / 2^14
//   MinMax      N_MM     per-image min-max (what 8-bit thermal cameras output)
//   WideClip    N_WC     clipped to [raw(0 °C), raw(60 °C)], scaled to [0, 1]
//   NarrowClip  N_NC     clipped to [raw(τmin), raw(τmax)], scaled to [0, 1]; one channel
//   ClipColour  N_CC     N_NC through matplotlib's jet; three channels
// τ is 10-40 °C indoors and 0-30 °C outdoors (core/scene.hpp). The network input is the N_NC
// image and the thermal loss image the N_CC one, each then normalised as (x - 0.45) / 0.225
// (the input, optionally, per image instead: InputNorm).
#pragma once
#include <algorithm>
#include <cmath>
#include <string>

#include "../core/error.hpp"
#include "../core/parallel.hpp"
#include "../core/scene.hpp"
#include "../core/tensor.hpp"
#include "colormap.hpp"
#include "radiometry.hpp"

namespace tsfm::thermal {

enum class Representation { Whole, MinMax, WideClip, NarrowClip, ClipColour };

inline const char* representation_name(Representation r) {
  switch (r) {
    case Representation::Whole: return "N_whole";
    case Representation::MinMax: return "N_MM";
    case Representation::WideClip: return "N_WC";
    case Representation::NarrowClip: return "N_NC";
    case Representation::ClipColour: return "N_CC";
  }
  return "?";
}

inline int representation_channels(Representation r) {
  return r == Representation::ClipColour ? 3 : 1;
}

// The clipping range τ in °C; a scene type's by default (core/scene.hpp).
struct ThermalRange {
  double min_c = scene_defaults(Scene::Indoor).t_min, max_c = scene_defaults(Scene::Indoor).t_max;
  static ThermalRange of(Scene s) { return {scene_defaults(s).t_min, scene_defaults(s).t_max}; }
  static ThermalRange indoor() { return of(Scene::Indoor); }
  static ThermalRange outdoor() { return of(Scene::Outdoor); }
  static ThermalRange wide() { return {0, 60}; }
};

inline constexpr float kNormMean = 0.45f, kNormStd = 0.225f;

// x <- (x - 0.45) / 0.225 over n values.
inline void normalise(float* x, Index n) {
  for (Index i = 0; i < n; ++i) x[i] = (x[i] - kNormMean) / kNormStd;
}

// How the thermal network input is normalised after its representation:
//   Fixed  (x - 0.45) / 0.225, the reference's
//   Image  each image to mean 0 and standard deviation 1 over its pixels (at least kMinImageStd
//          of the [0, 1] scale, so that a flat image gives zeros). An offset and a gain of the
//          whole image leave it unchanged: a scene seen at another ambient temperature (a street
//          by day, then by night) gives the network the same input, where clipping spares it.
enum class InputNorm { Fixed, Image };

inline const char* input_norm_name(InputNorm n) {
  return n == InputNorm::Image ? "image" : "fixed";
}

// "fixed" or "image"; an error names `who` (the flag or field).
inline InputNorm parse_input_norm(const std::string& s, const std::string& who) {
  if (s == "fixed") return InputNorm::Fixed;
  if (s == "image") return InputNorm::Image;
  throw Error(who + ": expected fixed or image, got '" + s + "'");
}

inline constexpr double kMinImageStd = 0.01;

// x <- (x - mean) / max(std, kMinImageStd) over n values, the sums in double in index order.
inline void standardise(float* x, Index n) {
  if (n <= 0) return;
  double sum = 0;
  for (Index i = 0; i < n; ++i) sum += x[i];
  const double mean = sum / static_cast<double>(n);
  double ss = 0;
  for (Index i = 0; i < n; ++i) ss += (x[i] - mean) * (x[i] - mean);
  const double inv = 1.0 / std::max(std::sqrt(ss / static_cast<double>(n)), kMinImageStd);
  for (Index i = 0; i < n; ++i) x[i] = static_cast<float>((x[i] - mean) * inv);
}

// Normalises one image of n values as `norm` says.
inline void normalise_input(float* x, Index n, InputNorm norm) {
  if (norm == InputNorm::Image) return standardise(x, n);
  normalise(x, n);
}

namespace detail {
// Clips raw counts to [lo, hi] and scales them to [0, 1].
inline void clip_scale(const float* raw, Index n, double lo, double hi, float* out) {
  const double s = hi > lo ? 1.0 / (hi - lo) : 0.0;
  for (Index i = 0; i < n; ++i)
    out[i] = static_cast<float>((std::clamp(static_cast<double>(raw[i]), lo, hi) - lo) * s);
}
}  // namespace detail

// One image of n raw counts to the representation's planes: out holds
// representation_channels(rep) planes of n values.
inline void thermal_representation(const float* raw, Index n, Representation rep,
                                   const ThermalRange& range, const Camera& camera, float* out) {
  check(range.max_c > range.min_c, "thermal_representation: range must have min < max, got [",
        range.min_c, ", ", range.max_c, "] °C");
  switch (rep) {
    case Representation::Whole:
      for (Index i = 0; i < n; ++i) out[i] = raw[i] / 16384.0f;
      return;
    case Representation::MinMax: {
      if (n == 0) return;
      const auto [lo, hi] = std::minmax_element(raw, raw + n);
      detail::clip_scale(raw, n, *lo, *hi, out);
      return;
    }
    case Representation::WideClip:
      detail::clip_scale(raw, n, camera.raw(ThermalRange::wide().min_c),
                         camera.raw(ThermalRange::wide().max_c), out);
      return;
    case Representation::NarrowClip:
      detail::clip_scale(raw, n, camera.raw(range.min_c), camera.raw(range.max_c), out);
      return;
    case Representation::ClipColour:
      // The clipped image goes into the last plane, then is colourised over all three.
      detail::clip_scale(raw, n, camera.raw(range.min_c), camera.raw(range.max_c), out + 2 * n);
      for (Index i = 0; i < n; ++i) {
        const int k = colormap_index(out[2 * n + i]);
        for (int c = 2; c >= 0; --c)  // plane 2 is read above before it is overwritten
          out[c * n + i] = k < 0 ? 0.0f : static_cast<float>(color_table(Colormap::Jet)[k][c]);
      }
      return;
  }
}

// raw (N, 1, H, W) counts -> (N, C, H, W) in [0, 1], C = representation_channels(rep).
inline Tensor<float> thermal_representation(const Tensor<float>& raw, Representation rep,
                                            const ThermalRange& range = ThermalRange::indoor(),
                                            const Camera& camera = {}) {
  check_rank4(raw, "thermal_representation", "raw");
  check(raw.c() == 1, "thermal_representation: raw must have 1 channel, got ", raw.shape().str());
  const int C = representation_channels(rep);
  Tensor<float> out({raw.n(), C, raw.h(), raw.w()});
  const Index hw = raw.h() * raw.w();
  parallel_for(
      raw.n(),
      [&](Index n) {
        thermal_representation(raw.data() + n * hw, hw, rep, range, camera,
                               out.data() + n * C * hw);
      },
      raw.numel() * 8);
  return out;
}

}  // namespace tsfm::thermal
