// Nearest-neighbour upsampling by 2 in H and W: out(i, j) = x(i / 2, j / 2). Backward sums each
// 2×2 block of the output gradient. Threading: over N·C planes.
#pragma once
#include "../core/parallel.hpp"
#include "../core/tape.hpp"

namespace tsfm {

template <class T>
void upsample_nearest2_forward(Tensor<T>& out, const Tensor<T>& x) {
  const Index H = x.h(), W = x.w();
  parallel_for(
      x.n() * x.c(),
      [&](Index nc) {
        const T* src = x.data() + nc * H * W;
        T* dst = out.data() + nc * 4 * H * W;
        for (Index i = 0; i < 2 * H; ++i)
          for (Index j = 0; j < 2 * W; ++j) dst[i * 2 * W + j] = src[(i / 2) * W + j / 2];
      },
      out.numel());
}

template <class T>
void upsample_nearest2_backward(Tensor<T>& dX, const Tensor<T>& dOut) {
  const Index H = dX.h(), W = dX.w();
  parallel_for(
      dX.n() * dX.c(),
      [&](Index nc) {
        T* dst = dX.data() + nc * H * W;
        const T* g = dOut.data() + nc * 4 * H * W;
        for (Index i = 0; i < H; ++i)
          for (Index j = 0; j < W; ++j) {
            const T* g0 = g + (2 * i) * 2 * W + 2 * j;
            dst[i * W + j] += g0[0] + g0[1] + g0[2 * W] + g0[2 * W + 1];
          }
      },
      dOut.numel());
}

template <class T>
Var<T> upsample_nearest2(const Var<T>& x) {
  check_rank4(x.value(), "upsample_nearest2", "x");
  const Tensor<T>& v = x.value();
  Tensor<T> out(Shape{v.n(), v.c(), 2 * v.h(), 2 * v.w()});
  upsample_nearest2_forward(out, v);
  return detail::record<T>("upsample_nearest2", std::move(out), {x}, [](Node<T>& self) {
    upsample_nearest2_backward(*detail::input_grad(self, 0), self.grad);
  });
}

}  // namespace tsfm
