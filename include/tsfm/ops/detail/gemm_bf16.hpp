// The bfloat16 form of gemm.hpp's GEMM, for `--precision bf16` on CPUs with AVX512_BF16:
// C (float) = or += op(A) · op(B), the operands rounded to bfloat16 (round to nearest even) as
// they are packed, the products summed in float by VDPBF16PS. Same contract and layout as the
// float GEMM (column-major, transposes, accumulate, threads splitting C in fixed parts, the same
// bits whatever the thread count).
//
// VDPBF16PS takes terms in pairs: lane i of the accumulator gains a[2i]·b[2i] + a[2i+1]·b[2i+1].
// So the packed panels hold pairs of terms side by side: an A panel, for pair q and row i, the
// two values of terms 2q and 2q + 1 in one 32-bit word (a vector of 16 words covers 16 rows); a
// B panel, for pair q and column j, the same, broadcast to every lane. An odd k gets a zero term.
// The tile is 48 × 8 (24 zmm accumulators), as the float kernel's.
#pragma once
#include <algorithm>
#include <cstdint>
#include <cstring>
#include <vector>

#include "../../core/parallel.hpp"
#include "../../core/tensor.hpp"
#include "gemm_split.hpp"
#if defined(__AVX512BF16__) && defined(__AVX512F__)
#include <immintrin.h>
#define TSFM_HAVE_BF16 1
#else
#define TSFM_HAVE_BF16 0
#endif

namespace tsfm::detail {

// Whether this build has the bfloat16 kernel and the CPU running it can execute it.
inline bool bf16_supported() {
#if TSFM_HAVE_BF16
  static const bool cpu = __builtin_cpu_supports("avx512bf16");
  return cpu;
#else
  return false;
#endif
}

// float → bfloat16, round to nearest even; NaN stays a (quiet) NaN.
inline std::uint16_t to_bf16(float f) {
  std::uint32_t u;
  std::memcpy(&u, &f, sizeof u);
  if ((u & 0x7fffffffu) > 0x7f800000u) return static_cast<std::uint16_t>((u >> 16) | 0x40u);
  u += 0x7fffu + ((u >> 16) & 1u);
  return static_cast<std::uint16_t>(u >> 16);
}
inline float from_bf16(std::uint16_t h) {
  const std::uint32_t u = std::uint32_t(h) << 16;
  float f;
  std::memcpy(&f, &u, sizeof f);
  return f;
}
// The pair (lo, hi) as VDPBF16PS reads it: lo in the low half of the word.
inline std::uint32_t bf16_pair(float lo, float hi) {
  return std::uint32_t(to_bf16(lo)) | (std::uint32_t(to_bf16(hi)) << 16);
}

#if TSFM_HAVE_BF16
namespace gemm_bf16_impl {
constexpr Index MR = 48, NR = 8, V = 16, RV = 3;
constexpr Index KC = 384, MC = 256, NC = 3072;  // KC even: whole pairs

template <int R>
inline void micro_kernel_rows(Index pairs, const std::uint32_t* __restrict a,
                              const std::uint32_t* __restrict b, float* __restrict c, Index ldc,
                              bool add) {
  __m512 acc[NR][R];
#pragma GCC unroll 8
  for (int j = 0; j < NR; ++j)
#pragma GCC unroll 3
    for (int r = 0; r < R; ++r) acc[j][r] = _mm512_setzero_ps();
  for (Index q = 0; q < pairs; ++q) {
    __m512bh av[R];
#pragma GCC unroll 3
    for (int r = 0; r < R; ++r) av[r] = (__m512bh)_mm512_loadu_si512(a + r * V);
#pragma GCC unroll 8
    for (int j = 0; j < NR; ++j) {
      const __m512bh bv = (__m512bh)_mm512_set1_epi32(static_cast<int>(b[j]));
#pragma GCC unroll 3
      for (int r = 0; r < R; ++r) acc[j][r] = _mm512_dpbf16_ps(acc[j][r], av[r], bv);
    }
    a += MR;
    b += NR;
  }
#pragma GCC unroll 8
  for (int j = 0; j < NR; ++j) {
    float* cj = c + j * ldc;
#pragma GCC unroll 3
    for (int r = 0; r < R; ++r)
      _mm512_storeu_ps(cj + r * V,
                       add ? _mm512_add_ps(_mm512_loadu_ps(cj + r * V), acc[j][r]) : acc[j][r]);
  }
}

inline void micro_kernel(int rv, Index pairs, const std::uint32_t* a, const std::uint32_t* b,
                         float* c, Index ldc, bool add) {
  if (rv == 3) return micro_kernel_rows<3>(pairs, a, b, c, ldc, add);
  if (rv == 2) return micro_kernel_rows<2>(pairs, a, b, c, ldc, add);
  micro_kernel_rows<1>(pairs, a, b, c, ldc, add);
}

// Two rows of 16 floats → 16 words of (bf16(lo[i]), bf16(hi[i])).
inline __m512i pair16(const float* lo, const float* hi) {
  const __m512i l = _mm512_cvtepu16_epi32((__m256i)_mm512_cvtneps_pbh(_mm512_loadu_ps(lo)));
  const __m512i h = _mm512_cvtepu16_epi32((__m256i)_mm512_cvtneps_pbh(_mm512_loadu_ps(hi)));
  return _mm512_or_si512(l, _mm512_slli_epi32(h, 16));
}

// Terms p0 .. p0 + kc of one contiguous row of floats as pairs, into out[q·stride], q < pairs;
// an odd kc ends with a zero term.
inline void row_pairs(std::uint32_t* __restrict out, Index stride, const float* src, Index kc) {
  const Index pairs = (kc + 1) / 2;
  Index q = 0;
  alignas(64) std::uint32_t w[16];
  for (; 2 * q + 32 <= kc; q += 16) {
    const __m512bh h =
        _mm512_cvtne2ps_pbh(_mm512_loadu_ps(src + 2 * q + 16), _mm512_loadu_ps(src + 2 * q));
    _mm512_store_si512(w, (__m512i)h);
    for (int e = 0; e < 16; ++e) out[(q + e) * stride] = w[e];
  }
  for (; q < pairs; ++q)
    out[q * stride] = bf16_pair(src[2 * q], 2 * q + 1 < kc ? src[2 * q + 1] : 0.f);
}

// op(A) rows [i0, i0 + mr), terms [p0, p0 + kc) into dst (pairs × MR words).
inline void pack_a(std::uint32_t* __restrict dst, const float* A, Index lda, bool trans, Index i0,
                   Index mr, Index p0, Index kc) {
  const Index pairs = (kc + 1) / 2;
  if (trans) {  // row i of op(A) is contiguous in p
    for (Index i = 0; i < mr; ++i) row_pairs(dst + i, MR, A + p0 + (i0 + i) * lda, kc);
    for (Index q = 0; q < pairs; ++q)
      for (Index i = mr; i < MR; ++i) dst[q * MR + i] = 0;
    return;
  }
  for (Index q = 0; q < pairs; ++q) {
    std::uint32_t* d = dst + q * MR;
    const float* lo = A + i0 + (p0 + 2 * q) * lda;
    Index i = 0;
    if (2 * q + 1 < kc) {
      const float* hi = lo + lda;
      for (; i + V <= mr; i += V) _mm512_storeu_si512(d + i, pair16(lo + i, hi + i));
      for (; i < mr; ++i) d[i] = bf16_pair(lo[i], hi[i]);
    } else {
      for (; i < mr; ++i) d[i] = bf16_pair(lo[i], 0.f);
    }
    for (; i < MR; ++i) d[i] = 0;
  }
}

// op(B) columns [j0, j0 + nr), terms [p0, p0 + kc) into dst (pairs × NR words).
inline void pack_b(std::uint32_t* __restrict dst, const float* B, Index ldb, bool trans, Index j0,
                   Index nr, Index p0, Index kc) {
  const Index pairs = (kc + 1) / 2;
  if (!trans) {  // column j of op(B) is contiguous in p
    for (Index j = 0; j < nr; ++j) row_pairs(dst + j, NR, B + p0 + (j0 + j) * ldb, kc);
  } else {
    for (Index q = 0; q < pairs; ++q) {
      const float* lo = B + j0 + (p0 + 2 * q) * ldb;
      const float* hi = lo + ldb;
      for (Index j = 0; j < nr; ++j)
        dst[q * NR + j] = bf16_pair(lo[j], 2 * q + 1 < kc ? hi[j] : 0.f);
    }
  }
  for (Index q = 0; q < pairs; ++q)
    for (Index j = nr; j < NR; ++j) dst[q * NR + j] = 0;
}

inline void gemm_part(Index i0, Index i1, Index j0, Index j1, Index k, const float* A, Index lda,
                      bool ta, const float* B, Index ldb, bool tb, float* C, Index ldc,
                      bool accumulate, std::uint32_t* pa, std::uint32_t* pb) {
  alignas(64) float edge[MR * NR];
  for (Index jc = j0; jc < j1; jc += NC) {
    const Index nc = std::min(NC, j1 - jc);
    for (Index pc = 0; pc < k; pc += KC) {
      const Index kc = std::min(KC, k - pc), pairs = (kc + 1) / 2;
      const bool add = accumulate || pc > 0;
      for (Index jr = 0; jr < nc; jr += NR)
        pack_b(pb + jr * pairs, B, ldb, tb, jc + jr, std::min(NR, nc - jr), pc, kc);
      for (Index ic = i0; ic < i1; ic += MC) {
        const Index mc = std::min(MC, i1 - ic);
        for (Index ir = 0; ir < mc; ir += MR)
          pack_a(pa + ir * pairs, A, lda, ta, ic + ir, std::min(MR, mc - ir), pc, kc);
        for (Index jr = 0; jr < nc; jr += NR) {
          const Index nr = std::min(NR, nc - jr);
          for (Index ir = 0; ir < mc; ir += MR) {
            const Index mr = std::min(MR, mc - ir);
            const int rv = static_cast<int>((mr + V - 1) / V);
            float* c = C + (ic + ir) + (jc + jr) * ldc;
            const std::uint32_t *a = pa + ir * pairs, *b = pb + jr * pairs;
            if (mr == rv * V && nr == NR) {
              micro_kernel(rv, pairs, a, b, c, ldc, add);
            } else {
              micro_kernel(rv, pairs, a, b, edge, MR, false);
              for (Index j = 0; j < nr; ++j)
                for (Index i = 0; i < mr; ++i)
                  c[i + j * ldc] = add ? c[i + j * ldc] + edge[i + j * MR] : edge[i + j * MR];
            }
          }
        }
      }
    }
  }
}
}  // namespace gemm_bf16_impl
#endif

// C (m × n, ldc) = or += op(A) · op(B) with the operands in bfloat16; as gemm(). Only where
// bf16_supported(); the caller checks.
inline void gemm_bf16(Index m, Index n, Index k, const float* A, Index lda, bool ta, const float* B,
                      Index ldb, bool tb, float* C, Index ldc, bool accumulate) {
#if TSFM_HAVE_BF16
  using namespace gemm_bf16_impl;
  if (m <= 0 || n <= 0) return;
  if (k <= 0) return gemm_empty_sum(m, n, C, ldc, accumulate);
  const Index pairs = KC / 2;
  const std::size_t pa_size = static_cast<std::size_t>(round_up(std::min(MC, m), MR) * pairs);
  const std::size_t pb_size = static_cast<std::size_t>(round_up(std::min(NC, n), NR) * pairs);
  thread_local std::vector<std::uint32_t> pa_buf, pb_buf;
  gemm_split(m, n, k, MR, NR, [&](Index i0, Index i1, Index j0, Index j1) {
    if (pa_buf.size() < pa_size) pa_buf.resize(pa_size);
    if (pb_buf.size() < pb_size) pb_buf.resize(pb_size);
    gemm_part(i0, i1, j0, j1, k, A, lda, ta, B, ldb, tb, C, ldc, accumulate, pa_buf.data(),
              pb_buf.data());
  });
#else
  (void)m, (void)n, (void)k, (void)A, (void)lda, (void)ta, (void)B, (void)ldb, (void)tb, (void)C,
      (void)ldc, (void)accumulate;
  check(false, "gemm_bf16: this build has no bfloat16 kernel (needs AVX512_BF16 at compile time)");
#endif
}

}  // namespace tsfm::detail
