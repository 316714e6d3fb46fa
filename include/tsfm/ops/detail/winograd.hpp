// Winograd convolutions for 3×3, stride-1 layers (Lavin & Gray 2016), with 2×2 output tiles,
// F(2×2, 3×3) below, or 4×4 ones, F(4×4, 3×3) in winograd4.hpp. F(2×2, 3×3): each 2×2 output
// tile comes from the 4×4 input patch d under it as
//   Y = Aᵀ [ (G g Gᵀ) ⊙ (Bᵀ d B) ] A,
//   Bᵀ = [1 0 -1 0; 0 1 1 0; 0 -1 1 0; 0 1 0 -1],  G = [1 0 0; ½ ½ ½; ½ -½ ½; 0 0 1],
//   Aᵀ = [1 1 1 0; 0 1 -1 -1],
// 16 products where direct correlation needs 36. Over channels, each of the α² positions ξ of the
// α×α transform (α = 4, or 6 for F(4×4, 3×3)) is one GEMM:
// M_ξ (tiles, Cout) = V_ξ (tiles, Cin) · U_ξ (Cin, Cout).
//
// Tiles: output tile (n, ti, tj) of size m covers rows m·ti .. m·ti + m - 1 and the same columns;
// its patch starts at input row m·ti - pad and column m·tj - pad, zero outside the image. Outputs
// past Ho, Wo are dropped. The tile rows of all images form one sequence r = n·th + ti, cut into
// chunks of whole tile rows, so the deep layers' small images stack into one GEMM.
//
// Which tile: F(4×4, 3×3) does 2.25/4 of F(2×2, 3×3)'s products and moves 2.25/4 of its transform
// data, but its weight transform is 36/16 the size. It is taken where the layer's weights are
// small beside its activations (wino_tile); the deep layers keep 2×2 tiles.
//
// Backward, as the adjoint of the same identity:
// - dX: a 3×3 stride-1 convolution of dY with the kernel flipped and Cin, Cout swapped, padding
//   2 - pad (accumulating into dX). For F(2×2, 3×3) its weight transform is the forward one
//   rearranged: G J = P G for the column reversal J and the swap P of rows 0 and 3, so
//   G·rot180(g)·Gᵀ = P (G g Gᵀ) Pᵀ, and the backward GEMM at ξ reads the forward U at P(ξ),
//   transposed. F(4×4, 3×3) transforms the rotated kernels themselves;
// - dW: dg = Gᵀ [ Σ_tiles (A dy Aᵀ) ⊙ (Bᵀ d B) ] G, the sum over tiles being per ξ the GEMM
//   dU_ξ (Cin, Cout) += V_ξᵀ · Ŷ_ξ with Ŷ = A dy Aᵀ from each tile of dY.
//
// Each transform (winograd4.hpp's too) takes one channel's tile rows after the other, so that a
// plane is read, and each of the transform's rows written, in order (visiting every channel for
// each tile row jumped by a plane between short rows, and stalled on the loads).
//
// Threading: chunks are split between threads, each thread with its own buffers and, for dW,
// its own dU summed in thread order afterwards. GEMMs run on one thread. The forward and dX
// chunks are handed out as threads come free (each chunk writes only its own output rows, so
// which thread takes it changes no number); dW's are split statically, as its sums follow the
// split. The deep layers (few tiles) are one wide chunk whose α² GEMMs, and the transforms'
// channels, are split between threads instead, in fixed parts. Either way results are the same
// run to run.
#pragma once
#include <Eigen/Core>
#include <algorithm>
#include <unordered_map>
#include <vector>

#include "../../core/parallel.hpp"
#include "gemm.hpp"
#include "im2col.hpp"
#include "winograd4.hpp"
#include "winograd_common.hpp"
#if defined(__AVX512F__)
#include <immintrin.h>
#endif

namespace tsfm::detail {

template <class T>
using WinoBuf = std::vector<T, TrackedAllocator<T>>;

inline bool winograd_applies(const ConvGeom& g) {
  return g.kh == 3 && g.kw == 3 && g.stride == 1 && g.pad <= 2 && g.Cin >= 8 && g.Cout >= 8;
}

// The output tile: 2×2 or 4×4.
enum class WinoTile { F2, F4 };
constexpr Index wino_m(WinoTile t) { return t == WinoTile::F2 ? 2 : 4; }
constexpr Index wino_positions(WinoTile t) { return t == WinoTile::F2 ? 16 : 36; }

struct WinoTiling {
  WinoTile tile;
  Index th, tw, rows, chunk_rows, chunks;
  bool wide;  // one chunk, the 16 GEMMs and the transforms' channels split between threads
};

// Chunks of about kWinoChunk / max(Cin, Cout) · 16 / α² tiles (at least 64), their number a multiple of
// the thread count where the layer has that many tile rows, so that threads get equal shares.
// Layers of at most kWinoWide tiles in all (the deep ones) are one wide chunk instead: split by
// tiles, each thread's GEMMs would be short and every thread would pack all of U.
constexpr Index kWinoChunk = Index(1) << 14;
constexpr Index kWinoWide = 512;

inline WinoTiling wino_tiling(const ConvGeom& g, Index N, int threads, WinoTile tile) {
  WinoTiling t{};
  const Index m = wino_m(tile);
  t.tile = tile;
  t.th = (g.Ho + m - 1) / m;
  t.tw = (g.Wo + m - 1) / m;
  t.rows = N * t.th;
  const Index tiles =
      std::max<Index>(64, kWinoChunk / std::max(g.Cin, g.Cout) * 16 / wino_positions(tile));
  Index chunks = (t.rows + std::max<Index>(1, tiles / t.tw) - 1) / std::max<Index>(1, tiles / t.tw);
  chunks = std::min(t.rows, (chunks + threads - 1) / threads * threads);
  t.chunk_rows = (t.rows + chunks - 1) / chunks;
  t.chunks = (t.rows + t.chunk_rows - 1) / t.chunk_rows;
  t.wide = threads > 1 && t.rows * t.tw <= kWinoWide;
  if (t.wide) t.chunk_rows = t.rows, t.chunks = 1;
  return t;
}

// U[(ξ·Cout + co)·Cin + ci] = (G g Gᵀ)_ξ, g = w(co, ci), w (Cout, Cin, 3, 3).
template <class T>
void wino_weights(T* U, const T* w, Index Cout, Index Cin) {
  const Index s = Cout * Cin;  // ξ stride
  wino_weight_blocks<T>(Cout, Cin, Cout * Cin * 64, [&](Index co, Index c0, Index nb, auto taps) {
    wino_load_taps(taps, w, co, Cin, c0, nb);
    T* u = U + co * Cin + c0;
#pragma omp simd
    for (Index j = 0; j < nb; ++j) {
      T e[4][3];  // G g
      for (int b = 0; b < 3; ++b) {
        const T g0 = taps[b][j], g1 = taps[3 + b][j], g2 = taps[6 + b][j];
        e[0][b] = g0;
        e[1][b] = T(0.5) * (g0 + g1 + g2);
        e[2][b] = T(0.5) * (g0 - g1 + g2);
        e[3][b] = g2;
      }
      for (int a = 0; a < 4; ++a) {
        u[(a * 4 + 0) * s + j] = e[a][0];
        u[(a * 4 + 1) * s + j] = T(0.5) * (e[a][0] + e[a][1] + e[a][2]);
        u[(a * 4 + 2) * s + j] = T(0.5) * (e[a][0] - e[a][1] + e[a][2]);
        u[(a * 4 + 3) * s + j] = e[a][2];
      }
    }
  });
}

// The position of the 4×4 transform that P moves ξ to: rows and columns 0 and 3 swapped.
constexpr Index wino_flip(Index xi) {
  return (xi / 4 == 0   ? 3
          : xi / 4 == 3 ? 0
                        : xi / 4) *
             4 +
         (xi % 4 == 0   ? 3
          : xi % 4 == 3 ? 0
                        : xi % 4);
}

// dW(co, ci) += Gᵀ dU_ξ(ci, co) G, dU[(ξ·Cout + co)·Cin + ci] (Cin × Cout column-major per ξ).
template <class T>
void wino_weights_adjoint(T* dW, const T* dU, Index Cout, Index Cin) {
  const Index s = Cout * Cin;  // ξ stride
  wino_weight_blocks<T>(Cout, Cin, Cout * Cin * 64, [&](Index co, Index c0, Index nb, auto taps) {
    const T* u = dU + co * Cin + c0;
#pragma omp simd
    for (Index j = 0; j < nb; ++j) {
      T e[3][4];  // Gᵀ u
      for (int b = 0; b < 4; ++b) {
        const T u0 = u[(0 + b) * s + j], u1 = u[(4 + b) * s + j], u2 = u[(8 + b) * s + j],
                u3 = u[(12 + b) * s + j];
        e[0][b] = u0 + T(0.5) * (u1 + u2);
        e[1][b] = T(0.5) * (u1 - u2);
        e[2][b] = T(0.5) * (u1 + u2) + u3;
      }
      for (int a = 0; a < 3; ++a) {
        taps[a * 3 + 0][j] = e[a][0] + T(0.5) * (e[a][1] + e[a][2]);
        taps[a * 3 + 1][j] = T(0.5) * (e[a][1] - e[a][2]);
        taps[a * 3 + 2][j] = T(0.5) * (e[a][1] + e[a][2]) + e[a][3];
      }
    }
    wino_add_taps<T>(dW, taps, co, Cin, c0, nb);
  });
}

// The two passes of F(2×2, 3×3)'s input transform on one channel of one tile row.
// Rows: e_a[j] = (Bᵀ d)_a over the patch's 4 image rows d_0 .. d_3, j in [0, n):
//   e_0 = d_0 - d_2,  e_1 = d_1 + d_2,  e_2 = d_2 - d_1,  e_3 = d_1 - d_3.
// Columns: v_b[tj] = (e B)_b from e[2tj .. 2tj + 3], tj in [0, tw), the same combinations.
// The plain loops are the reference; on AVX-512 the float passes run in whole 16-float vectors
// with masked tails, where the short rows of the deep layers (5 to 20 tiles) would otherwise leave
// most of the work to the loops' scalar remainders. Both do the same single operations, so the
// numbers are the same, bit for bit.
template <class T>
void wino2_rows_plain(T* __restrict e0, T* __restrict e1, T* __restrict e2, T* __restrict e3,
                      const T* __restrict d0, const T* __restrict d1, const T* __restrict d2,
                      const T* __restrict d3, Index n) {
#pragma omp simd
  for (Index j = 0; j < n; ++j) {
    e0[j] = d0[j] - d2[j];
    e1[j] = d1[j] + d2[j];
    e2[j] = d2[j] - d1[j];
    e3[j] = d1[j] - d3[j];
  }
}

template <class T>
void wino2_cols_plain(T* __restrict v0, T* __restrict v1, T* __restrict v2, T* __restrict v3,
                      const T* __restrict e, Index tw) {
#pragma omp simd
  for (Index tj = 0; tj < tw; ++tj) {
    const T q0 = e[2 * tj], q1 = e[2 * tj + 1], q2 = e[2 * tj + 2], q3 = e[2 * tj + 3];
    v0[tj] = q0 - q2;
    v1[tj] = q1 + q2;
    v2[tj] = q2 - q1;
    v3[tj] = q1 - q3;
  }
}

template <class T>
void wino2_rows(T* e0, T* e1, T* e2, T* e3, const T* d0, const T* d1, const T* d2, const T* d3,
                Index n) {
  wino2_rows_plain(e0, e1, e2, e3, d0, d1, d2, d3, n);
}

template <class T>
void wino2_cols(T* v0, T* v1, T* v2, T* v3, const T* e, Index tw) {
  wino2_cols_plain(v0, v1, v2, v3, e, tw);
}

#if defined(__AVX512F__)
template <>
inline void wino2_rows<float>(float* e0, float* e1, float* e2, float* e3, const float* d0,
                              const float* d1, const float* d2, const float* d3, Index n) {
  for (Index j = 0; j < n; j += 16) {
    const __mmask16 k = wino_lanes(n - j);
    const __m512 a0 = _mm512_maskz_loadu_ps(k, d0 + j), a1 = _mm512_maskz_loadu_ps(k, d1 + j),
                 a2 = _mm512_maskz_loadu_ps(k, d2 + j), a3 = _mm512_maskz_loadu_ps(k, d3 + j);
    _mm512_mask_storeu_ps(e0 + j, k, _mm512_sub_ps(a0, a2));
    _mm512_mask_storeu_ps(e1 + j, k, _mm512_add_ps(a1, a2));
    _mm512_mask_storeu_ps(e2 + j, k, _mm512_sub_ps(a2, a1));
    _mm512_mask_storeu_ps(e3 + j, k, _mm512_sub_ps(a1, a3));
  }
}

// 16 tiles at a time: e[2tj .. 2tj + 31] and e[2tj + 2 .. 2tj + 33] as two pairs of vectors, their
// even and odd lanes the patches' columns 0, 1 and 2, 3. Only e[0 .. 2tw + 2) is read.
template <>
inline void wino2_cols<float>(float* v0, float* v1, float* v2, float* v3, const float* e,
                              Index tw) {
  const __m512i even = wino_pick_lanes(0), odd = wino_pick_lanes(1);
  for (Index tj = 0; tj < tw; tj += 16) {
    const Index nt = std::min<Index>(16, tw - tj), len = 2 * nt + 2;  // floats the tiles read
    const float* p = e + 2 * tj;
    const __m512 lo = _mm512_maskz_loadu_ps(wino_lanes(len), p),
                 hi = _mm512_maskz_loadu_ps(wino_lanes(len - 16), p + 16),
                 lo2 = _mm512_maskz_loadu_ps(wino_lanes(len - 2), p + 2),
                 hi2 = _mm512_maskz_loadu_ps(wino_lanes(len - 18), p + 18);
    const __m512 q0 = _mm512_permutex2var_ps(lo, even, hi),
                 q1 = _mm512_permutex2var_ps(lo, odd, hi),
                 q2 = _mm512_permutex2var_ps(lo2, even, hi2),
                 q3 = _mm512_permutex2var_ps(lo2, odd, hi2);
    const __mmask16 k = wino_lanes(nt);
    _mm512_mask_storeu_ps(v0 + tj, k, _mm512_sub_ps(q0, q2));
    _mm512_mask_storeu_ps(v1 + tj, k, _mm512_add_ps(q1, q2));
    _mm512_mask_storeu_ps(v2 + tj, k, _mm512_sub_ps(q2, q1));
    _mm512_mask_storeu_ps(v3 + tj, k, _mm512_sub_ps(q1, q3));
  }
}
#endif

// V[(ξ·C + c)·Tc + t] = (Bᵀ d B)_ξ for the tiles t of tile rows [r0, r1) of x (N, C, H, W).
// Bᵀ acts on the patch's rows first, on whole image rows (contiguous), giving 4 rows e_a of
// the padded width, e_a[j] for input column j - pad; the columns' transform then reads e_a at
// 2tj .. 2tj + 3, stride-2 loads that vectorise as permutes. Rows outside the image are zero.
// rows: scratch of 16·(tw + 1).
template <class T>
void wino_input(T* V, const T* x, Index C, Index H, Index W, Index pad, const WinoTiling& tl,
                Index r0, Index r1, T* rows, Index c0 = 0, Index c1 = -1) {
  const Index tw = tl.tw, L = 2 * (tw + 1), Tc = (r1 - r0) * tw, s = C * Tc;
  // e_a over [0, L): columns j - pad inside [0, W) for j in [pad, hi), zero elsewhere.
  const Index hi = std::min(L, W + pad);
  T* e = rows;             // 4 rows of L
  T* zero = rows + 4 * L;  // a zero image row, W <= L - pad
  std::fill(zero, zero + W, T(0));
  for (Index a = 0; a < 4; ++a) {
    std::fill(e + a * L, e + a * L + std::min(pad, L), T(0));
    std::fill(e + a * L + hi, e + (a + 1) * L, T(0));
  }
  if (c1 < 0) c1 = C;
  for (Index c = c0; c < c1; ++c) {
    for (Index r = r0; r < r1; ++r) {
      const Index n = r / tl.th, ti = r % tl.th, t0 = (r - r0) * tw;
      const T* plane = x + (n * C + c) * H * W;
      const T* d[4];
      for (Index a = 0; a < 4; ++a) {
        const Index i = 2 * ti - pad + a;
        d[a] = i >= 0 && i < H ? plane + i * W : zero;
      }
      wino2_rows(e + pad, e + L + pad, e + 2 * L + pad, e + 3 * L + pad, d[0], d[1], d[2], d[3],
                 hi - pad);
      for (Index a = 0; a < 4; ++a) {
        T* v0 = V + ((a * 4 + 0) * C + c) * Tc + t0;
        wino2_cols(v0, v0 + s, v0 + 2 * s, v0 + 3 * s, e + a * L, tw);
      }
    }
  }
}

// The two passes of F(2×2, 3×3)'s gradient-output transform on one channel of one tile row.
// Split: a row of dy (Wo long; null: zero) into its even and odd columns, ph[j] and ph[tw + j]
// for j in [0, tw), zero past Wo. Tiles: y_ξ[tj] at y + ξ·s = (A d Aᵀ)_ξ from the tile row's two
// rows split so, q0 at in, q1 at in + 2tw: row a of A d is q0, q0 + q1, q0 - q1, -q1, and the
// same over the columns. The plain loops are the reference; on AVX-512 the float ones run in
// 16-tile vectors with masked tails (the deep layers' rows are 5 to 20 tiles), even and odd
// columns picked by permutes; the same single operations, so the same bits.
template <class T>
void wino2_split_dy_plain(T* ph, Index tw, const T* row, Index Wo) {
  wino_split_row<2>(ph, tw, row, Wo, Index(0), tw);
}

template <class T>
void wino2_grad_tiles_plain(T* y, Index s, const T* in, Index tw) {
  const T *q0e = in, *q0o = in + tw, *q1e = in + 2 * tw, *q1o = in + 3 * tw;
  for (Index a = 0; a < 4; ++a) {
    const T sa = a == 3 ? T(0) : T(1), sb = a == 0 ? T(0) : a == 1 ? T(1) : T(-1);
    T* __restrict v0 = y + (4 * a) * s;
    T* __restrict v1 = v0 + s;
    T* __restrict v2 = v1 + s;
    T* __restrict v3 = v2 + s;
#pragma omp simd
    for (Index tj = 0; tj < tw; ++tj) {
      const T e = sa * q0e[tj] + sb * q1e[tj], o = sa * q0o[tj] + sb * q1o[tj];
      v0[tj] = e;
      v1[tj] = e + o;
      v2[tj] = e - o;
      v3[tj] = -o;
    }
  }
}

template <class T>
void wino2_split_dy(T* ph, Index tw, const T* row, Index Wo) {
  wino2_split_dy_plain(ph, tw, row, Wo);
}

template <class T>
void wino2_grad_tiles(T* y, Index s, const T* in, Index tw) {
  wino2_grad_tiles_plain(y, s, in, tw);
}

#if defined(__AVX512F__)
template <>
inline void wino2_split_dy<float>(float* ph, Index tw, const float* row, Index Wo) {
  const __m512i even = wino_pick_lanes(0), odd = wino_pick_lanes(1);
  for (Index j = 0; j < tw; j += 16) {
    const __mmask16 k = wino_lanes(tw - j);
    __m512 lo = _mm512_setzero_ps(), hi = _mm512_setzero_ps();
    if (row) {
      const Index left = Wo - 2 * j;  // columns of the row from 2j on
      lo = _mm512_maskz_loadu_ps(wino_lanes(left), row + 2 * j);
      hi = _mm512_maskz_loadu_ps(wino_lanes(left - 16), row + 2 * j + 16);
    }
    _mm512_mask_storeu_ps(ph + j, k, _mm512_permutex2var_ps(lo, even, hi));
    _mm512_mask_storeu_ps(ph + tw + j, k, _mm512_permutex2var_ps(lo, odd, hi));
  }
}

template <>
inline void wino2_grad_tiles<float>(float* y, Index s, const float* in, Index tw) {
  for (Index tj = 0; tj < tw; tj += 16) {
    const __mmask16 k = wino_lanes(tw - tj);
    const __m512 q0e = _mm512_maskz_loadu_ps(k, in + tj),
                 q0o = _mm512_maskz_loadu_ps(k, in + tw + tj),
                 q1e = _mm512_maskz_loadu_ps(k, in + 2 * tw + tj),
                 q1o = _mm512_maskz_loadu_ps(k, in + 3 * tw + tj);
    // Row a of A d as the plain loop forms it, sa·q0 + sb·q1 (products by 0 and ±1 are exact,
    // so this rounds, signed zeros included, as the loop does with or without contraction), and
    // -o as a product by -1 (0 - o would turn -0 into +0).
    const __m512 minus1 = _mm512_set1_ps(-1.0f);
    for (int a = 0; a < 4; ++a) {
      const __m512 sa = _mm512_set1_ps(a == 3 ? 0.0f : 1.0f), sb = _mm512_set1_ps(a == 0   ? 0.0f
                                                                                  : a == 1 ? 1.0f
                                                                                           : -1.0f);
      const __m512 e = _mm512_add_ps(_mm512_mul_ps(sa, q0e), _mm512_mul_ps(sb, q1e)),
                   o = _mm512_add_ps(_mm512_mul_ps(sa, q0o), _mm512_mul_ps(sb, q1o));
      float* v = y + (4 * a) * s + tj;
      _mm512_mask_storeu_ps(v, k, e);
      _mm512_mask_storeu_ps(v + s, k, _mm512_add_ps(e, o));
      _mm512_mask_storeu_ps(v + 2 * s, k, _mm512_sub_ps(e, o));
      _mm512_mask_storeu_ps(v + 3 * s, k, _mm512_mul_ps(minus1, o));
    }
  }
}
#endif

// Ŷ[(ξ·C + c)·Tc + t] = (A dy Aᵀ)_ξ for the 2×2 tiles of dy (N, C, Ho, Wo), zero past Ho, Wo.
// rows: scratch of 16·(tw + 1).
template <class T>
void wino_grad_output(T* Y, const T* dy, Index C, Index Ho, Index Wo, const WinoTiling& tl,
                      Index r0, Index r1, T* rows, Index c0 = 0, Index c1 = -1) {
  const Index tw = tl.tw, Tc = (r1 - r0) * tw, s = C * Tc;
  T* in = rows;  // 2 rows × (even, odd), each tw long
  if (c1 < 0) c1 = C;
  for (Index c = c0; c < c1; ++c) {
    for (Index r = r0; r < r1; ++r) {
      const Index n = r / tl.th, ti = r % tl.th, t0 = (r - r0) * tw;
      const T* plane = dy + (n * C + c) * Ho * Wo;
      for (Index a = 0; a < 2; ++a) {
        const Index i = 2 * ti + a;
        wino2_split_dy(in + 2 * a * tw, tw, i < Ho ? plane + i * Wo : nullptr, Wo);
      }
      wino2_grad_tiles(Y + c * Tc + t0, s, in, tw);
    }
  }
}

// One channel's tile row of F(2×2, 3×3)'s output transform: y_a (a < nrows, each Wo long) =
// (Aᵀ m A)(a, ·) + b0, or += without b0, m_ξ[tj] at m + ξ·s + tj for tj in [0, tw):
//   e_0 = m_0 + m_1 + m_2,  e_1 = m_1 - m_2 - m_3 over the rows of m, then the same over e's
// columns, and the two output columns of each tile interleaved into the row. The plain loops
// are the reference (o: scratch of 4·tw); the AVX-512 float one runs in 16-tile vectors with
// masked tails and interleaves in registers, the same single operations, so the same bits.
template <class T>
void wino2_output_row_plain(T* y0, T* y1, Index nrows, const T* m, Index s, Index tw, Index Wo,
                            bool accumulate, T b0, T* __restrict o) {
#pragma omp simd
  for (Index tj = 0; tj < tw; ++tj) {
    T e[2][4];  // Aᵀ m
    for (int b = 0; b < 4; ++b) {
      const T m0 = m[(0 + b) * s + tj], m1 = m[(4 + b) * s + tj], m2 = m[(8 + b) * s + tj],
              m3 = m[(12 + b) * s + tj];
      e[0][b] = m0 + m1 + m2;
      e[1][b] = m1 - m2 - m3;
    }
    for (int a = 0; a < 2; ++a) {  // (a, b) at o[(2a + b)·tw + tj]
      o[(2 * a) * tw + tj] = e[a][0] + e[a][1] + e[a][2];
      o[(2 * a + 1) * tw + tj] = e[a][1] - e[a][2] - e[a][3];
    }
  }
  T* y[2] = {y0, y1};
  for (Index a = 0; a < nrows; ++a) wino_store_row<2>(y[a], o + 2 * a * tw, tw, Wo, accumulate, b0);
}

template <class T>
void wino2_output_row(T* y0, T* y1, Index nrows, const T* m, Index s, Index tw, Index Wo,
                      bool accumulate, T b0, T* o) {
  wino2_output_row_plain(y0, y1, nrows, m, s, tw, Wo, accumulate, b0, o);
}

#if defined(__AVX512F__)
template <>
inline void wino2_output_row<float>(float* y0, float* y1, Index nrows, const float* m, Index s,
                                    Index tw, Index Wo, bool accumulate, float b0, float*) {
  const __m512i lo = _mm512_setr_epi32(0, 16, 1, 17, 2, 18, 3, 19, 4, 20, 5, 21, 6, 22, 7, 23);
  const __m512i hi =
      _mm512_setr_epi32(8, 24, 9, 25, 10, 26, 11, 27, 12, 28, 13, 29, 14, 30, 15, 31);
  const __m512 bias = _mm512_set1_ps(b0);
  float* y[2] = {y0, y1};
  for (Index tj = 0; tj < tw; tj += 16) {
    const __mmask16 k = wino_lanes(tw - tj);
    __m512 e[2][4];
    for (int b = 0; b < 4; ++b) {
      const __m512 m0 = _mm512_maskz_loadu_ps(k, m + (0 + b) * s + tj),
                   m1 = _mm512_maskz_loadu_ps(k, m + (4 + b) * s + tj),
                   m2 = _mm512_maskz_loadu_ps(k, m + (8 + b) * s + tj),
                   m3 = _mm512_maskz_loadu_ps(k, m + (12 + b) * s + tj);
      e[0][b] = _mm512_add_ps(_mm512_add_ps(m0, m1), m2);
      e[1][b] = _mm512_sub_ps(_mm512_sub_ps(m1, m2), m3);
    }
    const Index cols = std::min<Index>(32, Wo - 2 * tj);  // output columns of these tiles
    const __mmask16 klo = wino_lanes(cols), khi = wino_lanes(cols - 16);
    for (Index a = 0; a < nrows; ++a) {
      const __m512 o0 = _mm512_add_ps(_mm512_add_ps(e[a][0], e[a][1]), e[a][2]);
      const __m512 o1 = _mm512_sub_ps(_mm512_sub_ps(e[a][1], e[a][2]), e[a][3]);
      __m512 v0 = _mm512_permutex2var_ps(o0, lo, o1), v1 = _mm512_permutex2var_ps(o0, hi, o1);
      float* p = y[a] + 2 * tj;
      if (accumulate) {
        v0 = _mm512_add_ps(_mm512_maskz_loadu_ps(klo, p), v0);
        v1 = _mm512_add_ps(_mm512_maskz_loadu_ps(khi, p + 16), v1);
      } else {
        v0 = _mm512_add_ps(v0, bias);
        v1 = _mm512_add_ps(v1, bias);
      }
      _mm512_mask_storeu_ps(p, klo, v0);
      _mm512_mask_storeu_ps(p + 16, khi, v1);
    }
  }
}
#endif

// out(n, co, 2ti + a, 2tj + b) = bias(co) + (Aᵀ m A)(a, b), or += without the bias when
// accumulating; m from M[(ξ·Cout + co)·Tc + t], out (N, Cout, Ho, Wo). rows: scratch of 4·tw.
template <class T>
void wino_output(T* out, const T* M, const T* bias, bool accumulate, Index Cout, Index Ho, Index Wo,
                 const WinoTiling& tl, Index r0, Index r1, T* rows, Index c0 = 0, Index c1 = -1) {
  const Index tw = tl.tw, Tc = (r1 - r0) * tw, s = Cout * Tc;
  if (c1 < 0) c1 = Cout;
  for (Index co = c0; co < c1; ++co) {
    for (Index r = r0; r < r1; ++r) {
      const Index n = r / tl.th, ti = r % tl.th, t0 = (r - r0) * tw;
      const Index nrows = std::min<Index>(2, Ho - 2 * ti);
      T* y0 = out + ((n * Cout + co) * Ho + 2 * ti) * Wo;
      wino2_output_row(y0, y0 + Wo, nrows, M + co * Tc + t0, s, tw, Wo, accumulate,
                       bias ? bias[co] : T(0), rows);
    }
  }
}

// How chunks go to threads. Dynamic: one at a time as threads come free, for chunks whose results
// do not depend on the thread that computes them (the convolutions' outputs: each chunk writes its
// own rows, tid naming only scratch), so that a thread slowed by other work on its core does not
// hold the other at the barrier. Static: a fixed split (dW, whose per-thread sums follow it).
enum class WinoSchedule { Static, Dynamic };

// Runs chunk(c, tid) for every chunk, the chunks split between `slots` threads.
template <class F>
void wino_for_chunks(const WinoTiling& tl, int slots, WinoSchedule schedule, F&& chunk) {
  if (slots > 1 && schedule == WinoSchedule::Dynamic) {
#pragma omp parallel for schedule(dynamic, 1) num_threads(slots)
    for (Index c = 0; c < tl.chunks; ++c) chunk(c, thread_id());
  } else if (slots > 1) {
#pragma omp parallel for schedule(static) num_threads(slots)
    for (Index c = 0; c < tl.chunks; ++c) chunk(c, thread_id());
  } else {
    for (Index c = 0; c < tl.chunks; ++c) chunk(c, 0);
  }
}

// Runs f(lo, hi) on `threads` threads for equal parts [lo, hi) of [0, n).
template <class F>
void wino_split(Index n, int threads, F&& f) {
#pragma omp parallel for schedule(static) num_threads(threads)
  for (int t = 0; t < threads; ++t) f(n * t / threads, n * (t + 1) / threads);
}

// The transforms of either tile, channels [c0, c1) of tile rows [r0, r1); scratch: wino_scratch.
inline Index wino_scratch(const WinoTiling& tl) {
  return tl.tile == WinoTile::F2 ? 16 * (tl.tw + 1) : wino4_scratch(tl.tw);
}
template <class T>
void wino_input_of(const WinoTiling& tl, T* V, const T* x, Index C, Index H, Index W, Index pad,
                   Index r0, Index r1, T* rows, Index c0, Index c1) {
  if (tl.tile == WinoTile::F2)
    wino_input(V, x, C, H, W, pad, tl, r0, r1, rows, c0, c1);
  else
    wino4_input(V, x, C, H, W, pad, tl, r0, r1, rows, c0, c1);
}
template <class T>
void wino_grad_output_of(const WinoTiling& tl, T* Y, const T* dy, Index C, Index Ho, Index Wo,
                         Index r0, Index r1, T* rows, Index c0, Index c1) {
  if (tl.tile == WinoTile::F2)
    wino_grad_output(Y, dy, C, Ho, Wo, tl, r0, r1, rows, c0, c1);
  else
    wino4_grad_output(Y, dy, C, Ho, Wo, tl, r0, r1, rows, c0, c1);
}
template <class T>
void wino_output_of(const WinoTiling& tl, T* out, const T* M, const T* bias, bool accumulate,
                    Index Cout, Index Ho, Index Wo, Index r0, Index r1, T* rows, Index c0,
                    Index c1) {
  if (tl.tile == WinoTile::F2)
    wino_output(out, M, bias, accumulate, Cout, Ho, Wo, tl, r0, r1, rows, c0, c1);
  else
    wino4_output(out, M, bias, accumulate, Cout, Ho, Wo, tl, r0, r1, rows, c0, c1);
}

// out (N, Cout, Ho, Wo) (+)= conv of x (N, Cin, H, W) with the transformed weights U
// (α², Cout, Cin), geometry g (3×3, stride 1). flipped: this is the backward of the forward conv
// (Cin → Cout swapped) whose layout U has, and g's kernel the flipped one: for F(2×2, 3×3) U is
// the forward transform, for F(4×4, 3×3) that of the rotated kernels (wino4_weights, rotate).
template <class T>
void winograd_conv(T* out, const T* x, const T* U, WinoTile tile, bool flipped, const T* bias,
                   bool accumulate, Index N, const ConvGeom& g) {
  const int threads = max_threads();
  const WinoTiling tl = wino_tiling(g, N, threads, tile);
  const Index Tmax = tl.chunk_rows * tl.tw, X = wino_positions(tile);
  // M_ξ (Tc, Cout) = V_ξ (Tc, Cin) · U_ξ (Cin, Cout), or · U_ξ'ᵀ with U_ξ' (Cout, Cin).
  auto gemm = [&](const T* V, T* M, Index Tc, Index xi) {
    if (flipped)
      detail::gemm(Tc, g.Cout, g.Cin, V + xi * g.Cin * Tc, Tc, false,
                   U + (tile == WinoTile::F2 ? wino_flip(xi) : xi) * g.Cout * g.Cin, g.Cout, true,
                   M + xi * g.Cout * Tc, Tc, false);
    else
      detail::gemm(Tc, g.Cout, g.Cin, V + xi * g.Cin * Tc, Tc, false, U + xi * g.Cout * g.Cin,
                   g.Cin, false, M + xi * g.Cout * Tc, Tc, false);
  };
  const std::size_t rs = static_cast<std::size_t>(wino_scratch(tl));
  if (tl.wide) {
    WinoBuf<T> V(static_cast<std::size_t>(X * g.Cin * Tmax)),
        M(static_cast<std::size_t>(X * g.Cout * Tmax)), R(rs * threads);
    wino_split(g.Cin, threads, [&](Index c0, Index c1) {
      wino_input_of(tl, V.data(), x, g.Cin, g.H, g.W, g.pad, 0, tl.rows,
                    R.data() + rs * thread_id(), c0, c1);
    });
    wino_split(X, threads, [&](Index x0, Index x1) {
      for (Index xi = x0; xi < x1; ++xi) gemm(V.data(), M.data(), Tmax, xi);
    });
    wino_split(g.Cout, threads, [&](Index c0, Index c1) {
      wino_output_of(tl, out, M.data(), bias, accumulate, g.Cout, g.Ho, g.Wo, 0, tl.rows,
                     R.data() + rs * thread_id(), c0, c1);
    });
    return;
  }
  const int slots = std::max(1, std::min<int>(threads, static_cast<int>(tl.chunks)));
  // Each thread's buffers, made here on the calling thread: which thread takes which chunks, and
  // so whether a thread takes any, changes from run to run, and the step's allocation plan
  // (core/alloc_plan.hpp) wants the same blocks asked for in the same order each time.
  std::vector<WinoBuf<T>> Vs(slots), Ms(slots), rows(slots);
  for (int t = 0; t < slots; ++t) {
    Vs[t].resize(static_cast<std::size_t>(X * g.Cin * Tmax));
    Ms[t].resize(static_cast<std::size_t>(X * g.Cout * Tmax));
    rows[t].resize(rs);
  }
  wino_for_chunks(tl, slots, WinoSchedule::Dynamic, [&](Index c, int tid) {
    auto &V = Vs[tid], &M = Ms[tid], &R = rows[tid];
    const Index r0 = c * tl.chunk_rows, r1 = std::min(tl.rows, r0 + tl.chunk_rows);
    const Index Tc = (r1 - r0) * tl.tw;
    wino_input_of(tl, V.data(), x, g.Cin, g.H, g.W, g.pad, r0, r1, R.data(), Index(0), g.Cin);
    for (Index xi = 0; xi < X; ++xi) gemm(V.data(), M.data(), Tc, xi);
    wino_output_of(tl, out, M.data(), bias, accumulate, g.Cout, g.Ho, g.Wo, r0, r1, R.data(),
                   Index(0), g.Cout);
  });
}

// dW (Cout, Cin, 3, 3) += the weight gradient of the conv of x (N, Cin, H, W) given dy
// (N, Cout, Ho, Wo).
template <class T>
void winograd_conv_dw(T* dW, const T* x, const T* dy, WinoTile tile, Index N, const ConvGeom& g) {
  const int threads = max_threads();
  const WinoTiling tl = wino_tiling(g, N, threads, tile);
  const Index X = wino_positions(tile);
  const Index Tmax = tl.chunk_rows * tl.tw, UU = X * g.Cout * g.Cin;
  // dU_ξ (Cin, Cout) (+)= V_ξᵀ · Ŷ_ξ, V_ξ (Tc, Cin) and Ŷ_ξ (Tc, Cout).
  auto gemm = [&](T* dU, const T* V, const T* Y, Index Tc, Index xi, bool add) {
    detail::gemm(g.Cin, g.Cout, Tc, V + xi * g.Cin * Tc, Tc, true, Y + xi * g.Cout * Tc, Tc, false,
                 dU + xi * g.Cout * g.Cin, g.Cin, add);
  };
  auto adjoint = [&](const T* dU) {
    if (tile == WinoTile::F2)
      wino_weights_adjoint(dW, dU, g.Cout, g.Cin);
    else
      wino4_weights_adjoint(dW, dU, g.Cout, g.Cin);
  };
  const std::size_t rs = static_cast<std::size_t>(wino_scratch(tl));
  if (tl.wide) {
    WinoBuf<T> V(static_cast<std::size_t>(X * g.Cin * Tmax)),
        Y(static_cast<std::size_t>(X * g.Cout * Tmax)), dU(static_cast<std::size_t>(UU)),
        R(rs * threads);
    wino_split(g.Cin, threads, [&](Index c0, Index c1) {
      wino_input_of(tl, V.data(), x, g.Cin, g.H, g.W, g.pad, 0, tl.rows,
                    R.data() + rs * thread_id(), c0, c1);
    });
    wino_split(g.Cout, threads, [&](Index c0, Index c1) {
      wino_grad_output_of(tl, Y.data(), dy, g.Cout, g.Ho, g.Wo, 0, tl.rows,
                          R.data() + rs * thread_id(), c0, c1);
    });
    wino_split(X, threads, [&](Index x0, Index x1) {
      for (Index xi = x0; xi < x1; ++xi) gemm(dU.data(), V.data(), Y.data(), Tmax, xi, false);
    });
    adjoint(dU.data());
    return;
  }
  const int slots = std::max(1, std::min<int>(threads, static_cast<int>(tl.chunks)));
  std::vector<WinoBuf<T>> Vs(slots), Ys(slots), rows(slots), dUs(slots);
  wino_for_chunks(tl, slots, WinoSchedule::Static, [&](Index c, int tid) {
    auto &V = Vs[tid], &Y = Ys[tid], &R = rows[tid], &dU = dUs[tid];
    const bool first = dU.empty();
    if (first) dU.resize(static_cast<std::size_t>(UU));
    V.resize(static_cast<std::size_t>(X * g.Cin * Tmax));
    Y.resize(static_cast<std::size_t>(X * g.Cout * Tmax));
    R.resize(rs);
    const Index r0 = c * tl.chunk_rows, r1 = std::min(tl.rows, r0 + tl.chunk_rows);
    const Index Tc = (r1 - r0) * tl.tw;
    wino_input_of(tl, V.data(), x, g.Cin, g.H, g.W, g.pad, r0, r1, R.data(), Index(0), g.Cin);
    wino_grad_output_of(tl, Y.data(), dy, g.Cout, g.Ho, g.Wo, r0, r1, R.data(), Index(0), g.Cout);
    for (Index xi = 0; xi < X; ++xi) gemm(dU.data(), V.data(), Y.data(), Tc, xi, !first);
  });
  WinoBuf<T>& sum = dUs[0];
  for (int s = 1; s < slots; ++s)
    if (!dUs[s].empty())
      for (Index i = 0; i < UU; ++i) sum[i] += dUs[s][i];
  if (!sum.empty()) adjoint(sum.data());
}

// ---- which tile -------------------------------------------------------------------------------
// 4×4 tiles where the layer's output is at least kWino4Width columns wide and its weights are at
// most kWino4Weights floats, else 2×2. On narrower rows the GEMMs are short (a few tiles a row,
// few rows), and large weights make the 4×4 weight transform, 36/9 of them, cost more than its
// GEMMs save. bench_conv's conv_fwd_bwd_f2 against _f4, B = 4, 2 threads, 2-core AVX-512 EPYC,
// since the 4×4 passes run in masked vectors (2026-12-25): at 32×40, 128 → 128 8.7 → 6.5 ms and
// 256 → 128 (295 k weights) 16.5 → 12.3 ms with 4×4 tiles; at 16×20, 256 → 256 7.0 → 8.0 ms and
// 512 → 256 14.6 → 15.2 ms, at 8×10 twice the time. WinoTileGuard forces one tile on this thread
// while it lives (tests, benchmarks).
constexpr Index kWino4Width = 32;
constexpr Index kWino4Weights = Index(1) << 19;

inline int& wino_forced_tile() {
  thread_local int forced = -1;  // -1: chosen by shape; else a WinoTile
  return forced;
}

inline WinoTile wino_tile(const ConvGeom& g) {
  if (wino_forced_tile() >= 0) return static_cast<WinoTile>(wino_forced_tile());
  return g.Wo >= kWino4Width && g.Cin * g.Cout * 9 <= kWino4Weights ? WinoTile::F4 : WinoTile::F2;
}

class WinoTileGuard {
 public:
  explicit WinoTileGuard(WinoTile t) : prev_(wino_forced_tile()) {
    wino_forced_tile() = static_cast<int>(t);
  }
  ~WinoTileGuard() { wino_forced_tile() = prev_; }
  WinoTileGuard(const WinoTileGuard&) = delete;
  WinoTileGuard& operator=(const WinoTileGuard&) = delete;

 private:
  int prev_;
};

// ---- the weights' transforms, kept while the weights are fixed --------------------------------
// In a training step each conv layer runs several times with the same weights: the depth net
// once a view, the pose net twice a pair and again when it is recomputed in backward, and every
// backward needs the transform again. While a WinoWeightCache is alive on a thread, the weight
// tensors it was made with are taken to be fixed: each one's transform (of a kind: F(2×2, 3×3),
// F(4×4, 3×3), or F(4×4, 3×3) of the rotated kernels) is made on its first use there and kept
// until the cache is destroyed (α²/9 of the weights' memory each), forward and backward sharing
// it. Other weights are transformed at each call, as without a cache.
enum class WinoWeights { F2, F4, F4Rotated };
constexpr WinoTile wino_tile_of(WinoWeights k) {
  return k == WinoWeights::F2 ? WinoTile::F2 : WinoTile::F4;
}

template <class T>
void wino_weights_kind(T* U, const T* w, Index Cout, Index Cin, WinoWeights kind) {
  if (kind == WinoWeights::F2)
    wino_weights(U, w, Cout, Cin);
  else
    wino4_weights(U, w, Cout, Cin, kind == WinoWeights::F4Rotated);
}

template <class T>
class WinoWeightCache {
 public:
  explicit WinoWeightCache(const std::vector<const T*>& fixed) : prev_(active()) {
    for (const T* w : fixed) kept_.emplace(w, Kept{});
    active() = this;
  }
  ~WinoWeightCache() { active() = prev_; }
  WinoWeightCache(const WinoWeightCache&) = delete;
  WinoWeightCache& operator=(const WinoWeightCache&) = delete;

  // U (α², Cout, Cin) of w (Cout, Cin, 3, 3) from the cache active on this thread, made on first
  // use; nullptr where no cache is active or w is not one of its weights.
  static const T* find(const T* w, Index Cout, Index Cin, WinoWeights kind) {
    WinoWeightCache* c = active();
    if (!c) return nullptr;
    const auto it = c->kept_.find(w);
    if (it == c->kept_.end()) return nullptr;
    Kept& k = it->second;
    if (k.U[0].empty() && k.U[1].empty() && k.U[2].empty()) k.Cout = Cout, k.Cin = Cin;
    if (k.Cout != Cout || k.Cin != Cin) return nullptr;
    WinoBuf<T>& U = k.U[static_cast<int>(kind)];
    if (U.empty()) {
      U.resize(static_cast<std::size_t>(wino_positions(wino_tile_of(kind)) * Cout * Cin));
      wino_weights_kind(U.data(), w, Cout, Cin, kind);
    }
    return U.data();
  }

  // Hands back the transforms of these weights, of every kind; each is made again on its next
  // use, with the same numbers. For a network that will not run again until its backward: its
  // transforms then need not be held through the other network's backward. Returns their bytes.
  std::size_t release(const std::vector<const T*>& weights) {
    std::size_t bytes = 0;
    for (const T* w : weights) {
      const auto it = kept_.find(w);
      if (it == kept_.end()) continue;
      for (WinoBuf<T>& U : it->second.U) {
        bytes += U.size() * sizeof(T);
        WinoBuf<T>().swap(U);
      }
    }
    return bytes;
  }

 private:
  struct Kept {
    WinoBuf<T> U[3];  // by WinoWeights
    Index Cout = 0, Cin = 0;
  };
  static WinoWeightCache*& active() {
    thread_local WinoWeightCache* cache = nullptr;
    return cache;
  }
  std::unordered_map<const T*, Kept> kept_;
  WinoWeightCache* prev_;
};

// U of w (Cout, Cin, 3, 3) of geometry g, of a kind: the cached one, or made into `own`.
template <class T>
const T* wino_weights_of(WinoBuf<T>& own, const T* w, const ConvGeom& g, WinoWeights kind) {
  if (const T* U = WinoWeightCache<T>::find(w, g.Cout, g.Cin, kind)) return U;
  own.resize(static_cast<std::size_t>(wino_positions(wino_tile_of(kind)) * g.Cout * g.Cin));
  wino_weights_kind(own.data(), w, g.Cout, g.Cin, kind);
  return own.data();
}

// Forward: out (N, Cout, Ho, Wo) = conv(x, w) + b.
template <class T>
void winograd_forward(T* out, const T* x, const T* w, const T* b, Index N, const ConvGeom& g) {
  const WinoTile tile = wino_tile(g);
  WinoBuf<T> own;
  winograd_conv(
      out, x, wino_weights_of(own, w, g, tile == WinoTile::F2 ? WinoWeights::F2 : WinoWeights::F4),
      tile, false, b, false, N, g);
}

// Backward: dX (N, Cin, H, W) += conv(dy, flipped w) with padding 2 - pad; dW += as above.
template <class T>
void winograd_backward(T* dX, T* dW, const T* dy, const T* x, const T* w, Index N,
                       const ConvGeom& g) {
  const WinoTile tile = wino_tile(g);
  if (dX) {
    const ConvGeom gb{g.Cout, g.Ho, g.Wo, g.Cin, 3, 3, 1, 2 - g.pad, g.H, g.W};
    WinoBuf<T> own;
    const T* U =
        wino_weights_of(own, w, g, tile == WinoTile::F2 ? WinoWeights::F2 : WinoWeights::F4Rotated);
    winograd_conv(dX, dy, U, tile, true, static_cast<const T*>(nullptr), true, N, gb);
  }
  if (dW) winograd_conv_dw(dW, x, dy, tile, N, g);
}

}  // namespace tsfm::detail
