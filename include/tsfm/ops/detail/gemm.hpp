// Single-precision GEMM for the convolutions: C (m × n) = or += op(A) · op(B), all column-major,
// op(X) = X or Xᵀ. The conv kernels call it on their GEMM shapes (Winograd's 16 batched GEMMs, the
// im2col ones and their transposes in backward).
//
// The layout of the classic packed GEMM (Goto & van de Geijn 2008, as in BLIS):
//   for each block of kc terms of the sum, each block of nc columns of B:
//     pack op(B)[kc × nc] into panels of nr columns, each stored k-major (nr values a term);
//     for each block of mc rows of op(A):
//       pack op(A)[mc × kc] into panels of mr rows, each stored k-major (mr values a term);
//       for each B panel, each A panel: the micro-kernel adds the mr × nr product of the two
//       panels into C, from registers.
// Panels the micro-kernel can read where they are, op(A)'s whole-vector row panels when A is not
// transposed and op(B)'s full-width column panels, are not copied; the others, transposed or at an
// edge, are packed (padded with zeros), so one micro-kernel serves every case. Transposed A is
// packed by 8 × 8 register transposes. The micro-kernel keeps an mr × nr tile of C in registers:
// AVX-512 48 × 8 (24 zmm accumulators), AVX2 + FMA 24 × 4 (12 ymm), else a portable 8 × 4 of plain
// loops.
//
// Each element of C is the sum over the kc blocks, in order, of a block's sum of products in order
// of k, fused multiply-adds from zero: the same operations whatever the thread count or the split,
// so results are bit-identical run to run and across thread counts. Threads split C's columns (or
// its rows, where C is narrow) into fixed parts; inside an OpenMP region the GEMM runs on one thread.
// Double precision, and matrix-vector products, go through Eigen.
#pragma once
#include <Eigen/Core>
#include <algorithm>
#include <cstring>
#include <string>
#include <vector>

#include "../../core/parallel.hpp"
#include "../../core/tensor.hpp"
#include "gemm_bf16.hpp"
#include "gemm_split.hpp"
#if defined(__AVX__)
#include <immintrin.h>
#endif

namespace tsfm {

// The precision of the convolutions' float GEMMs, for the whole process: Float32 (the default) or
// BFloat16 (operands rounded to bfloat16, products summed in float; see gemm_bf16.hpp), where
// the CPU has AVX512_BF16. Set it before the work starts, not while GEMMs run.
enum class MatmulPrecision { Float32, BFloat16 };

namespace detail {
inline MatmulPrecision& matmul_precision_state() {
  static MatmulPrecision p = MatmulPrecision::Float32;
  return p;
}
}  // namespace detail

inline MatmulPrecision matmul_precision() { return detail::matmul_precision_state(); }

// Whether MatmulPrecision::BFloat16 can run here: a build with the kernel, a CPU with AVX512_BF16.
inline bool bf16_matmul_supported() { return detail::bf16_supported(); }

// What bfloat16 needs and what is missing here, for the errors that refuse it.
inline std::string bf16_missing() {
  return std::string(
             "needs a CPU with AVX512_BF16 and a build for it (-march=native on such a "
             "CPU); this ") +
         (TSFM_HAVE_BF16 ? "CPU lacks AVX512_BF16" : "build has no bfloat16 kernel");
}

inline void set_matmul_precision(MatmulPrecision p) {
  check(p != MatmulPrecision::BFloat16 || bf16_matmul_supported(),
        "precision bf16: ", bf16_missing());
  detail::matmul_precision_state() = p;
}

// "f32" and "bf16", as the command lines and run.json spell them.
inline const char* precision_name(MatmulPrecision p) {
  return p == MatmulPrecision::BFloat16 ? "bf16" : "f32";
}
inline MatmulPrecision parse_precision(const std::string& s) {
  if (s == "f32") return MatmulPrecision::Float32;
  if (s == "bf16") return MatmulPrecision::BFloat16;
  throw Error("precision: expected f32 or bf16, got '" + s + "'");
}

// While alive, the GEMMs run at the given precision; the previous one afterwards.
class MatmulPrecisionGuard {
 public:
  explicit MatmulPrecisionGuard(MatmulPrecision p) : prev_(matmul_precision()) {
    set_matmul_precision(p);
  }
  ~MatmulPrecisionGuard() { detail::matmul_precision_state() = prev_; }
  MatmulPrecisionGuard(const MatmulPrecisionGuard&) = delete;
  MatmulPrecisionGuard& operator=(const MatmulPrecisionGuard&) = delete;

 private:
  MatmulPrecision prev_;
};

}  // namespace tsfm

namespace tsfm::detail {

// Which micro-kernel this build uses, for benchmarks and notes.
inline const char* gemm_kernel_name() {
#if defined(__AVX512F__)
  return "avx512 48x8";
#elif defined(__AVX2__) && defined(__FMA__)
  return "avx2 24x4";
#else
  return "portable 8x4";
#endif
}

namespace gemm_impl {
// NR = 8 and 4 divide every channel count of the networks (the GEMMs' n), so the tiles of the
// conv shapes are whole.
#if defined(__AVX512F__)
constexpr Index MR = 48, NR = 8;
#elif defined(__AVX2__) && defined(__FMA__)
constexpr Index MR = 24, NR = 4;
#else
constexpr Index MR = 8, NR = 4;
#endif
// kc terms: a B panel (nr × kc) within L1; mc rows: an A block (mc × kc) within L2; nc: B's block.
constexpr Index KC = 320, MC = 256, NC = 3072;

// The mr × nr product of panels a (kc × MR) and b (kc × NR), k-major, into c (ldc): c = or +=.
// The tile is MR / V vectors of V floats by NR columns, all in registers.
#if defined(__AVX512F__)
using Vec = __m512;
constexpr int V = 16;
inline Vec vload(const float* p) { return _mm512_loadu_ps(p); }
inline void vstore(float* p, Vec v) { _mm512_storeu_ps(p, v); }
inline Vec vzero() { return _mm512_setzero_ps(); }
inline Vec vbcast(const float* p) { return _mm512_set1_ps(*p); }
inline Vec vfma(Vec a, Vec b, Vec c) { return _mm512_fmadd_ps(a, b, c); }
inline Vec vadd(Vec a, Vec b) { return _mm512_add_ps(a, b); }
#elif defined(__AVX2__) && defined(__FMA__)
using Vec = __m256;
constexpr int V = 8;
inline Vec vload(const float* p) { return _mm256_loadu_ps(p); }
inline void vstore(float* p, Vec v) { _mm256_storeu_ps(p, v); }
inline Vec vzero() { return _mm256_setzero_ps(); }
inline Vec vbcast(const float* p) { return _mm256_broadcast_ss(p); }
inline Vec vfma(Vec a, Vec b, Vec c) { return _mm256_fmadd_ps(a, b, c); }
inline Vec vadd(Vec a, Vec b) { return _mm256_add_ps(a, b); }
#endif

// The first RV·V rows of the tile: the full tile, or the fewer vectors an edge panel needs.
// a: term p's rows at a + p·as; b: term p, column j at b + p·bp + j·bj (packed: as = MR, bp = NR,
// bj = 1; read in place from A or B otherwise).
template <int RV>
inline void micro_kernel_rows(Index kc, const float* __restrict a, Index as,
                              const float* __restrict b, Index bp, Index bj, float* __restrict c,
                              Index ldc, bool add) {
#if defined(__AVX512F__) || (defined(__AVX2__) && defined(__FMA__))
  Vec acc[NR][RV];
#pragma GCC unroll 8
  for (int j = 0; j < NR; ++j)
#pragma GCC unroll 3
    for (int r = 0; r < RV; ++r) acc[j][r] = vzero();
  for (Index p = 0; p < kc; ++p) {
    Vec av[RV];
#pragma GCC unroll 3
    for (int r = 0; r < RV; ++r) av[r] = vload(a + r * V);
#pragma GCC unroll 8
    for (int j = 0; j < NR; ++j) {
      const Vec bv = vbcast(b + j * bj);
#pragma GCC unroll 3
      for (int r = 0; r < RV; ++r) acc[j][r] = vfma(av[r], bv, acc[j][r]);
    }
    a += as;
    b += bp;
  }
#pragma GCC unroll 8
  for (int j = 0; j < NR; ++j) {
    float* cj = c + j * ldc;
#pragma GCC unroll 3
    for (int r = 0; r < RV; ++r)
      vstore(cj + r * V, add ? vadd(vload(cj + r * V), acc[j][r]) : acc[j][r]);
  }
#else
  float acc[NR][MR] = {};
  for (Index p = 0; p < kc; ++p) {
    for (int j = 0; j < NR; ++j)
      for (int i = 0; i < MR; ++i) acc[j][i] = std::fma(a[i], b[j * bj], acc[j][i]);
    a += as;
    b += bp;
  }
  for (int j = 0; j < NR; ++j)
    for (int i = 0; i < MR; ++i) c[j * ldc + i] = add ? c[j * ldc + i] + acc[j][i] : acc[j][i];
#endif
}

#if defined(__AVX512F__) || (defined(__AVX2__) && defined(__FMA__))
constexpr int RV = MR / V;  // vectors a column of the tile
#else
constexpr int V = MR, RV = 1;
#endif

// The first rv·V rows (rv <= RV) of the tile.
inline void micro_kernel(int rv, Index kc, const float* a, Index as, const float* b, Index bp,
                         Index bj, float* c, Index ldc, bool add) {
  static_assert(RV <= 3, "micro_kernel: dispatch covers up to 3 vectors");
  if constexpr (RV >= 3)
    if (rv == 3) return micro_kernel_rows < RV >= 3 ? 3 : 1 > (kc, a, as, b, bp, bj, c, ldc, add);
  if constexpr (RV >= 2)
    if (rv == 2) return micro_kernel_rows < RV >= 2 ? 2 : 1 > (kc, a, as, b, bp, bj, c, ldc, add);
  micro_kernel_rows<1>(kc, a, as, b, bp, bj, c, ldc, add);
}

// A panel of op(A) rows [i0, i0 + mr) and terms [p0, p0 + kc) into dst (kc × MR, k-major), rows
// past mr zero. op(A)(i, p) = A[i + p·lda], or A[p + i·lda] when transposed.
inline void pack_a(float* __restrict dst, const float* A, Index lda, bool trans, Index i0, Index mr,
                   Index p0, Index kc) {
  if (!trans) {
    for (Index p = 0; p < kc; ++p) {
      const float* src = A + i0 + (p0 + p) * lda;
      float* d = dst + p * MR;
      if (mr == MR) {
        std::memcpy(d, src, sizeof(float) * MR);
      } else {
        std::memcpy(d, src, sizeof(float) * static_cast<std::size_t>(mr));
        std::fill(d + mr, d + MR, 0.f);
      }
    }
    return;
  }
  // Transposed: row i of op(A) is column i of A, contiguous in p. In blocks of 8 terms × 8 rows,
  // transposed in registers where AVX has them; the rest one by one.
  constexpr Index PB = 8;
  const Index pfull = kc / PB * PB;
#if defined(__AVX__)
  const Index ifull = mr / 8 * 8;
  for (Index pb = 0; pb < pfull; pb += PB)
    for (Index ib = 0; ib < ifull; ib += 8) {
      const float* src = A + p0 + pb + (i0 + ib) * lda;
      __m256 r[8], t[8];
      for (int q = 0; q < 8; ++q) r[q] = _mm256_loadu_ps(src + q * lda);
      for (int q = 0; q < 8; q += 2) {
        t[q] = _mm256_unpacklo_ps(r[q], r[q + 1]);
        t[q + 1] = _mm256_unpackhi_ps(r[q], r[q + 1]);
      }
      for (int q = 0; q < 8; q += 4) {
        r[q] = _mm256_shuffle_ps(t[q], t[q + 2], _MM_SHUFFLE(1, 0, 1, 0));
        r[q + 1] = _mm256_shuffle_ps(t[q], t[q + 2], _MM_SHUFFLE(3, 2, 3, 2));
        r[q + 2] = _mm256_shuffle_ps(t[q + 1], t[q + 3], _MM_SHUFFLE(1, 0, 1, 0));
        r[q + 3] = _mm256_shuffle_ps(t[q + 1], t[q + 3], _MM_SHUFFLE(3, 2, 3, 2));
      }
      float* d = dst + pb * MR + ib;
      for (int q = 0; q < 4; ++q) {
        _mm256_storeu_ps(d + q * MR, _mm256_permute2f128_ps(r[q], r[q + 4], 0x20));
        _mm256_storeu_ps(d + (q + 4) * MR, _mm256_permute2f128_ps(r[q], r[q + 4], 0x31));
      }
    }
#else
  const Index ifull = 0;
#endif
  for (Index pb = 0; pb < kc; pb += PB) {
    const Index pe = std::min(kc, pb + PB);
    for (Index i = pb < pfull ? ifull : 0; i < mr; ++i) {
      const float* src = A + p0 + (i0 + i) * lda;
      for (Index p = pb; p < pe; ++p) dst[p * MR + i] = src[p];
    }
    for (Index p = pb; p < pe; ++p)
      for (Index i = mr; i < MR; ++i) dst[p * MR + i] = 0.f;
  }
}

// A panel of op(B) columns [j0, j0 + nr) and terms [p0, p0 + kc) into dst (kc × NR, k-major),
// columns past nr zero. op(B)(p, j) = B[p + j·ldb], or B[j + p·ldb] when transposed.
inline void pack_b(float* __restrict dst, const float* B, Index ldb, bool trans, Index j0, Index nr,
                   Index p0, Index kc) {
  if (trans) {
    for (Index p = 0; p < kc; ++p) {
      const float* src = B + j0 + (p0 + p) * ldb;
      float* d = dst + p * NR;
      for (Index j = 0; j < nr; ++j) d[j] = src[j];
      for (Index j = nr; j < NR; ++j) d[j] = 0.f;
    }
    return;
  }
  for (Index j = 0; j < NR; ++j) {
    if (j >= nr) {
      for (Index p = 0; p < kc; ++p) dst[p * NR + j] = 0.f;
      continue;
    }
    const float* src = B + p0 + (j0 + j) * ldb;
    for (Index p = 0; p < kc; ++p) dst[p * NR + j] = src[p];
  }
}

// The GEMM over rows [i0, i1) and columns [j0, j1) of C, on the calling thread, with its own
// packing buffers (pa: MC × KC, pb: KC × NC, both rounded up to whole panels).
inline void gemm_part(Index i0, Index i1, Index j0, Index j1, Index k, const float* A, Index lda,
                      bool ta, const float* B, Index ldb, bool tb, float* C, Index ldc,
                      bool accumulate, float* pa, float* pb) {
  alignas(64) float edge[MR * NR];
  // Panels read in place where the micro-kernel can: op(A)'s whole-vector row panels when A is
  // not transposed (its rows are contiguous), op(B)'s full-width column panels. The others, and
  // with them every edge, are packed.
  struct APanel {
    const float* p;
    Index step;
  };
  struct BPanel {
    const float* p;
    Index pstep, jstep;
  };
  APanel ap[(MC + MR - 1) / MR];
  BPanel bpn[(NC + NR - 1) / NR];
  for (Index jc = j0; jc < j1; jc += NC) {
    const Index nc = std::min(NC, j1 - jc);
    for (Index pc = 0; pc < k; pc += KC) {
      const Index kc = std::min(KC, k - pc);
      const bool add = accumulate || pc > 0;
      for (Index jr = 0; jr < nc; jr += NR) {
        const Index nr = std::min(NR, nc - jr), col = jc + jr;
        BPanel& b = bpn[jr / NR];
        if (nr < NR) {
          pack_b(pb + jr * kc, B, ldb, tb, col, nr, pc, kc);
          b = {pb + jr * kc, NR, 1};
        } else {
          b = tb ? BPanel{B + col + pc * ldb, ldb, 1} : BPanel{B + pc + col * ldb, 1, ldb};
        }
      }
      for (Index ic = i0; ic < i1; ic += MC) {
        const Index mc = std::min(MC, i1 - ic);
        for (Index ir = 0; ir < mc; ir += MR) {
          const Index mr = std::min(MR, mc - ir);
          if (!ta && mr % V == 0) {
            ap[ir / MR] = {A + ic + ir + pc * lda, lda};
          } else {
            pack_a(pa + ir * kc, A, lda, ta, ic + ir, mr, pc, kc);
            ap[ir / MR] = {pa + ir * kc, MR};
          }
        }
        for (Index jr = 0; jr < nc; jr += NR) {
          const Index nr = std::min(NR, nc - jr);
          const BPanel& b = bpn[jr / NR];
          for (Index ir = 0; ir < mc; ir += MR) {
            const Index mr = std::min(MR, mc - ir);
            const int rv = static_cast<int>((mr + V - 1) / V);
            const APanel& a = ap[ir / MR];
            float* c = C + (ic + ir) + (jc + jr) * ldc;
            if (mr == rv * V && nr == NR) {
              micro_kernel(rv, kc, a.p, a.step, b.p, b.pstep, b.jstep, c, ldc, add);
            } else {
              micro_kernel(rv, kc, a.p, a.step, b.p, b.pstep, b.jstep, edge, MR, false);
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

}  // namespace gemm_impl

// Eigen's GEMM (or GEMV), same contract.
template <class T>
void gemm_eigen(Index m, Index n, Index k, const T* A, Index lda, bool ta, const T* B, Index ldb,
                bool tb, T* C, Index ldc, bool accumulate) {
  using Mat = Eigen::Matrix<T, Eigen::Dynamic, Eigen::Dynamic>;
  using Map = Eigen::Map<const Mat, 0, Eigen::OuterStride<>>;
  Eigen::Map<Mat, 0, Eigen::OuterStride<>> Cm(C, m, n, Eigen::OuterStride<>(ldc));
  if (k <= 0) {
    if (!accumulate) Cm.setZero();
    return;
  }
  const Map Am(A, ta ? k : m, ta ? m : k, Eigen::OuterStride<>(lda));
  const Map Bm(B, tb ? n : k, tb ? k : n, Eigen::OuterStride<>(ldb));
  auto run = [&](const auto& a, const auto& b) {
    if (accumulate)
      Cm.noalias() += a * b;
    else
      Cm.noalias() = a * b;
  };
  if (ta && tb)
    run(Am.transpose(), Bm.transpose());
  else if (ta)
    run(Am.transpose(), Bm);
  else if (tb)
    run(Am, Bm.transpose());
  else
    run(Am, Bm);
}

// C (m × n, ldc) = op(A) · op(B), or += when accumulate; op(A) m × k, op(B) k × n, column-major
// with leading dimensions lda, ldb; ta / tb: A / B stored transposed. Outside an OpenMP region it
// splits C between max_threads() threads.
inline void gemm(Index m, Index n, Index k, const float* A, Index lda, bool ta, const float* B,
                 Index ldb, bool tb, float* C, Index ldc, bool accumulate) {
  using namespace gemm_impl;
  if (m <= 0 || n <= 0) return;
  if (matmul_precision() == MatmulPrecision::BFloat16)
    return gemm_bf16(m, n, k, A, lda, ta, B, ldb, tb, C, ldc, accumulate);
  // A matrix-vector product (the 1-channel heads): Eigen's GEMV, one thread, is made for it.
  if (n == 1) return gemm_eigen(m, n, k, A, lda, ta, B, ldb, tb, C, ldc, accumulate);
  if (k <= 0) return gemm_empty_sum(m, n, C, ldc, accumulate);
  const std::size_t pa_size = static_cast<std::size_t>(round_up(std::min(MC, m), MR) * KC);
  const std::size_t pb_size = static_cast<std::size_t>(round_up(std::min(NC, n), NR) * KC);
  // Packing buffers, one pair a thread, kept for the next call (outside the tensor accounting).
  thread_local std::vector<float> pa_buf, pb_buf;
  gemm_split(m, n, k, MR, NR, [&](Index i0, Index i1, Index j0, Index j1) {
    if (pa_buf.size() < pa_size) pa_buf.resize(pa_size);
    if (pb_buf.size() < pb_size) pb_buf.resize(pb_size);
    gemm_part(i0, i1, j0, j1, k, A, lda, ta, B, ldb, tb, C, ldc, accumulate, pa_buf.data(),
              pb_buf.data());
  });
}

// Double precision: Eigen's GEMM (the tests' and gradient checks' precision).
inline void gemm(Index m, Index n, Index k, const double* A, Index lda, bool ta, const double* B,
                 Index ldb, bool tb, double* C, Index ldc, bool accumulate) {
  gemm_eigen(m, n, k, A, lda, ta, B, ldb, tb, C, ldc, accumulate);
}

// The plain triple loop, the reference the tests hold gemm to (accumulating in double).
template <class T>
void gemm_naive(Index m, Index n, Index k, const T* A, Index lda, bool ta, const T* B, Index ldb,
                bool tb, T* C, Index ldc, bool accumulate) {
  for (Index j = 0; j < n; ++j)
    for (Index i = 0; i < m; ++i) {
      double s = 0;
      for (Index p = 0; p < k; ++p)
        s += double(ta ? A[p + i * lda] : A[i + p * lda]) *
             double(tb ? B[j + p * ldb] : B[p + j * ldb]);
      C[i + j * ldc] = accumulate ? T(C[i + j * ldc] + s) : T(s);
    }
}

}  // namespace tsfm::detail
