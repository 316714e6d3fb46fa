// What both Winograd tiles (winograd.hpp's 2×2, winograd4.hpp's 4×4) share: rows of an image split
// into their columns mod m and back, and the weight transforms' blocks of channels.
//
// The weight transforms go through blocks of
// kWinoBlock input channels, held as 9 rows of taps g_k(ci). w stores the 9 taps of a channel
// together, and a vectorised loop over channels that reads or writes them there, 9 apart, ran
// 2–5x slower (AVX2, measured) than this: a strided copy between w and the block, and the
// arithmetic on the block's contiguous rows. Output channels are split between threads.
#pragma once
#include <Eigen/Core>
#include <algorithm>

#include "../../core/parallel.hpp"
#if defined(__AVX512F__)
#include <immintrin.h>
#endif

namespace tsfm::detail {

#if defined(__AVX512F__)
// The first n (0 .. 16) lanes.
inline __mmask16 wino_lanes(Index n) {
  return n >= 16 ? __mmask16(0xFFFF) : __mmask16((1u << std::max<Index>(n, 0)) - 1u);
}

// permutex2var indices of the even (first = 0) or odd (first = 1) lanes of a pair of vectors.
inline __m512i wino_pick_lanes(int first) {
  return _mm512_add_epi32(
      _mm512_setr_epi32(0, 2, 4, 6, 8, 10, 12, 14, 16, 18, 20, 22, 24, 26, 28, 30),
      _mm512_set1_epi32(first));
}
#endif

constexpr Index kWinoBlock = 64;
template <class T>
using WinoTaps = Eigen::Map<Eigen::Matrix<T, 9, Eigen::Dynamic, Eigen::RowMajor>, 0,
                            Eigen::OuterStride<kWinoBlock>>;
template <class T>
using WinoKernels = Eigen::Matrix<T, 9, Eigen::Dynamic>;  // column ci: the 9 taps of channel ci

// f(co, c0, nb, taps) for every block [c0, c0 + nb) of input channels of every output channel co
// of (Cout, Cin, 3, 3) weights; taps: a block's scratch, 9 rows of kWinoBlock. work: as
// parallel_for's.
template <class T, class F>
void wino_weight_blocks(Index Cout, Index Cin, Index work, F&& f) {
  parallel_for(
      Cout,
      [&](Index co) {
        alignas(64) T taps[9][kWinoBlock];
        for (Index c0 = 0; c0 < Cin; c0 += kWinoBlock)
          f(co, c0, std::min(kWinoBlock, Cin - c0), taps);
      },
      work);
}

// The taps of w(co, c0 .. c0 + nb) into the block's rows, w (Cout, Cin, 3, 3).
template <class T>
void wino_load_taps(T (*taps)[kWinoBlock], const T* w, Index co, Index Cin, Index c0, Index nb) {
  WinoTaps<T>(taps[0], 9, nb) = Eigen::Map<const WinoKernels<T>>(w + (co * Cin + c0) * 9, 9, nb);
}

// dW(co, c0 .. c0 + nb) += the block's rows.
template <class T>
void wino_add_taps(T* dW, const T (*taps)[kWinoBlock], Index co, Index Cin, Index c0, Index nb) {
  Eigen::Map<WinoKernels<T>>(dW + (co * Cin + c0) * 9, 9, nb) +=
      Eigen::Map<const Eigen::Matrix<T, 9, Eigen::Dynamic, Eigen::RowMajor>, 0,
                 Eigen::OuterStride<kWinoBlock>>(taps[0], 9, nb);
}

// A row of an image plane split into its m phases: ph[k·ld + j] = row(m·j + k - pad) for j in
// [0, len), zero outside [0, W) (row null: all zero).
template <int m, class T>
void wino_split_row(T* __restrict ph, Index ld, const T* __restrict row, Index W, Index pad,
                    Index len) {
  // Every column inside [0, W) for j in [lo, hi).
  const Index lo = std::min(len, (pad + m - 1) / m);
  const Index hi = row ? std::max(lo, std::min(len, (W + pad) / m)) : lo;
  auto edge = [&](Index j) {
    for (int k = 0; k < m; ++k) {
      const Index c = m * j + k - pad;
      ph[k * ld + j] = row && c >= 0 && c < W ? row[c] : T(0);
    }
  };
  for (Index j = 0; j < lo; ++j) edge(j);
  const T* src = row ? row - pad : nullptr;
#pragma omp simd
  for (Index j = lo; j < hi; ++j)
    for (int k = 0; k < m; ++k) ph[k * ld + j] = src[m * j + k];
  for (Index j = hi; j < len; ++j) edge(j);
}

// The inverse for an output row y (Wo long) from its m phases o[k·ld + j] = y(m·j + k):
// y = o + b0, or y += o when accumulating (b0 unused). The plain loops are the reference; on
// AVX-512 the float one for m = 4 interleaves 16 tiles' 4 phases in registers (a 4 × 4 transpose
// of 4-float blocks) and stores whole vectors with masked tails, the same single additions, so
// the same bits.
template <int m, class T>
void wino_store_row_plain(T* __restrict y, const T* __restrict o, Index ld, Index Wo,
                          bool accumulate, T b0) {
  const Index full = Wo / m, rem = Wo % m;
  if (accumulate) {
#pragma omp simd
    for (Index j = 0; j < full; ++j)
      for (int k = 0; k < m; ++k) y[m * j + k] += o[k * ld + j];
    for (Index k = 0; k < rem; ++k) y[m * full + k] += o[k * ld + full];
  } else {
#pragma omp simd
    for (Index j = 0; j < full; ++j)
      for (int k = 0; k < m; ++k) y[m * j + k] = o[k * ld + j] + b0;
    for (Index k = 0; k < rem; ++k) y[m * full + k] = o[k * ld + full] + b0;
  }
}

template <int m, class T>
void wino_store_row(T* y, const T* o, Index ld, Index Wo, bool accumulate, T b0) {
  wino_store_row_plain<m>(y, o, ld, Wo, accumulate, b0);
}

#if defined(__AVX512F__)
template <>
inline void wino_store_row<4, float>(float* y, const float* o, Index ld, Index Wo, bool accumulate,
                                     float b0) {
  const Index n = (Wo + 3) / 4;  // tiles that reach into the row
  const __m512 bias = _mm512_set1_ps(b0);
  for (Index j = 0; j < n; j += 16) {
    const __mmask16 k = wino_lanes(n - j);
    const __m512 p0 = _mm512_maskz_loadu_ps(k, o + j), p1 = _mm512_maskz_loadu_ps(k, o + ld + j),
                 p2 = _mm512_maskz_loadu_ps(k, o + 2 * ld + j),
                 p3 = _mm512_maskz_loadu_ps(k, o + 3 * ld + j);
    // In each 4-float block b, u_i = the 4 phases of tile 4b + i.
    const __m512 t0 = _mm512_unpacklo_ps(p0, p1), t1 = _mm512_unpackhi_ps(p0, p1),
                 t2 = _mm512_unpacklo_ps(p2, p3), t3 = _mm512_unpackhi_ps(p2, p3);
    const __m512 u0 = _mm512_shuffle_ps(t0, t2, _MM_SHUFFLE(1, 0, 1, 0)),
                 u1 = _mm512_shuffle_ps(t0, t2, _MM_SHUFFLE(3, 2, 3, 2)),
                 u2 = _mm512_shuffle_ps(t1, t3, _MM_SHUFFLE(1, 0, 1, 0)),
                 u3 = _mm512_shuffle_ps(t1, t3, _MM_SHUFFLE(3, 2, 3, 2));
    // Output vector q: block b of u_0 .. u_3 for b = q, i.e. tiles 4q .. 4q + 3 in order.
    const __m512 v0 = _mm512_shuffle_f32x4(u0, u1, _MM_SHUFFLE(1, 0, 1, 0)),
                 v1 = _mm512_shuffle_f32x4(u2, u3, _MM_SHUFFLE(1, 0, 1, 0)),
                 v2 = _mm512_shuffle_f32x4(u0, u1, _MM_SHUFFLE(3, 2, 3, 2)),
                 v3 = _mm512_shuffle_f32x4(u2, u3, _MM_SHUFFLE(3, 2, 3, 2));
    const __m512 out[4] = {_mm512_shuffle_f32x4(v0, v1, _MM_SHUFFLE(2, 0, 2, 0)),
                           _mm512_shuffle_f32x4(v0, v1, _MM_SHUFFLE(3, 1, 3, 1)),
                           _mm512_shuffle_f32x4(v2, v3, _MM_SHUFFLE(2, 0, 2, 0)),
                           _mm512_shuffle_f32x4(v2, v3, _MM_SHUFFLE(3, 1, 3, 1))};
    for (int q = 0; q < 4; ++q) {
      const Index at = 4 * j + 16 * q;
      const __mmask16 kq = wino_lanes(Wo - at);
      if (!kq) break;
      float* yq = y + at;
      const __m512 r = accumulate ? _mm512_add_ps(_mm512_maskz_loadu_ps(kq, yq), out[q])
                                  : _mm512_add_ps(out[q], bias);
      _mm512_mask_storeu_ps(yq, kq, r);
    }
  }
}
#endif

}  // namespace tsfm::detail
