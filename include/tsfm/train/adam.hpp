// Adam with L2 weight decay, the update torch.optim.Adam makes (PyTorch 1.13, one tensor at a time):
//   g ← grad + wd·p;  m ← β1·m + (1-β1)·g;  v ← β2·v + (1-β2)·g²;
//   p ← p - (lr / (1 - β1^t)) · m / (sqrt(v) / sqrt(1 - β2^t) + eps)
// Parameters without a gradient this step are left alone (their moments too), as PyTorch does.
// scale_lr(prefix, s) gives the parameters whose names start with prefix a learning rate of s·lr,
// as a PyTorch parameter group with its own lr would.
#pragma once
#include <cmath>
#include <string>
#include <utility>
#include <vector>

#include "../core/parallel.hpp"
#include "../core/tape.hpp"

namespace tsfm {

struct AdamOptions {
  double lr = 1e-4;
  double beta1 = 0.9;    // train.py --momentum
  double beta2 = 0.999;  // train.py --beta
  double eps = 1e-8;
  double weight_decay = 0;
};

template <class T>
class Adam {
 public:
  struct Slot {
    std::string name;
    Var<T>* param;
    Tensor<T> exp_avg, exp_avg_sq;  // shape of the parameter
    double lr_scale = 1;            // this parameter's lr is lr_scale · lr
    bool frozen = false;            // neither it nor its moments change (requires_grad = False)
  };

  Adam(std::vector<std::pair<std::string, Var<T>*>> params, AdamOptions opt) : opt_(opt) {
    for (auto& [name, p] : params)
      slots_.push_back({name, p, Tensor<T>(p->shape()), Tensor<T>(p->shape())});
  }

  void step() {
    ++step_;
    const double bc1 = 1 - std::pow(opt_.beta1, double(step_));
    const double bc2_sqrt = std::sqrt(1 - std::pow(opt_.beta2, double(step_)));
    const T b1 = T(opt_.beta1), b2 = T(opt_.beta2), wd = T(opt_.weight_decay), eps = T(opt_.eps);
    const T inv_bc2 = T(1 / bc2_sqrt);
    parallel_for(
        Index(slots_.size()),
        [&](Index k) {
          Slot& s = slots_[static_cast<std::size_t>(k)];
          if (s.frozen || !s.param->has_grad()) return;
          const T step_size =
              T(opt_.lr * s.lr_scale / bc1);  // lr · 1 is exact: unscaled steps as before
          T* p = s.param->mutable_value().data();
          const T* g0 = s.param->grad().data();
          T* m = s.exp_avg.data();
          T* v = s.exp_avg_sq.data();
          for (Index i = 0; i < s.exp_avg.numel(); ++i) {
            const T g = g0[i] + wd * p[i];
            m[i] = m[i] * b1 + (T(1) - b1) * g;
            v[i] = v[i] * b2 + (T(1) - b2) * g * g;
            p[i] -= step_size * m[i] / (std::sqrt(v[i]) * inv_bc2 + eps);
          }
        },
        Index(1) << 20);
  }

  void zero_grad() {
    for (Slot& s : slots_) s.param->zero_grad();
  }

  std::int64_t steps() const { return step_; }
  void set_steps(std::int64_t n) { step_ = n; }
  std::vector<Slot>& slots() { return slots_; }
  const std::vector<Slot>& slots() const { return slots_; }
  const AdamOptions& options() const { return opt_; }
  void set_lr(double lr) { opt_.lr = lr; }
  // Freezes (or thaws) the parameters whose names start with prefix; returns how many matched.
  int freeze(const std::string& prefix, bool frozen) {
    return for_prefix(prefix, [&](Slot& s) { s.frozen = frozen; });
  }
  // Scales the lr of the parameters whose names start with prefix; returns how many matched.
  int scale_lr(const std::string& prefix, double scale) {
    check(std::isfinite(scale) && scale > 0, "Adam: an lr scale must be positive, got ", scale);
    return for_prefix(prefix, [&](Slot& s) { s.lr_scale = scale; });
  }

 private:
  template <class F>
  int for_prefix(const std::string& prefix, F&& f) {
    int n = 0;
    for (Slot& s : slots_)
      if (s.name.compare(0, prefix.size(), prefix) == 0) f(s), ++n;
    return n;
  }

  AdamOptions opt_;
  std::vector<Slot> slots_;
  std::int64_t step_ = 0;
};

}  // namespace tsfm
