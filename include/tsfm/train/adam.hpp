// Adam with L2 weight decay, the update torch.optim.Adam makes (PyTorch 1.13, one tensor at a time):
//   g ← grad + wd·p;  m ← β1·m + (1-β1)·g;  v ← β2·v + (1-β2)·g²;
//   p ← p - (lr / (1 - β1^t)) · m / (sqrt(v) / sqrt(1 - β2^t) + eps)
// Parameters without a gradient this step are left alone (their moments too), as PyTorch does.
// scale_lr(prefix, s) gives the parameters whose names start with prefix a learning rate of s·lr,
// as a PyTorch parameter group with its own lr would.
#pragma once
#include <algorithm>
#include <cmath>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>
#if defined(__AVX__)
#include <immintrin.h>
#endif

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

// The constants of one update: β1, β2, weight decay, eps, 1 / sqrt(1 - β2^t), lr / (1 - β1^t).
template <class T>
struct AdamConsts {
  T b1, b2, wd, eps, inv_bc2, step_size;
};

// One value's update, with the fused multiply-adds that the compiler made of the header's formula
// (g = wd·p + grad; m = m·β1 + (1-β1)·g; v = v·β2 + ((1-β2)·g)·g; p -= (step·m) / (sqrt(v)·c + eps)),
// written out so that the vector loop below does exactly the same operations.
template <class T>
inline void adam_update_one(T& p, T g0, T& m, T& v, const AdamConsts<T>& c) {
  const T g = std::fma(c.wd, p, g0);
  m = std::fma(m, c.b1, (T(1) - c.b1) * g);
  v = std::fma(v, c.b2, ((T(1) - c.b2) * g) * g);
  p -= (c.step_size * m) / std::fma(std::sqrt(v), c.inv_bc2, c.eps);
}

// n values' updates. In float on AVX-512 or AVX2 + FMA, 16 or 8 at a time (a scalar sqrt that may
// set errno keeps the compiler from vectorising the plain loop); square root and division are
// correctly rounded in vectors as in scalars, so every value is adam_update_one's.
template <class T>
void adam_update(T* p, const T* g0, T* m, T* v, Index n, const AdamConsts<T>& c) {
  Index i = 0;
#if defined(__AVX512F__) || (defined(__AVX2__) && defined(__FMA__))
  if constexpr (std::is_same_v<T, float>) {
#if defined(__AVX512F__)
    using Vec = __m512;
    constexpr Index L = 16;
    const auto set = [](float x) { return _mm512_set1_ps(x); };
    const auto load = [](const float* q) { return _mm512_loadu_ps(q); };
    const auto store = [](float* q, Vec x) { _mm512_storeu_ps(q, x); };
    const auto fma = [](Vec a, Vec b, Vec d) { return _mm512_fmadd_ps(a, b, d); };
    const auto mul = [](Vec a, Vec b) { return _mm512_mul_ps(a, b); };
    const auto div = [](Vec a, Vec b) { return _mm512_div_ps(a, b); };
    const auto sub = [](Vec a, Vec b) { return _mm512_sub_ps(a, b); };
    const auto sqrt = [](Vec a) { return _mm512_sqrt_ps(a); };
#else
    using Vec = __m256;
    constexpr Index L = 8;
    const auto set = [](float x) { return _mm256_set1_ps(x); };
    const auto load = [](const float* q) { return _mm256_loadu_ps(q); };
    const auto store = [](float* q, Vec x) { _mm256_storeu_ps(q, x); };
    const auto fma = [](Vec a, Vec b, Vec d) { return _mm256_fmadd_ps(a, b, d); };
    const auto mul = [](Vec a, Vec b) { return _mm256_mul_ps(a, b); };
    const auto div = [](Vec a, Vec b) { return _mm256_div_ps(a, b); };
    const auto sub = [](Vec a, Vec b) { return _mm256_sub_ps(a, b); };
    const auto sqrt = [](Vec a) { return _mm256_sqrt_ps(a); };
#endif
    const Vec wd = set(c.wd), b1 = set(c.b1), b2 = set(c.b2), nb1 = set(1.f - c.b1),
              nb2 = set(1.f - c.b2), inv = set(c.inv_bc2), eps = set(c.eps),
              step = set(c.step_size);
    for (; i + L <= n; i += L) {
      const Vec pv = load(p + i), g = fma(wd, pv, load(g0 + i));
      const Vec mv = fma(load(m + i), b1, mul(nb1, g));
      const Vec vv = fma(load(v + i), b2, mul(mul(nb2, g), g));
      store(m + i, mv);
      store(v + i, vv);
      store(p + i, sub(pv, div(mul(step, mv), fma(sqrt(vv), inv, eps))));
    }
  }
#endif
  for (; i < n; ++i) adam_update_one(p[i], g0[i], m[i], v[i], c);
}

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

  // The update is elementwise, so the parameters are cut into blocks of kBlock values, split
  // evenly between threads whatever the tensors' sizes (a static schedule over blocks: the same
  // numbers whatever the thread count), and each block's loop runs in vectors (adam_update).
  void step() {
    ++step_;
    const double bc1 = 1 - std::pow(opt_.beta1, double(step_));
    const double bc2_sqrt = std::sqrt(1 - std::pow(opt_.beta2, double(step_)));
    const AdamConsts<T> c{T(opt_.beta1), T(opt_.beta2),   T(opt_.weight_decay),
                          T(opt_.eps),   T(1 / bc2_sqrt), T(0)};
    struct Block {
      Slot* slot;
      Index begin, end;
    };
    std::vector<Block> blocks;
    for (Slot& s : slots_) {
      if (s.frozen || !s.param->has_grad()) continue;
      for (Index b = 0; b < s.exp_avg.numel(); b += kBlock)
        blocks.push_back({&s, b, std::min(s.exp_avg.numel(), b + kBlock)});
    }
    Index total = 0;
    for (const Block& b : blocks) total += b.end - b.begin;
    parallel_for(
        Index(blocks.size()),
        [&](Index k) {
          const Block& b = blocks[static_cast<std::size_t>(k)];
          Slot& s = *b.slot;
          AdamConsts<T> cs = c;
          cs.step_size =
              T(opt_.lr * s.lr_scale / bc1);  // lr · 1 is exact: unscaled steps as before
          adam_update(s.param->mutable_value().data() + b.begin, s.param->grad().data() + b.begin,
                      s.exp_avg.data() + b.begin, s.exp_avg_sq.data() + b.begin, b.end - b.begin,
                      cs);
        },
        total * 16);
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

  static constexpr Index kBlock = Index(1) << 14;
  AdamOptions opt_;
  std::vector<Slot> slots_;
  std::int64_t step_ = 0;
};

}  // namespace tsfm
