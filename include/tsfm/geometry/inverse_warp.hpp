// Inverse warp (SC-SfMLearner's inverse_warp2, sampled pixel-exactly): the reference image seen
// from the target camera. For each target pixel p = (j, i) of image n, with P = [R | t] the
// target → reference motion and K the intrinsics:
//   X = D(p)·K⁻¹·[j, i, 1]ᵀ,  X' = R·X + t,  computed_depth = max(X'_z, 1e-3),
//   u = (K·X')_xy / computed_depth,  valid = 0 ≤ u_x ≤ W-1 and 0 ≤ u_y ≤ H-1,
//   warped = img sampled at u, projected_depth = ref_depth sampled at u (bilinear, zeros
//   padding, integer coordinates at pixel centres; see ops/sampler.hpp).
// An invalid point samples 0 and passes no gradient to u (computed_depth still has one).
// Gradients reach img, depth, ref_depth and the pose; none reaches K or valid.
// K must be a pinhole matrix (last row [0 0 1]), so (K·X')_z = X'_z.
//
// Two implementations:
// - Fused (the fast path): a row of target pixels at a time, projected, its sampler taps
//   computed (ops/sampler.hpp), then one pass samples the image's channels and the reference
//   depth together. Per image the projection folds to q = D·A·[j, i, 1]ᵀ + b with A = K·R·K⁻¹,
//   b = K·t; backward recomputes it, takes dA and db, and maps them back: dR = Kᵀ·dA·K⁻ᵀ,
//   dt = Kᵀ·db. Nothing is saved between forward and backward but the inputs.
// - Composite (the reference): project_pixels (plain loops over X, X', K·X') gives the grid,
//   NaN where invalid, and computed_depth; grid_sample (naive) then samples img and ref_depth.
// Threading: the fused forward runs over N·H rows; its backward scatters into the image
// gradients and sums pose gradients per image, so each thread owns whole images (deterministic,
// no atomics). The composite path runs serially.
#pragma once
#include <Eigen/Core>
#include <Eigen/LU>
#include <algorithm>
#include <cmath>
#include <limits>
#include <memory>
#include <vector>

#include "../core/parallel.hpp"
#include "../core/tape.hpp"
#include "../ops/sampler.hpp"
#include "pose.hpp"

namespace tsfm {

enum class WarpImpl { Fused, Composite };

constexpr double kWarpMinDepth = 1e-3;  // the clamp of computed_depth

template <class T>
struct WarpResult {
  Var<T> warped;           // (N, C, H, W)
  Tensor<T> valid;         // (N, 1, H, W), 1 where u lies in the image, else 0
  Var<T> projected_depth;  // (N, 1, H, W), ref_depth sampled at u
  Var<T> computed_depth;   // (N, 1, H, W), max(X'_z, 1e-3)
};

template <class T>
struct Projection {
  Var<T> grid;            // (N, H, W, 2), u in pixels; NaN (both coordinates) where invalid
  Var<T> computed_depth;  // (N, 1, H, W)
  Tensor<T> valid;        // (N, 1, H, W)
};

namespace detail {

// Throws unless K is (N, 3, 3) of finite, invertible pinhole matrices (last row [0 0 1]).
template <class T>
void check_intrinsics(const Tensor<T>& K, Index N, const char* op) {
  check(K.rank() == 3 && K.dim(0) == N && K.dim(1) == 3 && K.dim(2) == 3, op, ": K must be (", N,
        ", 3, 3), got ", K.shape().str());
  for (Index n = 0; n < N; ++n) {
    const T* k = K.data() + n * 9;
    const Eigen::Map<const Eigen::Matrix<T, 3, 3, Eigen::RowMajor>> m(k);
    check(m.allFinite(), op, ": K[", n, "] has a non-finite entry");
    check(k[6] == 0 && k[7] == 0 && k[8] == 1, op, ": K[", n,
          "] must have last row [0, 0, 1], got [", k[6], ", ", k[7], ", ", k[8], "]");
    check(invertibility(m) > kSingular, op, ": K[", n, "] is singular (det ",
          double(m.template cast<double>().determinant()), "), expected invertible intrinsics");
  }
}

// The pose argument: (N, 6) vectors or (N, 3, 4) matrices.
template <class T>
Var<T> pose_matrix(const Var<T>& pose, Index N, const char* op) {
  const Shape& s = pose.shape();
  const bool vec = s.rank() == 2 && s[0] == N && s[1] == 6;
  const bool mat = s.rank() == 3 && s[0] == N && s[1] == 3 && s[2] == 4;
  check(vec || mat, op, ": pose must be (", N, ", 6) or (", N, ", 3, 4), got ", s.str());
  return vec ? pose_vec2mat(pose) : pose;
}

inline void check_depth(const Shape& depth, const Shape& img, const char* op, const char* arg) {
  check(depth == Shape{img[0], 1, img[2], img[3]}, op, ": ", arg, " must be (", img[0], ", 1, ",
        img[2], ", ", img[3], ") for img ", img.str(), ", got ", depth.str());
}

// Per image: q = D·A·[j, i, 1]ᵀ + b with A = K·R·K⁻¹ and b = K·t.
struct WarpCamera {
  Eigen::Matrix3d K, Kinv, A;
  Eigen::Vector3d b;
};

template <class T>
std::vector<WarpCamera> warp_cameras(const Tensor<T>& P, const Tensor<T>& K) {
  std::vector<WarpCamera> cams(static_cast<std::size_t>(P.dim(0)));
  for (Index n = 0; n < P.dim(0); ++n) {
    WarpCamera& c = cams[static_cast<std::size_t>(n)];
    for (int r = 0; r < 3; ++r)
      for (int k = 0; k < 3; ++k) c.K(r, k) = K[n * 9 + r * 3 + k];
    const Mat4<double> Pn = se3_at(P, n).template cast<double>();
    c.Kinv = c.K.inverse();
    c.A = c.K * Pn.topLeftCorner<3, 3>() * c.Kinv;
    c.b = c.K * Pn.topRightCorner<3, 1>();
  }
  return cams;
}

// Row scratch of the fused kernels, per target pixel j of one row: r = A·[j, i, 1]ᵀ, q_z,
// cz = max(q_z, 1e-3), u and v (NaN where invalid); in backward the gradients to u, v and q.
template <class T>
struct WarpRow {
  ScratchVec<T> rx, ry, rz, qz, cz, u, v, gu, gv, gqx, gqy, gqz, zero, cols;
  void resize(Index n) {
    for (auto* x : {&rx, &ry, &rz, &qz, &cz, &u, &v, &gu, &gv, &gqx, &gqy, &gqz, &zero, &cols})
      x->assign(static_cast<std::size_t>(n), T(0));
    for (Index j = 0; j < n; ++j) cols[static_cast<std::size_t>(j)] = T(j);
  }
};

template <class T>
WarpRow<T>& scratch_warp_row(Index n) {
  thread_local WarpRow<T> row;
  if (static_cast<Index>(row.u.size()) < n) row.resize(n);
  return row;
}

// Projects row i of one image (depth d (W)) with a = A row-major (9), b (3). Restrict-qualified
// outputs and no branches, so that it vectorizes.
template <class T>
void project_row_kernel(T* __restrict rx, T* __restrict ry, T* __restrict rz, T* __restrict qz,
                        T* __restrict cz, T* __restrict u, T* __restrict v, const T* __restrict d,
                        const T* a, const T* b, Index i, Index H, Index W) {
  const T ti = T(i), xmax = T(W - 1), ymax = T(H - 1), nan = std::numeric_limits<T>::quiet_NaN();
  const T a0 = a[0], a3 = a[3], a6 = a[6], b0 = b[0], b1 = b[1], b2 = b[2];
  const T cx = a[1] * ti + a[2], cy = a[4] * ti + a[5], c0 = a[7] * ti + a[8];
  for (Index j = 0; j < W; ++j) {
    const T tj = T(j);
    const T x = a0 * tj + cx, y = a3 * tj + cy, z = a6 * tj + c0;
    const T qx = d[j] * x + b0, qy = d[j] * y + b1, q = d[j] * z + b2;
    const T c = std::max(q, T(kWarpMinDepth));  // NaN stays NaN, as torch.clamp
    const T uj = qx / c, vj = qy / c;
    const bool ok = (uj >= 0) & (uj <= xmax) & (vj >= 0) & (vj <= ymax);
    rx[j] = x, ry[j] = y, rz[j] = z, qz[j] = q, cz[j] = c;
    u[j] = ok ? uj : nan;
    v[j] = ok ? vj : nan;
  }
}

template <class T>
void project_row(WarpRow<T>& w, const T* a, const T* b, const T* d, Index i, Index H, Index W) {
  project_row_kernel(w.rx.data(), w.ry.data(), w.rz.data(), w.qz.data(), w.cz.data(), w.u.data(),
                     w.v.data(), d, a, b, i, H, W);
}

// Through u = q_xy / cz and cz = max(q_z, 1e-3), per pixel (u, v read as 0 where invalid, where
// du = dv = 0): dq_xy = (du, dv) / cz, dq_z = [q_z ≥ 1e-3]·(dComputed - (du·u + dv·v) / cz);
// then through q = D·r + b: dD += <dq, r> (when kDepth).
template <bool kDepth, class T>
void chain_row_kernel(T* __restrict gqx, T* __restrict gqy, T* __restrict gqz, T* __restrict dd,
                      const T* __restrict gu, const T* __restrict gv, const T* __restrict gc,
                      const T* __restrict u, const T* __restrict v, const T* __restrict cz,
                      const T* __restrict qz, const T* __restrict rx, const T* __restrict ry,
                      const T* __restrict rz, Index W) {
  for (Index j = 0; j < W; ++j) {
    const T uj = u[j] == u[j] ? u[j] : T(0), vj = v[j] == v[j] ? v[j] : T(0);
    const T x = gu[j] / cz[j], y = gv[j] / cz[j];
    const T dcz = gc[j] - (x * uj + y * vj);
    const T z = qz[j] >= T(kWarpMinDepth) ? dcz : T(0);
    gqx[j] = x, gqy[j] = y, gqz[j] = z;
    if constexpr (kDepth) dd[j] += x * rx[j] + y * ry[j] + z * rz[j];
  }
}

template <class T>
struct WarpCoeffs {
  T a[9], b[3];
};

template <class T>
std::vector<WarpCoeffs<T>> warp_coeffs(const std::vector<WarpCamera>& cams) {
  std::vector<WarpCoeffs<T>> co(cams.size());
  for (std::size_t n = 0; n < cams.size(); ++n) {
    for (int r = 0; r < 3; ++r) {
      for (int k = 0; k < 3; ++k) co[n].a[r * 3 + k] = T(cams[n].A(r, k));
      co[n].b[r] = T(cams[n].b(r));
    }
  }
  return co;
}
}  // namespace detail

// ---- fused kernel ------------------------------------------------------------------------------

// img (N, C, H, W), depth and ref_depth (N, 1, H, W), P (N, 3, 4), K (N, 3, 3)
// -> warped (N, C, H, W); valid, projected_depth, computed_depth (N, 1, H, W)
template <class T>
void inverse_warp_forward(Tensor<T>& warped, Tensor<T>& valid, Tensor<T>& projected_depth,
                          Tensor<T>& computed_depth, const Tensor<T>& img, const Tensor<T>& depth,
                          const Tensor<T>& ref_depth, const Tensor<T>& P, const Tensor<T>& K) {
  const Index C = img.c(), H = img.h(), W = img.w(), HW = H * W;
  const std::vector<detail::WarpCoeffs<T>> co = detail::warp_coeffs<T>(detail::warp_cameras(P, K));
  parallel_for(
      img.n() * H,
      [&](Index row) {
        const Index n = row / H, i = row % H, o = n * HW + i * W;
        const detail::WarpCoeffs<T>& c = co[static_cast<std::size_t>(n)];
        detail::WarpRow<T>& w = detail::scratch_warp_row<T>(W);
        detail::TapRow<T>& t = detail::scratch_taps<T>(W);
        detail::project_row(w, c.a, c.b, depth.data() + o, i, H, W);
        detail::fill_taps(t, w.u.data(), w.v.data(), 1, W, H, W, Padding::Zeros);
        // Planes 0..C-1: the image's channels; plane C: the reference depth.
        for (Index c0 = 0; c0 <= C; c0 += detail::kMaxPlanes) {
          detail::Planes<T> pl;
          for (Index ch = c0; ch <= std::min(C, c0 + detail::kMaxPlanes - 1); ++ch) {
            if (ch < C)
              pl.add(img.data() + (n * C + ch) * HW, warped.data() + (n * C + ch) * HW + i * W);
            else
              pl.add(ref_depth.data() + n * HW, projected_depth.data() + o);
          }
          detail::sample_row(pl, t, W);
        }
        T* cd = computed_depth.data() + o;
        T* val = valid.data() + o;
        for (Index j = 0; j < W; ++j) {
          const auto k = static_cast<std::size_t>(j);
          cd[j] = w.cz[k];
          val[j] =
              t.any[k] ? T(1) : T(0);  // a valid u reads its corner (⌊u_x⌋, ⌊u_y⌋); others nothing
        }
      },
      img.n() * HW * (C * 8 + 60));
}

// Per valid pixel, with S = [img; ref_depth] and dS = [dWarped; dProjected]:
//   dImg, dRefDepth (corner k) += w_k·dS (a scatter);
//   du = Σ_c dS_c·Σ_k ∂w_k/∂x·S_c(k), dv likewise (detail::TapRow);
//   u = q_x/cz, v = q_y/cz:  dq_x = du/cz, dq_y = dv/cz, dcz = dComputed - (du·u + dv·v)/cz;
// every pixel: dq_z = dcz where q_z ≥ 1e-3 (else 0), then with q = D·r + b, r = A·[j, i, 1]ᵀ:
//   dD += <dq, r>,  dA += D·dq·[j, i, 1],  db += dq;  per image dR = Kᵀ·dA·K⁻ᵀ, dt = Kᵀ·db.
// dProjected and dComputed may be null (no gradient arrived); so may any written gradient.
template <class T>
void inverse_warp_backward(Tensor<T>* dImg, Tensor<T>* dDepth, Tensor<T>* dRefDepth, Tensor<T>* dP,
                           const Tensor<T>& dWarped, const Tensor<T>* dProjected,
                           const Tensor<T>* dComputed, const Tensor<T>& img, const Tensor<T>& depth,
                           const Tensor<T>& ref_depth, const Tensor<T>& P, const Tensor<T>& K) {
  const Index C = img.c(), H = img.h(), W = img.w(), HW = H * W;
  const std::vector<detail::WarpCamera> cams = detail::warp_cameras(P, K);
  const std::vector<detail::WarpCoeffs<T>> co = detail::warp_coeffs<T>(cams);
  const bool need_u = dDepth || dP;
  parallel_for(
      img.n(),
      [&](Index n) {
        using Arr = Eigen::Array<T, Eigen::Dynamic, 1>;
        using CMap = Eigen::Map<const Arr>;
        const detail::WarpCoeffs<T>& c = co[static_cast<std::size_t>(n)];
        const T* src = img.data() + n * C * HW;
        const T* rd = ref_depth.data() + n * HW;
        T* dsrc = dImg ? dImg->data() + n * C * HW : nullptr;
        T* drd = dRefDepth ? dRefDepth->data() + n * HW : nullptr;
        detail::WarpRow<T>& w = detail::scratch_warp_row<T>(W);
        detail::TapRow<T>& t = detail::scratch_taps<T>(W);
        Eigen::Matrix3d dA = Eigen::Matrix3d::Zero();
        Eigen::Vector3d db = Eigen::Vector3d::Zero();
        for (Index i = 0; i < H; ++i) {
          const Index o = n * HW + i * W;
          const T* d = depth.data() + o;
          detail::project_row(w, c.a, c.b, d, i, H, W);
          detail::fill_taps(t, w.u.data(), w.v.data(), 1, W, H, W, Padding::Zeros);
          T *gu = w.gu.data(), *gv = w.gv.data();
          std::fill(gu, gu + W, T(0));
          std::fill(gv, gv + W, T(0));
          for (Index c0 = 0; c0 <= C; c0 += detail::kMaxPlanes) {
            detail::Planes<T> pl;
            for (Index ch = c0; ch <= std::min(C, c0 + detail::kMaxPlanes - 1); ++ch) {
              if (ch < C)
                pl.add(src + ch * HW, nullptr, dWarped.data() + (n * C + ch) * HW + i * W,
                       dsrc ? dsrc + ch * HW : nullptr);
              else if (dProjected)
                pl.add(rd, nullptr, dProjected->data() + o, drd);
            }
            detail::sample_row_backward(need_u ? gu : nullptr, gv, pl, t, W);
          }
          if (!need_u) continue;
          (dDepth ? detail::chain_row_kernel<true, T>
                  : detail::chain_row_kernel<false, T>)(w.gqx.data(), w.gqy.data(), w.gqz.data(),
                                                        dDepth ? dDepth->data() + o : nullptr, gu,
                                                        gv,
                                                        dComputed ? dComputed->data() + o
                                                                  : w.zero.data(),
                                                        w.u.data(), w.v.data(), w.cz.data(),
                                                        w.qz.data(), w.rx.data(), w.ry.data(),
                                                        w.rz.data(), W);
          // dA += D·dq·[j, i, 1], db += dq, as row sums.
          const CMap D(d, W), J(w.cols.data(), W);
          const T* gq[3] = {w.gqx.data(), w.gqy.data(), w.gqz.data()};
          for (int r = 0; r < 3; ++r) {
            const CMap g(gq[r], W);
            const double s1 = double((D * g).sum());
            dA(r, 0) += double((D * g * J).sum());
            dA(r, 1) += s1 * double(i);
            dA(r, 2) += s1;
            db(r) += double(g.sum());
          }
        }
        if (dP) {
          const detail::WarpCamera& cam = cams[static_cast<std::size_t>(n)];
          const Eigen::Matrix3d dR = cam.K.transpose() * dA * cam.Kinv.transpose();
          const Eigen::Vector3d dt = cam.K.transpose() * db;
          T* g = dP->data() + n * 12;
          for (int r = 0; r < 3; ++r) {
            for (int k = 0; k < 3; ++k) g[r * 4 + k] += T(dR(r, k));
            g[r * 4 + 3] += T(dt(r));
          }
        }
      },
      img.n() * HW * (C * 20 + 80));
}

// ---- composite reference: projection, then the sampler ----------------------------------------

// depth (N, 1, H, W), P (N, 3, 4), K (N, 3, 3) -> grid (N, H, W, 2) (NaN where invalid),
// computed_depth and valid (N, 1, H, W). Plain loops, step by step as in the header note.
template <class T>
void project_pixels_forward_naive(Tensor<T>& grid, Tensor<T>& computed_depth, Tensor<T>& valid,
                                  const Tensor<T>& depth, const Tensor<T>& P, const Tensor<T>& K) {
  using V3 = Eigen::Matrix<T, 3, 1>;
  const Index H = depth.h(), W = depth.w();
  for (Index n = 0; n < depth.n(); ++n) {
    const Mat3<T> Kn = Eigen::Map<const Eigen::Matrix<T, 3, 3, Eigen::RowMajor>>(K.data() + n * 9);
    const Mat3<T> Kinv = Kn.inverse();
    const Mat4<T> Pn = se3_at(P, n);
    for (Index i = 0; i < H; ++i)
      for (Index j = 0; j < W; ++j) {
        const V3 X = depth.at(n, 0, i, j) * (Kinv * V3(T(j), T(i), T(1)));
        const V3 Xr = Pn.template topLeftCorner<3, 3>() * X + Pn.template topRightCorner<3, 1>();
        const V3 q = Kn * Xr;
        const T cz = std::max(Xr(2), T(kWarpMinDepth));
        const T u = q(0) / cz, v = q(1) / cz;
        const bool ok = u >= 0 && u <= T(W - 1) && v >= 0 && v <= T(H - 1);
        T* g = grid.data() + ((n * H + i) * W + j) * 2;
        g[0] = ok ? u : std::numeric_limits<T>::quiet_NaN();
        g[1] = ok ? v : std::numeric_limits<T>::quiet_NaN();
        computed_depth.at(n, 0, i, j) = cz;
        valid.at(n, 0, i, j) = ok ? T(1) : T(0);
      }
  }
}

// Valid points: du, dv = dGrid; dq_xy = (du, dv)/cz; dcz = dComputed - (du·u + dv·v)/cz.
// Every point: dX'_z gets dcz where X'_z ≥ 1e-3; dX' += Kᵀ·dq;
//   dR += dX'·Xᵀ, dt += dX', dD += <Rᵀ·dX', K⁻¹·[j, i, 1]ᵀ>.
template <class T>
void project_pixels_backward_naive(Tensor<T>* dDepth, Tensor<T>* dP, const Tensor<T>* dGrid,
                                   const Tensor<T>* dComputed, const Tensor<T>& depth,
                                   const Tensor<T>& P, const Tensor<T>& K) {
  using V3 = Eigen::Matrix<T, 3, 1>;
  const Index H = depth.h(), W = depth.w();
  for (Index n = 0; n < depth.n(); ++n) {
    const Mat3<T> Kn = Eigen::Map<const Eigen::Matrix<T, 3, 3, Eigen::RowMajor>>(K.data() + n * 9);
    const Mat3<T> Kinv = Kn.inverse();
    const Mat4<T> Pn = se3_at(P, n);
    const Mat3<T> R = Pn.template topLeftCorner<3, 3>();
    Mat3<T> dR = Mat3<T>::Zero();
    V3 dt = V3::Zero();
    for (Index i = 0; i < H; ++i)
      for (Index j = 0; j < W; ++j) {
        const V3 ray = Kinv * V3(T(j), T(i), T(1));
        const V3 X = depth.at(n, 0, i, j) * ray;
        const V3 Xr = R * X + Pn.template topRightCorner<3, 1>();
        const V3 q = Kn * Xr;
        const T cz = std::max(Xr(2), T(kWarpMinDepth));
        const T u = q(0) / cz, v = q(1) / cz;
        const bool ok = u >= 0 && u <= T(W - 1) && v >= 0 && v <= T(H - 1);
        T du = 0, dv = 0;
        if (ok && dGrid) {
          const T* g = dGrid->data() + ((n * H + i) * W + j) * 2;
          du = g[0], dv = g[1];
        }
        const T dcz = (dComputed ? dComputed->at(n, 0, i, j) : T(0)) - (du * u + dv * v) / cz;
        V3 dq(du / cz, dv / cz, T(0));
        V3 dXr = Kn.transpose() * dq;
        if (Xr(2) >= T(kWarpMinDepth)) dXr(2) += dcz;
        dR += dXr * X.transpose();
        dt += dXr;
        if (dDepth) dDepth->at(n, 0, i, j) += (R.transpose() * dXr).dot(ray);
      }
    if (dP)
      for (int r = 0; r < 3; ++r) {
        for (int k = 0; k < 3; ++k) (*dP)[n * 12 + r * 4 + k] += dR(r, k);
        (*dP)[n * 12 + r * 4 + 3] += dt(r);
      }
  }
}

// depth (N, 1, H, W), P (N, 3, 4), K (N, 3, 3) -> the sampling grid of the inverse warp
template <class T>
Projection<T> project_pixels(const Var<T>& depth, const Var<T>& P, const Tensor<T>& K) {
  const Shape& s = depth.shape();
  check(s.rank() == 4 && s[1] == 1, "project_pixels: depth must be (N, 1, H, W), got ", s.str());
  check(P.shape() == Shape{s[0], 3, 4}, "project_pixels: P must be (", s[0], ", 3, 4), got ",
        P.shape().str());
  detail::check_intrinsics(K, s[0], "project_pixels");
  Tensor<T> grid(Shape{s[0], s[2], s[3], 2}), cd(s), valid(s);
  project_pixels_forward_naive(grid, cd, valid, depth.value(), P.value(), K);
  auto slot = std::make_shared<Tensor<T>>();
  Var<T> g =
      detail::record<T>("project_pixels", std::move(grid), {depth, P}, [K, slot](Node<T>& self) {
        const Tensor<T>* dC = slot->numel() ? slot.get() : nullptr;
        project_pixels_backward_naive(detail::input_grad(self, 0), detail::input_grad(self, 1),
                                      &self.grad, dC, detail::input_value(self, 0),
                                      detail::input_value(self, 1), K);
      });
  Var<T> c = detail::side_output<T>("project_pixels.computed_depth", std::move(cd), g, slot);
  return {g, c, std::move(valid)};
}

// ---- op --------------------------------------------------------------------------------------

// img (N, C, H, W) reference image, depth (N, 1, H, W) target depth, ref_depth (N, 1, H, W),
// pose (N, 6) vector or (N, 3, 4) matrix, target → reference; K (N, 3, 3), no gradient.
template <class T>
WarpResult<T> inverse_warp(const Var<T>& img, const Var<T>& depth, const Var<T>& ref_depth,
                           const Var<T>& pose, const Tensor<T>& K,
                           WarpImpl impl = WarpImpl::Fused) {
  const char* op = "inverse_warp";
  const Shape& s = img.shape();
  check(s.rank() == 4 && s[2] >= 1 && s[3] >= 1 && s[2] * s[3] < (Index(1) << 31), op,
        ": img must be (N, C, H, W) with 1 to 2^31 - 1 pixels per plane, got ", s.str());
  detail::check_depth(depth.shape(), s, op, "depth");
  detail::check_depth(ref_depth.shape(), s, op, "ref_depth");
  const Var<T> P = detail::pose_matrix(pose, s[0], op);
  detail::check_intrinsics(K, s[0], op);
  if (impl == WarpImpl::Composite) {
    Projection<T> pr = project_pixels(depth, P, K);
    return {grid_sample(img, pr.grid, Padding::Zeros, SamplerImpl::Naive), std::move(pr.valid),
            grid_sample(ref_depth, pr.grid, Padding::Zeros, SamplerImpl::Naive), pr.computed_depth};
  }
  const Shape s1{s[0], 1, s[2], s[3]};
  Tensor<T> warped(s), valid(s1), pd(s1), cd(s1);
  inverse_warp_forward(warped, valid, pd, cd, img.value(), depth.value(), ref_depth.value(),
                       P.value(), K);
  auto slot_p = std::make_shared<Tensor<T>>(), slot_c = std::make_shared<Tensor<T>>();
  Var<T> w = detail::record<T>(
      op, std::move(warped), {img, depth, ref_depth, P}, [K, slot_p, slot_c](Node<T>& self) {
        using detail::input_grad, detail::input_value;
        inverse_warp_backward(input_grad(self, 0), input_grad(self, 1), input_grad(self, 2),
                              input_grad(self, 3), self.grad,
                              slot_p->numel() ? slot_p.get() : nullptr,
                              slot_c->numel() ? slot_c.get() : nullptr, input_value(self, 0),
                              input_value(self, 1), input_value(self, 2), input_value(self, 3), K);
      });
  Var<T> p = detail::side_output<T>("inverse_warp.projected_depth", std::move(pd), w, slot_p);
  Var<T> c = detail::side_output<T>("inverse_warp.computed_depth", std::move(cd), w, slot_c);
  return {w, std::move(valid), p, c};
}

// ---- explicit instantiations -----------------------------------------------------------------
// The kernels in float and double; the project's own targets (TSFM_COMPILED) take them from
// src/kernels_*.cpp, compiled once (ops/conv.hpp says more).
#define TSFM_INVERSE_WARP_KERNELS(EXTERN, T)                                                    \
  EXTERN template void inverse_warp_forward<T>(                                                 \
      Tensor<T>&, Tensor<T>&, Tensor<T>&, Tensor<T>&, const Tensor<T>&, const Tensor<T>&,       \
      const Tensor<T>&, const Tensor<T>&, const Tensor<T>&);                                    \
  EXTERN template void inverse_warp_backward<T>(                                                \
      Tensor<T>*, Tensor<T>*, Tensor<T>*, Tensor<T>*, const Tensor<T>&, const Tensor<T>*,       \
      const Tensor<T>*, const Tensor<T>&, const Tensor<T>&, const Tensor<T>&, const Tensor<T>&, \
      const Tensor<T>&);
#if defined(TSFM_COMPILED) && !defined(TSFM_INSTANTIATE_INVERSE_WARP)
TSFM_INVERSE_WARP_KERNELS(extern, float)
TSFM_INVERSE_WARP_KERNELS(extern, double)
#endif

}  // namespace tsfm
