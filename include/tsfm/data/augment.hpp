// Geometry of the per-sample image transform, shared by both cameras: resize to the training
// resolution, then (augmenting) a zoom by z in [1, max_zoom] per axis cropped back to size at an
// integer offset, then a horizontal flip. Coordinates are pixel centres at integers. Per axis the
// transform is affine; the source coordinate of output pixel x (after undoing the flip) is
//   x_src = a·x + b,   a = S / Sz,   b = (o + 0.5)·a - 0.5,
// with S the stored size, Sz = floor(D·z) the zoomed size (D the training size) and o the crop
// offset in [0, Sz - D]. Intrinsics follow: f' = f / a, c' = (c - b) / a; a flip then maps
// cx' -> (W - 1) - cx' and mirrors the world, so the thermal -> RGB extrinsic and the poses become
// M·T·M with M = diag(-1, 1, 1, 1).
//
// Images are resampled separably with a triangle filter of radius max(1, a) source pixels (plain
// bilinear when enlarging, area-like when shrinking), edges clamped; the identity transform copies
// exactly. Depth, which must not mix measured and missing values, takes the nearest source pixel.
#pragma once
#include <Eigen/Core>
#include <algorithm>
#include <cmath>
#include <vector>

#include "../core/error.hpp"
#include "../core/rng.hpp"
#include "../core/tensor.hpp"

namespace tsfm::data {

// x_src = a·x + b along one axis.
struct AxisMap {
  double a = 1, b = 0;
};

// One sample's transform, drawn once and applied to every view and both cameras.
struct Augmentation {
  bool flip = false;
  int zoomed_w = 0, zoomed_h = 0;  // Sz per axis; 0 = no zoom (the training size)
  int crop_x = 0, crop_y = 0;      // o per axis

  // Draws a flip with probability flip_p and a zoom in [1, max_zoom) per axis with a random crop,
  // as the reference's RandomScaleCrop does (independent x and y factors).
  static Augmentation draw(Rng& rng, int width, int height, double max_zoom, double flip_p) {
    Augmentation g;
    g.flip = rng.uniform() < flip_p;
    const double zx = rng.uniform(1, max_zoom), zy = rng.uniform(1, max_zoom);
    g.zoomed_w = std::max(width, static_cast<int>(width * zx));
    g.zoomed_h = std::max(height, static_cast<int>(height * zy));
    g.crop_x = static_cast<int>(rng.below(static_cast<std::uint64_t>(g.zoomed_w - width + 1)));
    g.crop_y = static_cast<int>(rng.below(static_cast<std::uint64_t>(g.zoomed_h - height + 1)));
    return g;
  }
};

// The axis map from a stored size to the training size through the zoom and crop.
inline AxisMap axis_map(int stored, int train, int zoomed, int offset) {
  const int sz = zoomed > 0 ? zoomed : train;
  AxisMap m;
  m.a = static_cast<double>(stored) / sz;
  m.b = (offset + 0.5) * m.a - 0.5;
  return m;
}

// Intrinsics at the training resolution (flip included) from the stored ones.
inline Eigen::Matrix3d transform_intrinsics(const Eigen::Matrix3d& K, const AxisMap& mx,
                                            const AxisMap& my, bool flip, int train_width) {
  Eigen::Matrix3d k = K;
  k(0, 0) = K(0, 0) / mx.a;
  k(0, 1) = K(0, 1) / mx.a;
  k(0, 2) = (K(0, 2) - mx.b) / mx.a;
  k(1, 1) = K(1, 1) / my.a;
  k(1, 2) = (K(1, 2) - my.b) / my.a;
  if (flip) {
    k(0, 2) = (train_width - 1) - k(0, 2);
    k(0, 1) = -k(0, 1);  // a skew changes sign under the mirror
  }
  return k;
}

namespace detail {
// Filter taps of one axis: output x reads taps [first[x], first[x] + count) of `weight`
// (stride `max_taps` per output), at source indices index[...].
struct Taps {
  int max_taps = 0;
  std::vector<int> count, index;
  std::vector<float> weight;
};

inline Taps make_taps(int src, int dst, const AxisMap& m, bool flip) {
  Taps t;
  const double r = std::max(1.0, m.a);
  t.max_taps = 2 * static_cast<int>(std::ceil(r)) + 1;
  t.count.assign(static_cast<std::size_t>(dst), 0);
  t.index.assign(static_cast<std::size_t>(dst * t.max_taps), 0);
  t.weight.assign(static_cast<std::size_t>(dst * t.max_taps), 0.0f);
  for (int x = 0; x < dst; ++x) {
    const double xs = m.a * (flip ? dst - 1 - x : x) + m.b;
    const int lo = static_cast<int>(std::ceil(xs - r)), hi = static_cast<int>(std::floor(xs + r));
    double sum = 0;
    int n = 0;
    const std::size_t base = static_cast<std::size_t>(x * t.max_taps);
    for (int i = lo; i <= hi && n < t.max_taps; ++i) {
      const double w = 1.0 - std::abs(i - xs) / r;
      if (w <= 0) continue;
      t.index[base + n] = std::clamp(i, 0, src - 1);
      t.weight[base + n] = static_cast<float>(w);
      sum += w;
      ++n;
    }
    for (int k = 0; k < n; ++k) t.weight[base + k] = static_cast<float>(t.weight[base + k] / sum);
    t.count[static_cast<std::size_t>(x)] = n;
  }
  return t;
}

inline int nearest_index(int src, int dst, int x, const AxisMap& m, bool flip) {
  const double xs = m.a * (flip ? dst - 1 - x : x) + m.b;
  return std::clamp(static_cast<int>(std::floor(xs + 0.5)), 0, src - 1);
}
}  // namespace detail

// Resamples C planes of (src_h, src_w) floats into C planes of (dst_h, dst_w). `src` is
// channel-interleaved when `interleaved` (H, W, C), planar (C, H, W) otherwise; `dst` is planar.
template <class S>
void resample(const S* src, int channels, int src_h, int src_w, bool interleaved, float* dst,
              int dst_h, int dst_w, const AxisMap& mx, const AxisMap& my, bool flip) {
  const detail::Taps tx = detail::make_taps(src_w, dst_w, mx, flip);
  const detail::Taps ty = detail::make_taps(src_h, dst_h, my, false);
  std::vector<float> tmp(static_cast<std::size_t>(channels) * src_h * dst_w);  // (C, src_h, dst_w)
  const auto at = [&](int c, int y, int x) -> float {
    return interleaved
               ? static_cast<float>(src[(static_cast<std::size_t>(y) * src_w + x) * channels + c])
               : static_cast<float>(src[(static_cast<std::size_t>(c) * src_h + y) * src_w + x]);
  };
  for (int c = 0; c < channels; ++c)
    for (int y = 0; y < src_h; ++y) {
      float* row = &tmp[(static_cast<std::size_t>(c) * src_h + y) * dst_w];
      for (int x = 0; x < dst_w; ++x) {
        const std::size_t base = static_cast<std::size_t>(x * tx.max_taps);
        float v = 0;
        for (int k = 0; k < tx.count[static_cast<std::size_t>(x)]; ++k)
          v += tx.weight[base + k] * at(c, y, tx.index[base + k]);
        row[x] = v;
      }
    }
  for (int c = 0; c < channels; ++c)
    for (int y = 0; y < dst_h; ++y) {
      float* out = dst + (static_cast<std::size_t>(c) * dst_h + y) * dst_w;
      std::fill(out, out + dst_w, 0.0f);
      const std::size_t base = static_cast<std::size_t>(y * ty.max_taps);
      for (int k = 0; k < ty.count[static_cast<std::size_t>(y)]; ++k) {
        const float w = ty.weight[base + k];
        const float* in = &tmp[(static_cast<std::size_t>(c) * src_h + ty.index[base + k]) * dst_w];
        for (int x = 0; x < dst_w; ++x) out[x] += w * in[x];
      }
    }
}

// Nearest-neighbour resampling of one (src_h, src_w) plane, for depth.
inline void resample_nearest(const float* src, int src_h, int src_w, float* dst, int dst_h,
                             int dst_w, const AxisMap& mx, const AxisMap& my, bool flip) {
  std::vector<int> ix(static_cast<std::size_t>(dst_w));
  for (int x = 0; x < dst_w; ++x)
    ix[static_cast<std::size_t>(x)] = detail::nearest_index(src_w, dst_w, x, mx, flip);
  for (int y = 0; y < dst_h; ++y) {
    const float* row =
        src + static_cast<std::size_t>(detail::nearest_index(src_h, dst_h, y, my, false)) * src_w;
    for (int x = 0; x < dst_w; ++x)
      dst[static_cast<std::size_t>(y) * dst_w + x] = row[ix[static_cast<std::size_t>(x)]];
  }
}

}  // namespace tsfm::data
