// Reductions: sum and mean to one element (shape (1)), mean over channels keeping the channel axis
// (N, 1, H, W), mean over H and W (N, C, 1, 1), and a masked mean. Sums accumulate in double in a
// fixed order, so float results are accurate and reproducible.
// The masked mean is sum(x·m) / sum(m) with the mask broadcast over the channels of x; it is 0
// (with no gradient) when sum(m) <= min_count, which callers use for a minimum valid fraction.
// Under a BatchGroupScope (core/group.hpp) its sums and min_count are the group's: every process
// gets the whole batch's mean, and the gradient of its own shard's share.
#pragma once
#include <vector>

#include "../core/group.hpp"
#include "../core/parallel.hpp"
#include "../core/tape.hpp"
#include "detail/lanes.hpp"
#include "elementwise.hpp"

namespace tsfm {

template <class T>
Var<T> sum(const Var<T>& x) {
  double s = 0;
  const T* p = x.value().data();
  for (Index i = 0; i < x.value().numel(); ++i) s += p[i];
  return detail::record<T>("sum", Tensor<T>(Shape{1}, T(s)), {x}, [](Node<T>& self) {
    detail::input_grad(self, 0)->vec() += self.grad[0];
  });
}

template <class T>
Var<T> mean(const Var<T>& x) {
  const Index n = x.value().numel();
  check(n > 0, "mean: empty input ", x.shape().str());
  double s = 0;
  const T* p = x.value().data();
  for (Index i = 0; i < n; ++i) s += p[i];
  return detail::record<T>("mean", Tensor<T>(Shape{1}, T(s / n)), {x}, [n](Node<T>& self) {
    detail::input_grad(self, 0)->vec() += self.grad[0] / T(n);
  });
}

// (N, C, H, W) -> (N, 1, H, W)
template <class T>
Var<T> mean_channels(const Var<T>& x) {
  check_rank4(x.value(), "mean_channels", "x");
  const Index N = x.value().n(), C = x.value().c(), HW = x.value().h() * x.value().w();
  check(C > 0, "mean_channels: x ", x.shape().str(), " has no channels");
  Tensor<T> out(Shape{N, 1, x.value().h(), x.value().w()});
  const T* px = x.value().data();
  for (Index n = 0; n < N; ++n)
    for (Index c = 0; c < C; ++c)
      for (Index i = 0; i < HW; ++i) out[n * HW + i] += px[(n * C + c) * HW + i];
  out.vec() /= T(C);
  return detail::record<T>("mean_channels", std::move(out), {x}, [N, C, HW](Node<T>& self) {
    T* d = detail::input_grad(self, 0)->data();
    const T* g = self.grad.data();
    for (Index n = 0; n < N; ++n)
      for (Index c = 0; c < C; ++c)
        for (Index i = 0; i < HW; ++i) d[(n * C + c) * HW + i] += g[n * HW + i] / T(C);
  });
}

// (N, C, H, W) -> (N, C, 1, 1)
template <class T>
Var<T> mean_hw(const Var<T>& x) {
  check_rank4(x.value(), "mean_hw", "x");
  const Index NC = x.value().n() * x.value().c(), HW = x.value().h() * x.value().w();
  check(HW > 0, "mean_hw: x ", x.shape().str(), " has no pixels");
  Tensor<T> out(Shape{x.value().n(), x.value().c(), 1, 1});
  const T* px = x.value().data();
  for (Index k = 0; k < NC; ++k) {
    double s = 0;
    for (Index i = 0; i < HW; ++i) s += px[k * HW + i];
    out[k] = T(s / HW);
  }
  return detail::record<T>("mean_hw", std::move(out), {x}, [NC, HW](Node<T>& self) {
    T* d = detail::input_grad(self, 0)->data();
    for (Index k = 0; k < NC; ++k) {
      const T g = self.grad[k] / T(HW);
      for (Index i = 0; i < HW; ++i) d[k * HW + i] += g;
    }
  });
}

namespace detail {
// The masked mean's sums: Σ x·m and Σ m in double, those of the batch
// group under a BatchGroupScope; on: whether the mean is taken (Σ m > min_count).
struct MaskedSums {
  double num = 0, den = 0;
  bool on = false;
};
template <class T>
MaskedSums masked_sums(const T* px, const T* pm, const Broadcast& bc, double min_count) {
  // Each plane's sums in 8 lanes (detail/lanes.hpp), the planes split between threads, then
  // summed in order: the same numbers whatever the thread count.
  MaskedSums s;
  const Index NC = bc.n * bc.c, HW = bc.hw;
  std::vector<double> part(static_cast<std::size_t>(2 * NC));
  parallel_for(
      NC,
      [&](Index nc) {
        const T* x = px + nc * HW;
        const T* m = pm + (bc.b_bc ? nc / bc.c : nc) * HW;
        double num[kSumLanes] = {}, den[kSumLanes] = {};
        add_lanes(num, HW, [x, m](Index i) { return double(x[i]) * m[i]; });
        add_lanes(den, HW, [m](Index i) { return double(m[i]); });
        part[static_cast<std::size_t>(2 * nc)] = sum_lanes(num);
        part[static_cast<std::size_t>(2 * nc + 1)] = sum_lanes(den);
      },
      NC * HW * 2);
  for (Index nc = 0; nc < NC; ++nc) {
    s.num += part[static_cast<std::size_t>(2 * nc)];
    s.den += part[static_cast<std::size_t>(2 * nc + 1)];
  }
  if (batch_groups().loss) {
    double g[3] = {s.num, s.den, min_count};
    batch_sum(g, 3);
    s.num = g[0], s.den = g[1], min_count = g[2];
  }
  s.on = s.den > min_count && s.den > 0;
  return s;
}
}  // namespace detail

// x (N, C, H, W); mask (N, 1, H, W) or the shape of x, no gradient. Returns shape (1).
template <class T>
Var<T> masked_mean(const Var<T>& x, const Tensor<T>& mask, double min_count = 0) {
  const detail::Broadcast bc = detail::broadcast("masked_mean", x.shape(), mask.shape());
  check(bc.out == x.shape(), "masked_mean: mask ", mask.shape().str(), " must broadcast to x ",
        x.shape().str());
  const detail::MaskedSums ms = detail::masked_sums(x.value().data(), mask.data(), bc, min_count);
  const bool on = ms.on;
  const double den = ms.den;
  const T value = on ? T(ms.num / den) : T(0);
  Tensor<T> m = mask;
  return detail::record<T>("masked_mean", Tensor<T>(Shape{1}, value), {x},
                           [bc, m = std::move(m), on, den](Node<T>& self) {
                             if (!on) return;
                             T* d = detail::input_grad(self, 0)->data();
                             const T g = T(self.grad[0] / den);
                             for (Index nc = 0; nc < bc.n * bc.c; ++nc) {
                               const Index im = (bc.b_bc ? nc / bc.c : nc) * bc.hw;
                               for (Index i = 0; i < bc.hw; ++i) d[nc * bc.hw + i] += g * m[im + i];
                             }
                           });
}

}  // namespace tsfm
