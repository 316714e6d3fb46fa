// Max pooling, k×k window, stride s, padding p with -inf (PyTorch MaxPool2d; ResNet uses 3/2/1).
// Forward saves the flat input index of each window's maximum (the first one on ties, scanning
// rows then columns); backward adds the output gradient there.
// Threading: over N·C planes; each plane's scatter stays in its own plane.
#pragma once
#include <algorithm>
#include <cstdint>
#include <limits>
#include <vector>

#include "../core/parallel.hpp"
#include "../core/tape.hpp"

namespace tsfm {

inline Index pool_out_size(Index n, Index k, Index s, Index p) { return (n + 2 * p - k) / s + 1; }

namespace detail {
// The maximum over window (oi, oj) of one plane and its index, scanning rows then columns and
// keeping the first of equal values (the first value inside the image starts the scan, so a NaN
// there is kept and a later NaN never wins). Bounds-checked: the border windows, and the
// reference for the interior kernel below.
template <class T>
void max_pool_window(const T* src, Index H, Index W, Index k, Index s, Index p, Index oi, Index oj,
                     T& best_out, std::int32_t& arg_out) {
  T best = -std::numeric_limits<T>::infinity();
  Index arg = -1;
  for (Index di = 0; di < k; ++di) {
    const Index i = oi * s - p + di;
    if (i < 0 || i >= H) continue;
    for (Index dj = 0; dj < k; ++dj) {
      const Index j = oj * s - p + dj;
      if (j < 0 || j >= W) continue;
      const T v = src[i * W + j];
      if (v > best || arg < 0) best = v, arg = i * W + j;
    }
  }
  best_out = best;
  arg_out = static_cast<std::int32_t>(arg);
}

// Output columns [j0, j1) of row oi of a 3×3, stride-2 pool, whose windows lie inside the image
// in columns; the window's rows di0..di1 are those inside it. The same scan as max_pool_window,
// one window row at a time over all columns (each value folded into the running maximum in the
// same order), with selects in place of branches, so that it vectorises across columns.
template <class T>
void max_pool_row_interior(const T* src, Index W, Index p, Index oi, Index j0, Index j1, Index di0,
                           Index di1, T* out, std::int32_t* argmax) {
  for (Index di = di0; di < di1; ++di) {
    const Index at0 = (oi * 2 - p + di) * W - p;  // index of column 2·oj - p is at0 + 2·oj
    const T* row = src + at0;
    const auto fold = [](T v, std::int32_t at, T& best, std::int32_t& arg) {
      const bool take = v > best;
      best = take ? v : best;
      arg = take ? at : arg;
    };
    if (di == di0) {
#pragma omp simd
      for (Index oj = j0; oj < j1; ++oj) {
        const std::int32_t at = static_cast<std::int32_t>(at0 + 2 * oj);
        T best = row[2 * oj];
        std::int32_t arg = at;
        fold(row[2 * oj + 1], at + 1, best, arg);
        fold(row[2 * oj + 2], at + 2, best, arg);
        out[oj] = best;
        argmax[oj] = arg;
      }
    } else {
#pragma omp simd
      for (Index oj = j0; oj < j1; ++oj) {
        const std::int32_t at = static_cast<std::int32_t>(at0 + 2 * oj);
        T best = out[oj];
        std::int32_t arg = argmax[oj];
        fold(row[2 * oj], at, best, arg);
        fold(row[2 * oj + 1], at + 1, best, arg);
        fold(row[2 * oj + 2], at + 2, best, arg);
        out[oj] = best;
        argmax[oj] = arg;
      }
    }
  }
}
}  // namespace detail

// The maximum's index in its input plane for each output, counted like a tensor (it is as large
// as the pool's output, and a training step plans its memory: core/alloc_plan.hpp).
using PoolIndices = std::vector<std::int32_t, detail::TrackedAllocator<std::int32_t>>;

// argmax (N·C·Ho·Wo): index of the maximum within its input plane. The 3×3, stride-2 windows
// (ResNet's) away from the left and right borders take the vectorised kernel; every other
// window the bounds-checked one. Both give the same values and indices.
template <class T>
void max_pool_forward(Tensor<T>& out, PoolIndices& argmax, const Tensor<T>& x, Index k, Index s,
                      Index p) {
  const Index H = x.h(), W = x.w(), Ho = out.h(), Wo = out.w();
  argmax.resize(static_cast<std::size_t>(out.numel()));
  const bool fast = k == 3 && s == 2;
  // Columns whose windows lie inside [0, W): oj·s - p >= 0 and oj·s - p + k <= W.
  const Index j0 = std::min(Wo, (p + s - 1) / s);
  const Index j1 = std::max(j0, std::min(Wo, W + p - k >= 0 ? (W + p - k) / s + 1 : 0));
  parallel_for(
      x.n() * x.c(),
      [&](Index nc) {
        const T* src = x.data() + nc * H * W;
        for (Index oi = 0; oi < Ho; ++oi) {
          T* o = out.data() + (nc * Ho + oi) * Wo;
          std::int32_t* a = argmax.data() + (nc * Ho + oi) * Wo;
          const Index di0 = std::max<Index>(0, p - oi * s), di1 = std::min(k, H + p - oi * s);
          const bool row_fast = fast && di0 < di1;
          for (Index oj = 0; oj < Wo; ++oj) {
            if (row_fast && oj == j0 && j0 < j1) {
              detail::max_pool_row_interior(src, W, p, oi, j0, j1, di0, di1, o, a);
              oj = j1 - 1;
              continue;
            }
            detail::max_pool_window(src, H, W, k, s, p, oi, oj, o[oj], a[oj]);
          }
        }
      },
      out.numel() * k * k);
}

template <class T>
void max_pool_backward(Tensor<T>& dX, const Tensor<T>& dOut, const PoolIndices& argmax) {
  const Index HW = dX.h() * dX.w(), HoWo = dOut.h() * dOut.w();
  parallel_for(
      dX.n() * dX.c(),
      [&](Index nc) {
        T* dst = dX.data() + nc * HW;
        for (Index o = nc * HoWo; o < (nc + 1) * HoWo; ++o)
          dst[argmax[static_cast<std::size_t>(o)]] += dOut[o];
      },
      dOut.numel());
}

template <class T>
Var<T> max_pool2d(const Var<T>& x, Index k = 3, Index s = 2, Index p = 1) {
  check_rank4(x.value(), "max_pool2d", "x");
  check(k >= 1 && s >= 1 && p >= 0 && 2 * p <= k, "max_pool2d: kernel ", k, ", stride ", s,
        ", padding ", p, " are invalid (need k >= 1, s >= 1, 0 <= p <= k/2)");
  const Tensor<T>& v = x.value();
  check(v.h() + 2 * p >= k && v.w() + 2 * p >= k, "max_pool2d: input ", v.shape().str(),
        " is smaller than the ", k, "x", k, " window");
  Tensor<T> out(Shape{v.n(), v.c(), pool_out_size(v.h(), k, s, p), pool_out_size(v.w(), k, s, p)});
  PoolIndices argmax;
  max_pool_forward(out, argmax, v, k, s, p);
  if (!grad_enabled() || !x.requires_grad()) argmax = {};
  return detail::record<T>("max_pool2d", std::move(out), {x},
                           [argmax = std::move(argmax)](Node<T>& self) {
                             max_pool_backward(*detail::input_grad(self, 0), self.grad, argmax);
                           });
}

// ---- explicit instantiations -----------------------------------------------------------------
// The kernels in float and double; the project's own targets (TSFM_COMPILED) take them from
// src/kernels_*.cpp, compiled once (ops/conv.hpp says more).
#define TSFM_POOL_KERNELS(EXTERN, T)                                                          \
  EXTERN template void max_pool_forward<T>(Tensor<T>&, PoolIndices&, const Tensor<T>&, Index, \
                                           Index, Index);                                     \
  EXTERN template void max_pool_backward<T>(Tensor<T>&, const Tensor<T>&, const PoolIndices&);
#if defined(TSFM_COMPILED) && !defined(TSFM_INSTANTIATE_POOL)
TSFM_POOL_KERNELS(extern, float)
TSFM_POOL_KERNELS(extern, double)
#endif

}  // namespace tsfm
