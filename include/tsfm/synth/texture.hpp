// The synthetic world's surfaces and light: procedural visible textures and temperature fields,
// and the lighting of each condition. Textures are band-limited to the pixel footprint (octaves
// and edges finer than about two pixels fade to their mean), which keeps the high-frequency
// visible texture free of aliasing.
#pragma once
#include <Eigen/Core>
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <vector>

#include "raycast.hpp"
#include "scene.hpp"

namespace tsfm::synth {

enum class Lighting { WellLit, Varying, Dark, Day, Night };

inline const char* lighting_name(Lighting l) {
  switch (l) {
    case Lighting::WellLit: return "welllit";
    case Lighting::Varying: return "varying";
    case Lighting::Dark: return "dark";
    case Lighting::Day: return "day";
    case Lighting::Night: return "night";
  }
  return "?";
}

// The visible camera and the light at one instant.
struct LightState {
  std::vector<double> lamp;    // per scene lamp: power scale (0 = off)
  double indirect = 0;         // uniform fill light
  double sun = 0, sky = 0;     // outdoor day
  double emission = 1;         // scale of lamps' and screens' own light
  double window_emission = 0;  // lit windows at night
  double sky_radiance = 0;     // what the camera sees of the sky
  double exposure = 1;
  double full_well = 2000, read_noise = 2;  // electrons at white, electrons
};

namespace detail {
inline std::uint32_t hash2(std::int32_t x, std::int32_t y, std::uint32_t s) {
  std::uint32_t h = s * 0x9E3779B1u ^ static_cast<std::uint32_t>(x) * 0x85EBCA77u ^
                    static_cast<std::uint32_t>(y) * 0xC2B2AE3Du;
  h ^= h >> 15;
  h *= 0x2C1B3C6Du;
  h ^= h >> 12;
  h *= 0x297A2D39u;
  h ^= h >> 15;
  return h;
}
inline double hash01(std::int32_t x, std::int32_t y, std::uint32_t s) {
  return (hash2(x, y, s) >> 8) * (1.0 / 16777216.0);
}
inline double smoothstep(double e0, double e1, double x) {
  const double t = std::clamp((x - e0) / (e1 - e0), 0.0, 1.0);
  return t * t * (3 - 2 * t);
}
inline double fract(double x) { return x - std::floor(x); }
// 1 where a feature of frequency f (per metre) is coarser than ~4 pixels of footprint w (m),
// 0 where finer than ~1.3 pixels.
inline double fade(double f, double w) { return std::clamp(1.5 - 2.0 * f * w, 0.0, 1.0); }

// Value noise in [-1, 1] with quintic interpolation (C2, so temperature fields are smooth).
inline double vnoise(double x, double y, std::uint32_t s) {
  const double fx = std::floor(x), fy = std::floor(y);
  const auto ix = static_cast<std::int32_t>(fx), iy = static_cast<std::int32_t>(fy);
  const double tx = x - fx, ty = y - fy;
  const double ux = tx * tx * tx * (tx * (tx * 6 - 15) + 10);
  const double uy = ty * ty * ty * (ty * (ty * 6 - 15) + 10);
  const double a = hash01(ix, iy, s), b = hash01(ix + 1, iy, s), c = hash01(ix, iy + 1, s),
               d = hash01(ix + 1, iy + 1, s);
  return 2 * (a + (b - a) * ux + (c - a) * uy + (a - b - c + d) * ux * uy) - 1;
}

// Octaves from frequency f0 (per metre) upward, each faded by the footprint w (m).
inline double fbm(double x, double y, std::uint32_t s, int octaves, double f0, double w) {
  double sum = 0, amp = 1, norm = 0, f = f0;
  for (int o = 0; o < octaves; ++o) {
    const double k = fade(f, w);
    if (k > 0) sum += amp * k * vnoise(x * f, y * f, s + 1013u * static_cast<std::uint32_t>(o));
    norm += amp;
    amp *= 0.55;
    f *= 2.03;
  }
  return sum / norm;
}

// Grid lines of relative width g in cells of size 1/f: 1 on a line, 0 inside a cell; fades to
// the lines' coverage (2g) when cells shrink below a few pixels.
inline double grid_line(double a, double b, double f, double g, double w) {
  const double fw = std::max(w * f, 1e-4), k = fade(f, w);
  const double ea = std::min(fract(a * f), 1 - fract(a * f)),
               eb = b == 0 ? 1 : std::min(fract(b * f), 1 - fract(b * f));
  const double line = 1 - smoothstep(g - fw, g + fw, std::min(ea, eb));
  return k * line + (1 - k) * std::min(1.0, 2 * g * (b == 0 ? 1 : 2));
}

inline Vec3 mix(const Vec3& a, const Vec3& b, double t) { return a + (b - a) * t; }

struct Surface {
  Vec3 albedo, emission;
};

// Visible appearance of material m at hit h; w is the pixel footprint in metres.
inline Surface surface(const Material& m, const Hit& h, double w, const LightState& L) {
  const double u = h.u, v = h.v, s = m.scale;
  const std::uint32_t sd = m.seed;
  Surface out{m.color_a, Vec3::Zero()};
  switch (m.pattern) {
    case Pattern::Plaster: {
      const double stain = fbm(u, v, sd, 2, 0.8, w), rough = fbm(u, v, sd + 1, 4, 9, w),
                   fine = fbm(u, v, sd + 2, 2, 70, w);
      Vec3 c = mix(m.color_a, m.color_b, smoothstep(-0.1, 0.5, stain)) *
               (1 + 0.22 * rough + 0.15 * fine);
      // Posters and prints here and there: colourful, detailed rectangles.
      const double pu = u / 1.4, pv = (v - 0.9) / 1.1;
      const auto cu = static_cast<std::int32_t>(std::floor(pu)),
                 cv = static_cast<std::int32_t>(std::floor(pv));
      if (cv == 0 && hash01(cu, cv, sd + 7) < 0.35) {
        const double fu = fract(pu), fv = fract(pv),
                     edge = std::min({fu - 0.2, 0.8 - fu, fv - 0.15, 0.85 - fv});
        const double in = smoothstep(-w, w, edge * 1.4) * fade(0.7, w);
        const Vec3 art(0.5 + 0.45 * fbm(u, v, sd + 11, 4, 3, w),
                       0.45 + 0.45 * fbm(u, v, sd + 12, 4, 4, w),
                       0.4 + 0.45 * fbm(u, v, sd + 13, 4, 5, w));
        c = mix(c, art.cwiseMax(0.02), in);
      }
      out.albedo = c;
      break;
    }
    case Pattern::Tiles:
    case Pattern::Paving:
    case Pattern::CeilingPanels: {
      const auto iu = static_cast<std::int32_t>(std::floor(u * s)),
                 iv = static_cast<std::int32_t>(std::floor(v * s));
      const double k = fade(s, w);  // per-tile tone, its mean where tiles get too small
      const double tone = k * hash01(iu, iv, sd) + (1 - k) * 0.5;
      Vec3 c = mix(m.color_a, m.color_b * 1.3, 0.7 * tone);
      const double speck = fbm(u, v, sd + 3, 3, m.pattern == Pattern::CeilingPanels ? 45 : 25, w);
      c *= 1 + 0.25 * speck;
      const double g = m.pattern == Pattern::CeilingPanels ? 0.03 : 0.025;
      out.albedo = mix(c, m.color_b * (m.pattern == Pattern::CeilingPanels ? 1.2 : 0.45),
                       grid_line(u, v, s, g, w));
      break;
    }
    case Pattern::Wood: {
      const double warp = fbm(u, v, sd, 2, 0.9, w);
      const double ring = 0.5 + 0.5 * std::sin(6.2832 * (v * s + 2.0 * warp)) * fade(2 * s, w);
      const double grain = vnoise(u * 3, v * 90, sd + 5) * fade(90, w);
      const double plank = grid_line(u, 0, 1.0 / 0.18, 0.02, w);
      out.albedo = mix(m.color_a, m.color_b, 0.6 * ring) *
                   (1 + 0.25 * grain + 0.1 * fbm(u, v, sd + 6, 3, 20, w));
      out.albedo = mix(out.albedo, m.color_b * 0.5, 0.6 * plank);
      break;
    }
    case Pattern::Cardboard: {
      Vec3 c = m.color_a * (1 + 0.12 * fbm(u, v, sd, 3, 6, w) + 0.1 * fbm(u, v, sd + 1, 2, 60, w));
      const double tape = smoothstep(-w, w, 0.06 - std::abs(fract(v * s) - 0.5) / s) * fade(s, w);
      c = mix(c, m.color_b, tape);
      const auto mu = static_cast<std::int32_t>(std::floor(u * 12)),
                 mv = static_cast<std::int32_t>(std::floor(v * 30));
      if (hash01(mu, mv, sd + 9) > 0.88) c *= 1 - 0.6 * fade(30, w);  // printed marks
      out.albedo = c;
      break;
    }
    case Pattern::Fabric: {
      const double weave = std::sin(6.2832 * u * s) * std::sin(6.2832 * v * s) * fade(s, w);
      const double stripe = smoothstep(-w * 5, w * 5, std::sin(6.2832 * v * 5) * 0.2) * fade(5, w);
      out.albedo = mix(m.color_a, m.color_b, 0.6 * stripe) *
                   (1 + 0.15 * weave + 0.25 * fbm(u, v, sd, 3, 2.5, w));
      break;
    }
    case Pattern::Metal:
    case Pattern::CarPaint: {
      const double brushed = vnoise(u * 4, v * 120, sd) * fade(120, w);
      Vec3 c = mix(m.color_a, m.color_b, 0.5 + 0.5 * fbm(u, v, sd + 1, 3, 2, w)) *
               (1 + (m.pattern == Pattern::Metal ? 0.18 : 0.05) * brushed +
                0.08 * fbm(u, v, sd + 2, 2, 40, w));
      if (m.pattern == Pattern::Metal) c = mix(c, m.color_b * 0.5, grid_line(u, 0, s / 4, 0.02, w));
      out.albedo = c;
      break;
    }
    case Pattern::Bricks: {
      const double row = v * s, col = u * s * 0.35 + 0.5 * std::floor(row);
      const auto iu = static_cast<std::int32_t>(std::floor(col)),
                 iv = static_cast<std::int32_t>(std::floor(row));
      Vec3 c =
          m.color_a * (0.75 + 0.5 * hash01(iu, iv, sd)) * (1 + 0.15 * fbm(u, v, sd + 1, 3, 30, w));
      const double fw = w * s, k = fade(s, w);
      const double e = std::min(
          {fract(row), 1 - fract(row), (fract(col)) * 0.35 * 2.8, (1 - fract(col)) * 0.35 * 2.8});
      const double mortar = k * (1 - smoothstep(0.08 - fw, 0.08 + fw, e)) + (1 - k) * 0.25;
      out.albedo = mix(c, m.color_b, mortar);
      break;
    }
    case Pattern::Facade: {
      const double F = s, bay = 3.0;
      const double cu = u / bay, cv = (v - 0.4) / F;
      const auto iu = static_cast<std::int32_t>(std::floor(cu)),
                 iv = static_cast<std::int32_t>(std::floor(cv));
      const double fu = fract(cu), fv = fract(cv);
      Vec3 wall =
          m.color_a * (1 + 0.18 * fbm(u, v, sd, 3, 1.5, w) + 0.14 * fbm(u, v, sd + 1, 3, 20, w));
      wall = mix(wall, wall * 0.8, grid_line(0, v, 1.0 / F, 0.03, w));  // floor bands
      const double edge =
          std::min({(fu - 0.2) * bay, (0.8 - fu) * bay, (fv - 0.3) * F, (0.88 - fv) * F});
      const double k = fade(1.0 / bay, w);
      const double win = k * smoothstep(-w, w, edge) + (1 - k) * 0.35;
      const double frame = k * (smoothstep(-w, w, edge + 0.08) - smoothstep(-w, w, edge));
      const Vec3 glass = m.color_b * (1 + 0.5 * fbm(u, v, sd + 2, 2, 0.6, w));
      out.albedo = mix(mix(wall, glass, win), Vec3(0.75, 0.75, 0.72), frame * 0.8);
      if (L.window_emission > 0 && iv >= 0 && hash01(iu, iv, sd + 5) > 0.68)
        out.emission = Vec3(1.0, 0.78, 0.45) * (L.window_emission * m.emission * win *
                                                (0.4 + 0.6 * hash01(iu, iv, sd + 6)));
      break;
    }
    case Pattern::Asphalt: {
      Vec3 c =
          m.color_a * (1 + 0.35 * fbm(u, v, sd, 3, 18, w) + 0.25 * fbm(u, v, sd + 1, 2, 0.5, w));
      const double half = m.scale;  // the road's half width
      const double centre =
          smoothstep(-w, w, 0.07 - std::abs(u)) * smoothstep(-w, w, fract(v / 6.0) < 0.5 ? 1 : -1);
      const double edge = smoothstep(-w, w, 0.07 - std::abs(std::abs(u) - (half - 0.3)));
      out.albedo =
          mix(c, m.color_b * (0.8 + 0.2 * fbm(u, v, sd + 2, 2, 10, w)), std::max(centre, edge));
      break;
    }
    case Pattern::Glass:
      out.albedo =
          m.color_b * (1 + 0.6 * fbm(u, v, sd, 2, 0.8, w)) +
          Vec3::Constant(0.04 * fade(4, w) * std::max(0.0, std::sin(6.2832 * (u + v) * 1.3)));
      break;
    case Pattern::Lamp:
      out.albedo = m.color_a;
      out.emission = Vec3(1.0, 0.95, 0.85) *
                     (m.emission * L.emission * (0.85 + 0.15 * grid_line(u, v, s, 0.05, w)));
      break;
    case Pattern::Screen: {
      const Vec3 content(0.5 + 0.5 * fbm(u, v, sd, 4, 8, w), 0.5 + 0.5 * fbm(u, v, sd + 1, 4, 6, w),
                         0.7 + 0.3 * fbm(u, v, sd + 2, 4, 5, w));
      const double lines = 0.5 + 0.5 * std::sin(6.2832 * v * 60) * fade(60, w);
      out.albedo = m.color_a;
      out.emission = content.cwiseMax(0.0) * (m.emission * (0.7 + 0.3 * lines) * L.emission);
      break;
    }
  }
  out.albedo = out.albedo.cwiseMax(0.005).cwiseMin(0.95);
  return out;
}

// Temperature in °C of material m at hit h (smooth fields; hot objects).
inline double temperature(const Scene& sc, const Material& m, const Hit& h) {
  const double f = 1.0 / m.wavelength;
  double t = sc.ambient_c + m.temp_offset +
             m.temp_amp * (vnoise(h.u * f, h.v * f, m.seed + 101) +
                           0.4 * vnoise(h.u * 2.3 * f, h.v * 2.3 * f, m.seed + 102));
  if (sc.thermal_detail > 0)
    t += sc.thermal_detail * (0.7 * vnoise(h.u / 0.5, h.v / 0.5, m.seed + 104) +
                              0.3 * vnoise(h.u / 0.2, h.v / 0.2, m.seed + 105));
  if (!sc.outdoor)
    t += 0.35 * (-h.p.y() - 1.5);  // warm air rises
  else
    t += sc.sun_heating * std::max(0.0, h.n.dot(sc.sun_dir));  // sun-warmed faces
  if (m.hot_c > 0) {
    const double hot = m.hot_c + 0.8 * vnoise(h.u * 3, h.v * 3, m.seed + 103);
    if (m.hot_axis < 0) return hot;
    const double x = h.p(m.hot_axis);
    const double r = std::clamp((x - m.hot_from) / (m.hot_to - m.hot_from), 0.0, 1.0);
    t += r * r * (3 - 2 * r) * (hot - t);
  }
  return t;
}
}  // namespace detail

// The light of `mode` at frame `frame` (only Varying changes with time).
inline LightState light_state(const Scene& sc, Lighting mode, int frame) {
  LightState L;
  L.lamp.assign(sc.lamps.size(), 0.0);
  switch (mode) {
    case Lighting::WellLit:
      std::fill(L.lamp.begin(), L.lamp.end(), 1.0);
      L.indirect = 0.18;
      L.exposure = 1.3;
      L.full_well = 10000, L.read_noise = 3;
      break;
    case Lighting::Varying: {
      double mean = 0;
      for (std::size_t i = 0; i < L.lamp.size(); ++i) {
        const double slow = 0.5 + 0.5 * std::sin(6.2832 * frame / 160.0 + sc.lamps[i].phase);
        const bool off = detail::hash01(static_cast<std::int32_t>(i), frame / 37, 77) < 0.25;
        L.lamp[i] = off ? 0.0 : 0.15 + 0.85 * slow;
        mean += L.lamp[i];
      }
      mean /= std::max<std::size_t>(1, L.lamp.size());
      L.indirect = 0.02 + 0.16 * mean;
      L.emission = 0.3 + 0.7 * mean;
      L.exposure = 1.3;
      L.full_well = 6000, L.read_noise = 3;
      break;
    }
    case Lighting::Dark:
      L.indirect = 0.0012;  // light leaking in; the lamps are off
      L.emission = 0.0;
      L.exposure = 1.3;
      L.full_well = 600, L.read_noise = 1.2;
      break;
    case Lighting::Day:
      L.sun = 1.0;
      L.sky = 0.35;
      L.sky_radiance = 1.0;
      L.exposure = 0.6;
      L.full_well = 15000, L.read_noise = 3;
      L.emission = 0;
      break;
    case Lighting::Night:
      std::fill(L.lamp.begin(), L.lamp.end(), 1.0);
      L.indirect = 0.002;
      L.window_emission = 1.0;
      L.emission = 1.0;
      L.sky_radiance = 0.003;
      L.exposure = 1.0;
      L.full_well = 600, L.read_noise = 1.2;
      break;
  }
  return L;
}

}  // namespace tsfm::synth
