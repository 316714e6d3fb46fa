// The synthetic world's two sensors, rendering a frame by per-pixel ray casting.
//
// Thermal: temperature (smooth, low-contrast fields around ambient, hot objects at 35-45 °C) ->
// raw counts through the camera's radiometry (the Planck model of the A65 by default;
// thermal::Camera) -> Gaussian optics blur -> sensor noise of NETD (°C, turned into counts by
// d raw / d °C) -> 16-bit, or with the agc8 camera 8-bit by the frame's own gain. Sky is very cold. Visible: albedo · irradiance (lamps,
// sun, sky, a little indirect light; no shadows) + emission, times exposure, with shot and read
// noise in electrons, then gamma 1/2.2 -> 8-bit.
//
// Noise is drawn from a table of normal deviates (made once with Rng) indexed by a per-row Rng
// seeded from (seed, row), so images do not depend on the thread count. Rows run in parallel
// (parallel_for; inline when already inside a parallel region, as in the dataset writer).
#pragma once
#include <Eigen/Core>
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <stdexcept>
#include <string>
#include <vector>

#include "../core/parallel.hpp"
#include "../core/rng.hpp"
#include "../thermal/radiometry.hpp"
#include "raycast.hpp"
#include "scene.hpp"
#include "texture.hpp"

namespace tsfm::synth {

struct Camera {
  Eigen::Matrix3d K = Eigen::Matrix3d::Identity();
  int width = 320, height = 256;
};

struct ThermalSensor {
  thermal::Camera camera;   // what its counts mean: the A65's Planck counts by default
  double netd = 0.05;       // °C, per-pixel temporal noise
  double blur_sigma = 0.7;  // px, optics
};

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
  const double sky_raw = sensor.camera.raw(sc.sky_c);
  parallel_for(H, [&](Index y) {
    Hit h;
    for (int x = 0; x < W; ++x) {
      const std::size_t i = static_cast<std::size_t>(y * W + x);
      if (trace(sc, g.o, g.dir(x, double(y)), h)) {
        const double t = detail::temperature(sc, sc.materials[static_cast<std::size_t>(h.mat)], h);
        temp[i] = static_cast<float>(t);
        counts[i] = static_cast<float>(sensor.camera.raw(t));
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
  const bool agc = sensor.camera.kind == thermal::Camera::Kind::Agc8;
  // With agc8 the counts are those of the Planck model behind the gain, 14-bit.
  const long top = static_cast<long>(agc ? thermal::kRawMax : sensor.camera.max_count());
  parallel_for(H, [&](Index y) {
    detail::NormalStream noise(detail::row_seed(noise_seed, int(y)));
    for (int x = 0; x < W; ++x) {
      const std::size_t i = static_cast<std::size_t>(y * W + x);
      const double sigma = sensor.netd * sensor.camera.counts_per_kelvin(temp[i]);
      double v = counts[i] + sigma * noise.next();
      if (!std::isfinite(v)) v = 0, bad_row[static_cast<std::size_t>(y)] = 1;
      raw[i] = static_cast<std::uint16_t>(std::clamp(std::lround(v), 0L, top));
    }
  });
  detail::check_rows(bad_row, "render_thermal");
  if (agc) {  // 8-bit automatic gain: the frame's 1st to 99th percentile onto 0-255
    const thermal::AgcStretch s = thermal::agc_stretch(raw, counts.size());
    const double lo = s.lo, hi = s.hi;
    for (std::size_t i = 0; i < counts.size(); ++i)
      raw[i] = static_cast<std::uint16_t>(
          std::clamp(std::lround(255 * (raw[i] - lo) / (hi - lo)), 0L, 255L));
  }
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

}  // namespace tsfm::synth
