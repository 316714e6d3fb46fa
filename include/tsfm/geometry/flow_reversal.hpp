// Flow reversal by Gaussian splatting (the paper's forward depth warp, step 2): every source pixel
// p = (j, i) moves by its flow to q = p + flow(p) and is splatted onto the four integer neighbours
// n of q with weight w(p, n) = exp(-‖q - n‖²):
//   splat(c, n) = Σ_p w(p, n)·values(c, p),   weight(n) = Σ_p w(p, n).
//
// Conventions: values (N, C, H, W); flow (N, 2, H, W), channel 0 = dx (along W), 1 = dy (along H).
// The neighbours are (j + ⌊dx⌋ + {0, 1}, i + ⌊dy⌋ + {0, 1}) (the fixture adds after the floor);
// neighbour k is (x0 + (k & 1), y0 + (k >> 1)), as the sampler's corners. Neighbours outside the
// image are dropped. A hit neighbour is within √2 of q, so its weight is at least e⁻².
// A source whose flow is NaN or ±inf lands outside: it contributes nothing, and its values and
// flow get zero gradient. The weights are not differentiable where q crosses an integer (the
// neighbours change); elsewhere ∂w/∂q = -2(q - n)·w.
//
// Depth ordering (used by forward_depth_warp, in detail): with a depth z (N, 1, H, W), z > 0, each
// weight is also scaled by exp(-(ln z(p) - ln z_near(n)) / σ), z_near(n) the smallest z among the
// sources hitting n (treated as a constant). Normalised results (splat / weight) do not depend on
// z_near at all — it only keeps the nearest source's factor at exactly 1 so nothing underflows —
// so treating it as a constant is exact. The log makes the ordering scale-invariant, as monocular
// depth is.
//
// Implementations: *_naive recompute every weight per (image, channel, neighbour) on one thread,
// the reference; the fast kernels compute a source row's landings and weights in one vectorised
// pass (one exp per neighbour, a branch-free exp), then scatter (forward) or gather (backward)
// every channel from them. The backward recomputes the weights rather than saving them: at one
// vectorised pass per row that is cheaper than writing and re-reading four planes.
// Threading (fast): the forward scatter splits whole images between threads; with fewer images
// than threads each image is cut into `slices` bands of source rows, slice s > 0 accumulating
// into its own buffer, and the buffers are added in slice order. No atomics: results are the
// same run to run for a thread count. The backward gathers (each source pixel writes only its
// own gradients), so it splits rows freely.
#pragma once
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <memory>
#include <type_traits>
#include <vector>

#include "../core/parallel.hpp"
#include "../core/tape.hpp"

namespace tsfm {

enum class SplatImpl { Fast, Naive };

template <class T>
struct SplatResult {
  Var<T> splat;   // (N, C, H, W)
  Var<T> weight;  // (N, 1, H, W)
};

namespace detail {

template <class T>
using TrackedVector = std::vector<T, TrackedAllocator<T>>;

constexpr std::int32_t kNoLanding = std::numeric_limits<std::int32_t>::min();
constexpr double kFactorials[13] = {1,    1,     2,      6,       24,       120,      720,
                                    5040, 40320, 362880, 3628800, 39916800, 479001600};

// Bit k set when neighbour k of top-left (x0, y0) lies in the image.
inline unsigned splat_inside(Index x0, Index y0, Index H, Index W) {
  const bool xa = x0 >= 0, xb = x0 + 1 < W, ya = y0 >= 0, yb = y0 + 1 < H;
  return unsigned(xa && ya) | unsigned(xb && ya) << 1 | unsigned(xa && yb) << 2 |
         unsigned(xb && yb) << 3;
}

// What the fast forward keeps for the backward: only the depth ordering's z_near. The weights
// are recomputed (vectorised, that is cheaper than storing and re-reading four planes).
template <class T>
struct SplatSaved {
  Tensor<T> log_zn;  // (N, 1, H, W): ln z_near; empty without depth ordering
};

// exp(x) for -80 <= x <= 0, branch-free so that loops over it vectorise (GCC vectorises no
// std::exp without -ffast-math): x = k·ln 2 + r with |r| <= ln 2 / 2 (Cody-Waite, ln 2 split in
// two so k·ln2_hi is exact), e^r by Cephes' expf polynomial (float) or Taylor to r¹³ (double),
// and 2^k written into the exponent bits. Relative error below 1e-7 (float), 4e-16 (double).
template <class T>
inline T exp_nonpositive(T x) {
  constexpr bool is_float = std::is_same_v<T, float>;
  using I = std::conditional_t<is_float, std::int32_t, std::int64_t>;
  const I ki = static_cast<I>(x * T(1.4426950408889634) - T(0.5));  // round(x / ln 2) as x <= 0
  const T k = static_cast<T>(ki);
  const T r = (x - k * T(0.693145751953125)) - k * T(1.428606820309417232e-6);
  T p;
  if constexpr (is_float) {
    const T q = (((((T(1.9875691500e-4) * r + T(1.3981999507e-3)) * r + T(8.3334519073e-3)) * r +
                   T(4.1665795894e-2)) *
                      r +
                  T(1.6666665459e-1)) *
                     r +
                 T(5.0000001201e-1));
    p = q * r * r + r + 1;
  } else {
    p = T(1) / T(6227020800);
    for (int n = 12; n >= 1; --n) p = p * r + T(1) / T(kFactorials[n]);
    p = p * r + 1;
  }
  const I bits = (ki + (is_float ? 127 : 1023)) << (is_float ? 23 : 52);  // 2^k
  return p * __builtin_bit_cast(T, bits);
}

// ⌊x⌋ for |x| < 2³¹, by truncation (std::floor does not vectorise under -ftrapping-math).
template <class T>
inline T floor_small(T x) {
  const T t = static_cast<T>(static_cast<std::int32_t>(x));
  return t - static_cast<T>(t > x);  // no conditional arithmetic, so loops stay branch-free
}

// Each image is cut into this many bands of source rows so that every thread has work.
inline Index splat_slices(Index N, Index H) {
  const Index threads = max_threads();
  return N >= threads ? 1 : std::min<Index>(H, (threads + N - 1) / N);
}

// Runs body(n, r0, r1, buf) for every (image n, slice of source rows [r0, r1)): slice 0 gets
// buf = nullptr (accumulate into the result), slice s > 0 its own buffer of `per_image` values
// filled with `init`. Then merge(n, buf) for the buffers of image n, in slice order.
template <class T, class Body, class Merge>
void sliced_scatter(Index N, Index H, Index per_image, T init, Body&& body, Merge&& merge) {
  const Index S = splat_slices(N, H);
  TrackedVector<T> extra(static_cast<std::size_t>((S - 1) * N * per_image), init);
  parallel_for(
      N * S,
      [&](Index t) {
        const Index n = t / S, s = t % S;
        T* buf = s ? extra.data() + (n * (S - 1) + s - 1) * per_image : nullptr;
        body(n, s * H / S, (s + 1) * H / S, buf);
      },
      N * per_image * 16);
  if (S > 1)
    parallel_for(
        N,
        [&](Index n) {
          for (Index s = 1; s < S; ++s) merge(n, extra.data() + (n * (S - 1) + s - 1) * per_image);
        },
        N * per_image * (S - 1));
}

// ---- fast ------------------------------------------------------------------------------------

// One source row's landings and weights, the scratch of one thread. Neighbour k of source j is
// at plane offset off[k·W + j] with weight w[k·W + j]; outside the image, off is 0 and w is 0.
template <class T>
struct SplatRow {
  std::vector<std::int32_t> x0, y0, off;  // (W), (W), (4, W)
  std::vector<T> w, ax, ay;               // (4, W), (W), (W): w_k and the offsets of q from n_0
  explicit SplatRow(Index W)
      : x0(static_cast<std::size_t>(W)),
        y0(static_cast<std::size_t>(W)),
        off(static_cast<std::size_t>(4 * W)),
        w(static_cast<std::size_t>(4 * W)),
        ax(static_cast<std::size_t>(W)),
        ay(static_cast<std::size_t>(W)) {}
};

// The landings and Gaussian weights of source row i (dx, dy: its flow rows), in one vectorised
// pass: x0, y0 the top-left neighbour (x0 = kNoLanding where nothing lands in the image or the
// flow is not finite), w_k = exp(-‖q - n_k‖²), ax, ay in [0, 1) (finite even where nothing lands).
template <class T>
void splat_row(SplatRow<T>& r, const T* dx, const T* dy, Index i, Index H, Index W) {
  const std::int32_t h = static_cast<std::int32_t>(H), wd = static_cast<std::int32_t>(W);
  const std::int32_t ii = static_cast<std::int32_t>(i);
  const T xlim = T(W + 1), ylim = T(H + 1);
  std::int32_t* X0 = r.x0.data();
  std::int32_t* Y0 = r.y0.data();
  std::int32_t* off = r.off.data();
  T* w = r.w.data();
  T* AX = r.ax.data();
  T* AY = r.ay.data();
#pragma omp simd
  for (std::int32_t j = 0; j < wd; ++j) {
    // Branch-free, or GCC will not vectorise: & and | for && and ||, 0/1 int32 masks multiplied
    // in rather than selects, and no select with a constant arm. The clamps send NaN to -lim
    // (the comparison fails) before any cast.
    const std::int32_t finite = static_cast<std::int32_t>(std::abs(dx[j]) <= xlim) &
                                static_cast<std::int32_t>(std::abs(dy[j]) <= ylim);  // 0 for NaN
    const T cx = dx[j] > -xlim ? dx[j] : -xlim, cy = dy[j] > -ylim ? dy[j] : -ylim;
    const T sx = cx < xlim ? cx : xlim, sy = cy < ylim ? cy : ylim;
    const T fx = floor_small(sx), fy = floor_small(sy);
    const std::int32_t x0 = j + static_cast<std::int32_t>(fx);
    const std::int32_t y0 = ii + static_cast<std::int32_t>(fy);
    const T ax = sx - fx, ay = sy - fy, bx = ax - 1, by = ay - 1;
    const std::int32_t xa = (x0 >= 0) & (x0 < wd), xb = (x0 + 1 >= 0) & (x0 + 1 < wd);
    const std::int32_t ya = (y0 >= 0) & (y0 < h), yb = (y0 + 1 >= 0) & (y0 + 1 < h);
    const std::int32_t any = finite & (xa | xb) & (ya | yb);
    const std::int32_t m0 = any & xa & ya, m1 = any & xb & ya;
    const std::int32_t m2 = any & xa & yb, m3 = any & xb & yb;
    X0[j] = any * x0 + (1 - any) * kNoLanding;
    Y0[j] = y0;
    AX[j] = ax;
    AY[j] = ay;
    const std::int32_t base = y0 * wd + x0;
    off[j] = m0 * base;
    off[wd + j] = m1 * (base + 1);
    off[2 * wd + j] = m2 * (base + wd);
    off[3 * wd + j] = m3 * (base + wd + 1);
    const T e0 = exp_nonpositive(-(ay * ay + ax * ax)), e1 = exp_nonpositive(-(ay * ay + bx * bx));
    const T e2 = exp_nonpositive(-(by * by + ax * ax)), e3 = exp_nonpositive(-(by * by + bx * bx));
    w[j] = e0 * static_cast<T>(m0);
    w[wd + j] = e1 * static_cast<T>(m1);
    w[2 * wd + j] = e2 * static_cast<T>(m2);
    w[3 * wd + j] = e3 * static_cast<T>(m3);
  }
}

// ln z_near(n) of every pixel hit by a source (+inf elsewhere): the smallest z landing on it,
// with the landings of splat_row. A minimum does not depend on the order of the updates.
template <class T>
void splat_log_z_near(Tensor<T>& log_zn, const Tensor<T>& flow, const Tensor<T>& z) {
  const Index N = flow.n(), H = flow.h(), W = flow.w(), HW = H * W;
  const T inf = std::numeric_limits<T>::infinity();
  log_zn.fill(inf);
  sliced_scatter<T>(
      N, H, HW, inf,
      [&](Index n, Index r0, Index r1, T* buf) {
        T* zn = buf ? buf : log_zn.data() + n * HW;
        const T* zp = z.data() + n * HW;
        SplatRow<T> r(W);
        for (Index i = r0; i < r1; ++i) {
          const T* dx = flow.data() + n * 2 * HW + i * W;
          splat_row(r, dx, dx + HW, i, H, W);
          for (Index j = 0; j < W; ++j)
            for (Index k = 0; k < 4; ++k)
              if (r.w[static_cast<std::size_t>(k * W + j)] != 0) {  // neighbour k is hit
                T& m = zn[r.off[static_cast<std::size_t>(k * W + j)]];
                m = std::min(m, zp[i * W + j]);
              }
        }
      },
      [&](Index n, const T* buf) {
        T* zn = log_zn.data() + n * HW;
        for (Index q = 0; q < HW; ++q) zn[q] = std::min(zn[q], buf[q]);
      });
  T* l = log_zn.data();
  for (Index q = 0; q < log_zn.numel(); ++q) l[q] = std::log(l[q]);
}

// Fills `r` for source row i of image n: splat_row, then with depth ordering (z and log_zn
// given) each weight times exp((ln z_near(n_k) - ln z(p)) / σ).
template <class T>
void splat_weights(SplatRow<T>& r, const Tensor<T>& flow, const Tensor<T>* z,
                   const Tensor<T>* log_zn, T inv_sigma, Index n, Index i) {
  const Index H = flow.h(), W = flow.w(), HW = H * W;
  const T* dx = flow.data() + n * 2 * HW + i * W;
  splat_row(r, dx, dx + HW, i, H, W);
  if (!z) return;
  const T* zr = z->data() + n * HW + i * W;
  const T* lzn = log_zn->data() + n * HW;
  for (Index j = 0; j < W; ++j) {
    if (r.x0[static_cast<std::size_t>(j)] == kNoLanding) continue;
    const T lz = std::log(zr[j]);
    for (Index k = 0; k < 4; ++k) {
      T& w = r.w[static_cast<std::size_t>(k * W + j)];
      if (w != 0) w *= std::exp((lzn[r.off[static_cast<std::size_t>(k * W + j)]] - lz) * inv_sigma);
    }
  }
}

// values (N, C, H, W), flow (N, 2, H, W), z (N, 1, H, W) or null -> splat (N, C, H, W) and
// weight (N, 1, H, W), both zero-initialised by the caller; fills `saved`.
template <class T>
void splat_forward(Tensor<T>& splat, Tensor<T>& weight, SplatSaved<T>& saved,
                   const Tensor<T>& values, const Tensor<T>& flow, const Tensor<T>* z, T sigma) {
  const Index N = values.n(), C = values.c(), H = values.h(), W = values.w(), HW = H * W;
  if (z) {
    saved.log_zn = Tensor<T>(weight.shape());
    splat_log_z_near(saved.log_zn, flow, *z);
  }
  const T inv_sigma = z ? T(1) / sigma : T(0);
  // Buffers of slices s > 0: C splat planes, then the weight plane.
  sliced_scatter<T>(
      N, H, (C + 1) * HW, T(0),
      [&](Index n, Index r0, Index r1, T* buf) {
        T* sp = buf ? buf : splat.data() + n * C * HW;
        T* wp = buf ? buf + C * HW : weight.data() + n * HW;
        const T* v = values.data() + n * C * HW;
        SplatRow<T> r(W);
        const T* w = r.w.data();
        const std::int32_t* off = r.off.data();
        for (Index i = r0; i < r1; ++i) {
          splat_weights(r, flow, z, &saved.log_zn, inv_sigma, n, i);
          for (Index j = 0; j < W; ++j) {
            if (r.x0[static_cast<std::size_t>(j)] == kNoLanding) continue;
            const unsigned in = splat_inside(r.x0[static_cast<std::size_t>(j)],
                                             r.y0[static_cast<std::size_t>(j)], H, W);
            const Index o[4] = {off[j], off[W + j], off[2 * W + j], off[3 * W + j]};
            const T wk[4] = {w[j], w[W + j], w[2 * W + j], w[3 * W + j]};
            const Index p = i * W + j;
            if (in == 15) {
              for (Index c = 0; c < C; ++c) {
                T* s = sp + c * HW;
                const T vc = v[c * HW + p];
                s[o[0]] += wk[0] * vc, s[o[1]] += wk[1] * vc;
                s[o[2]] += wk[2] * vc, s[o[3]] += wk[3] * vc;
              }
              wp[o[0]] += wk[0], wp[o[1]] += wk[1], wp[o[2]] += wk[2], wp[o[3]] += wk[3];
              continue;
            }
            for (int k = 0; k < 4; ++k) {
              if (!(in >> k & 1)) continue;
              for (Index c = 0; c < C; ++c) sp[c * HW + o[k]] += wk[k] * v[c * HW + p];
              wp[o[k]] += wk[k];
            }
          }
        }
      },
      [&](Index n, const T* buf) {
        T* sp = splat.data() + n * C * HW;
        T* wp = weight.data() + n * HW;
        for (Index q = 0; q < C * HW; ++q) sp[q] += buf[q];
        for (Index q = 0; q < HW; ++q) wp[q] += buf[C * HW + q];
      });
}

// With G_k = ∂L/∂w_k = Σ_c dSplat(c, n_k)·values(c, p) + dWeight(n_k) for neighbour k of p:
//   dValues(c, p) += Σ_k w_k·dSplat(c, n_k),
//   dFlow(p) += Σ_k G_k·w_k·(-2)(q - n_k)      (∂w/∂q = -2(q - n)·w; the floor has no gradient),
//   dZ(p) += Σ_k G_k·w_k·(-1 / (σ·z(p)))       (depth ordering: ∂ ln w / ∂z = -1 / (σ z)).
// Row by row: the weights recomputed exactly as the forward computed them, then one vectorised
// gather pass per channel (a neighbour outside the image reads offset 0 and is masked out).
// dSplat or dWeight may be null (that output got no gradient); so may each written gradient.
// dValues and dFlow may be the same buffer (values = flow): they are only ever added to.
template <class T>
void splat_backward(Tensor<T>* dValues, Tensor<T>* dFlow, Tensor<T>* dZ, const Tensor<T>* dSplat,
                    const Tensor<T>* dWeight, const Tensor<T>& values, const Tensor<T>& flow,
                    const Tensor<T>* z, T sigma, const SplatSaved<T>& saved) {
  const Index N = values.n(), C = values.c(), H = values.h(), W = values.w(), HW = H * W;
  const T inv_sigma = z ? T(1) / sigma : T(0);
  const bool par = max_threads() > 1 && N * H > 1 && N * HW * (C + 2) >= (Index(1) << 15);
  (void)par;
#pragma omp parallel if (par)
  {
    SplatRow<T> r(W);
    std::vector<T> Gbuf(static_cast<std::size_t>(4 * W));
    const T* w0 = r.w.data();
    const T *w1 = w0 + W, *w2 = w1 + W, *w3 = w2 + W;
    const std::int32_t* o0 = r.off.data();
    const std::int32_t *o1 = o0 + W, *o2 = o1 + W, *o3 = o2 + W;
    T* G0 = Gbuf.data();
    T *G1 = G0 + W, *G2 = G1 + W, *G3 = G2 + W;
#pragma omp for schedule(static)
    for (Index row = 0; row < N * H; ++row) {
      const Index n = row / H, i = row % H, o = i * W;
      splat_weights(r, flow, z, &saved.log_zn, inv_sigma, n, i);
      std::fill(Gbuf.begin(), Gbuf.end(), T(0));
      for (Index c = 0; dSplat && c < C; ++c) {
        const T* g = dSplat->data() + (n * C + c) * HW;
        const T* vc = values.data() + (n * C + c) * HW + o;
        T* dv = dValues ? dValues->data() + (n * C + c) * HW + o : nullptr;
#pragma omp simd
        for (Index j = 0; j < W; ++j) {
          const T g0 = w0[j] != 0 ? g[o0[j]] : T(0), g1 = w1[j] != 0 ? g[o1[j]] : T(0);
          const T g2 = w2[j] != 0 ? g[o2[j]] : T(0), g3 = w3[j] != 0 ? g[o3[j]] : T(0);
          G0[j] += g0 * vc[j], G1[j] += g1 * vc[j], G2[j] += g2 * vc[j], G3[j] += g3 * vc[j];
          if (dv) dv[j] += w0[j] * g0 + w1[j] * g1 + w2[j] * g2 + w3[j] * g3;
        }
      }
      if (dWeight) {
        const T* g = dWeight->data() + n * HW;
#pragma omp simd
        for (Index j = 0; j < W; ++j) {
          G0[j] += w0[j] != 0 ? g[o0[j]] : T(0), G1[j] += w1[j] != 0 ? g[o1[j]] : T(0);
          G2[j] += w2[j] != 0 ? g[o2[j]] : T(0), G3[j] += w3[j] != 0 ? g[o3[j]] : T(0);
        }
      }
      // t_k = G_k·w_k; q - n_k = (ax - (k & 1), ay - (k >> 1)).
      const T* ax = r.ax.data();
      const T* ay = r.ay.data();
      if (dFlow) {
        T* dfx = dFlow->data() + n * 2 * HW + o;
        T* dfy = dfx + HW;
#pragma omp simd
        for (Index j = 0; j < W; ++j) {
          const T t0 = G0[j] * w0[j], t1 = G1[j] * w1[j], t2 = G2[j] * w2[j], t3 = G3[j] * w3[j];
          dfx[j] += -2 * ((t0 + t2) * ax[j] + (t1 + t3) * (ax[j] - 1));
          dfy[j] += -2 * ((t0 + t1) * ay[j] + (t2 + t3) * (ay[j] - 1));
        }
      }
      if (dZ && z) {
        T* dz = dZ->data() + n * HW + o;
        const T* zr = z->data() + n * HW + o;
        for (Index j = 0; j < W; ++j)
          dz[j] -=
              (G0[j] * w0[j] + G1[j] * w1[j] + G2[j] * w2[j] + G3[j] * w3[j]) * inv_sigma / zr[j];
      }
    }
  }
}

// ---- naive reference -------------------------------------------------------------------------

// The neighbour (r, c) = (i + ⌊dy⌋ + a, j + ⌊dx⌋ + b) of source (i, j), tested in floating point;
// false outside the image or for a non-finite flow.
template <class T>
inline bool naive_neighbour(T dx, T dy, Index i, Index j, int a, int b, Index H, Index W, Index& r,
                            Index& c) {
  if (!(std::isfinite(dx) && std::isfinite(dy))) return false;
  const T rr = T(i) + std::floor(dy) + T(a), cc = T(j) + std::floor(dx) + T(b);
  if (!(rr >= 0 && rr <= T(H - 1) && cc >= 0 && cc <= T(W - 1))) return false;
  r = static_cast<Index>(rr), c = static_cast<Index>(cc);
  return true;
}

// z_near per pixel (+inf where nothing lands), single thread.
template <class T>
Tensor<T> naive_z_near(const Tensor<T>& flow, const Tensor<T>& z) {
  const Index N = flow.n(), H = flow.h(), W = flow.w();
  Tensor<T> zn(Shape{N, 1, H, W}, std::numeric_limits<T>::infinity());
  for (Index n = 0; n < N; ++n)
    for (Index i = 0; i < H; ++i)
      for (Index j = 0; j < W; ++j)
        for (int a = 0; a < 2; ++a)
          for (int b = 0; b < 2; ++b) {
            Index r, c;
            if (naive_neighbour(flow.at(n, 0, i, j), flow.at(n, 1, i, j), i, j, a, b, H, W, r, c))
              zn.at(n, 0, r, c) = std::min(zn.at(n, 0, r, c), z.at(n, 0, i, j));
          }
  return zn;
}

// The weight of neighbour (a, b) of source (n, i, j): exp(-‖q - n‖²), times
// (z_near / z)^(1/σ) with depth ordering.
template <class T>
inline T naive_weight(const Tensor<T>& flow, const Tensor<T>* z, const Tensor<T>& zn, T sigma,
                      Index n, Index i, Index j, int a, int b, Index r, Index c) {
  const T dx = flow.at(n, 0, i, j), dy = flow.at(n, 1, i, j);
  const T ex = dx - (std::floor(dx) + T(b)), ey = dy - (std::floor(dy) + T(a));
  if (!z) return std::exp(-(ey * ey + ex * ex));
  return std::exp((std::log(zn.at(n, 0, r, c)) - std::log(z->at(n, 0, i, j))) / sigma -
                  (ey * ey + ex * ex));
}

template <class T>
void splat_forward_naive(Tensor<T>& splat, Tensor<T>& weight, const Tensor<T>& values,
                         const Tensor<T>& flow, const Tensor<T>* z, T sigma) {
  const Index N = values.n(), C = values.c(), H = values.h(), W = values.w();
  const Tensor<T> zn = z ? naive_z_near(flow, *z) : Tensor<T>();
  for (Index n = 0; n < N; ++n)
    for (Index i = 0; i < H; ++i)
      for (Index j = 0; j < W; ++j)
        for (int a = 0; a < 2; ++a)
          for (int b = 0; b < 2; ++b) {
            Index r, c;
            if (!naive_neighbour(flow.at(n, 0, i, j), flow.at(n, 1, i, j), i, j, a, b, H, W, r, c))
              continue;
            const T w = naive_weight(flow, z, zn, sigma, n, i, j, a, b, r, c);
            for (Index ch = 0; ch < C; ++ch) splat.at(n, ch, r, c) += w * values.at(n, ch, i, j);
            weight.at(n, 0, r, c) += w;
          }
}

// Same math as splat_backward, every weight recomputed.
template <class T>
void splat_backward_naive(Tensor<T>* dValues, Tensor<T>* dFlow, Tensor<T>* dZ,
                          const Tensor<T>* dSplat, const Tensor<T>* dWeight,
                          const Tensor<T>& values, const Tensor<T>& flow, const Tensor<T>* z,
                          T sigma) {
  const Index N = values.n(), C = values.c(), H = values.h(), W = values.w();
  const Tensor<T> zn = z ? naive_z_near(flow, *z) : Tensor<T>();
  for (Index n = 0; n < N; ++n)
    for (Index i = 0; i < H; ++i)
      for (Index j = 0; j < W; ++j)
        for (int a = 0; a < 2; ++a)
          for (int b = 0; b < 2; ++b) {
            const T dx = flow.at(n, 0, i, j), dy = flow.at(n, 1, i, j);
            Index r, c;
            if (!naive_neighbour(dx, dy, i, j, a, b, H, W, r, c)) continue;
            const T w = naive_weight(flow, z, zn, sigma, n, i, j, a, b, r, c);
            T G = dWeight ? dWeight->at(n, 0, r, c) : T(0);
            for (Index ch = 0; ch < C; ++ch) {
              const T gs = dSplat ? dSplat->at(n, ch, r, c) : T(0);
              G += gs * values.at(n, ch, i, j);
              if (dValues) dValues->at(n, ch, i, j) += w * gs;
            }
            if (dFlow) {
              dFlow->at(n, 0, i, j) += G * w * -2 * (dx - (std::floor(dx) + T(b)));
              dFlow->at(n, 1, i, j) += G * w * -2 * (dy - (std::floor(dy) + T(a)));
            }
            if (dZ && z) dZ->at(n, 0, i, j) += -G * w / (sigma * z->at(n, 0, i, j));
          }
}

inline void check_flow_reversal(const Shape& values, const Shape& flow) {
  check(values.rank() == 4, "flow_reversal: values must be (N, C, H, W), got ", values.str());
  check(flow.rank() == 4 && flow[0] == values[0] && flow[1] == 2 && flow[2] == values[2] &&
            flow[3] == values[3],
        "flow_reversal: flow must be (N, 2, H, W) for values ", values.str(), ", got ", flow.str());
}

// The splat node's saved state.
template <class T>
struct FlowReversalState {
  SplatSaved<T> saved;
};

}  // namespace detail

// values (N, C, H, W), flow (N, 2, H, W) -> splat (N, C, H, W), weight (N, 1, H, W).
// The weight node records the splat node as its input: its backward hands its gradient to the
// splat node's backward, which runs next and serves both outputs in one gather.
template <class T>
SplatResult<T> flow_reversal(const Var<T>& values, const Var<T>& flow,
                             SplatImpl impl = SplatImpl::Fast) {
  detail::check_flow_reversal(values.shape(), flow.shape());
  const Tensor<T>& v = values.value();
  Tensor<T> splat(v.shape()), weight(Shape{v.n(), 1, v.h(), v.w()});
  auto state = std::make_shared<detail::FlowReversalState<T>>();
  auto dweight = std::make_shared<Tensor<T>>();  // the weight output's gradient, once it arrives
  if (impl == SplatImpl::Fast)
    detail::splat_forward<T>(splat, weight, state->saved, v, flow.value(), nullptr, T(0));
  else
    detail::splat_forward_naive<T>(splat, weight, v, flow.value(), nullptr, T(0));
  SplatResult<T> r;
  r.splat = detail::record<T>(
      "flow_reversal", std::move(splat), {values, flow}, [state, dweight, impl](Node<T>& self) {
        const Tensor<T>* dW = dweight->empty() ? nullptr : dweight.get();
        Tensor<T>* dV = detail::input_grad(self, 0);
        Tensor<T>* dF = detail::input_grad(self, 1);
        const Tensor<T>& v = detail::input_value(self, 0);
        const Tensor<T>& f = detail::input_value(self, 1);
        if (impl == SplatImpl::Fast)
          detail::splat_backward<T>(dV, dF, nullptr, &self.grad, dW, v, f, nullptr, T(0),
                                    state->saved);
        else
          detail::splat_backward_naive<T>(dV, dF, nullptr, &self.grad, dW, v, f, nullptr, T(0));
      });
  r.weight = detail::side_output<T>("flow_reversal_weight", std::move(weight), r.splat, dweight);
  return r;
}

// ---- explicit instantiations -----------------------------------------------------------------
// The kernels in float and double; the project's own targets (TSFM_COMPILED) take them from
// src/kernels_*.cpp, compiled once (ops/conv.hpp says more).
#define TSFM_SPLAT_KERNELS(EXTERN, T)                                                           \
  EXTERN template void detail::splat_forward<T>(Tensor<T>&, Tensor<T>&, detail::SplatSaved<T>&, \
                                                const Tensor<T>&, const Tensor<T>&,             \
                                                const Tensor<T>*, T);                           \
  EXTERN template void detail::splat_backward<T>(                                               \
      Tensor<T>*, Tensor<T>*, Tensor<T>*, const Tensor<T>*, const Tensor<T>*, const Tensor<T>&, \
      const Tensor<T>&, const Tensor<T>*, T, const detail::SplatSaved<T>&);                     \
  EXTERN template void detail::splat_forward_naive<T>(Tensor<T>&, Tensor<T>&, const Tensor<T>&, \
                                                      const Tensor<T>&, const Tensor<T>*, T);   \
  EXTERN template void detail::splat_backward_naive<T>(                                         \
      Tensor<T>*, Tensor<T>*, Tensor<T>*, const Tensor<T>*, const Tensor<T>*, const Tensor<T>&, \
      const Tensor<T>&, const Tensor<T>*, T);
#if defined(TSFM_COMPILED) && !defined(TSFM_INSTANTIATE_SPLAT)
TSFM_SPLAT_KERNELS(extern, float)
TSFM_SPLAT_KERNELS(extern, double)
#endif

}  // namespace tsfm
