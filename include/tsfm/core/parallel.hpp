// The one threading policy: OpenMP over an outer loop with a static schedule, so each index
// always lands on the same thread for a given thread count and results are reproducible.
// Small loops run inline; nothing here nests.
#pragma once
#include <atomic>
#include <exception>

#include "tensor.hpp"
#ifdef _OPENMP
#include <omp.h>
#endif

namespace tsfm {

inline int max_threads() {
#ifdef _OPENMP
  return omp_in_parallel() ? 1 : omp_get_max_threads();
#else
  return 1;
#endif
}

inline void set_threads(int n) {
#ifdef _OPENMP
  if (n > 0) omp_set_num_threads(n);
#else
  (void)n;
#endif
}

inline int thread_id() {
#ifdef _OPENMP
  return omp_get_thread_num();
#else
  return 0;
#endif
}

// Calls f(i) for i in [0, n). `work` is a rough count of scalar operations in the whole loop; below
// a threshold the loop runs on the calling thread.
template <class F>
void parallel_for(Index n, F&& f, Index work = -1) {
  const Index total = work < 0 ? n * 1024 : work;
#ifdef _OPENMP
  if (n > 1 && total >= (Index(1) << 15) && !omp_in_parallel()) {
#pragma omp parallel for schedule(static)
    for (Index i = 0; i < n; ++i) f(i);
    return;
  }
#endif
  (void)total;
  for (Index i = 0; i < n; ++i) f(i);
}

// Calls f(i) for i in [0, n) over all threads, handed out dynamically `chunk` at a time: for loops
// of independent items of uneven cost, such as files to decode and write. An exception cannot
// leave an OpenMP region, so each is caught; once one is caught, items after it are skipped, and
// after the loop the one of the lowest index is rethrown: the same error whatever the thread
// count and timing.
template <class F>
void parallel_for_items(Index n, int chunk, F&& f) {
  std::exception_ptr error;
  std::atomic<Index> failed{n};  // the lowest index that has thrown so far
#pragma omp parallel for schedule(dynamic, chunk)
  for (Index i = 0; i < n; ++i) {
    if (i > failed.load(std::memory_order_relaxed)) continue;
    try {
      f(i);
    } catch (...) {
#pragma omp critical(tsfm_parallel_items_error)
      if (i < failed.load(std::memory_order_relaxed)) {
        failed.store(i, std::memory_order_relaxed);
        error = std::current_exception();
      }
    }
  }
  if (error) std::rethrow_exception(error);
}

}  // namespace tsfm
