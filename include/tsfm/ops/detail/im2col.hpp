// im2col / col2im for one image and a band of output rows, the layout the GEMM convolution uses:
// col is (K, P) row-major with K = Cin·kh·kw (row k = (ci·kh + ky)·kw + kx) and P the band's
// output pixels, so col(k, p) = x(ci, oi·s - pad + ky, oj·s - pad + kx), or 0 outside the image.
#pragma once
#include <algorithm>

#include "../../core/tensor.hpp"

namespace tsfm::detail {

struct ConvGeom {
  Index Cin, H, W, Cout, kh, kw, stride, pad, Ho, Wo;
  Index K() const { return Cin * kh * kw; }
  // Output columns oj whose input column oj·s - pad + kx lies in [0, W): [lo, hi).
  void valid_cols(Index kx, Index& lo, Index& hi) const {
    const Index a = pad - kx;  // need oj·s >= a
    lo = a > 0 ? (a + stride - 1) / stride : 0;
    const Index b = W - 1 + pad - kx;  // need oj·s <= b
    hi = b < 0 ? 0 : std::min(Wo, b / stride + 1);
    if (hi < lo) hi = lo;
  }
};

// x: one image (Cin, H, W); rows [r0, r1) of the output; col: (K, (r1 - r0)·Wo) with rows ld
// apart (ld = 0: packed).
template <class T>
void im2col(T* col, const T* x, const ConvGeom& g, Index r0, Index r1, Index ld = 0) {
  const Index P = ld ? ld : (r1 - r0) * g.Wo;
  for (Index ci = 0; ci < g.Cin; ++ci)
    for (Index ky = 0; ky < g.kh; ++ky)
      for (Index kx = 0; kx < g.kw; ++kx) {
        T* row = col + ((ci * g.kh + ky) * g.kw + kx) * P;
        Index lo, hi;
        g.valid_cols(kx, lo, hi);
        for (Index oi = r0; oi < r1; ++oi) {
          T* dst = row + (oi - r0) * g.Wo;
          const Index i = oi * g.stride - g.pad + ky;
          if (i < 0 || i >= g.H) {
            std::fill(dst, dst + g.Wo, T(0));
            continue;
          }
          const T* src = x + (ci * g.H + i) * g.W + kx - g.pad;
          std::fill(dst, dst + lo, T(0));
          if (g.stride == 1) {
            std::copy(src + lo, src + hi, dst + lo);
          } else {
            for (Index oj = lo; oj < hi; ++oj) dst[oj] = src[oj * g.stride];
          }
          std::fill(dst + hi, dst + g.Wo, T(0));
        }
      }
}

// The adjoint of im2col: dx(ci, i, j) += col(k, p) for every (k, p) that im2col read from (i, j).
template <class T>
void col2im_add(T* dx, const T* col, const ConvGeom& g, Index r0, Index r1, Index ld = 0) {
  const Index P = ld ? ld : (r1 - r0) * g.Wo;
  for (Index ci = 0; ci < g.Cin; ++ci)
    for (Index ky = 0; ky < g.kh; ++ky)
      for (Index kx = 0; kx < g.kw; ++kx) {
        const T* row = col + ((ci * g.kh + ky) * g.kw + kx) * P;
        Index lo, hi;
        g.valid_cols(kx, lo, hi);
        for (Index oi = r0; oi < r1; ++oi) {
          const Index i = oi * g.stride - g.pad + ky;
          if (i < 0 || i >= g.H) continue;
          const T* src = row + (oi - r0) * g.Wo;
          T* dst = dx + (ci * g.H + i) * g.W + kx - g.pad;
          if (g.stride == 1) {
            for (Index oj = lo; oj < hi; ++oj) dst[oj] += src[oj];
          } else {
            for (Index oj = lo; oj < hi; ++oj) dst[oj * g.stride] += src[oj];
          }
        }
      }
}

}  // namespace tsfm::detail
