// The transforms of Winograd F(4×4, 3×3) (Lavin & Gray 2016), points 0, ±1, ±2, ∞: each 4×4
// output tile comes from the 6×6 input patch d under it as Y = Aᵀ [ (G g Gᵀ) ⊙ (Bᵀ d B) ] A,
//   Bᵀ = [4  0 -5  0 1 0;  0 -4 -4  1 1 0;  0 4 -4 -1 1 0;  0 -2 -1 2 1 0;  0 2 -1 -2 1 0;
//         0  4  0 -5 0 1],
//   G  = [1/4 0 0;  -1/6 -1/6 -1/6;  -1/6 1/6 -1/6;  1/24 1/12 1/6;  1/24 -1/12 1/6;  0 0 1],
//   Aᵀ = [1 1 1 1 1 0;  0 1 -1 2 -2 0;  0 1 1 4 4 0;  0 1 -1 8 -8 1],
// 36 products for 16 outputs where F(2×2, 3×3) needs 64 and direct correlation 144. Position
// ξ = 6a + b of the 6×6 transform; the layouts are those of winograd.hpp with 36 positions:
// V[(ξ·C + c)·Tc + t], U[(ξ·Cout + co)·Cin + ci], M[(ξ·Cout + co)·Tc + t].
//
// Tile (n, ti, tj) covers output rows 4ti .. 4ti + 3 and columns 4tj .. 4tj + 3; its patch starts
// at input row 4ti - pad and column 4tj - pad, zero outside the image.
//
// Unlike F(2×2, 3×3), reversing the kernel is no permutation of these points (it maps p to 1/p),
// so dX's convolution with the flipped kernel uses its own transform (wino4_weights, rotate).
// Its rounding error is about ten times F(2×2, 3×3)'s in float (the 1/6, 1/24 and 8 above);
// tests bound it against the naive convolution.
#pragma once
#include <Eigen/Core>
#include <algorithm>

#include "../../core/parallel.hpp"
#include "winograd_common.hpp"

namespace tsfm::detail {

// G g for g over 3 taps, as the 6 values at the points.
template <class T>
inline void wino4_g(T g0, T g1, T g2, T& r0, T& r1, T& r2, T& r3, T& r4, T& r5) {
  const T q = T(1) / 4, h = T(1) / 6, t = T(1) / 12, v = T(1) / 24;
  r0 = q * g0;
  r1 = -h * (g0 + g1 + g2);
  r2 = -h * (g0 - g1 + g2);
  r3 = v * g0 + t * g1 + h * g2;
  r4 = v * g0 - t * g1 + h * g2;
  r5 = g2;
}

// Gᵀ u for u over the 6 points, as the 3 taps.
template <class T>
inline void wino4_gt(const T* u, T& g0, T& g1, T& g2) {
  const T q = T(1) / 4, h = T(1) / 6, t = T(1) / 12, v = T(1) / 24;
  const T p12 = u[1] + u[2], m12 = u[2] - u[1], p34 = u[3] + u[4], m34 = u[3] - u[4];
  g0 = q * u[0] - h * p12 + v * p34;
  g1 = h * m12 + t * m34;
  g2 = h * (p34 - p12) + u[5];
}

// U[(ξ·Cout + co)·Cin + ci] = (G g Gᵀ)_ξ, g = w(co, ci), w (Cout, Cin, 3, 3); rotate: g rotated
// by 180°, the kernel of dX's convolution.
template <class T>
void wino4_weights(T* U, const T* w, Index Cout, Index Cin, bool rotate) {
  const Index s = Cout * Cin;  // ξ stride
  wino_weight_blocks<T>(Cout, Cin, Cout * Cin * 200, [&](Index co, Index c0, Index nb, auto taps) {
    wino_load_taps(taps, w, co, Cin, c0, nb);
    if (rotate)  // tap k of the rotated kernel is tap 8 - k
      for (int k = 0; k < 4; ++k) std::swap_ranges(taps[k], taps[k] + nb, taps[8 - k]);
    T* u = U + co * Cin + c0;
#pragma omp simd
    for (Index j = 0; j < nb; ++j) {
      T e[6][3];  // G g
      for (int b = 0; b < 3; ++b)
        wino4_g(taps[b][j], taps[3 + b][j], taps[6 + b][j], e[0][b], e[1][b], e[2][b], e[3][b],
                e[4][b], e[5][b]);
      for (int a = 0; a < 6; ++a) {
        T* ua = u + (6 * a) * s + j;
        wino4_g(e[a][0], e[a][1], e[a][2], ua[0], ua[s], ua[2 * s], ua[3 * s], ua[4 * s],
                ua[5 * s]);
      }
    }
  });
}

// dW(co, ci) += Gᵀ dU_ξ(ci, co) G, dU[(ξ·Cout + co)·Cin + ci].
template <class T>
void wino4_weights_adjoint(T* dW, const T* dU, Index Cout, Index Cin) {
  const Index s = Cout * Cin;  // ξ stride
  wino_weight_blocks<T>(Cout, Cin, Cout * Cin * 200, [&](Index co, Index c0, Index nb, auto taps) {
    const T* u = dU + co * Cin + c0;
#pragma omp simd
    for (Index j = 0; j < nb; ++j) {
      T e[3][6];  // Gᵀ u
      for (int b = 0; b < 6; ++b) {
        T col[6];
        for (int a = 0; a < 6; ++a) col[a] = u[(6 * a + b) * s + j];
        wino4_gt(col, e[0][b], e[1][b], e[2][b]);
      }
      for (int a = 0; a < 3; ++a)
        wino4_gt(e[a], taps[3 * a][j], taps[3 * a + 1][j], taps[3 * a + 2][j]);
    }
    wino_add_taps<T>(dW, taps, co, Cin, c0, nb);
  });
}

// Bᵀ d for d over 6 rows (or columns), as the 6 values r0 .. r5.
// T may be a vector of S (GCC's vector extensions), the constants S.
template <class T, class S = T>
inline void wino4_bt(T d0, T d1, T d2, T d3, T d4, T d5, T& r0, T& r1, T& r2, T& r3, T& r4, T& r5) {
  const S two = 2, four = 4, five = 5;
  const T t1 = d4 - four * d2, t2 = d3 - four * d1, t3 = d4 - d2, t4 = two * (d3 - d1);
  r0 = four * d0 - five * d2 + d4;
  r1 = t1 + t2;
  r2 = t1 - t2;
  r3 = t3 + t4;
  r4 = t3 - t4;
  r5 = four * d1 - five * d3 + d5;
}

// Aᵀ m for m over the 6 points, as the 4 values y0 .. y3.
template <class T, class S = T>
inline void wino4_at(T m0, T m1, T m2, T m3, T m4, T m5, T& y0, T& y1, T& y2, T& y3) {
  const S two = 2, four = 4, eight = 8;
  const T s1 = m1 + m2, s2 = m1 - m2, s3 = m3 + m4, s4 = m3 - m4;
  y0 = m0 + s1 + s3;
  y1 = s2 + two * s4;
  y2 = s1 + four * s3;
  y3 = s2 + eight * s4 + m5;
}

// A y for y over 4 values, as the 6 values at the points.
template <class T, class S = T>
inline void wino4_a(T y0, T y1, T y2, T y3, T& r0, T& r1, T& r2, T& r3, T& r4, T& r5) {
  const S two = 2, four = 4, eight = 8;
  const T p = y0 + y2, m = y1 + y3, p4 = y0 + four * y2, m8 = two * y1 + eight * y3;
  r0 = y0;
  r1 = p + m;
  r2 = p - m;
  r3 = p4 + m8;
  r4 = p4 - m8;
  r5 = y3;
}

// The two passes of the input transform on one channel of one tile row.
// Rows: e_a[j] = (Bᵀ d)_a over the patch's 6 image rows d_0 .. d_5, j in [0, n), e_a at e + a·ld.
// Columns: v_b[tj] = (e Bᵀ)_b from e[4tj .. 4tj + 5], tj in [0, tw), v_b at v + b·s; e holds
// 4tw + 4 values. The plain loops are the reference: the rows one contiguous, the columns' one
// through the 4 phases of e (ph, scratch of 4(tw + 1)), so that its loads are contiguous too.
// On AVX-512 the float passes run in whole 16-float vectors with masked tails instead, the
// columns' phases picked out of 5 vectors by permutes, where the short rows of the deep layers
// (3 to 20 tiles) would leave the loops' scalar remainders most of the work. Both do the same
// single operations, so the numbers are the same, bit for bit.
template <class T>
void wino4_rows_plain(T* e, Index ld, const T* const* d, Index n) {
  const T* __restrict d0 = d[0], * __restrict d1 = d[1], * __restrict d2 = d[2], * __restrict d3 = d[3], * __restrict d4 = d[4], * __restrict d5 = d[5];
  T* __restrict e0 = e, * __restrict e1 = e0 + ld, * __restrict e2 = e1 + ld, * __restrict e3 = e2 + ld, * __restrict e4 = e3 + ld, * __restrict e5 = e4 + ld;
#pragma omp simd
  for (Index j = 0; j < n; ++j)
    wino4_bt(d0[j], d1[j], d2[j], d3[j], d4[j], d5[j], e0[j], e1[j], e2[j], e3[j], e4[j], e5[j]);
}

template <class T>
void wino4_cols_plain(T* v, Index s, const T* e, Index tw, T* ph) {
  const Index P = tw + 1;
  wino_split_row<4>(ph, P, e, 4 * P, Index(0), P);  // phase k at ph + k·P
  const T* __restrict p0 = ph, * __restrict p1 = ph + P, * __restrict p2 = ph + 2 * P, * __restrict p3 = ph + 3 * P;
  T* __restrict v0 = v, * __restrict v1 = v0 + s, * __restrict v2 = v1 + s, * __restrict v3 = v2 + s, * __restrict v4 = v3 + s, * __restrict v5 = v4 + s;
#pragma omp simd
  for (Index tj = 0; tj < tw; ++tj)
    wino4_bt(p0[tj], p1[tj], p2[tj], p3[tj], p0[tj + 1], p1[tj + 1], v0[tj], v1[tj], v2[tj], v3[tj],
             v4[tj], v5[tj]);
}

template <class T>
void wino4_rows(T* e, Index ld, const T* const* d, Index n) {
  wino4_rows_plain(e, ld, d, n);
}

template <class T>
void wino4_cols(T* v, Index s, const T* e, Index tw, T* ph) {
  wino4_cols_plain(v, s, e, tw, ph);
}

#if defined(__AVX512F__)
template <>
inline void wino4_rows<float>(float* e, Index ld, const float* const* d, Index n) {
  for (Index j = 0; j < n; j += 16) {
    const __mmask16 k = wino_lanes(n - j);
    __m512 r[6];
    wino4_bt<__m512, float>(_mm512_maskz_loadu_ps(k, d[0] + j), _mm512_maskz_loadu_ps(k, d[1] + j),
                            _mm512_maskz_loadu_ps(k, d[2] + j), _mm512_maskz_loadu_ps(k, d[3] + j),
                            _mm512_maskz_loadu_ps(k, d[4] + j), _mm512_maskz_loadu_ps(k, d[5] + j),
                            r[0], r[1], r[2], r[3], r[4], r[5]);
    for (int a = 0; a < 6; ++a) _mm512_mask_storeu_ps(e + a * ld + j, k, r[a]);
  }
}

// 16 tiles at a time from e[4tj .. 4tj + 65] in 5 vectors A0 .. A4: column k < 4 of tile tj + l
// is lane 4l + k of (A0, A1) for l < 8 and lane 4(l - 8) + k of (A2, A3) after; columns 4 and 5
// are columns 0 and 1 one tile on, lane 15 from A4. Only e[0 .. 4tw + 2) is read.
template <>
inline void wino4_cols<float>(float* v, Index s, const float* e, Index tw, float*) {
  __m512i pick[4];
  for (int k = 0; k < 4; ++k)
    pick[k] = _mm512_setr_epi32(k, 4 + k, 8 + k, 12 + k, 16 + k, 20 + k, 24 + k, 28 + k, k, 4 + k,
                                8 + k, 12 + k, 16 + k, 20 + k, 24 + k, 28 + k);
  const __m512i next0 = _mm512_setr_epi32(1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16);
  const __m512i next1 = _mm512_setr_epi32(1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 17);
  for (Index tj = 0; tj < tw; tj += 16) {
    const Index nt = std::min<Index>(16, tw - tj), len = 4 * nt + 2;  // floats the tiles read
    const float* p = e + 4 * tj;
    __m512 a[5];
    for (int i = 0; i < 5; ++i) a[i] = _mm512_maskz_loadu_ps(wino_lanes(len - 16 * i), p + 16 * i);
    __m512 col[6];
    for (int k = 0; k < 4; ++k) {
      const __m512 lo = _mm512_permutex2var_ps(a[0], pick[k], a[1]),
                   hi = _mm512_permutex2var_ps(a[2], pick[k], a[3]);
      col[k] = _mm512_shuffle_f32x4(lo, hi, 0x44);
    }
    col[4] = _mm512_permutex2var_ps(col[0], next0, a[4]);
    col[5] = _mm512_permutex2var_ps(col[1], next1, a[4]);
    __m512 r[6];
    wino4_bt<__m512, float>(col[0], col[1], col[2], col[3], col[4], col[5], r[0], r[1], r[2], r[3],
                            r[4], r[5]);
    const __mmask16 k = wino_lanes(nt);
    for (int b = 0; b < 6; ++b) _mm512_mask_storeu_ps(v + b * s + tj, k, r[b]);
  }
}
#endif

// The tiles' transforms of the output and of its gradient, tw tiles at a time.
// Output: o[(4a + b)·tw + tj] = (Aᵀ m A)(a, b), m_ξ[tj] at m + ξ·s.
// Gradient: y_ξ[tj] at y + ξ·s = (A d Aᵀ)_ξ, d(a, b)[tj] at in[(4a + b)·tw + tj].
// The plain loops are the reference; on AVX-512 the float ones run in 16-float vectors with masked
// tails (the deep layers have 3 to 10 tiles a row), the same single operations, the same bits.
template <class T>
void wino4_output_tiles_plain(T* __restrict o, const T* __restrict m, Index s, Index tw) {
#pragma omp simd
  for (Index tj = 0; tj < tw; ++tj) {
    T e[4][6];  // Aᵀ m
    for (int b = 0; b < 6; ++b)
      wino4_at(m[b * s + tj], m[(6 + b) * s + tj], m[(12 + b) * s + tj], m[(18 + b) * s + tj],
               m[(24 + b) * s + tj], m[(30 + b) * s + tj], e[0][b], e[1][b], e[2][b], e[3][b]);
    for (int a = 0; a < 4; ++a)
      wino4_at(e[a][0], e[a][1], e[a][2], e[a][3], e[a][4], e[a][5], o[(4 * a) * tw + tj],
               o[(4 * a + 1) * tw + tj], o[(4 * a + 2) * tw + tj], o[(4 * a + 3) * tw + tj]);
  }
}

template <class T>
void wino4_grad_tiles_plain(T* __restrict y, Index s, const T* __restrict in, Index tw) {
#pragma omp simd
  for (Index tj = 0; tj < tw; ++tj) {
    T e[6][4];  // A d
    for (int b = 0; b < 4; ++b)
      wino4_a(in[b * tw + tj], in[(4 + b) * tw + tj], in[(8 + b) * tw + tj], in[(12 + b) * tw + tj],
              e[0][b], e[1][b], e[2][b], e[3][b], e[4][b], e[5][b]);
    for (int a = 0; a < 6; ++a) {
      T* ya = y + (6 * a) * s + tj;
      wino4_a(e[a][0], e[a][1], e[a][2], e[a][3], ya[0], ya[s], ya[2 * s], ya[3 * s], ya[4 * s],
              ya[5 * s]);
    }
  }
}

template <class T>
void wino4_output_tiles(T* o, const T* m, Index s, Index tw) {
  wino4_output_tiles_plain(o, m, s, tw);
}

template <class T>
void wino4_grad_tiles(T* y, Index s, const T* in, Index tw) {
  wino4_grad_tiles_plain(y, s, in, tw);
}

#if defined(__AVX512F__)
template <>
inline void wino4_output_tiles<float>(float* o, const float* m, Index s, Index tw) {
  for (Index tj = 0; tj < tw; tj += 16) {
    const __mmask16 k = wino_lanes(tw - tj);
    __m512 e[4][6];
    for (int b = 0; b < 6; ++b) {
      const float* mb = m + b * s + tj;
      wino4_at<__m512, float>(
          _mm512_maskz_loadu_ps(k, mb), _mm512_maskz_loadu_ps(k, mb + 6 * s),
          _mm512_maskz_loadu_ps(k, mb + 12 * s), _mm512_maskz_loadu_ps(k, mb + 18 * s),
          _mm512_maskz_loadu_ps(k, mb + 24 * s), _mm512_maskz_loadu_ps(k, mb + 30 * s), e[0][b],
          e[1][b], e[2][b], e[3][b]);
    }
    for (int a = 0; a < 4; ++a) {
      __m512 r[4];
      wino4_at<__m512, float>(e[a][0], e[a][1], e[a][2], e[a][3], e[a][4], e[a][5], r[0], r[1],
                              r[2], r[3]);
      for (int b = 0; b < 4; ++b) _mm512_mask_storeu_ps(o + (4 * a + b) * tw + tj, k, r[b]);
    }
  }
}

template <>
inline void wino4_grad_tiles<float>(float* y, Index s, const float* in, Index tw) {
  for (Index tj = 0; tj < tw; tj += 16) {
    const __mmask16 k = wino_lanes(tw - tj);
    __m512 e[6][4];
    for (int b = 0; b < 4; ++b) {
      const float* ib = in + b * tw + tj;
      wino4_a<__m512, float>(_mm512_maskz_loadu_ps(k, ib), _mm512_maskz_loadu_ps(k, ib + 4 * tw),
                             _mm512_maskz_loadu_ps(k, ib + 8 * tw),
                             _mm512_maskz_loadu_ps(k, ib + 12 * tw), e[0][b], e[1][b], e[2][b],
                             e[3][b], e[4][b], e[5][b]);
    }
    for (int a = 0; a < 6; ++a) {
      __m512 r[6];
      wino4_a<__m512, float>(e[a][0], e[a][1], e[a][2], e[a][3], r[0], r[1], r[2], r[3], r[4],
                             r[5]);
      for (int b = 0; b < 6; ++b) _mm512_mask_storeu_ps(y + (6 * a + b) * s + tj, k, r[b]);
    }
  }
}
#endif

// Scratch that the F(4×4, 3×3) transforms below need, for tw tiles a row.
constexpr Index wino4_scratch(Index tw) { return 11 * 4 * (tw + 1) + 16 * tw; }

// V = (Bᵀ d B)_ξ for the tiles of tile rows [r0, r1) of x (N, C, H, W), channels [c0, c1).
// Bᵀ acts on the patch's 6 rows first, over whole padded image rows e_a (e_a[j] for input column
// j - pad, zero outside the image), then on each e_a's columns, tile tj at e_a[4tj .. 4tj + 5]
// (wino4_rows, wino4_cols).
// The tiling tl has tile size 4; rows: scratch of wino4_scratch(tw).
template <class T, class Tiling>
void wino4_input(T* V, const T* x, Index C, Index H, Index W, Index pad, const Tiling& tl, Index r0,
                 Index r1, T* rows, Index c0, Index c1) {
  const Index tw = tl.tw, P = tw + 1, L = 4 * P, Tc = (r1 - r0) * tw, s = C * Tc;
  const Index hi = std::min(L, W + pad);  // e_a's columns from the image: [pad, hi)
  T* e = rows;                            // 6 rows of L
  T* zero = rows + 6 * L;                 // a zero image row, W < L
  T* ph = rows + 7 * L;                   // the 4 phases of one e_a, each P long
  std::fill(zero, zero + L, T(0));
  for (Index a = 0; a < 6; ++a) {
    std::fill(e + a * L, e + a * L + std::min(pad, L), T(0));
    std::fill(e + a * L + hi, e + (a + 1) * L, T(0));
  }
  for (Index c = c0; c < c1; ++c) {
    for (Index r = r0; r < r1; ++r) {
      const Index n = r / tl.th, ti = r % tl.th, t0 = (r - r0) * tw;
      const T* plane = x + (n * C + c) * H * W;
      const T* d[6];
      for (Index a = 0; a < 6; ++a) {
        const Index i = 4 * ti - pad + a;
        d[a] = i >= 0 && i < H ? plane + i * W : zero;
      }
      wino4_rows(e + pad, L, d, hi - pad);
      for (Index a = 0; a < 6; ++a)
        wino4_cols(V + ((6 * a) * C + c) * Tc + t0, s, e + a * L, tw, ph);
    }
  }
}

// Ŷ = (A dy Aᵀ)_ξ for the 4×4 tiles of dy (N, C, Ho, Wo), zero past Ho, Wo; channels [c0, c1).
// Each of a tile row's 4 rows of dy is split by column mod 4 first. rows: wino4_scratch(tw).
template <class T, class Tiling>
void wino4_grad_output(T* Y, const T* dy, Index C, Index Ho, Index Wo, const Tiling& tl, Index r0,
                       Index r1, T* rows, Index c0, Index c1) {
  const Index tw = tl.tw, Tc = (r1 - r0) * tw, s = C * Tc;
  T* in = rows;  // row a, phase b at in + (4a + b)·tw
  for (Index c = c0; c < c1; ++c) {
    for (Index r = r0; r < r1; ++r) {
      const Index n = r / tl.th, ti = r % tl.th, t0 = (r - r0) * tw;
      const T* plane = dy + (n * C + c) * Ho * Wo;
      for (Index a = 0; a < 4; ++a) {
        const Index i = 4 * ti + a;
        wino_split_row<4>(in + 4 * a * tw, tw, i < Ho ? plane + i * Wo : nullptr, Wo, Index(0), tw);
      }
      wino4_grad_tiles(Y + c * Tc + t0, s, in, tw);
    }
  }
}

// out(n, co, 4ti + a, 4tj + b) = bias(co) + (Aᵀ m A)(a, b), or += without the bias when
// accumulating; m from M, out (N, Cout, Ho, Wo); channels [c0, c1). rows: wino4_scratch(tw).
template <class T, class Tiling>
void wino4_output(T* out, const T* M, const T* bias, bool accumulate, Index Cout, Index Ho,
                  Index Wo, const Tiling& tl, Index r0, Index r1, T* rows, Index c0, Index c1) {
  const Index tw = tl.tw, Tc = (r1 - r0) * tw, s = Cout * Tc;
  for (Index co = c0; co < c1; ++co) {
    for (Index r = r0; r < r1; ++r) {
      const Index n = r / tl.th, ti = r % tl.th, t0 = (r - r0) * tw;
      const Index nrows = std::min<Index>(4, Ho - 4 * ti);
      T* o = rows;  // (a, b) at o[(4a + b)·tw + tj]
      wino4_output_tiles(o, M + co * Tc + t0, s, tw);
      const T b0 = bias ? bias[co] : T(0);
      for (Index a = 0; a < nrows; ++a)
        wino_store_row<4>(out + ((n * Cout + co) * Ho + 4 * ti + a) * Wo, o + 4 * a * tw, tw, Wo,
                          accumulate, b0);
    }
  }
}

}  // namespace tsfm::detail
