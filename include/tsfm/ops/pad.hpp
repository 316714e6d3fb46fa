// Reflection padding of H and W by p on every side (PyTorch ReflectionPad2d): index -k maps to k
// and H-1+k maps to H-1-k, so the border pixel itself is not repeated. Needs p < H and p < W.
// Backward adds each output gradient into the input pixel it was copied from.
// Threading: over N·C planes.
#pragma once
#include <algorithm>

#include "../core/parallel.hpp"
#include "../core/tape.hpp"

namespace tsfm {
namespace detail {
inline Index reflect(Index i, Index n) {
  if (i < 0) return -i;
  if (i >= n) return 2 * (n - 1) - i;
  return i;
}

// d holds a row of W values at d + p; its p-wide borders get their reflections:
// d[j] = d[p + reflect(j - p, W)] for j < p and for j >= p + W.
template <class T>
void reflect_row_borders(T* d, Index W, Index p) {
  const T* mid = d + p;
  for (Index j = 0; j < p; ++j) {
    d[j] = mid[p - j];
    d[p + W + j] = mid[W - 2 - j];
  }
}

// The adjoint for one row: row[reflect(j - p, W)] += g[j] for j in [0, W + 2p), in the order of j.
template <class T>
void reflect_add_row(T* row, const T* g, Index W, Index p) {
  for (Index j = 0; j < p; ++j) row[p - j] += g[j];
  for (Index j = 0; j < W; ++j) row[j] += g[p + j];
  for (Index j = 0; j < p; ++j) row[W - 2 - j] += g[p + W + j];
}
}  // namespace detail

// x (N, C, H, W) -> (N, C, H + 2p, W + 2p)
template <class T>
void reflection_pad_forward(Tensor<T>& out, const Tensor<T>& x, Index p) {
  const Index H = x.h(), W = x.w(), Ho = H + 2 * p, Wo = W + 2 * p;
  parallel_for(
      x.n() * x.c(),
      [&](Index nc) {
        const T* src = x.data() + nc * H * W;
        T* dst = out.data() + nc * Ho * Wo;
        for (Index i = 0; i < Ho; ++i) {
          const T* row = src + detail::reflect(i - p, H) * W;
          T* d = dst + i * Wo;
          std::copy(row, row + W, d + p);
          detail::reflect_row_borders(d, W, p);
        }
      },
      out.numel());
}

// dX += scatter of dOut onto the source pixels.
template <class T>
void reflection_pad_backward(Tensor<T>& dX, const Tensor<T>& dOut, Index p) {
  const Index H = dX.h(), W = dX.w(), Ho = H + 2 * p, Wo = W + 2 * p;
  parallel_for(
      dX.n() * dX.c(),
      [&](Index nc) {
        T* dst = dX.data() + nc * H * W;
        const T* g = dOut.data() + nc * Ho * Wo;
        for (Index i = 0; i < Ho; ++i)
          detail::reflect_add_row(dst + detail::reflect(i - p, H) * W, g + i * Wo, W, p);
      },
      dOut.numel());
}

template <class T>
Var<T> reflection_pad(const Var<T>& x, Index p) {
  check_rank4(x.value(), "reflection_pad", "x");
  check(p >= 0 && p < x.value().h() && p < x.value().w(), "reflection_pad: padding ", p,
        " must be non-negative and below H and W of ", x.shape().str());
  const Tensor<T>& v = x.value();
  Tensor<T> out(Shape{v.n(), v.c(), v.h() + 2 * p, v.w() + 2 * p});
  reflection_pad_forward(out, v, p);
  return detail::record<T>("reflection_pad", std::move(out), {x}, [p](Node<T>& self) {
    reflection_pad_backward(*detail::input_grad(self, 0), self.grad, p);
  });
}

}  // namespace tsfm
