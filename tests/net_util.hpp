// Formula weights of the whole-network fixtures (data/fixtures/README in the shared notes): every
// parameter and buffer, in state_dict order, from splitmix64 of (seed << 40 | k << 28 | i).
#pragma once
#include <cmath>
#include <cstdint>
#include <string>
#include <tsfm/nn/module.hpp>
#include <tsfm/ops/conv.hpp>
#include <vector>

namespace tsfm::test {

inline double formula_uniform(std::uint64_t seed, std::uint64_t k, std::uint64_t i) {
  std::uint64_t z = (seed << 40) | (k << 28) | i;
  z += 0x9E3779B97F4A7C15ull;
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
  z ^= z >> 31;
  return double(z >> 11) * 0x1.0p-53 * 2 - 1;
}

inline bool ends_with(const std::string& s, const std::string& suffix) {
  return s.size() >= suffix.size() &&
         s.compare(s.size() - suffix.size(), suffix.size(), suffix) == 0;
}

template <class T, class Net>
void formula_init(Net& net, std::uint64_t seed) {
  std::uint64_t k = 0;
  net.visit("", [&](const std::string& name, nn::StateRef<T> r) {
    Tensor<T>& t = *r.tensor;
    for (Index i = 0; i < t.numel(); ++i) {
      const double u = formula_uniform(seed, k, std::uint64_t(i));
      double v;
      if (ends_with(name, "running_var"))
        v = 1 + 0.25 * (1 + u);
      else if (ends_with(name, "running_mean"))
        v = 0.1 * u;
      else if (t.rank() == 4)
        v = u * std::sqrt(6.0 / double(t.dim(1) * t.dim(2) * t.dim(3)));
      else if (ends_with(name, "weight"))
        v = 1 + 0.1 * u;
      else
        v = 0.1 * u;
      t[i] = T(v);
    }
    ++k;
  });
}

// The weights of `nets` other than `moving`, held fixed while a gradient check perturbs only the
// `moving` leaves: inside the returned FixedConvWeights each conv layer transforms its weights
// once, as in a training step, instead of at every one of the check's forward passes. The numbers
// are the same (conv2d's FixedConvWeights test); a moving weight left in would fail the check.
template <class... Nets>
FixedConvWeights<double> fixed_except(const std::vector<Var<double>*>& moving, Nets&... nets) {
  std::vector<const double*> fixed;
  for (const double* w : nn::parameter_data<double>(nets...)) {
    bool moves = false;
    for (const Var<double>* m : moving) moves = moves || m->value().data() == w;
    if (!moves) fixed.push_back(w);
  }
  return FixedConvWeights<double>(fixed);
}

}  // namespace tsfm::test
