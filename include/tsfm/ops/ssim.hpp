// SSIM loss map: clamp((1 - SSIM(x, y)) / 2, 0, 1) per pixel, with SSIM over the 3×3 windows of
// x and y reflection-padded by 1 (PyTorch ReflectionPad2d(1) then avg_pool2d(3, 1)):
//   S = (2·μx·μy + C1)(2·σxy + C2) / ((μx² + μy² + C1)(σx² + σy² + C2)),  C1 = 0.01², C2 = 0.03²,
//   σx² = E[x²] - μx², σy² = E[y²] - μy², σxy = E[xy] - μx·μy (biased, over the 9 window pixels).
//
// Two implementations with one interface:
// - Fused (default): one op. Horizontal 3-sums of x, y, x², y², xy per row, vertical 3-sums per
//   output row, then the map; backward recomputes those sums (nothing is saved beyond the inputs)
//   and applies the adjoint of the box filter to four per-pixel gradient maps.
// - Composite: reflection_pad, a 3×3 mean as a conv2d with a 1/9 kernel, mul, sub, div, clamp —
//   each with its own tested backward; the reference the fused op is held to.
// Conventions: x, y (N, C, H, W) of one shape, H, W >= 2 (reflection needs a neighbour); the map
// has that shape too.
// Threading: tasks are bands of kSsimBand rows of one plane, statically scheduled; a task
// recomputes its halo rows and writes only its own rows, so results do not depend on the thread
// count.
#pragma once
#include <algorithm>
#include <vector>

#include "../core/parallel.hpp"
#include "../core/tape.hpp"
#include "conv.hpp"
#include "elementwise.hpp"
#include "pad.hpp"
#include "shape.hpp"

namespace tsfm {

enum class SsimImpl { Fused, Composite };

namespace detail {

constexpr double kSsimC1 = 0.01 * 0.01, kSsimC2 = 0.03 * 0.03;
constexpr Index kSsimBand = 32;

// h[j] = s[j-1] + s[j] + s[j+1], reflected at the ends (s[-1] = s[1], s[W] = s[W-2]); W >= 2.
template <class T>
inline void box3(T* h, const T* s, Index W) {
  h[0] = s[1] + s[0] + s[1];
  for (Index j = 1; j + 1 < W; ++j) h[j] = s[j - 1] + s[j] + s[j + 1];
  h[W - 1] = s[W - 2] + s[W - 1] + s[W - 2];
}

// The adjoint of box3: a[k] = Σ_j [s[k] is read by h[j]]·g[j], the reflected reads counted:
// s[1] is read twice by h[0], s[W-2] twice by h[W-1].
template <class T>
inline void box3_adjoint(T* a, const T* g, Index W) {
  for (Index k = 1; k + 1 < W; ++k) a[k] = g[k - 1] + g[k] + g[k + 1];
  a[0] = g[0] + g[1];
  a[W - 1] = g[W - 2] + g[W - 1];
  a[1] += g[0];
  a[W - 2] += g[W - 1];
}

// The terms of the map at one pixel from the five window sums (9× the means).
template <class T>
struct SsimTerms {
  T mx, my, A1, A2, B1, B2, S, v;
};
template <class T>
inline SsimTerms<T> ssim_terms(T sx, T sy, T sxx, T syy, T sxy) {
  constexpr T ninth = T(1) / T(9), C1 = T(kSsimC1), C2 = T(kSsimC2);
  SsimTerms<T> t;
  t.mx = sx * ninth;
  t.my = sy * ninth;
  const T vx = sxx * ninth - t.mx * t.mx, vy = syy * ninth - t.my * t.my;
  const T cxy = sxy * ninth - t.mx * t.my;
  t.A1 = 2 * t.mx * t.my + C1;
  t.A2 = 2 * cxy + C2;
  t.B1 = t.mx * t.mx + t.my * t.my + C1;
  t.B2 = vx + vy + C2;
  t.S = (t.A1 * t.A2) / (t.B1 * t.B2);
  t.v = (1 - t.S) / 2;
  return t;
}

// Per-thread scratch: horizontal sums of x, y, x², y², xy for a band and its halo, four gradient
// maps after the horizontal adjoint, and product rows.
template <class T>
struct SsimScratch {
  std::vector<T> hs, gh, row;
  explicit SsimScratch(Index W)
      : hs(static_cast<std::size_t>(5 * (kSsimBand + 4) * W)),
        gh(static_cast<std::size_t>(4 * (kSsimBand + 2) * W)),
        row(static_cast<std::size_t>(7 * W)) {}
};

// Horizontal sums of rows [a0, a1] of one plane into hs (5 blocks of (a1 - a0 + 1) rows of W).
template <class T>
void ssim_row_sums(SsimScratch<T>& s, const T* x, const T* y, Index a0, Index a1, Index W) {
  const Index R = a1 - a0 + 1;
  T* xx = s.row.data();
  T* yy = xx + W;
  T* xy = yy + W;
  for (Index r = a0; r <= a1; ++r) {
    const T* xr = x + r * W;
    const T* yr = y + r * W;
    for (Index j = 0; j < W; ++j) {
      xx[j] = xr[j] * xr[j];
      yy[j] = yr[j] * yr[j];
      xy[j] = xr[j] * yr[j];
    }
    T* h = s.hs.data() + (r - a0) * W;
    box3(h, xr, W);
    box3(h + R * W, yr, W);
    box3(h + 2 * R * W, xx, W);
    box3(h + 3 * R * W, yy, W);
    box3(h + 4 * R * W, xy, W);
  }
}

// Runs task(nc, r0, r1, scratch) over every band of every plane.
template <class T, class F>
void ssim_for_bands(Index NC, Index H, Index W, F&& task) {
  const Index bands = (H + kSsimBand - 1) / kSsimBand, tasks = NC * bands;
  const bool par = max_threads() > 1 && tasks > 1 && NC * H * W >= (Index(1) << 14);
  (void)par;
#pragma omp parallel if (par)
  {
    SsimScratch<T> s(W);
#pragma omp for schedule(static)
    for (Index t = 0; t < tasks; ++t) {
      const Index r0 = (t % bands) * kSsimBand;
      task(t / bands, r0, std::min(H, r0 + kSsimBand), s);
    }
  }
}

// ---- fused -----------------------------------------------------------------------------------

// x, y (N, C, H, W) -> out (N, C, H, W)
template <class T>
void ssim_forward(Tensor<T>& out, const Tensor<T>& x, const Tensor<T>& y) {
  const Index H = x.h(), W = x.w(), HW = H * W;
  ssim_for_bands<T>(x.n() * x.c(), H, W, [&](Index nc, Index r0, Index r1, SsimScratch<T>& s) {
    const Index a0 = std::max<Index>(0, r0 - 1), a1 = std::min(H - 1, r1), R = a1 - a0 + 1;
    ssim_row_sums(s, x.data() + nc * HW, y.data() + nc * HW, a0, a1, W);
    for (Index i = r0; i < r1; ++i) {
      const Index u = reflect(i - 1, H) - a0, c = i - a0, d = reflect(i + 1, H) - a0;
      const T* h = s.hs.data();
      T* o = out.data() + nc * HW + i * W;
#pragma omp simd
      for (Index j = 0; j < W; ++j) {
        T q[5];
        for (int k = 0; k < 5; ++k) {
          const T* hk = h + k * R * W;
          q[k] = hk[u * W + j] + hk[c * W + j] + hk[d * W + j];
        }
        const T v = ssim_terms(q[0], q[1], q[2], q[3], q[4]).v;
        o[j] = std::min(std::max(v, T(0)), T(1));
      }
    }
  });
}

// With g = dOut where 0 <= v <= 1 (else 0), gS = ∂L/∂S = -g/2, D = B1·B2:
//   a1 = gS·A2/D, a2 = gS·A1/D, b1 = -gS·S/B1, b2 = -gS·S/B2   (∂L/∂A1, ∂L/∂A2, ∂L/∂B1, ∂L/∂B2)
//   ∂L/∂μx = 2μy(a1 - a2) + 2μx(b1 - b2),  ∂L/∂μy = 2μx(a1 - a2) + 2μy(b1 - b2),
//   ∂L/∂E[x²] = ∂L/∂E[y²] = b2,  ∂L/∂E[xy] = 2·a2.
// Each mean is a box sum / 9, whose adjoint B* spreads a map back over the windows, so
//   dX += B*(∂L/∂μx)/9 + 2x·B*(b2)/9 + y·B*(2a2)/9,
//   dY += B*(∂L/∂μy)/9 + 2y·B*(b2)/9 + x·B*(2a2)/9.
// B* is separable: box3_adjoint along each row of the maps, then along the columns.
template <class T>
void ssim_backward(Tensor<T>* dX, Tensor<T>* dY, const Tensor<T>& dOut, const Tensor<T>& x,
                   const Tensor<T>& y) {
  const Index H = x.h(), W = x.w(), HW = H * W;
  ssim_for_bands<T>(x.n() * x.c(), H, W, [&](Index nc, Index k0, Index k1, SsimScratch<T>& s) {
    // Rows [k0, k1) of dX read the gradient maps of rows [g0, g1], which read sums of [a0, a1].
    const Index g0 = std::max<Index>(0, k0 - 1), g1 = std::min(H - 1, k1), G = g1 - g0 + 1;
    const Index a0 = std::max<Index>(0, g0 - 1), a1 = std::min(H - 1, g1 + 1), R = a1 - a0 + 1;
    const T* xp = x.data() + nc * HW;
    const T* yp = y.data() + nc * HW;
    ssim_row_sums(s, xp, yp, a0, a1, W);
    T* gm = s.row.data() + 3 * W;  // 4 rows: ∂L/∂μx, ∂L/∂μy, b2, 2·a2
    for (Index i = g0; i <= g1; ++i) {
      const Index u = reflect(i - 1, H) - a0, c = i - a0, d = reflect(i + 1, H) - a0;
      const T* h = s.hs.data();
      const T* go = dOut.data() + nc * HW + i * W;
#pragma omp simd
      for (Index j = 0; j < W; ++j) {
        T q[5];
        for (int k = 0; k < 5; ++k) {
          const T* hk = h + k * R * W;
          q[k] = hk[u * W + j] + hk[c * W + j] + hk[d * W + j];
        }
        const SsimTerms<T> t = ssim_terms(q[0], q[1], q[2], q[3], q[4]);
        const T g = (t.v >= 0 && t.v <= 1) ? go[j] : T(0);
        const T gS = -g / 2, D = t.B1 * t.B2;
        const T a1 = gS * t.A2 / D, a2 = gS * t.A1 / D;
        const T b1 = -gS * t.S / t.B1, b2 = -gS * t.S / t.B2;
        gm[j] = 2 * t.my * (a1 - a2) + 2 * t.mx * (b1 - b2);
        gm[W + j] = 2 * t.mx * (a1 - a2) + 2 * t.my * (b1 - b2);
        gm[2 * W + j] = b2;
        gm[3 * W + j] = 2 * a2;
      }
      for (int k = 0; k < 4; ++k) box3_adjoint(s.gh.data() + (k * G + i - g0) * W, gm + k * W, W);
    }
    // Column adjoint: source row k is read by output rows k-1, k, k+1, and once more by row 0
    // (k = 1) or row H-1 (k = H-2) through the reflection.
    constexpr T ninth = T(1) / T(9);
    for (Index k = k0; k < k1; ++k) {
      const T cu = k >= 1 ? T(1 + (k == 1)) : T(0), cd = k + 1 < H ? T(1 + (k == H - 2)) : T(0);
      const Index u = std::max<Index>(k - 1, g0) - g0, c = k - g0, d = std::min(k + 1, g1) - g0;
      const T* gh = s.gh.data();
      const T* xr = xp + k * W;
      const T* yr = yp + k * W;
      T* dx = dX ? dX->data() + nc * HW + k * W : nullptr;
      T* dy = dY ? dY->data() + nc * HW + k * W : nullptr;
      const T* m0 = gh;
      const T* m1 = gh + G * W;
      const T* m2 = gh + 2 * G * W;
      const T* m3 = gh + 3 * G * W;
#pragma omp simd
      for (Index j = 0; j < W; ++j) {
        const T A0 = cu * m0[u * W + j] + m0[c * W + j] + cd * m0[d * W + j];
        const T A1 = cu * m1[u * W + j] + m1[c * W + j] + cd * m1[d * W + j];
        const T A2 = cu * m2[u * W + j] + m2[c * W + j] + cd * m2[d * W + j];
        const T A3 = cu * m3[u * W + j] + m3[c * W + j] + cd * m3[d * W + j];
        if (dx) dx[j] += (A0 + 2 * xr[j] * A2 + yr[j] * A3) * ninth;
        if (dy) dy[j] += (A1 + 2 * yr[j] * A2 + xr[j] * A3) * ninth;
      }
    }
  });
}

template <class T>
void check_ssim(const Shape& x, const Shape& y) {
  check(x.rank() == 4, "ssim_loss: x must be (N, C, H, W), got ", x.str());
  check(x == y, "ssim_loss: x ", x.str(), " and y ", y.str(), " must have the same shape");
  check(x[2] >= 2 && x[3] >= 2, "ssim_loss: H and W must be at least 2 for the reflection, got ",
        x.str());
}

// ---- composite reference -----------------------------------------------------------------------

// a (N, C, H + 2, W + 2) -> the 3×3 means (N, C, H, W), as one conv2d per plane.
template <class T>
Var<T> box_mean3(const Var<T>& a) {
  const Shape& s = a.shape();
  const Var<T> k(Tensor<T>(Shape{1, 1, 3, 3}, T(1) / T(9)));
  const Var<T> m =
      conv2d(reshape(a, Shape{s[0] * s[1], 1, s[2], s[3]}), k, Conv2dArgs{1, 0}, ConvImpl::Naive);
  return reshape(m, Shape{s[0], s[1], s[2] - 2, s[3] - 2});
}

}  // namespace detail

// x, y (N, C, H, W) -> the SSIM loss map (N, C, H, W)
template <class T>
Var<T> ssim_loss(const Var<T>& x, const Var<T>& y, SsimImpl impl = SsimImpl::Fused) {
  detail::check_ssim<T>(x.shape(), y.shape());
  if (impl == SsimImpl::Composite) {
    const T C1 = T(detail::kSsimC1), C2 = T(detail::kSsimC2);
    const Var<T> xp = reflection_pad(x, 1), yp = reflection_pad(y, 1);
    const Var<T> mx = detail::box_mean3(xp), my = detail::box_mean3(yp);
    const Var<T> vx = detail::box_mean3(xp * xp) - mx * mx;
    const Var<T> vy = detail::box_mean3(yp * yp) - my * my;
    const Var<T> cxy = detail::box_mean3(xp * yp) - mx * my;
    const Var<T> num = (T(2) * mx * my + C1) * (T(2) * cxy + C2);
    const Var<T> den = (mx * mx + my * my + C1) * (vx + vy + C2);
    return clamp((T(1) - num / den) * T(0.5), T(0), T(1));
  }
  Tensor<T> out(x.shape());
  detail::ssim_forward(out, x.value(), y.value());
  return detail::record<T>("ssim_loss", std::move(out), {x, y}, [](Node<T>& self) {
    detail::ssim_backward(detail::input_grad(self, 0), detail::input_grad(self, 1), self.grad,
                          detail::input_value(self, 0), detail::input_value(self, 1));
  });
}

// ---- explicit instantiations -----------------------------------------------------------------
// The kernels in float and double; the project's own targets (TSFM_COMPILED) take them from
// src/kernels_*.cpp, compiled once (ops/conv.hpp says more).
#define TSFM_SSIM_KERNELS(EXTERN, T)                                                            \
  EXTERN template void detail::ssim_forward<T>(Tensor<T>&, const Tensor<T>&, const Tensor<T>&); \
  EXTERN template void detail::ssim_backward<T>(Tensor<T>*, Tensor<T>*, const Tensor<T>&,       \
                                                const Tensor<T>&, const Tensor<T>&);
#if defined(TSFM_COMPILED) && !defined(TSFM_INSTANTIATE_SSIM)
TSFM_SSIM_KERNELS(extern, float)
TSFM_SSIM_KERNELS(extern, double)
#endif

}  // namespace tsfm
