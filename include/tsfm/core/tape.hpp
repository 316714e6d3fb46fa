// Reverse-mode autodiff. Every op result is a Node that records the nodes it was computed from
// and a backward function; together they form the tape of the computation. backward() orders the
// tape from the outputs (a depth-first post-order) and runs it in reverse, each node adding its
// gradient into its inputs' gradients. As soon as a node has passed its gradient on, its links
// and saved state are dropped, so activations are freed during the backward pass.
//
// Leaves with requires_grad (parameters, inputs under test) keep their gradient, which
// accumulates across backward calls until zero_grad(). Under NoGradGuard, ops record nothing and
// save nothing: results are plain values.
//
// With a profiler attached to the thread (core/profile.hpp), record() charges each op's forward
// and backward() each node's backward to it.
#pragma once
#include <functional>
#include <memory>
#include <unordered_set>
#include <utility>
#include <vector>

#include "parallel.hpp"
#include "profile.hpp"
#include "tensor.hpp"

namespace tsfm {

template <class T>
struct Node {
  Tensor<T> value;
  Tensor<T> grad;  // same shape as value once allocated; empty until a gradient arrives
  bool requires_grad = false;
  const char* op = "leaf";
  std::vector<std::shared_ptr<Node>> inputs;
  // Adds this node's gradient into its inputs' gradients; empty for leaves.
  std::function<void(Node&)> backward;

  // The gradient buffer, zero-filled on first use (by all threads: a serial fill of the large
  // ones cost 2 % of a training step).
  Tensor<T>& grad_buffer() {
    if (grad.shape() != value.shape()) {
      grad = Tensor<T>::uninitialized(value.shape());
      constexpr Index kPiece = Index(1) << 16;
      const Index n = grad.numel(), pieces = (n + kPiece - 1) / kPiece;
      T* g = grad.data();
      parallel_for(
          pieces,
          [&](Index k) { std::fill(g + k * kPiece, g + std::min(n, (k + 1) * kPiece), T(0)); },
          n / 4);
    }
    return grad;
  }
  // The gradient buffer for an op that writes every element of it: on first use it is not
  // filled, and fresh is true (write it); else it holds gradients already (add to them).
  Tensor<T>& grad_buffer_to_write(bool& fresh) {
    fresh = grad.shape() != value.shape();
    if (fresh) grad = Tensor<T>::uninitialized(value.shape());
    return grad;
  }
};

namespace detail {
inline bool& grad_mode() {
  thread_local bool enabled = true;
  return enabled;
}
}  // namespace detail

inline bool grad_enabled() { return detail::grad_mode(); }

// While alive, grad mode is `On`: NoGradGuard records nothing (inference mode); GradModeGuard
// records even inside a no-grad scope (a recomputation during backward).
template <bool On>
class GradModeScope {
 public:
  GradModeScope() : prev_(detail::grad_mode()) { detail::grad_mode() = On; }
  ~GradModeScope() { detail::grad_mode() = prev_; }
  GradModeScope(const GradModeScope&) = delete;
  GradModeScope& operator=(const GradModeScope&) = delete;

 private:
  bool prev_;
};
using NoGradGuard = GradModeScope<false>;
using GradModeGuard = GradModeScope<true>;

template <class T>
class Var {
 public:
  Var() = default;
  explicit Var(Tensor<T> value, bool requires_grad = false) : node_(std::make_shared<Node<T>>()) {
    node_->value = std::move(value);
    node_->requires_grad = requires_grad;
  }
  explicit Var(std::shared_ptr<Node<T>> node) : node_(std::move(node)) {}

  bool defined() const { return node_ != nullptr; }
  const Tensor<T>& value() const { return node_->value; }
  // Mutable access for optimisers and loaders; changing a recorded value invalidates its tape.
  Tensor<T>& mutable_value() { return node_->value; }
  const Shape& shape() const { return node_->value.shape(); }
  bool requires_grad() const { return node_->requires_grad; }
  bool has_grad() const { return node_->grad.shape() == node_->value.shape(); }
  // The accumulated gradient (zeros if none has arrived).
  const Tensor<T>& grad() const { return node_->grad_buffer(); }
  Tensor<T>& mutable_grad() { return node_->grad_buffer(); }
  void zero_grad() { node_->grad = Tensor<T>(); }
  const std::shared_ptr<Node<T>>& node() const { return node_; }
  const char* op() const { return node_->op; }

  // Backward from a one-element result (seed 1).
  void backward() const;

 private:
  std::shared_ptr<Node<T>> node_;
};

// A trainable leaf.
template <class T>
Var<T> parameter(Tensor<T> value) {
  return Var<T>(std::move(value), true);
}

namespace detail {
// The result node of an op. Records `inputs` and `backward` only when grad mode is on and some
// input needs a gradient; otherwise the result is a plain value and `backward` is discarded.
template <class T, class F>
Var<T> record(const char* op, Tensor<T> value, std::vector<Var<T>> inputs, F&& backward) {
  if (profile::Profiler* p = profile::active())
    p->record(op, profile::forward_flops(op, value.shape(),
                                         inputs.size() > 1 ? &inputs[1].shape() : nullptr));
  auto node = std::make_shared<Node<T>>();
  node->value = std::move(value);
  node->op = op;
  bool any = false;
  for (const auto& v : inputs) any = any || v.requires_grad();
  if (grad_enabled() && any) {
    node->requires_grad = true;
    node->inputs.reserve(inputs.size());
    for (auto& v : inputs) node->inputs.push_back(v.node());
    node->backward = std::forward<F>(backward);
  }
  return Var<T>(std::move(node));
}

// Gradient buffer of input i of `n`, or nullptr when that input needs no gradient.
template <class T>
Tensor<T>* input_grad(Node<T>& n, std::size_t i) {
  Node<T>& in = *n.inputs[i];
  return in.requires_grad ? &in.grad_buffer() : nullptr;
}
// The same for an op that writes all of the gradient: fresh says whether to write (=) or add.
template <class T>
Tensor<T>* input_grad_to_write(Node<T>& n, std::size_t i, bool& fresh) {
  Node<T>& in = *n.inputs[i];
  fresh = false;
  return in.requires_grad ? &in.grad_buffer_to_write(fresh) : nullptr;
}
template <class T>
const Tensor<T>& input_value(const Node<T>& n, std::size_t i) {
  return n.inputs[i]->value;
}

// A further output of a multi-output op whose main result is `main`. The node depends on `main`,
// so its backward runs first; it hands its gradient to `slot` for main's backward to read (and
// makes sure that backward runs) instead of adding into main's gradient.
template <class T>
Var<T> side_output(const char* op, Tensor<T> value, const Var<T>& main,
                   std::shared_ptr<Tensor<T>> slot) {
  return record<T>(op, std::move(value), {main}, [slot](Node<T>& self) {
    *slot = std::move(self.grad);
    input_grad(self, 0);
  });
}
}  // namespace detail

// Backward from several outputs at once, each with its upstream gradient `seeds[i]` (same shape
// as the output): the gradient of sum_i <seeds[i], outputs[i]>.
template <class T>
void backward(const std::vector<Var<T>>& outputs, const std::vector<Tensor<T>>& seeds) {
  check(outputs.size() == seeds.size(), "backward: ", outputs.size(), " outputs but ", seeds.size(),
        " seeds");
  for (std::size_t i = 0; i < outputs.size(); ++i)
    check(outputs[i].shape() == seeds[i].shape(), "backward: output ", i, " is ",
          outputs[i].shape().str(), " but its seed is ", seeds[i].shape().str());

  // Post-order DFS over nodes that need gradients; reversed, it runs consumers before producers.
  std::vector<std::shared_ptr<Node<T>>> order;
  std::unordered_set<const Node<T>*> seen;
  std::vector<std::pair<std::shared_ptr<Node<T>>, std::size_t>> stack;
  for (const auto& out : outputs) {
    if (!out.requires_grad() || seen.count(out.node().get())) continue;
    seen.insert(out.node().get());
    stack.emplace_back(out.node(), 0);
    while (!stack.empty()) {
      auto& [node, next] = stack.back();
      if (next < node->inputs.size()) {
        const auto& in = node->inputs[next++];
        if (in->requires_grad && !seen.count(in.get())) {
          seen.insert(in.get());
          stack.emplace_back(in, 0);
        }
      } else {
        order.push_back(node);
        stack.pop_back();
      }
    }
  }
  for (std::size_t i = 0; i < outputs.size(); ++i) {
    if (!outputs[i].requires_grad()) continue;
    outputs[i].node()->grad_buffer().vec() += seeds[i].vec();
  }
  profile::Profiler* const prof = profile::active();
  for (auto it = order.rbegin(); it != order.rend(); ++it) {
    Node<T>& n = **it;
    if (!n.backward) continue;  // a leaf: keep its gradient
    if (n.grad.shape() == n.value.shape()) {
      const profile::Scope timed(prof, n.op, profile::Pass::Backward,
                                 prof ? profile::backward_flops(n) : 0);
      n.backward(n);
    }
    // Done with this node: free its links, saved state and gradient.
    n.backward = nullptr;
    n.inputs.clear();
    n.inputs.shrink_to_fit();
    n.grad = Tensor<T>();
    n.requires_grad = false;
    it->reset();
  }
}

template <class T>
void Var<T>::backward() const {
  check(value().numel() == 1, "backward: needs a one-element result, got ", shape().str());
  tsfm::backward<T>({*this}, {Tensor<T>(shape(), T(1))});
}

}  // namespace tsfm
