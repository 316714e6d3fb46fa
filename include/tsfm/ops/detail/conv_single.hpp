// Direct convolution to a single output channel, stride 1, any kernel and zero padding: the
// depth decoder's disparity heads (3×3, 16 → 1 at full resolution). As im2col + GEMM these
// write and read a column matrix Cin·kh·kw times the image (47 MB an image at 256 × 320 for the
// 16-channel head) for a matrix-vector product, and ran at under 20 GFLOP/s; here each output
// row is summed in a row buffer that stays in L1.
//   forward: out(n, i, j) = b + Σ_{ci, ky, kx} w(ci, ky, kx) · x(n, ci, i - pad + ky, j - pad + kx),
//            the sum in order of (ci, ky, kx), one fused multiply-add a term, in float;
//   dX:      dx(n, ci, y, z) += Σ_{ky, kx} w(ci, ky, kx) · dy(n, y + pad - ky, z + pad - kx), in
//            order of (ky, kx); dX is only written, so it may be the input's own buffer;
//   dW:      dW(ci, ky, kx) += Σ_{n, i, j} dy(n, i, j) · x(n, ci, i - pad + ky, j - pad + kx): each
//            output row's terms in 16 lanes of T (row_dot), the rows' sums added in double.
// Terms outside the image are zero and skipped. Threads split output rows (forward), image planes
// (dX) or input channels (dW); each value is one thread's, in a fixed order: the same numbers
// whatever the thread count.
#pragma once
#include <algorithm>
#include <vector>

#include "../../core/parallel.hpp"
#include "im2col.hpp"

namespace tsfm::detail {

inline bool conv_single_applies(const ConvGeom& g) { return g.Cout == 1 && g.stride == 1; }

// Σ a(j)·b(j) over j in [0, n): in kRowLanes lanes of T (value j into lane j mod kRowLanes, a
// vector's worth of fused multiply-adds at a time), the lanes then added in order in double.
constexpr Index kRowLanes = 16;
template <class T>
double row_dot(const T* __restrict a, const T* __restrict b, Index n) {
  T lane[kRowLanes] = {};
  const Index full = n / kRowLanes * kRowLanes;
  for (Index j = 0; j < full; j += kRowLanes)
#pragma omp simd
    for (Index l = 0; l < kRowLanes; ++l) lane[l] += a[j + l] * b[j + l];
  for (Index j = full; j < n; ++j) lane[j - full] += a[j] * b[j];
  double s = 0;
  for (Index l = 0; l < kRowLanes; ++l) s += double(lane[l]);
  return s;
}

// out (N, 1, Ho, Wo) = conv(x (N, Cin, H, W), w (1, Cin, kh, kw)) + b (b may be null).
template <class T>
void conv_single_forward(T* out, const T* x, const T* w, const T* b, Index N, const ConvGeom& g) {
  const Index Wo = g.Wo;
  parallel_for(
      N * g.Ho,
      [&](Index r) {
        const Index n = r / g.Ho, oi = r % g.Ho;
        T* acc = out + r * Wo;
        std::fill(acc, acc + Wo, T(0));
        for (Index ci = 0; ci < g.Cin; ++ci)
          for (Index ky = 0; ky < g.kh; ++ky) {
            const Index i = oi - g.pad + ky;
            if (i < 0 || i >= g.H) continue;
            const T* row = x + ((n * g.Cin + ci) * g.H + i) * g.W - g.pad;
            for (Index kx = 0; kx < g.kw; ++kx) {
              Index lo, hi;
              g.valid_cols(kx, lo, hi);
              const T wk = w[(ci * g.kh + ky) * g.kw + kx];
              const T* src = row + kx;
#pragma omp simd
              for (Index oj = lo; oj < hi; ++oj) acc[oj] += wk * src[oj];
            }
          }
        if (b)
          for (Index oj = 0; oj < Wo; ++oj) acc[oj] += b[0];
      },
      N * g.Ho * Wo * g.K());
}

// dX (N, Cin, H, W) += the input's gradient given dy (N, 1, Ho, Wo).
template <class T>
void conv_single_backward_dx(T* dX, const T* dy, const T* w, Index N, const ConvGeom& g) {
  parallel_for(
      N * g.Cin,
      [&](Index nc) {
        const Index n = nc / g.Cin, ci = nc % g.Cin;
        T* plane = dX + nc * g.H * g.W;
        for (Index i = 0; i < g.H; ++i) {
          T* d = plane + i * g.W;
          for (Index ky = 0; ky < g.kh; ++ky) {
            const Index oi = i + g.pad - ky;
            if (oi < 0 || oi >= g.Ho) continue;
            const T* gy = dy + (n * g.Ho + oi) * g.Wo;
            for (Index kx = 0; kx < g.kw; ++kx) {
              // Input column z = oj - pad + kx for output columns oj in [lo, hi).
              Index lo, hi;
              g.valid_cols(kx, lo, hi);
              const T wk = w[(ci * g.kh + ky) * g.kw + kx];
              T* dst = d - g.pad + kx;
#pragma omp simd
              for (Index oj = lo; oj < hi; ++oj) dst[oj] += wk * gy[oj];
            }
          }
        }
      },
      N * g.Cin * g.H * g.W * g.kh * g.kw);
}

// dW (1, Cin, kh, kw) += the weight's gradient given x (N, Cin, H, W) and dy (N, 1, Ho, Wo).
template <class T>
void conv_single_backward_dw(T* dW, const T* x, const T* dy, Index N, const ConvGeom& g) {
  const Index taps = g.kh * g.kw;
  parallel_for(
      g.Cin,
      [&](Index ci) {
        std::vector<double> sums(static_cast<std::size_t>(taps), 0.0);  // a tap's sum
        for (Index n = 0; n < N; ++n)
          for (Index oi = 0; oi < g.Ho; ++oi) {
            const T* gy = dy + (n * g.Ho + oi) * g.Wo;
            for (Index ky = 0; ky < g.kh; ++ky) {
              const Index i = oi - g.pad + ky;
              if (i < 0 || i >= g.H) continue;
              const T* row = x + ((n * g.Cin + ci) * g.H + i) * g.W - g.pad;
              for (Index kx = 0; kx < g.kw; ++kx) {
                Index lo, hi;
                g.valid_cols(kx, lo, hi);
                sums[static_cast<std::size_t>(ky * g.kw + kx)] +=
                    row_dot(gy + lo, row + kx + lo, hi - lo);
              }
            }
          }
        for (Index t = 0; t < taps; ++t) dW[ci * taps + t] += T(sums[static_cast<std::size_t>(t)]);
      },
      N * g.Ho * g.Wo * g.K());
}

}  // namespace tsfm::detail
