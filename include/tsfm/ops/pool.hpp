// Max pooling, k×k window, stride s, padding p with -inf (PyTorch MaxPool2d; ResNet uses 3/2/1).
// Forward saves the flat input index of each window's maximum (the first one on ties, scanning
// rows then columns); backward adds the output gradient there.
// Threading: over N·C planes; each plane's scatter stays in its own plane.
#pragma once
#include <cstdint>
#include <limits>
#include <vector>

#include "../core/parallel.hpp"
#include "../core/tape.hpp"

namespace tsfm {

inline Index pool_out_size(Index n, Index k, Index s, Index p) { return (n + 2 * p - k) / s + 1; }

// argmax (N·C·Ho·Wo): index of the maximum within its input plane.
template <class T>
void max_pool_forward(Tensor<T>& out, std::vector<std::int32_t>& argmax, const Tensor<T>& x,
                      Index k, Index s, Index p) {
  const Index H = x.h(), W = x.w(), Ho = out.h(), Wo = out.w();
  argmax.resize(static_cast<std::size_t>(out.numel()));
  parallel_for(x.n() * x.c(), [&](Index nc) {
    const T* src = x.data() + nc * H * W;
    for (Index oi = 0; oi < Ho; ++oi)
      for (Index oj = 0; oj < Wo; ++oj) {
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
        const Index o = (nc * Ho + oi) * Wo + oj;
        out[o] = best;
        argmax[static_cast<std::size_t>(o)] = static_cast<std::int32_t>(arg);
      }
  }, out.numel() * k * k);
}

template <class T>
void max_pool_backward(Tensor<T>& dX, const Tensor<T>& dOut,
                       const std::vector<std::int32_t>& argmax) {
  const Index HW = dX.h() * dX.w(), HoWo = dOut.h() * dOut.w();
  parallel_for(dX.n() * dX.c(), [&](Index nc) {
    T* dst = dX.data() + nc * HW;
    for (Index o = nc * HoWo; o < (nc + 1) * HoWo; ++o)
      dst[argmax[static_cast<std::size_t>(o)]] += dOut[o];
  }, dOut.numel());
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
  std::vector<std::int32_t> argmax;
  max_pool_forward(out, argmax, v, k, s, p);
  if (!grad_enabled() || !x.requires_grad()) argmax = {};
  return detail::record<T>("max_pool2d", std::move(out), {x},
                           [argmax = std::move(argmax)](Node<T>& self) {
    max_pool_backward(*detail::input_grad(self, 0), self.grad, argmax);
  });
}

}  // namespace tsfm
