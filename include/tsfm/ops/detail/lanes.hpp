// Sums in double over 8 lanes: value i goes into lane i mod 8 and the lanes are added in order at
// the end, so that a long sum vectorises instead of waiting on each add's latency, in a fixed order
// (the same numbers wherever it runs). The reductions that a thread takes whole use it: a conv's
// bias gradient a channel, the masked mean's sums a plane.
#pragma once
#include "../../core/tensor.hpp"

namespace tsfm::detail {

constexpr Index kSumLanes = 8;

// lane[i mod 8] += v(i) for i in [0, n); a further call goes on from lane 0 again.
template <class F>
void add_lanes(double (&lane)[kSumLanes], Index n, F&& v) {
  const Index full = n / kSumLanes * kSumLanes;
  for (Index i = 0; i < full; i += kSumLanes)
#pragma omp simd
    for (Index l = 0; l < kSumLanes; ++l) lane[l] += v(i + l);
  for (Index i = full; i < n; ++i) lane[i - full] += v(i);
}

inline double sum_lanes(const double (&lane)[kSumLanes]) {
  double s = 0;
  for (Index l = 0; l < kSumLanes; ++l) s += lane[l];
  return s;
}

}  // namespace tsfm::detail
