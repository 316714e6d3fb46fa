// Activation recomputation (gradient checkpointing). recompute(op, inputs, f) runs f once without
// recording, so that only f's outputs stay alive after the forward pass; when the gradient of
// those outputs arrives, f runs again with recording on and the gradient goes backward through
// that second run. The activations inside f then live only while f's own backward runs, at the
// price of a second forward of f.
//
// f must be a pure function of its inputs and of leaves it captures (parameters): the second run
// gives the first run's values bit for bit. Batch-norm running statistics are updated by the
// first run only (the second runs under FreezeRunningStats).
#pragma once
#include <memory>
#include <vector>

#include "tape.hpp"

namespace tsfm {

namespace detail {
inline bool& running_stats_frozen() {
  thread_local bool frozen = false;
  return frozen;
}
}  // namespace detail

// True while training-mode batch norm must leave its running statistics as they are.
inline bool running_stats_frozen() { return detail::running_stats_frozen(); }

class FreezeRunningStats {
 public:
  FreezeRunningStats() : prev_(detail::running_stats_frozen()) {
    detail::running_stats_frozen() = true;
  }
  ~FreezeRunningStats() { detail::running_stats_frozen() = prev_; }
  FreezeRunningStats(const FreezeRunningStats&) = delete;
  FreezeRunningStats& operator=(const FreezeRunningStats&) = delete;

 private:
  bool prev_;
};

// f: (const std::vector<Var<T>>&) -> std::vector<Var<T>> with at least one output. Outside grad
// mode this is just f(inputs).
template <class T, class F>
std::vector<Var<T>> recompute(const char* op, const std::vector<Var<T>>& inputs, F f) {
  if (!grad_enabled()) return f(inputs);
  std::vector<Var<T>> first;
  {
    NoGradGuard off;
    first = f(inputs);
  }
  check(!first.empty(), op, ": the recomputed function returned no outputs");
  const std::size_t n = first.size();
  // The other outputs hand their gradients to the main node through these slots.
  std::vector<std::shared_ptr<Tensor<T>>> slots;
  for (std::size_t k = 1; k < n; ++k) slots.push_back(std::make_shared<Tensor<T>>());

  auto main = std::make_shared<Node<T>>();
  main->value = std::move(first[0].node()->value);
  main->op = op;
  main->requires_grad = true;  // the parameters inside f need gradients even when no input does
  for (const Var<T>& v : inputs) main->inputs.push_back(v.node());
  main->backward = [f, slots, n](Node<T>& self) {
    std::vector<Var<T>> leaves;
    for (const auto& in : self.inputs) leaves.emplace_back(in->value, in->requires_grad);
    std::vector<Var<T>> again;
    {
      GradModeGuard on;
      FreezeRunningStats frozen;
      again = f(leaves);
    }
    check(again.size() == n, self.op, ": the recomputation gave ", again.size(),
          " outputs, the first run ", n);
    std::vector<Var<T>> outs;
    std::vector<Tensor<T>> seeds;
    for (std::size_t k = 0; k < n; ++k) {
      Tensor<T>& g = k == 0 ? self.grad : *slots[k - 1];
      if (g.shape() != again[k].shape()) continue;  // no gradient reached this output
      outs.push_back(again[k]);
      seeds.push_back(std::move(g));
    }
    again.clear();
    tsfm::backward<T>(outs, seeds);
    for (std::size_t i = 0; i < leaves.size(); ++i)
      if (Tensor<T>* gi = detail::input_grad(self, i); gi && leaves[i].has_grad())
        gi->vec() += leaves[i].grad().vec();
  };
  std::vector<Var<T>> out{Var<T>(main)};
  for (std::size_t k = 1; k < n; ++k)
    out.push_back(
        detail::side_output<T>(op, std::move(first[k].node()->value), out[0], slots[k - 1]));
  return out;
}

}  // namespace tsfm
