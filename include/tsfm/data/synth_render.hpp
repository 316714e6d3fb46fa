// Rendering the synthetic world: per-pixel ray casting against the scene's analytic primitives,
// procedural surfaces, and the two sensors.
//
// A pixel (u, v) of a camera with intrinsics K and camera-to-world pose [R | c] casts the ray
// c + t·R·K⁻¹[u, v, 1]ᵀ, so the hit parameter t is the depth Z along the optical axis. Textures
// are band-limited to the pixel footprint (octaves and edges finer than about two pixels fade to
// their mean), which keeps the high-frequency visible texture free of aliasing.
//
// Thermal: temperature (smooth, low-contrast fields around ambient, hot objects at 35-45 °C) ->
// raw counts through the Planck model -> Gaussian optics blur -> sensor noise of NETD (°C, turned
// into counts by d raw / d °C) -> 16-bit. Sky is very cold. Visible: albedo · irradiance (lamps,
// sun, sky, a little indirect light; no shadows) + emission, times exposure, with shot and read
// noise in electrons, then gamma 1/2.2 -> 8-bit.
//
// Noise is drawn from a table of normal deviates (made once with Rng) indexed by a per-row Rng
// seeded from (seed, row), so images do not depend on the thread count. Rows run in parallel
// (parallel_for; inline when already inside a parallel region, as in the dataset writer).
#pragma once
#include <Eigen/Core>
#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <limits>
#include <stdexcept>
#include <string>
#include <vector>

#include "../core/parallel.hpp"
#include "../core/rng.hpp"
#include "../thermal/radiometry.hpp"
#include "synth_scene.hpp"

namespace tsfm::synth {

struct Camera {
  Eigen::Matrix3d K = Eigen::Matrix3d::Identity();
  int width = 320, height = 256;
};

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

struct ThermalSensor {
  thermal::Planck planck;
  double netd = 0.05;       // °C, per-pixel temporal noise
  double blur_sigma = 0.7;  // px, optics
};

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

struct Hit {
  double t = 0;
  Vec3 p, n;  // point, unit normal facing the ray
  int mat = -1;
  double u = 0, v = 0;  // surface coordinates, m (v up where the surface is vertical)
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

// Slab test of the ray o + t·d (inv = 1 / d per axis): the entry t of an exterior box, the exit t
// of an interior one, or +inf.
inline double box_t(const Box& b, const Vec3& o, const Vec3& inv) {
  const double x1 = (b.lo.x() - o.x()) * inv.x(), x2 = (b.hi.x() - o.x()) * inv.x();
  const double y1 = (b.lo.y() - o.y()) * inv.y(), y2 = (b.hi.y() - o.y()) * inv.y();
  const double z1 = (b.lo.z() - o.z()) * inv.z(), z2 = (b.hi.z() - o.z()) * inv.z();
  const double tn = std::max(std::max(std::min(x1, x2), std::min(y1, y2)), std::min(z1, z2));
  const double tf = std::min(std::min(std::max(x1, x2), std::max(y1, y2)), std::max(z1, z2));
  const double t = b.interior ? tf : tn;
  return tn <= tf && t > 1e-6 ? t : std::numeric_limits<double>::infinity();
}

// The same test in float on the scene's packed slabs (lo.xyz, hi.xyz) of an exterior box: the
// grid walk's inner loop. The winner's t is recomputed in double.
inline float box_t_fast(const float* s, const float* o, const float* inv) {
  const float x1 = (s[0] - o[0]) * inv[0], x2 = (s[3] - o[0]) * inv[0];
  const float y1 = (s[1] - o[1]) * inv[1], y2 = (s[4] - o[1]) * inv[1];
  const float z1 = (s[2] - o[2]) * inv[2], z2 = (s[5] - o[2]) * inv[2];
  const float tn = std::max(std::max(std::min(x1, x2), std::min(y1, y2)), std::min(z1, z2));
  const float tf = std::min(std::min(std::max(x1, x2), std::max(y1, y2)), std::max(z1, z2));
  return tn <= tf && tn > 1e-5f ? tn : std::numeric_limits<float>::infinity();
}

// The side of a vertical cylinder, or one of its caps (part 1 top, 2 bottom).
inline double cylinder_t(const Cylinder& c, const Vec3& o, const Vec3& d, int& part) {
  double best = std::numeric_limits<double>::infinity();
  const double ox = o.x() - c.x, oz = o.z() - c.z;
  const double A = d.x() * d.x() + d.z() * d.z(), B = ox * d.x() + oz * d.z(),
               C = ox * ox + oz * oz - c.r * c.r;
  const double disc = B * B - A * C;
  if (disc < 0 || A < 1e-18) return best;
  const double t = (-B - std::sqrt(disc)) / A;
  if (t > 1e-6) {
    const double y = o.y() + t * d.y();
    if (y >= c.y_top && y <= c.y_bottom) best = t, part = 0;
  }
  if (std::abs(d.y()) > 1e-12)
    for (const double yc : {c.y_top, c.y_bottom}) {
      const double tc = (yc - o.y()) / d.y();
      if (tc <= 1e-6 || tc >= best) continue;
      const double x = ox + tc * d.x(), z = oz + tc * d.z();
      if (x * x + z * z <= c.r * c.r) best = tc, part = yc == c.y_top ? 1 : 2;
    }
  return best;
}
}  // namespace detail

// The nearest hit of the ray o + t·d (t > 0), or false for the sky. The grid is walked cell by
// cell (Amanatides-Woo) from the ray's entry; the walk stops once the best hit lies in the cells
// already visited.
inline bool trace(const Scene& sc, const Vec3& o, const Vec3& d, Hit& h) {
  Vec3 dd = d;
  for (int a = 0; a < 3; ++a)
    if (std::abs(dd(a)) < 1e-12) dd(a) = 1e-12;
  const Vec3 inv = dd.cwiseInverse();
  double best = std::numeric_limits<double>::infinity();
  int box = -1, cyl = -1, part = 0;
  for (int id : sc.global_boxes) {
    const double t = detail::box_t(sc.boxes[static_cast<std::size_t>(id)], o, inv);
    if (t < best) best = t, box = id;
  }
  if (sc.grid_nx > 0) {
    const float of[3] = {float(o.x()), float(o.y()), float(o.z())};
    const float invf[3] = {float(inv.x()), float(inv.y()), float(inv.z())};
    float bestf = static_cast<float>(best);
    const double gx1 = sc.grid_x0 + sc.grid_nx * sc.cell_x,
                 gz1 = sc.grid_z0 + sc.grid_nz * sc.cell_z;
    const double ax = (sc.grid_x0 - o.x()) * inv.x(), bx = (gx1 - o.x()) * inv.x();
    const double az = (sc.grid_z0 - o.z()) * inv.z(), bz = (gz1 - o.z()) * inv.z();
    const double t0 = std::max({0.0, std::min(ax, bx), std::min(az, bz)});
    const double t1 = std::min(std::max(ax, bx), std::max(az, bz));
    if (t0 <= t1 && t0 < best) {
      const double px = o.x() + t0 * dd.x(), pz = o.z() + t0 * dd.z();
      int i = std::clamp(static_cast<int>(std::floor((px - sc.grid_x0) / sc.cell_x)), 0,
                         sc.grid_nx - 1);
      int k = std::clamp(static_cast<int>(std::floor((pz - sc.grid_z0) / sc.cell_z)), 0,
                         sc.grid_nz - 1);
      const int si = dd.x() > 0 ? 1 : -1, sk = dd.z() > 0 ? 1 : -1;
      double tx = (sc.grid_x0 + (i + (si > 0)) * sc.cell_x - o.x()) * inv.x();
      double tz = (sc.grid_z0 + (k + (sk > 0)) * sc.cell_z - o.z()) * inv.z();
      const double dx = sc.cell_x * std::abs(inv.x()), dz = sc.cell_z * std::abs(inv.z());
      while (true) {
        const std::size_t c = static_cast<std::size_t>(k) * sc.grid_nx + i;
        for (std::uint32_t j = sc.grid_start[c]; j < sc.grid_start[c + 1]; ++j) {
          const int item = sc.grid_items[j];
          if (item >= 0) {
            const float t =
                detail::box_t_fast(&sc.box_slabs[static_cast<std::size_t>(item) * 6], of, invf);
            if (t < bestf) bestf = t, best = t, box = item, cyl = -1;
          } else {
            int p = 0;
            const double t =
                detail::cylinder_t(sc.cylinders[static_cast<std::size_t>(~item)], o, dd, p);
            if (t < best) best = t, bestf = static_cast<float>(t), cyl = ~item, part = p, box = -1;
          }
        }
        const double exit = std::min(tx, tz);
        if (best <= exit || exit >= t1) break;
        if (tx < tz) {
          i += si;
          tx += dx;
          if (i < 0 || i >= sc.grid_nx) break;
        } else {
          k += sk;
          tz += dz;
          if (k < 0 || k >= sc.grid_nz) break;
        }
      }
    }
  }
  if (box < 0 && cyl < 0) return false;
  if (box >= 0) {  // the winner's t again, in double; a ray grazing an edge can hit in float and
                   // miss in double (by the rounding, which the instruction set changes): it keeps
                   // the float t, a point on that edge
    const double t = detail::box_t(sc.boxes[static_cast<std::size_t>(box)], o, inv);
    if (t < std::numeric_limits<double>::infinity()) best = t;
  }
  h.t = best;
  h.p = o + best * d;
  if (cyl >= 0) {
    const Cylinder& c = sc.cylinders[static_cast<std::size_t>(cyl)];
    if (part == 0) {
      h.n = Vec3(h.p.x() - c.x, 0, h.p.z() - c.z) / c.r;
      h.u = std::atan2(h.n.z(), h.n.x()) * c.r;
      h.v = -h.p.y();
      h.mat = c.mat_side;
    } else {
      h.n = Vec3(0, part == 1 ? -1 : 1, 0);
      h.u = h.p.x();
      h.v = h.p.z();
      h.mat = c.mat_cap;
    }
    return true;
  }
  // The face: the slab that bounds t (entry for an exterior box, exit for an interior one).
  const Box& b = sc.boxes[static_cast<std::size_t>(box)];
  int axis = 0;
  double gapmin = 1e300;
  for (int a = 0; a < 3; ++a) {
    const double t1 = (b.lo(a) - o(a)) * inv(a), t2 = (b.hi(a) - o(a)) * inv(a);
    const double ta = b.interior ? std::max(t1, t2) : std::min(t1, t2);
    if (std::abs(ta - best) < gapmin) gapmin = std::abs(ta - best), axis = a;
  }
  const bool positive = b.interior ? dd(axis) > 0 : dd(axis) < 0;  // the face's outward side
  h.n = Vec3::Zero();
  h.n(axis) = (positive ? 1.0 : -1.0) * (b.interior ? -1.0 : 1.0);
  h.mat = b.mat[static_cast<std::size_t>(2 * axis + (positive ? 1 : 0))];
  if (axis == 0)
    h.u = h.p.z(), h.v = -h.p.y();
  else if (axis == 1)
    h.u = h.p.x(), h.v = h.p.z();
  else
    h.u = h.p.x(), h.v = -h.p.y();
  return true;
}

namespace detail {
// 65536 standard normal deviates, made once.
inline const std::vector<float>& normal_table() {
  static const std::vector<float> table = [] {
    Rng rng(0x6E6F697365ull);
    std::vector<float> t(65536);
    for (float& v : t) v = static_cast<float>(rng.normal());
    return t;
  }();
  return table;
}

// Four normal deviates per 64 random bits.
class NormalStream {
 public:
  explicit NormalStream(std::uint64_t seed) : rng_(seed) {}
  float next() {
    if (left_ == 0) bits_ = rng_.next_u64(), left_ = 4;
    --left_;
    const float v = normal_table()[static_cast<std::size_t>(bits_ & 0xffffu)];
    bits_ >>= 16;
    return v;
  }

 private:
  Rng rng_;
  std::uint64_t bits_ = 0;
  int left_ = 0;
};

inline std::uint64_t row_seed(std::uint64_t seed, int row) {
  Rng r(seed ^ (0xA24BAED4963EE407ull * static_cast<std::uint64_t>(row + 1)));
  return r.next_u64();
}

// The world direction of pixel (x, y): R·K⁻¹[x, y, 1]ᵀ (camera z component 1).
struct RayGen {
  Eigen::Matrix3d R;
  Vec3 o;
  double fx, fy, cx, cy, skew, inv_f;
  RayGen(const Eigen::Matrix4d& c2w, const Camera& cam)
      : R(c2w.topLeftCorner<3, 3>()),
        o(c2w.topRightCorner<3, 1>()),
        fx(cam.K(0, 0)),
        fy(cam.K(1, 1)),
        cx(cam.K(0, 2)),
        cy(cam.K(1, 2)),
        skew(cam.K(0, 1)),
        inv_f(1 / std::sqrt(fx * fy)) {}
  Vec3 dir(double x, double y) const {
    const double yc = (y - cy) / fy;
    return R * Vec3((x - cx - skew * yc) / fx, yc, 1.0);
  }
  // Footprint of one pixel at depth t on a surface with normal n (geometric mean of its axes).
  double footprint(double t, const Vec3& d, const Vec3& n) const {
    const double len = d.norm(), cosi = std::max(std::abs(n.dot(d)) / len, 0.05);
    return t * len * inv_f / std::sqrt(cosi);
  }
};

// After a render: rows where a pixel's signal was not finite (a defect in the tracer or the
// shading, written as 0) make it an error, raised outside the parallel loop.
inline void check_rows(const std::vector<char>& bad_row, const char* what) {
  const auto first = std::find(bad_row.begin(), bad_row.end(), 1);
  if (first == bad_row.end()) return;
  throw std::runtime_error(std::string("synth: ") + what + ": a non-finite signal in " +
                           std::to_string(std::count(bad_row.begin(), bad_row.end(), 1)) +
                           " rows, the first row " + std::to_string(first - bad_row.begin()) +
                           " (expected finite radiance everywhere)");
}
}  // namespace detail

// Depth Z (m) seen by a camera; 0 where the ray hits nothing. depth is (H, W).
inline void render_depth(const Scene& sc, const Eigen::Matrix4d& c2w, const Camera& cam,
                         float* depth) {
  const detail::RayGen g(c2w, cam);
  parallel_for(cam.height, [&](Index y) {
    Hit h;
    for (int x = 0; x < cam.width; ++x)
      depth[y * cam.width + x] =
          trace(sc, g.o, g.dir(x, double(y)), h) ? static_cast<float>(h.t) : 0.0f;
  });
}

// Thermal raw counts (H, W) and, if wanted, depth (H, W).
inline void render_thermal(const Scene& sc, const Eigen::Matrix4d& c2w, const Camera& cam,
                           const ThermalSensor& sensor, std::uint64_t noise_seed,
                           std::uint16_t* raw, float* depth = nullptr) {
  const int W = cam.width, H = cam.height;
  const detail::RayGen g(c2w, cam);
  std::vector<float> counts(static_cast<std::size_t>(W) * H), temp(counts.size()),
      tmp(counts.size());
  const double sky_raw = sensor.planck.raw(sc.sky_c);
  parallel_for(H, [&](Index y) {
    Hit h;
    for (int x = 0; x < W; ++x) {
      const std::size_t i = static_cast<std::size_t>(y * W + x);
      if (trace(sc, g.o, g.dir(x, double(y)), h)) {
        const double t = detail::temperature(sc, sc.materials[static_cast<std::size_t>(h.mat)], h);
        temp[i] = static_cast<float>(t);
        counts[i] = static_cast<float>(sensor.planck.raw(t));
        if (depth) depth[i] = static_cast<float>(h.t);
      } else {
        temp[i] = static_cast<float>(sc.sky_c);
        counts[i] = static_cast<float>(sky_raw);
        if (depth) depth[i] = 0;
      }
    }
  });
  // Optics: a separable Gaussian on the radiometric image, edges clamped.
  const int r = sensor.blur_sigma > 0 ? static_cast<int>(std::ceil(3 * sensor.blur_sigma)) : 0;
  std::vector<float> k(static_cast<std::size_t>(2 * r + 1), 1.0f);
  if (r > 0) {
    double sum = 0;
    for (int i = -r; i <= r; ++i)
      sum += k[static_cast<std::size_t>(i + r)] =
          static_cast<float>(std::exp(-0.5 * i * i / (sensor.blur_sigma * sensor.blur_sigma)));
    for (float& v : k) v = static_cast<float>(v / sum);
  }
  const auto blur = [&](const float* in, float* out, bool horizontal) {
    parallel_for(H, [&](Index y) {
      const auto tap = [&](int yy, int xx) { return in[static_cast<std::size_t>(yy) * W + xx]; };
      for (int x = 0; x < W; ++x) {
        float s = 0;
        const bool inside = horizontal ? x >= r && x < W - r : y >= r && y < H - r;
        for (int i = -r; i <= r; ++i) {
          const float v =
              horizontal ? (inside ? tap(int(y), x + i) : tap(int(y), std::clamp(x + i, 0, W - 1)))
                         : (inside ? tap(int(y) + i, x) : tap(std::clamp(int(y) + i, 0, H - 1), x));
          s += k[static_cast<std::size_t>(i + r)] * v;
        }
        out[static_cast<std::size_t>(y * W + x)] = s;
      }
    });
  };
  blur(counts.data(), tmp.data(), true);
  blur(tmp.data(), counts.data(), false);
  std::vector<char> bad_row(static_cast<std::size_t>(H), 0);  // a non-finite signal
  parallel_for(H, [&](Index y) {
    detail::NormalStream noise(detail::row_seed(noise_seed, int(y)));
    for (int x = 0; x < W; ++x) {
      const std::size_t i = static_cast<std::size_t>(y * W + x);
      const double sigma = sensor.netd * sensor.planck.counts_per_kelvin(temp[i]);
      double v = counts[i] + sigma * noise.next();
      if (!std::isfinite(v)) v = 0, bad_row[static_cast<std::size_t>(y)] = 1;
      raw[i] = static_cast<std::uint16_t>(
          std::clamp(std::lround(v), 0L, static_cast<long>(thermal::kRawMax)));
    }
  });
  detail::check_rows(bad_row, "render_thermal");
}

// Visible image (H, W, 3) under light L and, if wanted, depth (H, W).
inline void render_rgb(const Scene& sc, const Eigen::Matrix4d& c2w, const Camera& cam,
                       const LightState& L, std::uint64_t noise_seed, std::uint8_t* rgb,
                       float* depth = nullptr) {
  const int W = cam.width;
  const detail::RayGen g(c2w, cam);
  static const std::vector<std::uint8_t> gamma = [] {  // linear [0, 1] in 2^16 steps -> 8-bit
    std::vector<std::uint8_t> t(65536);
    for (std::size_t i = 0; i < t.size(); ++i)
      t[i] = static_cast<std::uint8_t>(std::lround(255 * std::pow(i / 65535.0, 1 / 2.2)));
    return t;
  }();
  const float full_well = static_cast<float>(L.full_well), inv_full_well = 1 / full_well,
              read_noise = static_cast<float>(L.read_noise);
  std::vector<char> bad_row(static_cast<std::size_t>(cam.height), 0);  // a non-finite radiance
  parallel_for(cam.height, [&](Index y) {
    Hit h;
    detail::NormalStream noise(detail::row_seed(noise_seed, int(y)));
    for (int x = 0; x < W; ++x) {
      const Vec3 d = g.dir(x, double(y));
      Vec3 radiance;
      if (trace(sc, g.o, d, h)) {
        const Material& m = sc.materials[static_cast<std::size_t>(h.mat)];
        const detail::Surface s = detail::surface(m, h, g.footprint(h.t, d, h.n), L);
        Vec3 E = Vec3::Constant(L.indirect);
        if (L.sun > 0) E += Vec3(1.0, 0.97, 0.9) * (L.sun * std::max(0.0, h.n.dot(sc.sun_dir)));
        if (L.sky > 0) E += Vec3(0.8, 0.88, 1.0) * (L.sky * (0.6 - 0.4 * h.n.y()));
        for (std::size_t i = 0; i < sc.lamps.size(); ++i) {
          if (L.lamp[i] <= 0) continue;
          const Lamp& lamp = sc.lamps[i];
          const Vec3 l = lamp.pos - h.p;
          const double d2 = l.squaredNorm(), cosl = h.n.dot(l) / std::sqrt(d2);
          if (cosl > 0) E += lamp.color * (L.lamp[i] * lamp.power * cosl / (d2 + 0.05));
        }
        radiance = s.albedo.cwiseProduct(E) + s.emission;
        if (depth) depth[y * W + x] = static_cast<float>(h.t);
      } else {
        const double up = std::clamp(-d.normalized().y(), 0.0, 1.0);
        radiance = detail::mix(Vec3(0.85, 0.88, 0.92), Vec3(0.35, 0.5, 0.85), std::sqrt(up)) *
                   L.sky_radiance;
        if (depth) depth[y * W + x] = 0;
      }
      for (int c = 0; c < 3; ++c) {  // electrons, with shot and read noise
        const float e = std::min(static_cast<float>(radiance(c) * L.exposure), 1.5f) * full_well;
        const float n = e + std::sqrt(std::max(e, 0.0f)) * noise.next() + read_noise * noise.next();
        float v = std::clamp(n * inv_full_well, 0.0f, 1.0f);
        if (!(v >= 0.0f && v <= 1.0f)) v = 0, bad_row[static_cast<std::size_t>(y)] = 1;
        rgb[(y * W + x) * 3 + c] = gamma[static_cast<std::size_t>(v * 65535 + 0.5f)];
      }
    }
  });
  detail::check_rows(bad_row, "render_rgb");
}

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
