// Derotation of an image pair: the rotation between two views estimated by direct alignment, and
// the reference resampled by it, so that what is left between the pair is the translation's
// parallax. A pose network sees the rotation's flow (several pixels a frame for a handheld
// camera) far more easily than the translation's (under a pixel), and from scratch it does not
// learn the translation at all while the rotation is in the pair (docs/experiments.md, "Poses
// under rotation"); on the derotated pair it does.
//
// Conventions: pixel (x, y) is at the centre of column x, row y; K maps camera rays to pixels.
// A rotation-only motion maps a target pixel p to K·R·K⁻¹·p in the reference, whatever the depth.
// - align_rotation(tgt, ref, K): the R that best maps tgt onto ref so, by Gauss–Newton on
//   Σ (ref(K·R·K⁻¹·p) − tgt(p))² over an image pyramid, R updated as R·Exp(δ); pixels that map
//   outside the reference are left out. Returns the identity where the alignment fails (too few
//   pixels in view, a singular system, an angle over AlignOptions::max_angle).
//   A translation's parallax enters that fit as rotation: moving forward down a corridor (a near
//   wall on one side, the far end in the middle) it finds a turn several times the true one.
//   With AlignOptions::method = Epipolar it goes on: Lucas–Kanade flow in patches from the target
//   to the reference resampled by that R, and the rotation refitted, with the translation's
//   direction, to the flow's component across the epipolar lines alone (a translation's flow runs
//   along them whatever the depth). Several times slower; the default stays Rotation.
//   align_rotation_naive is the same with central differences of the warped image in place of
//   the analytic Jacobian (the check of the fast one).
// - rotate_image(img, K, R): out(p) = img(K·R·K⁻¹·p), bilinear, clamped at the border: the
//   reference as a camera that had not rotated would see it. Then the motion target → reference
//   is R·P for the motion P target → resampled reference (premultiply_rotation).
// Arithmetic in double; pairs in parallel over N, each pair serial: the same numbers at any
// thread count. No gradient: the rotations and images are inputs to the networks and the loss.
#pragma once
#include <Eigen/Cholesky>
#include <Eigen/Core>
#include <Eigen/Geometry>
#include <Eigen/LU>
#include <algorithm>
#include <cmath>
#include <vector>

#include "../core/error.hpp"
#include "../core/parallel.hpp"
#include "../core/tensor.hpp"

namespace tsfm {

// Rotation: the direct rotation-only alignment. Epipolar: that, then the rotation refitted to a
// patch flow's component across the epipolar lines, which a translation's parallax does not
// have (align_rotation_epipolar).
enum class AlignMethod { Rotation, Epipolar };

struct AlignOptions {
  int iterations = 10;        // Gauss–Newton steps at most, per pyramid level
  int coarsest_side = 32;     // pyramid levels are added while the smaller side stays at least this
  double max_angle = 0.5;     // radians; a larger estimate is taken as a failure (the identity)
  double min_in_view = 0.25;  // of a level's pixels, for a step to be taken
  AlignMethod method = AlignMethod::Rotation;
  // The epipolar method's flow and fit:
  int epipolar_grid = 6;         // pixels between the flow's patches
  int epipolar_radius = 5;       // a patch's half side, pixels
  int epipolar_levels = 2;       // the flow's pyramid levels
  double epipolar_floor = 0.02;  // pixels, added to a patch's standard deviation in quadrature
  double epipolar_cauchy = 3;    // the robust weight's scale, in standard deviations
  // A fit from a sideways and one from a vertical translation replace the one from a forward
  // translation where their cost is below this fraction of its (0: the forward one alone).
  double epipolar_switch = 0.7;
  // A larger pair is estimated at a working size: halved (means of 2 × 2 pixels, K with it) until
  // its smaller side is at most this (0: at full size). The rotation does not depend on the size;
  // at 256 × 320 this makes the estimate a fifth of its full-size cost.
  Index estimate_side = 128;
};

namespace detail {

struct AlignLevel {
  Index h = 0, w = 0;
  Eigen::Matrix3d K;
  std::vector<double> tgt, ref, gx, gy;  // (h, w) each; gx, gy: the reference's gradient
};

// Bilinear sample of img (h, w) at (u, v) inside [0, w - 1] × [0, h - 1], in double.
template <class P>
double bilinear(const P* img, Index h, Index w, double u, double v) {
  const Index x0 = std::min(Index(u), w - 2), y0 = std::min(Index(v), h - 2);
  const double a = u - double(x0), b = v - double(y0);
  const P* r0 = img + y0 * w + x0;
  const P* r1 = r0 + w;
  return (1 - b) * ((1 - a) * r0[0] + a * r0[1]) + b * ((1 - a) * r1[0] + a * r1[1]);
}

// Level l + 1 of a pyramid: 2 × 2 means, and K for pixel centres, c' = (c + 0.5) / 2 - 0.5.
inline AlignLevel half_level(const AlignLevel& a) {
  AlignLevel b;
  b.h = a.h / 2, b.w = a.w / 2;
  b.K = a.K;
  b.K.row(0) *= 0.5, b.K.row(1) *= 0.5;
  b.K(0, 2) = (a.K(0, 2) + 0.5) * 0.5 - 0.5, b.K(1, 2) = (a.K(1, 2) + 0.5) * 0.5 - 0.5;
  b.K(2, 2) = 1;
  const auto half = [&](const std::vector<double>& s) {
    std::vector<double> d(std::size_t(b.h * b.w));
    for (Index y = 0; y < b.h; ++y)
      for (Index x = 0; x < b.w; ++x) {
        const double* p = s.data() + 2 * y * a.w + 2 * x;
        d[std::size_t(y * b.w + x)] = 0.25 * (p[0] + p[1] + p[a.w] + p[a.w + 1]);
      }
    return d;
  };
  b.tgt = half(a.tgt), b.ref = half(a.ref);
  return b;
}

// Central differences of the reference (one-sided at the border).
inline void gradients(AlignLevel& l) {
  l.gx.assign(l.ref.size(), 0), l.gy.assign(l.ref.size(), 0);
  for (Index y = 0; y < l.h; ++y)
    for (Index x = 0; x < l.w; ++x) {
      const Index x0 = std::max<Index>(x - 1, 0), x1 = std::min(x + 1, l.w - 1);
      const Index y0 = std::max<Index>(y - 1, 0), y1 = std::min(y + 1, l.h - 1);
      const std::size_t i = std::size_t(y * l.w + x);
      l.gx[i] =
          (l.ref[std::size_t(y * l.w + x1)] - l.ref[std::size_t(y * l.w + x0)]) / double(x1 - x0);
      l.gy[i] =
          (l.ref[std::size_t(y1 * l.w + x)] - l.ref[std::size_t(y0 * l.w + x)]) / double(y1 - y0);
    }
}

inline std::vector<AlignLevel> align_pyramid(const float* tgt, const float* ref, Index H, Index W,
                                             const Eigen::Matrix3d& K, int coarsest_side) {
  std::vector<AlignLevel> levels(1);
  levels[0].h = H, levels[0].w = W, levels[0].K = K;
  levels[0].tgt.assign(tgt, tgt + H * W), levels[0].ref.assign(ref, ref + H * W);
  while (levels.size() < 6 && std::min(levels.back().h, levels.back().w) / 2 >= coarsest_side)
    levels.push_back(half_level(levels.back()));
  for (AlignLevel& l : levels) gradients(l);
  return levels;
}

// Exp of the skew matrix of w (Rodrigues).
inline Eigen::Matrix3d so3_exp(const Eigen::Vector3d& w) {
  const double t = w.norm();
  Eigen::Matrix3d S;
  S << 0, -w(2), w(1), w(2), 0, -w(0), -w(1), w(0), 0;
  if (t < 1e-12) return Eigen::Matrix3d::Identity() + S;
  return Eigen::Matrix3d::Identity() + std::sin(t) / t * S + (1 - std::cos(t)) / (t * t) * S * S;
}

inline double rotation_angle(const Eigen::Matrix3d& R) {
  return std::acos(std::clamp((R.trace() - 1) / 2, -1.0, 1.0));
}

// One pyramid's Gauss–Newton. prepare(level, R), once an iteration, gives the per-pixel
// jacobian(x, y, J, e) (false: the pixel is out of view).
template <class Prepare>
Eigen::Matrix3d align_levels(std::vector<AlignLevel>& levels, const AlignOptions& o,
                             Prepare&& prepare) {
  Eigen::Matrix3d R = Eigen::Matrix3d::Identity();
  for (auto l = levels.rbegin(); l != levels.rend(); ++l) {
    for (int it = 0; it < o.iterations; ++it) {
      Eigen::Matrix3d A = Eigen::Matrix3d::Zero();
      Eigen::Vector3d g = Eigen::Vector3d::Zero();
      Index in_view = 0;
      Eigen::Vector3d J;
      double e = 0;
      const auto jacobian = prepare(*l, R);
      for (Index y = 0; y < l->h; ++y)
        for (Index x = 0; x < l->w; ++x) {
          if (!jacobian(x, y, J, e)) continue;
          A.noalias() += J * J.transpose();
          g += J * e;
          ++in_view;
        }
      if (double(in_view) < o.min_in_view * double(l->h * l->w)) break;
      const Eigen::LDLT<Eigen::Matrix3d> ldlt(A);
      if (ldlt.info() != Eigen::Success || !(ldlt.rcond() > 1e-12)) break;
      const Eigen::Vector3d d = -ldlt.solve(g);
      if (!d.allFinite()) break;
      R = R * so3_exp(d);
      if (d.norm() < 1e-7) break;
    }
  }
  if (!R.allFinite() || rotation_angle(R) > o.max_angle) return Eigen::Matrix3d::Identity();
  return R;
}

// Where target pixel (x, y) of level l lands in the reference under R: w = K·R·K⁻¹·(x, y, 1).
inline bool warp_pixel(const AlignLevel& l, const Eigen::Matrix3d& KRKi, double x, double y,
                       double& u, double& v) {
  const Eigen::Vector3d w = KRKi * Eigen::Vector3d(x, y, 1);
  if (!(w(2) > 1e-9)) return false;
  u = w(0) / w(2), v = w(1) / w(2);
  return u >= 0 && v >= 0 && u <= double(l.w - 1) && v <= double(l.h - 1);
}

// The direct alignment (AlignMethod::Rotation): tgt, ref (H, W) one channel; K (3 × 3) -> R
// with ref(K·R·K⁻¹·p) ≈ tgt(p).
inline Eigen::Matrix3d align_rotation_direct(const float* tgt, const float* ref, Index H, Index W,
                                             const Eigen::Matrix3d& K, const AlignOptions& o) {
  std::vector<detail::AlignLevel> levels =
      detail::align_pyramid(tgt, ref, H, W, K, o.coarsest_side);
  // e(δ) = ref(π(K·R·Exp(δ)·d)) − tgt(p), d = K⁻¹·p. At δ = 0, with q = R·d and w = K·q:
  // ∂q/∂δ = −R·[d]×, ∂(u, v)/∂w = [1/w₂, 0, −w₀/w₂²; 0, 1/w₂, −w₁/w₂²], and
  // J = [gx, gy](u, v) · ∂(u, v)/∂w · K · (−R·[d]×).
  const auto prepare = [](const detail::AlignLevel& l, const Eigen::Matrix3d& R) {
    const Eigen::Matrix3d Ki = l.K.inverse(), KR = l.K * R;
    return [&l, Ki, KR](Index x, Index y, Eigen::Vector3d& J, double& e) {
      const Eigen::Vector3d d = Ki * Eigen::Vector3d(double(x), double(y), 1);
      const Eigen::Vector3d w = KR * d;
      if (!(w(2) > 1e-9)) return false;
      const double u = w(0) / w(2), v = w(1) / w(2);
      if (!(u >= 0 && v >= 0 && u <= double(l.w - 1) && v <= double(l.h - 1))) return false;
      const double gx = detail::bilinear(l.gx.data(), l.h, l.w, u, v);
      const double gy = detail::bilinear(l.gy.data(), l.h, l.w, u, v);
      const Eigen::RowVector3d dw(gx / w(2), gy / w(2), -(gx * w(0) + gy * w(1)) / (w(2) * w(2)));
      Eigen::Matrix3d Dx;  // [d]×
      Dx << 0, -d(2), d(1), d(2), 0, -d(0), -d(1), d(0), 0;
      J = -(dw * KR * Dx).transpose();
      e = detail::bilinear(l.ref.data(), l.h, l.w, u, v) - l.tgt[std::size_t(y * l.w + x)];
      return true;
    };
  };
  return detail::align_levels(levels, o, prepare);
}

// A flow vector of the epipolar alignment: target pixel (x, y) seen at (x + u, y + v) in the
// reference, and the covariance of (u, v).
struct FlowMatch {
  double x, y, u, v;
  Eigen::Matrix2d cov;
};

// Patch-wise Lucas–Kanade from tgt to ref on a grid (o.epipolar_grid apart, windows of side
// 2·o.epipolar_radius + 1): a shift and a brightness offset per patch, coarse to fine over
// o.epipolar_levels levels, from no shift. Kept: the patches whose system is well conditioned and
// whose window stays in view at the finest level, with the shift's covariance (the residual's
// variance times the inverse system's shift block).
inline std::vector<FlowMatch> patch_flow(const float* tgt, const float* ref, Index H, Index W,
                                         const AlignOptions& o) {
  std::vector<AlignLevel> L(1);
  L[0].h = H, L[0].w = W, L[0].K = Eigen::Matrix3d::Identity();
  L[0].tgt.assign(tgt, tgt + H * W), L[0].ref.assign(ref, ref + H * W);
  while (int(L.size()) < o.epipolar_levels && std::min(L.back().h, L.back().w) / 2 >= 8)
    L.push_back(half_level(L.back()));
  for (AlignLevel& l : L) {  // here gx, gy are the target's gradient
    std::swap(l.tgt, l.ref);
    gradients(l);
    std::swap(l.tgt, l.ref);
  }
  const int r = o.epipolar_radius, n = (2 * r + 1) * (2 * r + 1);
  const std::size_t ns = static_cast<std::size_t>(n);
  std::vector<double> tv(ns);
  std::vector<Eigen::Vector3d> jac(ns);
  std::vector<FlowMatch> out;
  for (Index py = r; py + r < H; py += o.epipolar_grid)
    for (Index px = r; px + r < W; px += o.epipolar_grid) {
      Eigen::Vector3d q = Eigen::Vector3d::Zero();  // (u, v, offset) at full resolution
      Eigen::Matrix3d A;
      double sse = 0;
      bool ok = false;
      for (int li = int(L.size()) - 1; li >= 0; --li) {
        const AlignLevel& l = L[std::size_t(li)];
        const double s = double(1 << li);
        const double cx = (double(px) + 0.5) / s - 0.5, cy = (double(py) + 0.5) / s - 0.5;
        ok = cx - r >= 0 && cy - r >= 0 && cx + r <= double(l.w - 1) && cy + r <= double(l.h - 1);
        if (!ok) continue;  // a window out of view at this level: on from the last shift
        A.setZero();
        std::size_t k = 0;
        for (int dy = -r; dy <= r; ++dy)
          for (int dx = -r; dx <= r; ++dx, ++k) {
            const double X = cx + dx, Y = cy + dy;
            tv[k] = bilinear(l.tgt.data(), l.h, l.w, X, Y);
            jac[k] = Eigen::Vector3d(bilinear(l.gx.data(), l.h, l.w, X, Y),
                                     bilinear(l.gy.data(), l.h, l.w, X, Y), -1);
            A.noalias() += jac[k] * jac[k].transpose();
          }
        const Eigen::LDLT<Eigen::Matrix3d> ldlt(A);
        ok = ldlt.info() == Eigen::Success && ldlt.rcond() > 1e-10;
        if (!ok) continue;
        // e = ref(p + shift) − tgt(p) − offset, the reference's gradient taken as the target's
        Eigen::Vector3d lq(q(0) / s, q(1) / s, q(2));
        for (int it = 0; it < 20 && ok; ++it) {
          Eigen::Vector3d g = Eigen::Vector3d::Zero();
          sse = 0, k = 0;
          for (int dy = -r; dy <= r && ok; ++dy)
            for (int dx = -r; dx <= r; ++dx, ++k) {
              const double X = cx + dx + lq(0), Y = cy + dy + lq(1);
              ok = X >= 0 && Y >= 0 && X <= double(l.w - 1) && Y <= double(l.h - 1);
              if (!ok) break;
              const double e = bilinear(l.ref.data(), l.h, l.w, X, Y) - tv[k] - lq(2);
              g += jac[k] * e;
              sse += e * e;
            }
          if (!ok) break;
          const Eigen::Vector3d d = -ldlt.solve(g);
          lq += d;
          if (std::abs(d(0)) + std::abs(d(1)) < 1e-4) break;
        }
        if (ok) q = Eigen::Vector3d(lq(0) * s, lq(1) * s, lq(2));
      }
      if (!ok || !(std::hypot(q(0), q(1)) < 2.0 * r)) continue;
      FlowMatch m{double(px), double(py), q(0), q(1),
                  sse / double(n - 3) * A.inverse().topLeftCorner<2, 2>()};
      if (m.cov.allFinite()) out.push_back(m);
    }
  return out;
}

// Each match's distance from its epipolar line under the motion (Exp(ω), t), the line of
// K⁻ᵀ·[t]×·Exp(ω)·K⁻¹ through the target pixel, in the match's standard deviations across the
// line (its covariance plus floor² isotropic); 0 where the line is undefined (at the epipole).
inline void epipolar_residuals(const std::vector<FlowMatch>& M, const Eigen::Matrix3d& Ki,
                               double floor2, const Eigen::Vector3d& w, const Eigen::Vector3d& t,
                               std::vector<double>& res) {
  Eigen::Matrix3d T;
  T << 0, -t(2), t(1), t(2), 0, -t(0), -t(1), t(0), 0;
  const Eigen::Matrix3d F = Ki.transpose() * T * so3_exp(w) * Ki;
  res.resize(M.size());
  for (std::size_t i = 0; i < M.size(); ++i) {
    const FlowMatch& m = M[i];
    const Eigen::Vector3d l = F * Eigen::Vector3d(m.x, m.y, 1);
    const double nn = std::hypot(l(0), l(1));
    if (!(nn > 1e-12)) {
      res[i] = 0;
      continue;
    }
    const Eigen::Vector2d nv(l(0) / nn, l(1) / nn);
    const double d = (l(0) * (m.x + m.u) + l(1) * (m.y + m.v) + l(2)) / nn;
    res[i] = d / std::sqrt(nv.dot(m.cov * nv) + floor2);
  }
}

// The rotation Exp(ω) and translation direction t (a unit vector) of the motion that best explain
// the matches by the epipolar constraint alone: Σ log(1 + rᵢ²/c²) over epipolar_residuals rᵢ (a
// Cauchy weight, c = o.epipolar_cauchy). Depth does not enter: a translation's flow runs along
// its epipolar lines whatever the depth, and only rotation has a component across them. A small
// or no translation leaves t free and ω still fitted (t and −t give the same lines).
// Levenberg–Marquardt on (ω, t's tangent plane), numeric Jacobian, from the given ω and t;
// returns the cost.
inline double fit_epipolar(const std::vector<FlowMatch>& M, const Eigen::Matrix3d& K,
                           const AlignOptions& o, Eigen::Vector3d& w, Eigen::Vector3d& t) {
  using Vec5 = Eigen::Matrix<double, 5, 1>;
  using Mat5 = Eigen::Matrix<double, 5, 5>;
  const Eigen::Matrix3d Ki = K.inverse();
  const double c2 = o.epipolar_cauchy * o.epipolar_cauchy, f2 = o.epipolar_floor * o.epipolar_floor;
  const auto cost = [c2](const std::vector<double>& res) {
    double s = 0;
    for (double e : res) s += std::log1p(e * e / c2);
    return s;
  };
  std::vector<double> res, rp, rm;
  std::vector<Vec5> J(M.size());
  epipolar_residuals(M, Ki, f2, w, t, res);
  double E = cost(res), lambda = 1e-3;
  for (int it = 0; it < 50; ++it) {
    // t's tangent plane
    const Eigen::Vector3d a =
        std::abs(t(0)) < 0.6 ? Eigen::Vector3d::UnitX() : Eigen::Vector3d::UnitY();
    const Eigen::Vector3d b1 = t.cross(a).normalized(), b2 = t.cross(b1);
    const double h = 1e-6;
    for (int p = 0; p < 5; ++p) {
      Eigen::Vector3d wp = w, wm = w, tp = t, tm = t;
      if (p < 3) {
        wp(p) += h, wm(p) -= h;
      } else {
        const Eigen::Vector3d& b = p == 3 ? b1 : b2;
        tp = (t + h * b).normalized(), tm = (t - h * b).normalized();
      }
      epipolar_residuals(M, Ki, f2, wp, tp, rp);
      epipolar_residuals(M, Ki, f2, wm, tm, rm);
      for (std::size_t i = 0; i < M.size(); ++i) J[i](p) = (rp[i] - rm[i]) / (2 * h);
    }
    Mat5 A = Mat5::Zero();
    Vec5 g = Vec5::Zero();
    for (std::size_t i = 0; i < M.size(); ++i) {
      const double wt = 1 / (1 + res[i] * res[i] / c2);
      A.noalias() += wt * J[i] * J[i].transpose();
      g += wt * J[i] * res[i];
    }
    bool improved = false;
    for (int tries = 0; tries < 10 && !improved; ++tries) {
      Mat5 Ad = A;
      for (int p = 0; p < 5; ++p) Ad(p, p) += lambda * (A(p, p) + 1e-9);
      const Vec5 d = -Ad.ldlt().solve(g);
      if (!d.allFinite()) return E;
      const Eigen::Vector3d wn = w + d.head<3>(), tn = (t + d(3) * b1 + d(4) * b2).normalized();
      epipolar_residuals(M, Ki, f2, wn, tn, rp);
      const double En = cost(rp);
      if (En < E) {
        const bool small = d.norm() < 1e-7 || E - En < 1e-6 * E;
        w = wn, t = tn, E = En, res.swap(rp);
        lambda = std::max(lambda * 0.3, 1e-9);
        improved = true;
        if (small) return E;
      } else {
        lambda *= 10;
      }
    }
    if (!improved) return E;
  }
  return E;
}

// The epipolar alignment: the direct one (align_rotation_direct) gives R0; patch_flow from the
// target to the reference resampled by R0; fit_epipolar from ω = 0 and a forward translation
// (t = (0, 0, 1), the epipole at the principal point) gives the rotation left, R = R0·Exp(ω),
// unless a fit from t = (1, 0, 0) or (0, 1, 0) costs less than o.epipolar_switch times as much.
// (Keeping the lowest cost of all starts does worse on forward motion: a sideways translation
// with a turn explains a noisy flow about as well, the rotation–translation ambiguity.)
// R0 where there are too few matches or R is not finite or beyond max_angle.
inline Eigen::Matrix3d align_rotation_epipolar(const float* tgt, const float* ref, Index H, Index W,
                                               const Eigen::Matrix3d& K, const AlignOptions& o) {
  const Eigen::Matrix3d R0 = align_rotation_direct(tgt, ref, H, W, K, o);
  // the reference resampled by R0: D(p) = ref(K·R0·K⁻¹·p), clamped at the border
  std::vector<float> D(std::size_t(H * W));
  const Eigen::Matrix3d M = K * R0 * K.inverse();
  for (Index y = 0; y < H; ++y)
    for (Index x = 0; x < W; ++x) {
      const Eigen::Vector3d q = M * Eigen::Vector3d(double(x), double(y), 1);
      const double z = q(2) > 1e-9 ? q(2) : 1e-9;
      D[std::size_t(y * W + x)] =
          float(bilinear(ref, H, W, std::clamp(q(0) / z, 0.0, double(W - 1)),
                         std::clamp(q(1) / z, 0.0, double(H - 1))));
    }
  const std::vector<FlowMatch> matches = patch_flow(tgt, D.data(), H, W, o);
  if (matches.size() < 12) return R0;
  Eigen::Vector3d w = Eigen::Vector3d::Zero(), t(0, 0, 1);
  const double E = fit_epipolar(matches, K, o, w, t);
  if (o.epipolar_switch > 0) {
    Eigen::Vector3d wb = w;
    double Eb = E * o.epipolar_switch;
    for (const Eigen::Vector3d& t0 : {Eigen::Vector3d(1, 0, 0), Eigen::Vector3d(0, 1, 0)}) {
      Eigen::Vector3d w1 = Eigen::Vector3d::Zero(), t1 = t0;
      const double E1 = fit_epipolar(matches, K, o, w1, t1);
      if (E1 < Eb) Eb = E1, wb = w1;
    }
    w = wb;
  }
  const Eigen::Matrix3d R = R0 * so3_exp(w);
  if (!R.allFinite() || rotation_angle(R) > o.max_angle) return R0;
  return R;
}

}  // namespace detail

// tgt, ref (H, W) one channel; K (3 × 3) -> R with ref(K·R·K⁻¹·p) ≈ tgt(p)
inline Eigen::Matrix3d align_rotation(const float* tgt, const float* ref, Index H, Index W,
                                      const Eigen::Matrix3d& K, const AlignOptions& o = {}) {
  check(H >= 2 && W >= 2, "align_rotation: images must be at least 2 x 2, got ", H, " x ", W);
  if (o.estimate_side > 0 && std::min(H, W) > o.estimate_side) {
    const Index h = H / 2, w = W / 2;  // an odd last row or column is left out
    std::vector<float> a(std::size_t(h * w)), b(std::size_t(h * w));
    const auto half = [&](const float* in, std::vector<float>& out) {
      for (Index y = 0; y < h; ++y)
        for (Index x = 0; x < w; ++x) {
          const float* p = in + 2 * y * W + 2 * x;
          out[std::size_t(y * w + x)] = 0.25f * ((p[0] + p[1]) + (p[W] + p[W + 1]));
        }
    };
    half(tgt, a), half(ref, b);
    // A half-size pixel x' covers full-size pixels 2x' and 2x' + 1: x = 2x' + 0.5.
    Eigen::Matrix3d Kh = K;
    Kh.row(0) *= 0.5, Kh.row(1) *= 0.5;
    Kh(0, 2) = (K(0, 2) - 0.5) / 2, Kh(1, 2) = (K(1, 2) - 0.5) / 2;
    return align_rotation(a.data(), b.data(), h, w, Kh, o);
  }
  if (o.method == AlignMethod::Epipolar) {
    check(o.epipolar_grid >= 1 && o.epipolar_radius >= 1 && o.epipolar_levels >= 1,
          "align_rotation: epipolar_grid, epipolar_radius and epipolar_levels must be at least 1, "
          "got ",
          o.epipolar_grid, ", ", o.epipolar_radius, ", ", o.epipolar_levels);
    check(o.epipolar_floor >= 0 && o.epipolar_cauchy > 0 && o.epipolar_switch >= 0,
          "align_rotation: epipolar_floor and epipolar_switch must be at least 0 and "
          "epipolar_cauchy positive, got ",
          o.epipolar_floor, ", ", o.epipolar_switch, ", ", o.epipolar_cauchy);
    return detail::align_rotation_epipolar(tgt, ref, H, W, K, o);
  }
  return detail::align_rotation_direct(tgt, ref, H, W, K, o);
}

// The direct alignment by central differences of the warped reference (step 1e-4 rad), whatever
// o.method: the plain version of align_rotation_direct.
inline Eigen::Matrix3d align_rotation_naive(const float* tgt, const float* ref, Index H, Index W,
                                            const Eigen::Matrix3d& K, const AlignOptions& o = {}) {
  check(H >= 2 && W >= 2, "align_rotation: images must be at least 2 x 2, got ", H, " x ", W);
  std::vector<detail::AlignLevel> levels =
      detail::align_pyramid(tgt, ref, H, W, K, o.coarsest_side);
  const double h = 1e-4;
  const auto prepare = [h](const detail::AlignLevel& l, const Eigen::Matrix3d& R) {
    return [&l, R, h](Index x, Index y, Eigen::Vector3d& J, double& e) {
      const Eigen::Matrix3d Ki = l.K.inverse();
      double u, v;
      if (!detail::warp_pixel(l, l.K * R * Ki, double(x), double(y), u, v)) return false;
      for (int c = 0; c < 3; ++c) {
        double val[2];
        for (int s = 0; s < 2; ++s) {
          Eigen::Vector3d dv = Eigen::Vector3d::Zero();
          dv(c) = s ? -h : h;
          double us, vs;
          if (!detail::warp_pixel(l, l.K * R * detail::so3_exp(dv) * Ki, double(x), double(y), us,
                                  vs))
            return false;
          val[s] = detail::bilinear(l.ref.data(), l.h, l.w, us, vs);
        }
        J(c) = (val[0] - val[1]) / (2 * h);
      }
      e = detail::bilinear(l.ref.data(), l.h, l.w, u, v) - l.tgt[std::size_t(y * l.w + x)];
      return true;
    };
  };
  return detail::align_levels(levels, o, prepare);
}

// R_n·m: the motion of a whole pair from the motion m (4 × 4) that the pose net gives for the
// pair derotated by R_n, the n-th rotation of R (N, 3, 3).
template <class T>
Eigen::Matrix4d rotated_motion(const Tensor<T>& R, Index n, const Eigen::Matrix4d& m) {
  Eigen::Matrix4d Rn = Eigen::Matrix4d::Identity();
  for (int i = 0; i < 9; ++i) Rn(i / 3, i % 3) = double(R[n * 9 + i]);
  return Rn * m;
}

// The alignment that derotated pairs are made with, in training, evaluation and inference alike:
// the epipolar estimate, which a forward translation's parallax does not pull (docs/experiments.md,
// "An epipolar rotation estimate").
inline AlignOptions derotation_options() {
  AlignOptions o;
  o.method = AlignMethod::Epipolar;
  return o;
}

// tgt, ref (N, C, H, W), K (N, 3, 3) -> (N, 3, 3): each pair's rotation (align_rotation of the
// channels' means).
template <class T>
Tensor<T> align_rotations(const Tensor<T>& tgt, const Tensor<T>& ref, const Tensor<T>& K,
                          const AlignOptions& o = {}) {
  check(tgt.rank() == 4 && tgt.shape() == ref.shape(), "align_rotations: tgt ", tgt.shape().str(),
        " and ref ", ref.shape().str(), " must be the same (N, C, H, W)");
  const Index N = tgt.dim(0), C = tgt.dim(1), H = tgt.dim(2), W = tgt.dim(3);
  check(K.rank() == 3 && K.dim(0) == N && K.dim(1) == 3 && K.dim(2) == 3,
        "align_rotations: K must be (", N, ", 3, 3), got ", K.shape().str());
  Tensor<T> R({N, 3, 3});
  parallel_for(
      N,
      [&](Index n) {
        std::vector<float> a(std::size_t(H * W), 0.f), b(std::size_t(H * W), 0.f);
        for (Index c = 0; c < C; ++c)
          for (Index i = 0; i < H * W; ++i) {
            a[std::size_t(i)] += float(tgt[(n * C + c) * H * W + i]) / float(C);
            b[std::size_t(i)] += float(ref[(n * C + c) * H * W + i]) / float(C);
          }
        Eigen::Matrix3d Kn;
        for (int i = 0; i < 9; ++i) Kn(i / 3, i % 3) = double(K[n * 9 + i]);
        const Eigen::Matrix3d Rn = align_rotation(a.data(), b.data(), H, W, Kn, o);
        for (int i = 0; i < 9; ++i) R[n * 9 + i] = T(Rn(i / 3, i % 3));
      },
      N * H * W * 100);
  return R;
}

// img (N, C, H, W), K (N, 3, 3), R (N, 3, 3) -> (N, C, H, W): out(p) = img(K·R·K⁻¹·p), bilinear,
// positions clamped to the image.
template <class T>
Tensor<T> rotate_images(const Tensor<T>& img, const Tensor<T>& K, const Tensor<T>& R) {
  check(img.rank() == 4, "rotate_images: img must be (N, C, H, W), got ", img.shape().str());
  const Index N = img.dim(0), C = img.dim(1), H = img.dim(2), W = img.dim(3);
  check(H >= 2 && W >= 2, "rotate_images: images must be at least 2 x 2, got ", H, " x ", W);
  check(K.rank() == 3 && K.dim(0) == N && K.dim(1) == 3 && K.dim(2) == 3,
        "rotate_images: K must be (", N, ", 3, 3), got ", K.shape().str());
  check(R.rank() == 3 && R.dim(0) == N && R.dim(1) == 3 && R.dim(2) == 3,
        "rotate_images: R must be (", N, ", 3, 3), got ", R.shape().str());
  Tensor<T> out(img.shape());
  parallel_for(
      N,
      [&](Index n) {
        Eigen::Matrix3d Kn, Rn;
        for (int i = 0; i < 9; ++i)
          Kn(i / 3, i % 3) = double(K[n * 9 + i]), Rn(i / 3, i % 3) = double(R[n * 9 + i]);
        const Eigen::Matrix3d M = Kn * Rn * Kn.inverse();
        for (Index y = 0; y < H; ++y)
          for (Index x = 0; x < W; ++x) {
            const Eigen::Vector3d w = M * Eigen::Vector3d(double(x), double(y), 1);
            // Behind the camera (a rotation over 90 degrees) samples the nearest corner: clamped.
            const double z = w(2) > 1e-9 ? w(2) : 1e-9;
            const double u = std::clamp(w(0) / z, 0.0, double(W - 1));
            const double v = std::clamp(w(1) / z, 0.0, double(H - 1));
            for (Index c = 0; c < C; ++c)
              out[((n * C + c) * H + y) * W + x] =
                  T(detail::bilinear(img.data() + (n * C + c) * H * W, H, W, u, v));
          }
      },
      N * C * H * W * 20);
  return out;
}

// R (N, 3, 3) -> Rᵀ per item: the rotation of the pair the other way round.
template <class T>
Tensor<T> transpose_rotations(const Tensor<T>& R) {
  check(R.rank() == 3 && R.dim(1) == 3 && R.dim(2) == 3,
        "transpose_rotations: R must be (N, 3, 3), got ", R.shape().str());
  Tensor<T> out(R.shape());
  for (Index n = 0; n < R.dim(0); ++n)
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) out[n * 9 + i * 3 + j] = R[n * 9 + j * 3 + i];
  return out;
}

}  // namespace tsfm
