// Bilinear sampling of an image at pixel coordinates (PyTorch grid_sample, bilinear,
// align_corners=True, but in pixel units instead of [-1, 1]).
//
// Conventions: img (N, C, H, W); grid (N, Ho, Wo, 2) holds (x, y) per output pixel, x along the
// width and y along the height, in pixels, integer coordinates at pixel centres, so (j, i) reads
// img(n, c, i, j) exactly. The four corners around (x, y) weigh
//   (1-fx)(1-fy), fx(1-fy), (1-fx)fy, fx·fy   with fx = x - ⌊x⌋, fy = y - ⌊y⌋.
// Padding::Zeros: corners outside the image contribute 0 (to the value and to every gradient).
// Padding::Border: x and y are first clamped to [0, W-1] and [0, H-1]; the gradient to a clamped
// coordinate is 0 (at the bounds too, as PyTorch does).
// A NaN or infinite coordinate, under either padding, samples 0 and passes no gradient to the
// image or to the grid; callers mark points to drop that way. A non-finite image value reaches
// only the samples whose 2×2 window covers it, as in PyTorch.
//
// Two implementations with one interface: grid_sample_*_naive recompute everything per
// (n, c, output pixel), the reference; grid_sample_forward / grid_sample_backward work a row of
// output pixels at a time: the taps of the row (4 offsets, 4 weights and the weight factors of
// the gradient, detail::TapRow) are computed in vectorized loops, then one pass over the row
// reads each point's taps once for all channels (detail::sample_row and its backward).
// Threading: forward over N·Ho output rows. Backward scatters into the image gradient, so each
// thread owns whole images (N split between threads, no atomics): results do not depend on the
// thread count or timing. With one image the backward runs on one thread.
// Image planes must have fewer than 2^31 pixels (offsets are 32-bit).
#pragma once
#include <Eigen/Core>
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <vector>

#include "../core/parallel.hpp"
#include "../core/tape.hpp"

namespace tsfm {

enum class Padding { Zeros, Border };
enum class SamplerImpl { Fast, Naive };

namespace detail {

// The bilinear taps of a row of sample points, in arrays so that the loops filling them
// vectorize. Per point k, with (x0, y0) = ⌊(x, y)⌋, fx, fy the fractions and [·] a corner
// column or row inside the image:
//   wx0 = (1-fx)·[x0], wx1 = fx·[x0+1], wy0 = (1-fy)·[y0], wy1 = fy·[y0+1],
//   ex0 = ∂wx0/∂x = -[x0]·sx, ex1 = [x0+1]·sx, ey0 = -[y0]·sy, ey1 = [y0+1]·sy
//   (s = 0 along a coordinate that Border clamped, else 1);
//   value = Σ_ab w_ab·v_ab with w_ab = wy_a·wx_b, and for A_ab = Σ_c g_c·v_ab,c:
//   Σ_c g_c·∂value_c/∂x = wy0·(ex0·A00 + ex1·A01) + wy1·(ex0·A10 + ex1·A11),
//   Σ_c g_c·∂value_c/∂y = ey0·(wx0·A00 + wx1·A01) + ey1·(wx0·A10 + wx1·A11).
// A corner outside reads a clamped index, always a pixel that an inside corner of the same point
// reads too, with weight 0. any(k) = 0 for points that read nothing (outside, NaN, ±inf).
// Scratch rows are 64-byte aligned, so that Eigen's vectorized loops over them take the same
// path on every thread (results must not depend on the thread count).
template <class T>
using ScratchVec = std::vector<T, Eigen::aligned_allocator<T>>;

template <class T>
struct TapRow {
  // Per point k, one array each (structure of arrays, so that the loops filling them vectorize).
  ScratchVec<T> w00, w01, w10, w11;                  // corner weights
  ScratchVec<T> wx0, wx1, wy0, wy1;                  // their factors
  ScratchVec<T> ex0, ex1, ey0, ey1;                  // the factors' derivatives
  ScratchVec<std::int32_t> o00, o01, o10, o11, any;  // corner offsets in the (H, W) plane
  ScratchVec<T> x, y, xf, yf, sx, sy;                // work space
  void resize(Index n) {
    const auto m = static_cast<std::size_t>(n);
    for (auto* v : {&w00, &w01, &w10, &w11, &wx0, &wx1, &wy0, &wy1, &ex0, &ex1, &ey0, &ey1, &x, &y,
                    &xf, &yf, &sx, &sy})
      v->resize(m);
    for (auto* v : {&o00, &o01, &o10, &o11, &any}) v->resize(m);
  }
};

// One scratch row per thread, reused across calls (grows to the widest row seen).
template <class T>
TapRow<T>& scratch_taps(Index n) {
  thread_local TapRow<T> row;
  if (static_cast<Index>(row.any.size()) < n) row.resize(n);
  return row;
}

// A plain scratch vector per thread, at least n long.
template <class T>
ScratchVec<T>& scratch_row(Index n) {
  thread_local ScratchVec<T> v;
  if (static_cast<Index>(v.size()) < n) v.resize(static_cast<std::size_t>(n));
  return v;
}

// The taps are filled in three loops that vectorize: branch-free, a constant stride, outputs
// marked __restrict, and the floor through Eigen (GCC vectorizes std::floor only without
// trapping math).
// X, Y: the coordinates, clamped (Border) and -2 where no corner is inside; S: the factors s.
template <bool kBorder, int kStride, class T>
void taps_coords(T* __restrict X, T* __restrict Y, T* __restrict SX, T* __restrict SY,
                 const T* __restrict xs, const T* __restrict ys, Index n, Index H, Index W) {
  const T xmax = T(W - 1), ymax = T(H - 1), big = std::numeric_limits<T>::max();
  for (Index k = 0; k < n; ++k) {
    T x = xs[k * kStride], y = ys[k * kStride];
    bool ok;  // Border: finite points; Zeros: points with a corner inside. Both false for NaN.
    if constexpr (kBorder) {
      const T mx = std::abs(x), my = std::abs(y);
      ok = (mx <= big) & (my <= big);
      SX[k] = ((x > 0) & (x < xmax)) ? T(1) : T(0);
      SY[k] = ((y > 0) & (y < ymax)) ? T(1) : T(0);
      x = std::min(std::max(x, T(0)), xmax);
      y = std::min(std::max(y, T(0)), ymax);
    } else {
      ok = (x >= T(-1)) & (x <= T(W)) & (y >= T(-1)) & (y <= T(H));
      SX[k] = T(1);
      SY[k] = T(1);
    }
    X[k] = ok ? x : T(-2);
    Y[k] = ok ? y : T(-2);
  }
}

template <class T>
void taps_weights(T* __restrict w00, T* __restrict w01, T* __restrict w10, T* __restrict w11,
                  T* __restrict wx0, T* __restrict wx1, T* __restrict wy0, T* __restrict wy1,
                  T* __restrict ex0, T* __restrict ex1, T* __restrict ey0, T* __restrict ey1,
                  std::int32_t* __restrict o00, std::int32_t* __restrict o01,
                  std::int32_t* __restrict o10, std::int32_t* __restrict o11,
                  std::int32_t* __restrict any, const T* __restrict X, const T* __restrict XF,
                  const T* __restrict Y, const T* __restrict YF, const T* __restrict SX,
                  const T* __restrict SY, Index n, Index H, Index W) {
  const std::int32_t Wi = static_cast<std::int32_t>(W), Hi = static_cast<std::int32_t>(H);
  for (Index k = 0; k < n; ++k) {
    const T fx = X[k] - XF[k], fy = Y[k] - YF[k];
    const std::int32_t ix = static_cast<std::int32_t>(XF[k]), iy = static_cast<std::int32_t>(YF[k]);
    const bool ax = (ix >= 0) & (ix < Wi), bx = (ix + 1 >= 0) & (ix + 1 < Wi);
    const bool ay = (iy >= 0) & (iy < Hi), by = (iy + 1 >= 0) & (iy + 1 < Hi);
    const T mx0 = ax ? T(1) : T(0), mx1 = bx ? T(1) : T(0);
    const T my0 = ay ? T(1) : T(0), my1 = by ? T(1) : T(0);
    const T a0 = (1 - fx) * mx0, a1 = fx * mx1, b0 = (1 - fy) * my0, b1 = fy * my1;
    w00[k] = b0 * a0;
    w01[k] = b0 * a1;
    w10[k] = b1 * a0;
    w11[k] = b1 * a1;
    wx0[k] = a0;
    wx1[k] = a1;
    wy0[k] = b0;
    wy1[k] = b1;
    ex0[k] = -mx0 * SX[k];
    ex1[k] = mx1 * SX[k];
    ey0[k] = -my0 * SY[k];
    ey1[k] = my1 * SY[k];
    const std::int32_t cx0 = std::min(std::max(ix, 0), Wi - 1);
    const std::int32_t cx1 = std::min(std::max(ix + 1, 0), Wi - 1);
    const std::int32_t ry0 = std::min(std::max(iy, 0), Hi - 1) * Wi;
    const std::int32_t ry1 = std::min(std::max(iy + 1, 0), Hi - 1) * Wi;
    o00[k] = ry0 + cx0;
    o01[k] = ry0 + cx1;
    o10[k] = ry1 + cx0;
    o11[k] = ry1 + cx1;
    any[k] = (ax | bx) & (ay | by);
  }
}

// Taps of the n points (xs[k·stride], ys[k·stride]), stride 1 (two arrays) or 2 (a grid row).
template <class T>
void fill_taps(TapRow<T>& r, const T* xs, const T* ys, Index stride, Index n, Index H, Index W,
               Padding padding) {
  check(stride == 1 || stride == 2, "fill_taps: stride must be 1 or 2, got ", stride);
  T *X = r.x.data(), *Y = r.y.data(), *SX = r.sx.data(), *SY = r.sy.data();
  const bool border = padding == Padding::Border;
  if (stride == 1)
    (border ? taps_coords<true, 1, T> : taps_coords<false, 1, T>)(X, Y, SX, SY, xs, ys, n, H, W);
  else
    (border ? taps_coords<true, 2, T> : taps_coords<false, 2, T>)(X, Y, SX, SY, xs, ys, n, H, W);
  using Arr = Eigen::Array<T, Eigen::Dynamic, 1>;
  Eigen::Map<Arr>(r.xf.data(), n) = Eigen::Map<const Arr>(X, n).floor();
  Eigen::Map<Arr>(r.yf.data(), n) = Eigen::Map<const Arr>(Y, n).floor();
  taps_weights(r.w00.data(), r.w01.data(), r.w10.data(), r.w11.data(), r.wx0.data(), r.wx1.data(),
               r.wy0.data(), r.wy1.data(), r.ex0.data(), r.ex1.data(), r.ey0.data(), r.ey1.data(),
               r.o00.data(), r.o01.data(), r.o10.data(), r.o11.data(), r.any.data(), X, r.xf.data(),
               Y, r.yf.data(), SX, SY, n, H, W);
}

// Up to kMaxPlanes planes sampled at the same points in one pass (the image's channels, and for
// the inverse warp the reference depth too): the taps are loaded once per point for all planes.
constexpr int kMaxPlanes = 8;
template <class T>
struct Planes {
  int count = 0;
  const T* src[kMaxPlanes];  // (H, W) source planes
  T* out[kMaxPlanes];        // forward: the output row of each plane
  const T* g[kMaxPlanes];    // backward: the upstream row of each plane
  T* dsrc[kMaxPlanes];       // backward: the gradient plane of each source, or null
  void add(const T* s, T* o, const T* gr = nullptr, T* ds = nullptr) {
    src[count] = s, out[count] = o, g[count] = gr, dsrc[count] = ds;
    ++count;
  }
};

// out_c[k] = plane c sampled at point k of r (0 where the point reads nothing). kCount > 0: the
// number of planes, known at compile time (the loop over planes unrolls); 0: pl.count.
template <int kCount, class T>
void sample_row_impl(const Planes<T>& pl, const TapRow<T>& r, Index n) {
  const int count = kCount > 0 ? kCount : pl.count;
  const T* __restrict w00 = r.w00.data(), * __restrict w01 = r.w01.data();
  const T* __restrict w10 = r.w10.data(), * __restrict w11 = r.w11.data();
  const std::int32_t* __restrict o00 = r.o00.data(), * __restrict o01 = r.o01.data();
  const std::int32_t* __restrict o10 = r.o10.data(), * __restrict o11 = r.o11.data();
  const std::int32_t* __restrict any = r.any.data();
  for (Index k = 0; k < n; ++k) {
    const T a = w00[k], b = w01[k], c0 = w10[k], d = w11[k];
    const std::int32_t i00 = o00[k], i01 = o01[k], i10 = o10[k], i11 = o11[k];
    const bool inside = any[k];
    for (int c = 0; c < count; ++c) {
      const T* p = pl.src[c];
      const T v = a * p[i00] + b * p[i01] + c0 * p[i10] + d * p[i11];
      pl.out[c][k] = inside ? v : T(0);
    }
  }
}

template <class T>
void sample_row(const Planes<T>& pl, const TapRow<T>& r, Index n) {
  switch (pl.count) {
    case 1: return sample_row_impl<1>(pl, r, n);
    case 3: return sample_row_impl<3>(pl, r, n);
    case 4: return sample_row_impl<4>(pl, r, n);
    default: return sample_row_impl<0>(pl, r, n);
  }
}

// Backward of sample_row for upstream g_c: dsrc_c (where not null) += w_ab·g_c at the corners (a
// scatter), and, when kGrad, gx[k], gy[k] += Σ_c g_c·∂value_c/∂x, ∂value_c/∂y through A_ab (see
// TapRow). kCount as in sample_row_impl.
template <bool kGrad, int kCount, class T>
void sample_row_backward_impl(T* __restrict gx, T* __restrict gy, const Planes<T>& pl,
                              const TapRow<T>& r, Index n) {
  const int count = kCount > 0 ? kCount : pl.count;
  const T* __restrict w00 = r.w00.data(), * __restrict w01 = r.w01.data();
  const T* __restrict w10 = r.w10.data(), * __restrict w11 = r.w11.data();
  const T* __restrict wx0 = r.wx0.data(), * __restrict wx1 = r.wx1.data();
  const T* __restrict wy0 = r.wy0.data(), * __restrict wy1 = r.wy1.data();
  const T* __restrict ex0 = r.ex0.data(), * __restrict ex1 = r.ex1.data();
  const T* __restrict ey0 = r.ey0.data(), * __restrict ey1 = r.ey1.data();
  const std::int32_t* __restrict o00 = r.o00.data(), * __restrict o01 = r.o01.data();
  const std::int32_t* __restrict o10 = r.o10.data(), * __restrict o11 = r.o11.data();
  const std::int32_t* __restrict any = r.any.data();
  for (Index k = 0; k < n; ++k) {
    if (!any[k]) continue;
    const std::int32_t i00 = o00[k], i01 = o01[k], i10 = o10[k], i11 = o11[k];
    T a00 = 0, a01 = 0, a10 = 0, a11 = 0;
    for (int c = 0; c < count; ++c) {
      const T gc = pl.g[c][k];
      if (T* d = pl.dsrc[c]) {
        d[i00] += w00[k] * gc;
        d[i01] += w01[k] * gc;
        d[i10] += w10[k] * gc;
        d[i11] += w11[k] * gc;
      }
      if constexpr (kGrad) {
        const T* p = pl.src[c];
        a00 += gc * p[i00];
        a01 += gc * p[i01];
        a10 += gc * p[i10];
        a11 += gc * p[i11];
      }
    }
    if constexpr (kGrad) {
      gx[k] += wy0[k] * (ex0[k] * a00 + ex1[k] * a01) + wy1[k] * (ex0[k] * a10 + ex1[k] * a11);
      gy[k] += ey0[k] * (wx0[k] * a00 + wx1[k] * a01) + ey1[k] * (wx0[k] * a10 + wx1[k] * a11);
    }
  }
}

template <bool kGrad, class T>
void sample_row_backward_n(T* gx, T* gy, const Planes<T>& pl, const TapRow<T>& r, Index n) {
  switch (pl.count) {
    case 1: return sample_row_backward_impl<kGrad, 1>(gx, gy, pl, r, n);
    case 3: return sample_row_backward_impl<kGrad, 3>(gx, gy, pl, r, n);
    case 4: return sample_row_backward_impl<kGrad, 4>(gx, gy, pl, r, n);
    default: return sample_row_backward_impl<kGrad, 0>(gx, gy, pl, r, n);
  }
}

// gx, gy null: only the scatter.
template <class T>
void sample_row_backward(T* gx, T* gy, const Planes<T>& pl, const TapRow<T>& r, Index n) {
  if (gx)
    sample_row_backward_n<true>(gx, gy, pl, r, n);
  else
    sample_row_backward_n<false>(gx, gy, pl, r, n);
}

inline void check_grid_sample(const Shape& img, const Shape& grid) {
  check(img.rank() == 4, "grid_sample: img must be (N, C, H, W), got ", img.str());
  check(grid.rank() == 4 && grid[3] == 2, "grid_sample: grid must be (N, Ho, Wo, 2), got ",
        grid.str());
  check(grid[0] == img[0], "grid_sample: grid ", grid.str(), " has ", grid[0], " images but img ",
        img.str(), " has ", img[0]);
  check(img[2] >= 1 && img[3] >= 1 && img[2] * img[3] < (Index(1) << 31), "grid_sample: img ",
        img.str(), " must have 1 to 2^31 - 1 pixels per plane");
}
}  // namespace detail

// ---- naive reference -------------------------------------------------------------------------

// img (N, C, H, W), grid (N, Ho, Wo, 2) -> out (N, C, Ho, Wo)
template <class T>
void grid_sample_forward_naive(Tensor<T>& out, const Tensor<T>& img, const Tensor<T>& grid,
                               Padding padding) {
  const Index N = img.n(), C = img.c(), H = img.h(), W = img.w(), Ho = grid.dim(1),
              Wo = grid.dim(2);
  for (Index n = 0; n < N; ++n)
    for (Index c = 0; c < C; ++c)
      for (Index i = 0; i < Ho; ++i)
        for (Index j = 0; j < Wo; ++j) {
          const T* g = grid.data() + ((n * Ho + i) * Wo + j) * 2;
          T x = g[0], y = g[1], acc = 0;
          const bool finite = std::isfinite(x) && std::isfinite(y);
          if (padding == Padding::Border && finite) {
            x = std::min(std::max(x, T(0)), T(W - 1));
            y = std::min(std::max(y, T(0)), T(H - 1));
          }
          if (finite && x > T(-2) && x < T(W + 1) && y > T(-2) && y < T(H + 1)) {
            const Index x0 = static_cast<Index>(std::floor(x)),
                        y0 = static_cast<Index>(std::floor(y));
            const T fx = x - T(x0), fy = y - T(y0);
            for (Index dy = 0; dy < 2; ++dy)
              for (Index dx = 0; dx < 2; ++dx) {
                const Index xi = x0 + dx, yi = y0 + dy;
                if (xi < 0 || xi >= W || yi < 0 || yi >= H) continue;
                const T w = (dx ? fx : 1 - fx) * (dy ? fy : 1 - fy);
                acc += w * img.at(n, c, yi, xi);
              }
          }
          out.at(n, c, i, j) = acc;
        }
}

// v = Σ_k w_k·img(corner k), with w the products of (1-fx | fx) and (1-fy | fy):
//   dImg(corner k) += w_k·dOut,
//   dGrid_x += dOut·Σ_k ∂w_k/∂x·img(corner k),  ∂w/∂x = ±(1-fy) or ±fy (sign: right corners +),
//   dGrid_y likewise with ∂w/∂y = ±(1-fx) or ±fx (bottom corners +);
// Border multiplies ∂/∂x (∂/∂y) by 0 where it clamped x (y). Either gradient may be null.
template <class T>
void grid_sample_backward_naive(Tensor<T>* dImg, Tensor<T>* dGrid, const Tensor<T>& dOut,
                                const Tensor<T>& img, const Tensor<T>& grid, Padding padding) {
  const Index N = img.n(), C = img.c(), H = img.h(), W = img.w(), Ho = grid.dim(1),
              Wo = grid.dim(2);
  for (Index n = 0; n < N; ++n)
    for (Index c = 0; c < C; ++c)
      for (Index i = 0; i < Ho; ++i)
        for (Index j = 0; j < Wo; ++j) {
          const Index gi = ((n * Ho + i) * Wo + j) * 2;
          T x = grid[gi], y = grid[gi + 1], sx = 1, sy = 1;
          if (!(std::isfinite(x) && std::isfinite(y))) continue;
          if (padding == Padding::Border) {
            if (x <= 0 || x >= T(W - 1)) sx = 0;
            if (y <= 0 || y >= T(H - 1)) sy = 0;
            x = std::min(std::max(x, T(0)), T(W - 1));
            y = std::min(std::max(y, T(0)), T(H - 1));
          }
          if (!(x > T(-2) && x < T(W + 1) && y > T(-2) && y < T(H + 1))) continue;
          const Index x0 = static_cast<Index>(std::floor(x)),
                      y0 = static_cast<Index>(std::floor(y));
          const T fx = x - T(x0), fy = y - T(y0), go = dOut.at(n, c, i, j);
          for (Index dy = 0; dy < 2; ++dy)
            for (Index dx = 0; dx < 2; ++dx) {
              const Index xi = x0 + dx, yi = y0 + dy;
              if (xi < 0 || xi >= W || yi < 0 || yi >= H) continue;
              const T wx = dx ? fx : 1 - fx, wy = dy ? fy : 1 - fy;
              if (dImg) dImg->at(n, c, yi, xi) += wx * wy * go;
              if (dGrid) {
                const T v = img.at(n, c, yi, xi);
                (*dGrid)[gi] += go * v * (dx ? wy : -wy) * sx;
                (*dGrid)[gi + 1] += go * v * (dy ? wx : -wx) * sy;
              }
            }
        }
}

// ---- fast: taps once per output row, channels inside ------------------------------------------

template <class T>
void grid_sample_forward(Tensor<T>& out, const Tensor<T>& img, const Tensor<T>& grid,
                         Padding padding) {
  const Index C = img.c(), H = img.h(), W = img.w(), HW = H * W, Ho = grid.dim(1), Wo = grid.dim(2),
              HoWo = Ho * Wo;
  parallel_for(
      img.n() * Ho,
      [&](Index row) {
        const Index n = row / Ho, i = row % Ho;
        const T* g = grid.data() + row * Wo * 2;
        detail::TapRow<T>& t = detail::scratch_taps<T>(Wo);
        detail::fill_taps(t, g, g + 1, 2, Wo, H, W, padding);
        for (Index c0 = 0; c0 < C; c0 += detail::kMaxPlanes) {
          detail::Planes<T> pl;
          for (Index c = c0; c < std::min(C, c0 + detail::kMaxPlanes); ++c)
            pl.add(img.data() + (n * C + c) * HW, out.data() + (n * C + c) * HoWo + i * Wo);
          detail::sample_row(pl, t, Wo);
        }
      },
      img.n() * HoWo * (C * 8 + 40));
}

// Same math as grid_sample_backward_naive, with the taps of TapRow.
template <class T>
void grid_sample_backward(Tensor<T>* dImg, Tensor<T>* dGrid, const Tensor<T>& dOut,
                          const Tensor<T>& img, const Tensor<T>& grid, Padding padding) {
  const Index C = img.c(), H = img.h(), W = img.w(), HW = H * W, Ho = grid.dim(1), Wo = grid.dim(2),
              HoWo = Ho * Wo;
  parallel_for(
      img.n(),
      [&](Index n) {
        detail::TapRow<T>& t = detail::scratch_taps<T>(Wo);
        detail::ScratchVec<T>& gxy = detail::scratch_row<T>(2 * Wo);
        T *gx = gxy.data(), *gy = gx + Wo;
        for (Index i = 0; i < Ho; ++i) {
          const T* g = grid.data() + (n * HoWo + i * Wo) * 2;
          detail::fill_taps(t, g, g + 1, 2, Wo, H, W, padding);
          std::fill(gx, gx + 2 * Wo, T(0));
          for (Index c0 = 0; c0 < C; c0 += detail::kMaxPlanes) {
            detail::Planes<T> pl;
            for (Index c = c0; c < std::min(C, c0 + detail::kMaxPlanes); ++c)
              pl.add(img.data() + (n * C + c) * HW, nullptr,
                     dOut.data() + (n * C + c) * HoWo + i * Wo,
                     dImg ? dImg->data() + (n * C + c) * HW : nullptr);
            detail::sample_row_backward(dGrid ? gx : nullptr, gy, pl, t, Wo);
          }
          if (!dGrid) continue;
          T* dg = dGrid->data() + (n * HoWo + i * Wo) * 2;
          for (Index j = 0; j < Wo; ++j) dg[2 * j] += gx[j], dg[2 * j + 1] += gy[j];
        }
      },
      img.n() * HoWo * (C * 16 + 40));
}

// ---- op --------------------------------------------------------------------------------------

// img (N, C, H, W), grid (N, Ho, Wo, 2) in pixels -> (N, C, Ho, Wo)
template <class T>
Var<T> grid_sample(const Var<T>& img, const Var<T>& grid, Padding padding = Padding::Zeros,
                   SamplerImpl impl = SamplerImpl::Fast) {
  detail::check_grid_sample(img.shape(), grid.shape());
  const Tensor<T>& v = img.value();
  Tensor<T> out(Shape{v.n(), v.c(), grid.shape()[1], grid.shape()[2]});
  if (impl == SamplerImpl::Fast)
    grid_sample_forward(out, v, grid.value(), padding);
  else
    grid_sample_forward_naive(out, v, grid.value(), padding);
  return detail::record<T>(
      "grid_sample", std::move(out), {img, grid}, [padding, impl](Node<T>& self) {
        const auto run =
            impl == SamplerImpl::Fast ? grid_sample_backward<T> : grid_sample_backward_naive<T>;
        run(detail::input_grad(self, 0), detail::input_grad(self, 1), self.grad,
            detail::input_value(self, 0), detail::input_value(self, 1), padding);
      });
}

// ---- explicit instantiations -----------------------------------------------------------------
// The kernels in float and double; the project's own targets (TSFM_COMPILED) take them from
// src/kernels_*.cpp, compiled once (ops/conv.hpp says more).
#define TSFM_SAMPLER_KERNELS(EXTERN, T)                                                            \
  EXTERN template void grid_sample_forward_naive<T>(Tensor<T>&, const Tensor<T>&,                  \
                                                    const Tensor<T>&, Padding);                    \
  EXTERN template void grid_sample_backward_naive<T>(Tensor<T>*, Tensor<T>*, const Tensor<T>&,     \
                                                     const Tensor<T>&, const Tensor<T>&, Padding); \
  EXTERN template void grid_sample_forward<T>(Tensor<T>&, const Tensor<T>&, const Tensor<T>&,      \
                                              Padding);                                            \
  EXTERN template void grid_sample_backward<T>(Tensor<T>*, Tensor<T>*, const Tensor<T>&,           \
                                               const Tensor<T>&, const Tensor<T>&, Padding);
#if defined(TSFM_COMPILED) && !defined(TSFM_INSTANTIATE_SAMPLER)
TSFM_SAMPLER_KERNELS(extern, float)
TSFM_SAMPLER_KERNELS(extern, double)
#endif

}  // namespace tsfm
