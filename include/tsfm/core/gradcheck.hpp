// gradcheck: the one gradient check. Runs f on double inputs, reduces its outputs to
// L = Σ_o <w_o, out_o> with random weights w (so upstream gradients are not uniform), and compares
// the tape's dL/dinput with central differences (L(x + h) - L(x - h)) / 2h, element by element:
// |analytic - numeric| <= atol + rtol·|numeric|. Large inputs may be spot-checked on a seeded
// random subset of elements. gradcheck_leaves does the same for leaves a closure reads, such as a
// network's parameters.
#pragma once
#include <cmath>
#include <functional>
#include <sstream>
#include <string>
#include <vector>

#include "tape.hpp"

namespace tsfm {

struct GradcheckOptions {
  double step = 1e-6;
  double atol = 1e-7;
  double rtol = 1e-6;
  std::uint64_t seed = 1;
  Index max_elements = 4096;  // per input; above this a random subset is checked
};

struct GradcheckResult {
  bool ok = true;
  double max_abs_error = 0;
  Index checked = 0;
  std::string report;  // the first failures, with input, element and both values
};

using GradFn = std::function<std::vector<Var<double>>(const std::vector<Var<double>>&)>;

// The check itself, over leaves that f() reads (parameters of a network, say): f is run once with
// the tape for the analytic gradients, then without it for each perturbed element.
inline GradcheckResult gradcheck_leaves(const std::function<std::vector<Var<double>>()>& f,
                                        const std::vector<Var<double>*>& leaves,
                                        GradcheckOptions opt = {}) {
  Rng rng(opt.seed);
  for (Var<double>* v : leaves) v->zero_grad();
  std::vector<Var<double>> outs = f();
  std::vector<Tensor<double>> weights;
  for (const auto& o : outs) weights.push_back(Tensor<double>::normal(o.shape(), rng));
  backward(outs, weights);
  auto loss = [&] {
    NoGradGuard guard;
    std::vector<Var<double>> o = f();
    double l = 0;
    for (std::size_t k = 0; k < o.size(); ++k) l += (o[k].value().vec() * weights[k].vec()).sum();
    return l;
  };
  GradcheckResult r;
  std::ostringstream rep;
  int failures = 0;
  for (std::size_t i = 0; i < leaves.size(); ++i) {
    Tensor<double>& x = leaves[i]->mutable_value();
    const Tensor<double> analytic = leaves[i]->grad();
    const Index n = x.numel();
    std::vector<Index> elems;
    if (n <= opt.max_elements) {
      for (Index e = 0; e < n; ++e) elems.push_back(e);
    } else {
      for (Index e = 0; e < opt.max_elements; ++e)
        elems.push_back(static_cast<Index>(rng.below(static_cast<std::uint64_t>(n))));
    }
    for (Index e : elems) {
      const double x0 = x[e];
      x[e] = x0 + opt.step;
      const double lp = loss();
      x[e] = x0 - opt.step;
      const double lm = loss();
      x[e] = x0;
      const double num = (lp - lm) / (2 * opt.step), ana = analytic[e];
      const double err = std::abs(ana - num);
      r.max_abs_error = std::max(r.max_abs_error, err);
      ++r.checked;
      if (!(err <= opt.atol + opt.rtol * std::abs(num))) {
        r.ok = false;
        if (failures++ < 8)
          rep << "input " << i << " " << x.shape().str() << " element " << e << ": analytic " << ana
              << ", numeric " << num << "\n";
      }
    }
  }
  if (failures > 8) rep << "... " << failures << " failures in all\n";
  r.report = rep.str();
  return r;
}

// inputs: the values; differentiable[i]: whether input i is checked (others are constants).
inline GradcheckResult gradcheck(const GradFn& f, const std::vector<Tensor<double>>& inputs,
                                 const std::vector<bool>& differentiable,
                                 GradcheckOptions opt = {}) {
  check(inputs.size() == differentiable.size(), "gradcheck: ", inputs.size(), " inputs but ",
        differentiable.size(), " flags");
  std::vector<Var<double>> vars;
  std::vector<Var<double>*> leaves;
  for (std::size_t i = 0; i < inputs.size(); ++i)
    vars.emplace_back(inputs[i], bool(differentiable[i]));
  for (std::size_t i = 0; i < inputs.size(); ++i)
    if (differentiable[i]) leaves.push_back(&vars[i]);
  return gradcheck_leaves([&] { return f(vars); }, leaves, opt);
}

}  // namespace tsfm
