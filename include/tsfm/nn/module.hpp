// Building blocks of the networks: Conv2d and BatchNorm2d modules that own their parameters, the
// state walk every network provides, and ModeGuard, a scope's train/eval mode. `visit(prefix, f)`
// calls f(name, entry) for each parameter and buffer in PyTorch's state_dict order, with
// PyTorch's names, so weights move between the two.
#pragma once
#include <cmath>
#include <string>
#include <utility>
#include <vector>

#include "../ops/batchnorm.hpp"
#include "../ops/conv.hpp"
#include "../ops/pad.hpp"

namespace tsfm::nn {

// One entry of a network's state: a trainable parameter or a buffer (batch-norm running stats).
template <class T>
struct StateRef {
  Tensor<T>* tensor;  // the value (of the parameter or the buffer)
  Var<T>* param;      // the parameter, or null for a buffer
  bool is_param() const { return param != nullptr; }
};

enum class Init {
  KaimingNormalFanOut,  // encoder convs: N(0, 2 / (Cout·kh·kw))
  TorchDefault,         // PyTorch Conv2d default: U(±1/sqrt(fan_in)) for weight and bias
};

template <class T>
struct Conv2d {
  Var<T> weight;  // (Cout, Cin, k, k)
  Var<T> bias;    // (Cout) or undefined
  Conv2dArgs args;

  Conv2d() = default;
  Conv2d(Index cin, Index cout, Index k, Index stride, Index pad, bool with_bias, Init init,
         Rng& rng)
      : args{stride, pad} {
    Tensor<T> w({cout, cin, k, k});
    if (init == Init::KaimingNormalFanOut) {
      const double sd = std::sqrt(2.0 / double(cout * k * k));
      for (Index i = 0; i < w.numel(); ++i) w[i] = T(sd * rng.normal());
    } else {
      // kaiming_uniform(a = sqrt(5)): bound = sqrt(6 / ((1 + a²) fan_in)) = 1 / sqrt(fan_in)
      const double bound = 1.0 / std::sqrt(double(cin * k * k));
      for (Index i = 0; i < w.numel(); ++i) w[i] = T(rng.uniform(-bound, bound));
    }
    weight = parameter(std::move(w));
    if (with_bias) {
      const double bound = 1.0 / std::sqrt(double(cin * k * k));
      Tensor<T> b({cout});
      for (Index i = 0; i < cout; ++i) b[i] = T(rng.uniform(-bound, bound));
      bias = parameter(std::move(b));
    }
  }
  Var<T> operator()(const Var<T>& x) const { return conv2d(x, weight, bias, args); }

  template <class F>
  void visit(const std::string& p, F&& f) {
    f(p + "weight", StateRef<T>{&weight.mutable_value(), &weight});
    if (bias.defined()) f(p + "bias", StateRef<T>{&bias.mutable_value(), &bias});
  }
};

template <class T>
struct BatchNorm2d {
  static constexpr double kMomentum = 0.1, kEps = 1e-5;  // PyTorch's defaults
  Var<T> weight, bias;                                   // (C): γ = 1, β = 0 at init
  Tensor<T> running_mean, running_var;                   // (C): 0 and 1 at init

  BatchNorm2d() = default;
  explicit BatchNorm2d(Index c)
      : weight(parameter(Tensor<T>({c}, T(1)))),
        bias(parameter(Tensor<T>({c}, T(0)))),
        running_mean({c}, T(0)),
        running_var({c}, T(1)) {}
  Var<T> operator()(const Var<T>& x, Mode mode) {
    return batch_norm2d(x, weight, bias, running_mean, running_var, mode, kMomentum, kEps);
  }

  template <class F>
  void visit(const std::string& p, F&& f) {
    f(p + "weight", StateRef<T>{&weight.mutable_value(), &weight});
    f(p + "bias", StateRef<T>{&bias.mutable_value(), &bias});
    f(p + "running_mean", StateRef<T>{&running_mean, nullptr});
    f(p + "running_var", StateRef<T>{&running_var, nullptr});
  }
};

// Every parameter of a network, in state_dict order.
template <class T, class Net>
std::vector<Var<T>*> parameters(Net& net) {
  std::vector<Var<T>*> ps;
  net.visit("", [&](const std::string&, StateRef<T> r) {
    if (r.is_param()) ps.push_back(r.param);
  });
  return ps;
}

// Where the parameters' values of one or more networks are, for FixedConvWeights while they are
// not changed (a training step before the optimiser's, an evaluation).
template <class T, class... Nets>
std::vector<const T*> parameter_data(Nets&... nets) {
  std::vector<const T*> d;
  (..., [&](auto& net) {
    for (Var<T>* p : parameters<T>(net)) d.push_back(p->value().data());
  }(nets));
  return d;
}

template <class T, class Net>
Index parameter_count(Net& net) {
  Index n = 0;
  for (Var<T>* p : parameters<T>(net)) n += p->value().numel();
  return n;
}

// Puts networks (each with a `mode`) in one mode for a scope and gives each its previous mode back
// when the scope ends, also when an exception leaves it. A null network is skipped.
class ModeGuard {
 public:
  template <class... Nets>
  explicit ModeGuard(Mode m, Nets*... nets) {
    (..., [&](auto* net) {
      if (!net) return;
      saved_.emplace_back(&net->mode, net->mode);
      net->mode = m;
    }(nets));
  }
  ~ModeGuard() {
    for (auto it = saved_.rbegin(); it != saved_.rend(); ++it) *it->first = it->second;
  }
  ModeGuard(const ModeGuard&) = delete;
  ModeGuard& operator=(const ModeGuard&) = delete;

 private:
  std::vector<std::pair<Mode*, Mode>> saved_;  // each net's mode and what it was
};

template <class T, class Net>
void zero_grad(Net& net) {
  for (Var<T>* p : parameters<T>(net)) p->zero_grad();
}

}  // namespace tsfm::nn
