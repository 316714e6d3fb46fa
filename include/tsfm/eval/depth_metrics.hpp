// Depth errors of Eigen et al. (2014) with per-image median scaling (reference-notes §6).
// Per image, over the pixels whose GT g lies in (1e-3, cap] (cap 10 m indoor, 80 m outdoor):
// the prediction is scaled by median(g) / median(p), then clamped to [1e-3, cap] (scale first,
// as the reference's evaluation script does), and with p the result
//   AbsRel = mean |g - p| / g          SqRel  = mean (g - p)² / g
//   RMS    = sqrt(mean (g - p)²)       RMSlog = sqrt(mean (ln g - ln p)²)
//   δ<1.25^k = fraction of pixels with max(g / p, p / g) < 1.25^k, k = 1, 2, 3.
// The median is numpy's (the mean of the two middle values of an even count). Image means weight
// every image equally. Arithmetic in double; serial (one image is a few 10⁵ pixels).
#pragma once
#include <algorithm>
#include <cmath>
#include <vector>

#include "../core/error.hpp"
#include "../core/tensor.hpp"

namespace tsfm::eval {

inline constexpr double kMinDepth = 1e-3;

struct DepthMetrics {
  double abs_rel = 0, sq_rel = 0, rms = 0, rms_log = 0, a1 = 0, a2 = 0, a3 = 0;
  Index images = 0;
};

namespace detail {
// numpy.median of a non-empty set.
inline double median(std::vector<double> v) {
  const std::size_t h = v.size() / 2;
  std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(h), v.end());
  const double upper = v[h];
  if (v.size() % 2 == 1) return upper;
  return 0.5 * (*std::max_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(h)) + upper);
}

inline bool kept(float g, double cap) { return g > kMinDepth && g <= cap; }
}  // namespace detail

// One image: gt and pred each hold n depths in metres (the same pixel order); gt 0 = none.
// Throws when no GT pixel lies in (1e-3, cap] or the prediction at a kept pixel is not positive
// and finite.
inline DepthMetrics depth_errors(const float* gt, const float* pred, Index n, double cap) {
  check(std::isfinite(cap) && cap > kMinDepth, "depth_errors: cap must be finite and above ",
        kMinDepth, " m, got ", cap);
  std::vector<double> g, p;
  for (Index i = 0; i < n; ++i) {
    if (!detail::kept(gt[i], cap)) continue;
    check(std::isfinite(pred[i]) && pred[i] > 0, "depth_errors: the prediction at pixel ", i,
          " is ", pred[i], " m; it must be positive and finite where GT is valid");
    g.push_back(gt[i]);
    p.push_back(pred[i]);
  }
  check(!g.empty(), "depth_errors: no ground-truth pixel in (", kMinDepth, ", ", cap,
        "] m among the ", n, " pixels");
  const double scale = detail::median(g) / detail::median(p);
  DepthMetrics m;
  const double k = static_cast<double>(g.size());
  for (std::size_t i = 0; i < g.size(); ++i) {
    const double gi = g[i], pi = std::clamp(p[i] * scale, kMinDepth, cap);
    const double d = gi - pi, r = std::max(gi / pi, pi / gi), l = std::log(gi) - std::log(pi);
    m.abs_rel += std::abs(d) / gi;
    m.sq_rel += d * d / gi;
    m.rms += d * d;
    m.rms_log += l * l;
    m.a1 += r < 1.25;
    m.a2 += r < 1.25 * 1.25;
    m.a3 += r < 1.25 * 1.25 * 1.25;
  }
  m.abs_rel /= k, m.sq_rel /= k, m.a1 /= k, m.a2 /= k, m.a3 /= k;
  m.rms = std::sqrt(m.rms / k);
  m.rms_log = std::sqrt(m.rms_log / k);
  m.images = 1;
  return m;
}

// gt, pred (H, W), the same shape.
inline DepthMetrics depth_errors(const Tensor<float>& gt, const Tensor<float>& pred, double cap) {
  check(gt.shape() == pred.shape(), "depth_errors: GT ", gt.shape().str(), " and prediction ",
        pred.shape().str(), " differ in size");
  return depth_errors(gt.data(), pred.data(), gt.numel(), cap);
}

// The constant-depth floor: the errors of a prediction that is one constant, which median scaling
// turns into median(GT) at every pixel. A method should beat it.
inline DepthMetrics constant_depth_errors(const float* gt, Index n, double cap) {
  const std::vector<float> one(static_cast<std::size_t>(n), 1.0f);
  return depth_errors(gt, one.data(), n, cap);
}

// The mean over images of per-image metrics. Each add() weighs its metrics by their image count,
// so adding the means of groups gives the mean over all their images.
class DepthAccumulator {
 public:
  void add(const DepthMetrics& m) {
    const double w = static_cast<double>(m.images);
    sum_.abs_rel += w * m.abs_rel, sum_.sq_rel += w * m.sq_rel;
    sum_.rms += w * m.rms, sum_.rms_log += w * m.rms_log;
    sum_.a1 += w * m.a1, sum_.a2 += w * m.a2, sum_.a3 += w * m.a3;
    sum_.images += m.images;
  }
  Index images() const { return sum_.images; }
  // All zero with images 0 when nothing was added.
  DepthMetrics mean() const {
    if (sum_.images == 0) return {};
    const double k = static_cast<double>(sum_.images);
    DepthMetrics m = sum_;
    m.abs_rel /= k, m.sq_rel /= k, m.rms /= k, m.rms_log /= k;
    m.a1 /= k, m.a2 /= k, m.a3 /= k;
    return m;
  }

 private:
  DepthMetrics sum_;
};

}  // namespace tsfm::eval
