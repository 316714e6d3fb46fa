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
// y = o + b0, or y += o when accumulating (b0 unused).
template <int m, class T>
void wino_store_row(T* __restrict y, const T* __restrict o, Index ld, Index Wo, bool accumulate,
                    T b0) {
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

}  // namespace tsfm::detail
