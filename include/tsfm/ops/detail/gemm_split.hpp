// The thread split shared by the float and bfloat16 GEMMs: C (m × n) is cut into parts of whole
// panels, of NR columns where there are enough of them, else of MR rows, one part a thread. Each
// element of C is computed by one thread whatever the split, so the split changes no number.
#pragma once
#include <algorithm>

#include "../../core/parallel.hpp"
#include "../../core/tensor.hpp"

namespace tsfm::detail {

// Calls part(i0, i1, j0, j1) for each nonempty part of C, on max_threads() threads outside an
// OpenMP region when the product has at least 2²¹ multiply-adds, else on the calling thread.
template <class F>
void gemm_split(Index m, Index n, Index k, Index MR, Index NR, F&& part) {
  int threads = m * n * k >= (Index(1) << 21) ? max_threads() : 1;
  const Index npan = (n + NR - 1) / NR, mpan = (m + MR - 1) / MR;
  const bool by_cols = npan >= 4 * threads || npan >= mpan;
  threads = static_cast<int>(std::min<Index>(threads, by_cols ? npan : mpan));
  auto run = [&](int t) {
    Index i0 = 0, i1 = m, j0 = 0, j1 = n;
    if (by_cols) {
      j0 = std::min(n, npan * t / threads * NR), j1 = std::min(n, npan * (t + 1) / threads * NR);
    } else {
      i0 = std::min(m, mpan * t / threads * MR), i1 = std::min(m, mpan * (t + 1) / threads * MR);
    }
    if (i0 < i1 && j0 < j1) part(i0, i1, j0, j1);
  };
  if (threads > 1) {
#pragma omp parallel for schedule(static) num_threads(threads)
    for (int t = 0; t < threads; ++t) run(t);
  } else {
    run(0);
  }
}

// v rounded up to a multiple of `to`: a buffer of whole panels.
inline Index round_up(Index v, Index to) { return (v + to - 1) / to * to; }

// C = op(A) · op(B) with k = 0: zero, or unchanged when accumulating.
inline void gemm_empty_sum(Index m, Index n, float* C, Index ldc, bool accumulate) {
  if (!accumulate)
    for (Index j = 0; j < n; ++j) std::fill(C + j * ldc, C + j * ldc + m, 0.f);
}

}  // namespace tsfm::detail
