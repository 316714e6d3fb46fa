// Elementwise ops: binary add, sub, mul, div on equal shapes or with a one-channel operand
// (N, 1, H, W) broadcast over the channels of the other (N, C, H, W); unary abs, clamp, exp,
// square, reciprocal; and scalar forms. Gradients at kinks follow PyTorch: abs'(0) = 0, clamp
// passes the gradient where lo <= x <= hi.
// Threading: flat loops over N·C planes; a broadcast operand's gradient is reduced over C inside
// one image, so images are split between threads, never channels.
#pragma once
#include <algorithm>
#include <cmath>

#include "../core/parallel.hpp"
#include "../core/tape.hpp"

namespace tsfm {
namespace detail {

// Output layout of a binary op: out is (n, c, hw); a_bc / b_bc mark the operand broadcast over c.
struct Broadcast {
  Shape out;
  Index n = 1, c = 1, hw = 1;
  bool a_bc = false, b_bc = false;
};

inline Broadcast broadcast(const char* op, const Shape& a, const Shape& b) {
  Broadcast r;
  if (a == b) {
    r.out = a;
    r.hw = a.numel();
    return r;
  }
  const bool ok = a.rank() == 4 && b.rank() == 4 && a[0] == b[0] && a[2] == b[2] && a[3] == b[3] &&
                  (a[1] == 1 || b[1] == 1);
  check(ok, op, ": shapes ", a.str(), " and ", b.str(),
        " must be equal, or (N, C, H, W) and (N, 1, H, W)");
  r.a_bc = a[1] == 1 && b[1] != 1;
  r.b_bc = b[1] == 1 && a[1] != 1;
  r.out = r.a_bc ? b : a;
  r.n = a[0];
  r.c = r.out[1];
  r.hw = a[2] * a[3];
  return r;
}

// f(i) for i in [0, n), in chunks of 16384 (the unary ops' threading).
template <class F>
void for_chunks(Index n, F&& f) {
  constexpr Index kChunk = 16384;
  const Index chunks = (n + kChunk - 1) / kChunk;
  parallel_for(
      chunks,
      [&](Index k) {
        const Index e = std::min(n, (k + 1) * kChunk);
        for (Index i = k * kChunk; i < e; ++i) f(i);
      },
      n);
}

// f(x, y) -> value; dfdx(x, y, g) and dfdy(x, y, g) -> the gradient contributions for upstream g.
template <class T, class F, class DX, class DY>
Var<T> binary(const char* op, const Var<T>& a, const Var<T>& b, F f, DX dfdx, DY dfdy) {
  const Broadcast bc = broadcast(op, a.shape(), b.shape());
  Tensor<T> out = Tensor<T>::uninitialized(bc.out);  // written in full
  const T* pa = a.value().data();
  const T* pb = b.value().data();
  T* po = out.data();
  parallel_for(
      bc.n * bc.c,
      [&](Index nc) {
        const Index n = nc / bc.c, c = nc % bc.c;
        const T* xa = pa + (bc.a_bc ? n : nc) * bc.hw;
        const T* xb = pb + (bc.b_bc ? n : nc) * bc.hw;
        T* y = po + nc * bc.hw;
        for (Index i = 0; i < bc.hw; ++i) y[i] = f(xa[i], xb[i]);
        (void)c;
      },
      bc.n * bc.c * bc.hw);
  return record<T>(op, std::move(out), {a, b}, [bc, dfdx, dfdy](Node<T>& self) {
    Tensor<T>* dA = input_grad(self, 0);
    Tensor<T>* dB = input_grad(self, 1);
    const T* pa = input_value(self, 0).data();
    const T* pb = input_value(self, 1).data();
    const T* g = self.grad.data();
    parallel_for(
        bc.n,
        [&](Index n) {
          for (Index c = 0; c < bc.c; ++c) {
            const Index nc = n * bc.c + c;
            const Index ia = (bc.a_bc ? n : nc) * bc.hw, ib = (bc.b_bc ? n : nc) * bc.hw;
            const T* gy = g + nc * bc.hw;
            if (dA) {
              T* d = dA->data() + ia;
              for (Index i = 0; i < bc.hw; ++i) d[i] += dfdx(pa[ia + i], pb[ib + i], gy[i]);
            }
            if (dB) {
              T* d = dB->data() + ib;
              for (Index i = 0; i < bc.hw; ++i) d[i] += dfdy(pa[ia + i], pb[ib + i], gy[i]);
            }
          }
        },
        bc.n * bc.c * bc.hw);
  });
}

// f(x) -> y; df(x, y, g) -> dL/dx for upstream g.
template <class T, class F, class DF>
Var<T> unary(const char* op, const Var<T>& x, F f, DF df) {
  Tensor<T> out = Tensor<T>::uninitialized(x.shape());  // written in full
  const T* px = x.value().data();
  T* py = out.data();
  for_chunks(out.numel(), [&](Index i) { py[i] = f(px[i]); });
  return record<T>(op, std::move(out), {x}, [df](Node<T>& self) {
    Tensor<T>* dX = input_grad(self, 0);
    const T* px = input_value(self, 0).data();
    const T* py = self.value.data();
    const T* g = self.grad.data();
    T* d = dX->data();
    for_chunks(self.value.numel(), [&](Index i) { d[i] += df(px[i], py[i], g[i]); });
  });
}

}  // namespace detail

template <class T>
Var<T> add(const Var<T>& a, const Var<T>& b) {
  return detail::binary<T>(
      "add", a, b, [](T x, T y) { return x + y; }, [](T, T, T g) { return g; },
      [](T, T, T g) { return g; });
}
template <class T>
Var<T> sub(const Var<T>& a, const Var<T>& b) {
  return detail::binary<T>(
      "sub", a, b, [](T x, T y) { return x - y; }, [](T, T, T g) { return g; },
      [](T, T, T g) { return -g; });
}
template <class T>
Var<T> mul(const Var<T>& a, const Var<T>& b) {
  return detail::binary<T>(
      "mul", a, b, [](T x, T y) { return x * y; }, [](T, T y, T g) { return g * y; },
      [](T x, T, T g) { return g * x; });
}
// d(x/y)/dx = 1/y, d(x/y)/dy = -x/y².
template <class T>
Var<T> div(const Var<T>& a, const Var<T>& b) {
  return detail::binary<T>(
      "div", a, b, [](T x, T y) { return x / y; }, [](T, T y, T g) { return g / y; },
      [](T x, T y, T g) { return -g * x / (y * y); });
}

template <class T>
Var<T> abs(const Var<T>& x) {
  return detail::unary<T>(
      "abs", x, [](T v) { return std::abs(v); },
      [](T v, T, T g) { return v > 0 ? g : (v < 0 ? -g : T(0)); });
}
template <class T>
Var<T> clamp(const Var<T>& x, T lo, T hi) {
  check(lo <= hi, "clamp: lower bound ", lo, " is above upper bound ", hi);
  return detail::unary<T>(
      "clamp", x, [lo, hi](T v) { return std::min(std::max(v, lo), hi); },
      [lo, hi](T v, T, T g) { return (v >= lo && v <= hi) ? g : T(0); });
}
template <class T>
Var<T> exp(const Var<T>& x) {
  return detail::unary<T>(
      "exp", x, [](T v) { return std::exp(v); }, [](T, T y, T g) { return g * y; });
}
template <class T>
Var<T> square(const Var<T>& x) {
  return detail::unary<T>(
      "square", x, [](T v) { return v * v; }, [](T v, T, T g) { return 2 * v * g; });
}
// d(1/x)/dx = -1/x² = -y².
template <class T>
Var<T> reciprocal(const Var<T>& x) {
  return detail::unary<T>(
      "reciprocal", x, [](T v) { return T(1) / v; }, [](T, T y, T g) { return -g * y * y; });
}

// Scalar forms: x + s, x * s, s - x, s / x.
template <class T>
Var<T> add_scalar(const Var<T>& x, T s) {
  return detail::unary<T>(
      "add_scalar", x, [s](T v) { return v + s; }, [](T, T, T g) { return g; });
}
template <class T>
Var<T> mul_scalar(const Var<T>& x, T s) {
  return detail::unary<T>(
      "mul_scalar", x, [s](T v) { return v * s; }, [s](T, T, T g) { return g * s; });
}
template <class T>
Var<T> rsub_scalar(T s, const Var<T>& x) {
  return detail::unary<T>(
      "rsub_scalar", x, [s](T v) { return s - v; }, [](T, T, T g) { return -g; });
}
template <class T>
Var<T> rdiv_scalar(T s, const Var<T>& x) {
  return detail::unary<T>(
      "rdiv_scalar", x, [s](T v) { return s / v; }, [s](T v, T, T g) { return -g * s / (v * v); });
}

// x times a learned scalar s (a Var of one value), on the elements whose flat index modulo
// `period` is below `count`, the others passed through; period 0 scales them all. Translations
// of (N, 6) pose vectors are period 6, count 3. ds = Σ g·x over the scaled elements, summed in
// order in double (one value: no reduction across threads to make it depend on their count).
template <class T>
Var<T> scale_by(const Var<T>& x, const Var<T>& s, Index period = 0, Index count = 0) {
  check(s.value().numel() == 1, "scale_by: the scale must hold one value, got shape ",
        s.shape().str());
  const Index n = x.value().numel();
  check(period == 0 || (period > 0 && count >= 0 && count <= period && n % period == 0),
        "scale_by: period ", period, " and count ", count, " do not divide ", n, " elements");
  const auto scaled = [period, count](Index i) { return period == 0 || i % period < count; };
  const T k = s.value()[0];
  Tensor<T> out = Tensor<T>::uninitialized(x.shape());  // written in full
  const T* px = x.value().data();
  T* py = out.data();
  for (Index i = 0; i < n; ++i) py[i] = scaled(i) ? px[i] * k : px[i];
  return detail::record<T>("scale_by", std::move(out), {x, s}, [scaled](Node<T>& self) {
    Tensor<T>* dX = detail::input_grad(self, 0);
    Tensor<T>* dS = detail::input_grad(self, 1);
    const T* px = detail::input_value(self, 0).data();
    const T k = detail::input_value(self, 1)[0];
    const T* g = self.grad.data();
    const Index n = self.value.numel();
    double ds = 0;
    for (Index i = 0; i < n; ++i) {
      const bool on = scaled(i);
      if (dX) (*dX)[i] += on ? g[i] * k : g[i];
      if (on) ds += double(g[i]) * double(px[i]);
    }
    if (dS) (*dS)[0] += T(ds);
  });
}

template <class T>
Var<T> operator+(const Var<T>& a, const Var<T>& b) {
  return add(a, b);
}
template <class T>
Var<T> operator-(const Var<T>& a, const Var<T>& b) {
  return sub(a, b);
}
template <class T>
Var<T> operator*(const Var<T>& a, const Var<T>& b) {
  return mul(a, b);
}
template <class T>
Var<T> operator/(const Var<T>& a, const Var<T>& b) {
  return div(a, b);
}
template <class T>
Var<T> operator+(const Var<T>& x, T s) {
  return add_scalar(x, s);
}
template <class T>
Var<T> operator+(T s, const Var<T>& x) {
  return add_scalar(x, s);
}
template <class T>
Var<T> operator-(const Var<T>& x, T s) {
  return add_scalar(x, T(-s));
}
template <class T>
Var<T> operator-(T s, const Var<T>& x) {
  return rsub_scalar(s, x);
}
template <class T>
Var<T> operator*(const Var<T>& x, T s) {
  return mul_scalar(x, s);
}
template <class T>
Var<T> operator*(T s, const Var<T>& x) {
  return mul_scalar(x, s);
}
template <class T>
Var<T> operator/(const Var<T>& x, T s) {
  return mul_scalar(x, T(1) / s);
}
template <class T>
Var<T> operator/(T s, const Var<T>& x) {
  return rdiv_scalar(s, x);
}
template <class T>
Var<T> operator-(const Var<T>& x) {
  return mul_scalar(x, T(-1));
}

}  // namespace tsfm
