// Shape ops: reshape, concatenation along channels, and slicing along C, H or W. All copy.
#pragma once
#include <vector>

#include "../core/tape.hpp"

namespace tsfm {

template <class T>
Var<T> reshape(const Var<T>& x, const Shape& s) {
  check(s.numel() == x.shape().numel(), "reshape: cannot view ", x.shape().str(), " as ", s.str());
  return detail::record<T>("reshape", x.value().reshaped(s), {x}, [](Node<T>& self) {
    detail::input_grad(self, 0)->vec() += self.grad.vec();
  });
}

// xs[i] (N, C_i, H, W) -> (N, sum C_i, H, W)
template <class T>
Var<T> concat_channels(const std::vector<Var<T>>& xs) {
  check(!xs.empty(), "concat_channels: no inputs");
  for (std::size_t i = 0; i < xs.size(); ++i)
    check_rank4(xs[i].value(), "concat_channels", "input");
  const Shape& s0 = xs[0].shape();
  Index C = 0;
  for (const auto& x : xs) {
    const Shape& s = x.shape();
    check(s[0] == s0[0] && s[2] == s0[2] && s[3] == s0[3], "concat_channels: input ", s.str(),
          " does not match ", s0.str(), " in N, H or W");
    C += s[1];
  }
  const Index N = s0[0], HW = s0[2] * s0[3];
  Tensor<T> out(Shape{N, C, s0[2], s0[3]});
  Index c0 = 0;
  for (const auto& x : xs) {
    const Index Ci = x.shape()[1];
    for (Index n = 0; n < N; ++n)
      std::copy_n(x.value().data() + n * Ci * HW, Ci * HW, out.data() + (n * C + c0) * HW);
    c0 += Ci;
  }
  return detail::record<T>("concat_channels", std::move(out), xs, [N, C, HW](Node<T>& self) {
    Index c0 = 0;
    for (std::size_t k = 0; k < self.inputs.size(); ++k) {
      const Index Ci = self.inputs[k]->value.c();
      if (Tensor<T>* d = detail::input_grad(self, k))
        for (Index n = 0; n < N; ++n) {
          T* dst = d->data() + n * Ci * HW;
          const T* g = self.grad.data() + (n * C + c0) * HW;
          for (Index i = 0; i < Ci * HW; ++i) dst[i] += g[i];
        }
      c0 += Ci;
    }
  });
}

// Elements [start, start + length) along dim (1 = C, 2 = H, 3 = W) of a rank-4 tensor.
template <class T>
Var<T> slice(const Var<T>& x, int dim, Index start, Index length) {
  check_rank4(x.value(), "slice", "x");
  check(dim >= 1 && dim <= 3, "slice: dim must be 1 (C), 2 (H) or 3 (W), got ", dim);
  const Shape& s = x.shape();
  check(start >= 0 && length >= 0 && start + length <= s[dim], "slice: range [", start, ", ",
        start + length, ") is outside dim ", dim, " of ", s.str());
  // View as (outer, s[dim], inner) and copy the middle range.
  Index outer = 1, inner = 1;
  for (int i = 0; i < dim; ++i) outer *= s[i];
  for (int i = dim + 1; i < 4; ++i) inner *= s[i];
  Index d[4] = {s[0], s[1], s[2], s[3]};
  d[dim] = length;
  Tensor<T> out(Shape{d[0], d[1], d[2], d[3]});
  const Index full = s[dim];
  for (Index o = 0; o < outer; ++o)
    std::copy_n(x.value().data() + (o * full + start) * inner, length * inner,
                out.data() + o * length * inner);
  return detail::record<T>("slice", std::move(out), {x},
                           [outer, inner, full, start, length](Node<T>& self) {
                             T* dx = detail::input_grad(self, 0)->data();
                             for (Index o = 0; o < outer; ++o) {
                               T* dst = dx + (o * full + start) * inner;
                               const T* g = self.grad.data() + o * length * inner;
                               for (Index i = 0; i < length * inner; ++i) dst[i] += g[i];
                             }
                           });
}

}  // namespace tsfm
