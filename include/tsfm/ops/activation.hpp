// Activations: relu, elu (alpha 1 by default), sigmoid. Backward uses the saved output where that
// is cheaper: elu'(x) = y + alpha for x <= 0, sigmoid'(x) = y (1 - y). relu'(0) = 0.
#pragma once
#include <cmath>

#include "detail/expm1.hpp"
#include "elementwise.hpp"

namespace tsfm {

template <class T>
Var<T> relu(const Var<T>& x) {
  return detail::unary<T>(
      "relu", x, [](T v) { return v > 0 ? v : T(0); },
      [](T v, T, T g) { return v > 0 ? g : T(0); });
}

template <class T>
Var<T> elu(const Var<T>& x, T alpha = T(1)) {
  return detail::unary<T>(
      "elu", x, [alpha](T v) { return detail::elu_value(v, alpha); },
      [alpha](T v, T y, T g) { return v > 0 ? g : g * (y + alpha); });
}

template <class T>
Var<T> sigmoid(const Var<T>& x) {
  return detail::unary<T>(
      "sigmoid", x, [](T v) { return T(1) / (T(1) + std::exp(-v)); },
      [](T, T y, T g) { return g * y * (T(1) - y); });
}

}  // namespace tsfm
