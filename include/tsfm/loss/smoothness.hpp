// Edge-aware smoothness (SC-SfMLearner's get_smooth_loss) on the disparity divided by its mean
// per image, d̂ = d / (mean_hw d + 1e-7):
//   L = mean_x( |∂x d̂| · exp(-mean_c |∂x img|) ) + mean_y( |∂y d̂| · exp(-mean_c |∂y img|) ),
// ∂x the forward difference along W (N·H·(W-1) terms), ∂y along H (N·(H-1)·W terms).
// The image weights get no gradient. Threading: serial over images (a small loss term).
// Under a BatchGroupScope (core/group.hpp) the means are over the group's batch: a process's
// share, its sum over the whole batch's N terms, is summed over the group for the value, and
// its gradient is that of its share.
#pragma once
#include <cmath>
#include <vector>

#include "../core/group.hpp"
#include "../core/tape.hpp"

namespace tsfm::loss {

namespace detail {
constexpr double kSmoothEps = 1e-7;

// Edge weights exp(-mean_c |∂ img|) along W (wx: H × (W-1)) and H (wy: (H-1) × W), image n.
template <class T>
void edge_weights(std::vector<double>& wx, std::vector<double>& wy, const Tensor<T>& img, Index n) {
  const Index C = img.c(), H = img.h(), W = img.w();
  wx.assign(static_cast<std::size_t>(H * (W - 1)), 0);
  wy.assign(static_cast<std::size_t>((H - 1) * W), 0);
  for (Index c = 0; c < C; ++c) {
    const T* p = img.data() + (n * C + c) * H * W;
    for (Index i = 0; i < H; ++i)
      for (Index j = 0; j + 1 < W; ++j)
        wx[i * (W - 1) + j] += std::abs(double(p[i * W + j + 1] - p[i * W + j]));
    for (Index i = 0; i + 1 < H; ++i)
      for (Index j = 0; j < W; ++j)
        wy[i * W + j] += std::abs(double(p[(i + 1) * W + j] - p[i * W + j]));
  }
  for (double& v : wx) v = std::exp(-v / C);
  for (double& v : wy) v = std::exp(-v / C);
}

inline double sign(double v) { return v > 0 ? 1 : v < 0 ? -1 : 0; }
}  // namespace detail

// disp (N, 1, H, W), img (N, C, H, W) with H, W >= 2; returns shape (1).
//
// Backward: with s = mean d + ε, g(p) = ∂L/∂d̂(p) from the sign terms,
//   ∂L/∂d(p) = g(p) / s - (Σ_q g(q)·d(q)) / (s²·H·W).
template <class T>
Var<T> smoothness_loss(const Var<T>& disp, const Tensor<T>& img) {
  const Shape& s = disp.shape();
  check(s.rank() == 4 && s[1] == 1 && s[2] >= 2 && s[3] >= 2,
        "smoothness_loss: disp must be (N, 1, H, W) with H, W >= 2, got ", s.str());
  check(img.rank() == 4 && img.n() == s[0] && img.h() == s[2] && img.w() == s[3],
        "smoothness_loss: img must be (", s[0], ", C, ", s[2], ", ", s[3], "), got ",
        img.shape().str());
  const Index N = s[0], H = s[2], W = s[3], HW = H * W;
  const double nx = double(N * H * (W - 1)), ny = double(N * (H - 1) * W);
  const Tensor<T>& d = disp.value();
  std::vector<double> wx, wy;
  double total = 0;
  for (Index n = 0; n < N; ++n) {
    const T* p = d.data() + n * HW;
    double m = 0;
    for (Index i = 0; i < HW; ++i) m += p[i];
    const double inv = 1 / (m / HW + detail::kSmoothEps);
    detail::edge_weights(wx, wy, img, n);
    for (Index i = 0; i < H; ++i)
      for (Index j = 0; j + 1 < W; ++j)
        total += std::abs(double(p[i * W + j + 1] - p[i * W + j])) * inv * wx[i * (W - 1) + j] / nx;
    for (Index i = 0; i + 1 < H; ++i)
      for (Index j = 0; j < W; ++j)
        total += std::abs(double(p[(i + 1) * W + j] - p[i * W + j])) * inv * wy[i * W + j] / ny;
  }
  // The group's batch: this shard's share is N / N_group of its own mean.
  double share = 1;
  if (tsfm::detail::batch_groups().loss) {
    double s[2] = {total * double(N), double(N)};
    tsfm::detail::batch_sum(s, 2);
    share = double(N) / s[1];
    total = s[0] / s[1];
  }
  Tensor<T> im = img;
  return tsfm::detail::record<T>(
      "smoothness_loss", Tensor<T>(Shape{1}, T(total)), {disp},
      [im = std::move(im), N, H, W, nx, ny, share](Node<T>& self) {
        const Index HW = H * W;
        const Tensor<T>& d = tsfm::detail::input_value(self, 0);
        T* dd = tsfm::detail::input_grad(self, 0)->data();
        const double up = self.grad[0] * share;
        std::vector<double> wx, wy, g(static_cast<std::size_t>(HW));
        for (Index n = 0; n < N; ++n) {
          const T* p = d.data() + n * HW;
          double m = 0;
          for (Index i = 0; i < HW; ++i) m += p[i];
          const double sc = m / HW + detail::kSmoothEps;
          detail::edge_weights(wx, wy, im, n);
          std::fill(g.begin(), g.end(), 0.0);
          for (Index i = 0; i < H; ++i)
            for (Index j = 0; j + 1 < W; ++j) {
              const double v =
                  detail::sign(double(p[i * W + j + 1] - p[i * W + j])) * wx[i * (W - 1) + j] / nx;
              g[i * W + j + 1] += v;
              g[i * W + j] -= v;
            }
          for (Index i = 0; i + 1 < H; ++i)
            for (Index j = 0; j < W; ++j) {
              const double v =
                  detail::sign(double(p[(i + 1) * W + j] - p[i * W + j])) * wy[i * W + j] / ny;
              g[(i + 1) * W + j] += v;
              g[i * W + j] -= v;
            }
          double gd = 0;
          for (Index i = 0; i < HW; ++i) gd += g[i] * p[i];
          for (Index i = 0; i < HW; ++i)
            dd[n * HW + i] += T(up * (g[i] / sc - gd / (sc * sc * HW)));
        }
      });
}

}  // namespace tsfm::loss
