// Batch norm over (N, H, W) per channel (PyTorch BatchNorm2d).
// Training: y = (x - μ) / sqrt(σ² + eps) · γ + β with the batch mean μ and biased variance σ²;
// the running stats move by momentum m: r_μ ← (1 - m) r_μ + m μ, r_σ² ← (1 - m) r_σ² + m σ² M/(M-1)
// (M = N·H·W, the unbiased variance), except under FreezeRunningStats. Eval: the same formula
// with the running stats, which stay.
// Statistics accumulate in double. Threading: over channels, which are independent.
// Synchronised (under a BatchGroupScope with sync_bn, core/group.hpp): the statistics, and in
// backward the sums Σ g, Σ g·x̂ that dx needs, are the group's whole batch's (M its count),
// summed over the group per channel, one sum each; dγ and dβ stay this shard's (the gradients
// are summed over the group afterwards).
#pragma once
#include <cmath>
#include <vector>

#include "../core/group.hpp"
#include "../core/parallel.hpp"
#include "../core/recompute.hpp"
#include "../core/tape.hpp"

namespace tsfm {

enum class Mode { Train, Eval };

template <class T>
struct BatchNormSaved {
  std::vector<T> mean, invstd;  // (C): the statistics the output was normalised with
  Group* group = nullptr;       // synchronised over it (training only)
  double count = 0;             // values a channel's statistics were taken over
};

namespace detail {
// Per-channel sums over (N, H, W) in double, as 8 interleaved partial sums added in a fixed order
// at the end: the loop vectorises (a single running sum would wait on each add), and the result
// is the same for a shape whatever the build's vector width or the thread count.
constexpr int kBnLanes = 8;
struct BnSum {
  double lane[kBnLanes] = {};
  double total() const {
    double t = 0;
    for (double v : lane) t += v;
    return t;
  }
};
// Adds f(i) for i in [0, n) (one image plane of a channel) into the lanes, i into lane i mod 8.
template <class F>
void bn_accumulate(BnSum& s, Index n, F&& f) {
  double a[kBnLanes];  // a local copy: the loop vectorises over it
  for (int l = 0; l < kBnLanes; ++l) a[l] = s.lane[l];
  Index i = 0;
  for (; i + kBnLanes <= n; i += kBnLanes)
#pragma omp simd
    for (int l = 0; l < kBnLanes; ++l) a[l] += f(i + l);
  for (int l = 0; i < n; ++i, ++l) a[l] += f(i);
  for (int l = 0; l < kBnLanes; ++l) s.lane[l] = a[l];
}

// Σ g and Σ g·x̂ over one plane into the lanes, in one pass.
template <class T>
void bn_grad_sums(BnSum& sg, BnSum& sgx, const T* __restrict g, const T* __restrict p, Index n,
                  double mu, double inv) {
  double a[kBnLanes], b[kBnLanes];  // local copies: the loop vectorises over them
  for (int l = 0; l < kBnLanes; ++l) a[l] = sg.lane[l], b[l] = sgx.lane[l];
  Index i = 0;
  for (; i + kBnLanes <= n; i += kBnLanes)
#pragma omp simd
    for (int l = 0; l < kBnLanes; ++l) {
      const double v = g[i + l];
      a[l] += v;
      b[l] += v * ((p[i + l] - mu) * inv);
    }
  for (int l = 0; i < n; ++i, ++l) {
    const double v = g[i];
    a[l] += v;
    b[l] += v * ((p[i] - mu) * inv);
  }
  for (int l = 0; l < kBnLanes; ++l) sg.lane[l] = a[l], sgx.lane[l] = b[l];
}
}  // namespace detail

// x (N, C, H, W); gamma, beta (C); running_mean, running_var (C), updated in training.
// With an epilogue: out = relu(bn(x) [+ identity]) when relu (identity (N, C, H, W) or null),
// in the same pass, the same operations in the same order as bn then the elementwise ops.
template <class T>
void batch_norm_forward(Tensor<T>& out, BatchNormSaved<T>& saved, const Tensor<T>& x,
                        const Tensor<T>& gamma, const Tensor<T>& beta, Tensor<T>& running_mean,
                        Tensor<T>& running_var, Mode mode, double momentum, double eps,
                        const T* identity = nullptr, bool relu = false) {
  const Index N = x.n(), C = x.c(), HW = x.h() * x.w(), M = N * HW;
  saved.mean.assign(static_cast<std::size_t>(C), T(0));
  saved.invstd.assign(static_cast<std::size_t>(C), T(0));
  const bool update = !running_stats_frozen();  // read here: the flag is per thread
  Group* sync = mode == Mode::Train ? detail::batch_groups().batch_norm : nullptr;
  saved.group = sync;
  saved.count = double(M);
  // Σ x and Σ (x - μ)² of channel c over this process's batch.
  const auto channel_sum = [&](Index c) {
    detail::BnSum s;
    for (Index n = 0; n < N; ++n) {
      const T* p = x.data() + (n * C + c) * HW;
      detail::bn_accumulate(s, HW, [p](Index i) { return double(p[i]); });
    }
    return s.total();
  };
  const auto channel_squares = [&](Index c, double mu) {
    detail::BnSum sq;
    for (Index n = 0; n < N; ++n) {
      const T* p = x.data() + (n * C + c) * HW;
      detail::bn_accumulate(sq, HW, [p, mu](Index i) {
        const double d = p[i] - mu;
        return d * d;
      });
    }
    return sq.total();
  };
  // Synchronised: both sums over the group for every channel, before the pass below; else each
  // channel's in that pass.
  std::vector<double> gsum, gsq;
  if (sync) {
    gsum.assign(static_cast<std::size_t>(C + 1), 0.0);
    parallel_for(
        C, [&](Index c) { gsum[static_cast<std::size_t>(c)] = channel_sum(c); }, x.numel());
    gsum[static_cast<std::size_t>(C)] = double(M);
    sync->sum(gsum.data(), C + 1);
    saved.count = gsum[static_cast<std::size_t>(C)];
    gsq.assign(static_cast<std::size_t>(C), 0.0);
    parallel_for(
        C,
        [&](Index c) {
          gsq[static_cast<std::size_t>(c)] =
              channel_squares(c, gsum[static_cast<std::size_t>(c)] / saved.count);
        },
        x.numel());
    sync->sum(gsq.data(), C);
  }
  const double Mg = saved.count;
  parallel_for(
      C,
      [&](Index c) {
        double mu, var;
        if (mode == Mode::Train) {
          mu = sync ? gsum[static_cast<std::size_t>(c)] / Mg : channel_sum(c) / Mg;
          const double ss = sync ? gsq[static_cast<std::size_t>(c)] : channel_squares(c, mu);
          var = ss / Mg;
          if (update) {
            running_mean[c] = T((1 - momentum) * running_mean[c] + momentum * mu);
            running_var[c] = T((1 - momentum) * running_var[c] + momentum * ss / (Mg - 1));
          }
        } else {
          mu = running_mean[c];
          var = running_var[c];
        }
        const double inv = 1 / std::sqrt(var + eps);
        saved.mean[static_cast<std::size_t>(c)] = T(mu);
        saved.invstd[static_cast<std::size_t>(c)] = T(inv);
        const T scale = T(gamma[c] * inv), shift = T(beta[c] - mu * inv * gamma[c]);
        for (Index n = 0; n < N; ++n) {
          const T* __restrict p = x.data() + (n * C + c) * HW;
          T* __restrict q = out.data() + (n * C + c) * HW;
          if (!relu) {
#pragma omp simd
            for (Index i = 0; i < HW; ++i) q[i] = p[i] * scale + shift;
          } else if (identity) {
            const T* __restrict id = identity + (n * C + c) * HW;
#pragma omp simd
            for (Index i = 0; i < HW; ++i) {
              const T y = p[i] * scale + shift, z = y + id[i];
              q[i] = z > 0 ? z : T(0);
            }
          } else {
#pragma omp simd
            for (Index i = 0; i < HW; ++i) {
              const T y = p[i] * scale + shift;
              q[i] = y > 0 ? y : T(0);
            }
          }
        }
      },
      x.numel() * 3);
}

// With x̂ = (x - μ)·invstd and g the upstream gradient, per channel:
//   dβ += Σ g,  dγ += Σ g·x̂;
//   training (μ, σ² depend on x): dx += γ·invstd/M · (M·g - Σ g - x̂·Σ g·x̂);
//   eval: dx += γ·invstd·g.
// With the forward's relu epilogue, z its output (null: none): g is dOut·[z > 0], and the
// identity's gradient dIdentity (or null) gains it too. write_dX, write_dIdentity: those buffers
// hold nothing yet, and are written (=) instead of added to (the tape's first gradient).
template <class T>
void batch_norm_backward(Tensor<T>* dX, Tensor<T>* dGamma, Tensor<T>* dBeta, const Tensor<T>& dOut,
                         const BatchNormSaved<T>& saved, const Tensor<T>& x, const Tensor<T>& gamma,
                         Mode mode, const T* z = nullptr, T* dIdentity = nullptr,
                         bool write_dX = false, bool write_dIdentity = false) {
  const Index N = x.n(), C = x.c(), HW = x.h() * x.w();
  Group* sync = mode == Mode::Train ? saved.group : nullptr;
  const double M = sync ? saved.count : double(N * HW);
  // With the relu mask, g' of channel c's planes, into a buffer of this thread (a channel is at
  // most a few hundred KB: it stays in cache for the passes after it).
  const auto masked = []() -> std::vector<T>& {
    thread_local std::vector<T> m;
    return m;
  };
  const auto mask_channel = [&](Index c) {
    if (!z) return;
    std::vector<T>& buf = masked();
    buf.resize(static_cast<std::size_t>(N * HW));
    for (Index n = 0; n < N; ++n) {
      const T* __restrict g = dOut.data() + (n * C + c) * HW;
      const T* __restrict zz = z + (n * C + c) * HW;
      T* __restrict m = buf.data() + n * HW;
#pragma omp simd
      for (Index i = 0; i < HW; ++i) m[i] = zz[i] > 0 ? g[i] : T(0);
    }
  };
  const auto plane_grad = [&](Index c, Index n) -> const T* {
    return z ? masked().data() + n * HW : dOut.data() + (n * C + c) * HW;
  };
  // Σ g and Σ g·x̂ of channel c (masked first), and dβ, dγ from them.
  const auto channel_sums = [&](Index c, double& sg, double& sgx) {
    mask_channel(c);
    const double mu = saved.mean[static_cast<std::size_t>(c)];
    const double inv = saved.invstd[static_cast<std::size_t>(c)];
    detail::BnSum sg_s, sgx_s;
    for (Index n = 0; n < N; ++n)
      detail::bn_grad_sums(sg_s, sgx_s, plane_grad(c, n), x.data() + (n * C + c) * HW, HW, mu, inv);
    sg = sg_s.total(), sgx = sgx_s.total();
    if (dBeta) (*dBeta)[c] += T(sg);
    if (dGamma) (*dGamma)[c] += T(sgx);
  };
  // Synchronised: the group's Σ g and Σ g·x̂ first (dx needs them), this shard's for dγ, dβ.
  std::vector<double> gsums;
  if (sync) {
    gsums.assign(static_cast<std::size_t>(2 * C), 0.0);
    parallel_for(
        C,
        [&](Index c) {
          channel_sums(c, gsums[static_cast<std::size_t>(2 * c)],
                       gsums[static_cast<std::size_t>(2 * c + 1)]);
        },
        x.numel() * 2);
    sync->sum(gsums.data(), 2 * C);
  }
  parallel_for(
      C,
      [&](Index c) {
        const double inv = saved.invstd[static_cast<std::size_t>(c)];
        const double mu = saved.mean[static_cast<std::size_t>(c)];
        double sg, sgx;
        if (sync) {
          mask_channel(c);
          sg = gsums[static_cast<std::size_t>(2 * c)];
          sgx = gsums[static_cast<std::size_t>(2 * c + 1)];
        } else {
          channel_sums(c, sg, sgx);
        }
        const double k = gamma[c] * inv;
        for (Index n = 0; n < N; ++n) {
          const T* __restrict p = x.data() + (n * C + c) * HW;
          const T* __restrict g = plane_grad(c, n);
          if (dIdentity && z) {
            T* __restrict di = dIdentity + (n * C + c) * HW;
            if (write_dIdentity)
              std::copy(g, g + HW, di);
            else
#pragma omp simd
              for (Index i = 0; i < HW; ++i) di[i] += g[i];
          }
          if (!dX) continue;
          T* __restrict d = dX->data() + (n * C + c) * HW;
          if (mode == Mode::Train) {
            const T a = T(k), b = T(k * sg / M), cc = T(k * inv * sgx / M);
            const T m = T(mu);
            if (write_dX)
#pragma omp simd
              for (Index i = 0; i < HW; ++i) d[i] = a * g[i] - b - (p[i] - m) * cc;
            else
#pragma omp simd
              for (Index i = 0; i < HW; ++i) d[i] += a * g[i] - b - (p[i] - m) * cc;
          } else if (write_dX) {
#pragma omp simd
            for (Index i = 0; i < HW; ++i) d[i] = T(k) * g[i];
          } else {
#pragma omp simd
            for (Index i = 0; i < HW; ++i) d[i] += T(k) * g[i];
          }
        }
      },
      x.numel() * 4);
}

template <class T>
Var<T> batch_norm2d(const Var<T>& x, const Var<T>& gamma, const Var<T>& beta,
                    Tensor<T>& running_mean, Tensor<T>& running_var, Mode mode,
                    double momentum = 0.1, double eps = 1e-5) {
  check_rank4(x.value(), "batch_norm2d", "x");
  const Index C = x.value().c();
  const Shape sc{C};
  check(gamma.shape() == sc && beta.shape() == sc && running_mean.shape() == sc &&
            running_var.shape() == sc,
        "batch_norm2d: input ", x.shape().str(), " has ", C, " channels but gamma is ",
        gamma.shape().str(), ", beta ", beta.shape().str(), ", running_mean ",
        running_mean.shape().str(), ", running_var ", running_var.shape().str());
  check(mode == Mode::Eval || x.value().n() * x.value().h() * x.value().w() > 1,
        "batch_norm2d: training needs more than one value per channel, got input ",
        x.shape().str());
  Tensor<T> out = Tensor<T>::uninitialized(x.shape());  // written in full
  BatchNormSaved<T> saved;
  batch_norm_forward(out, saved, x.value(), gamma.value(), beta.value(), running_mean, running_var,
                     mode, momentum, eps);
  return detail::record<T>(
      "batch_norm2d", std::move(out), {x, gamma, beta},
      [saved = std::move(saved), mode](Node<T>& self) {
        bool fresh;
        Tensor<T>* dX = detail::input_grad_to_write(self, 0, fresh);
        batch_norm_backward(dX, detail::input_grad(self, 1), detail::input_grad(self, 2), self.grad,
                            saved, detail::input_value(self, 0), detail::input_value(self, 1), mode,
                            static_cast<const T*>(nullptr), static_cast<T*>(nullptr), fresh);
      });
}

// ---- explicit instantiations -----------------------------------------------------------------
// The kernels in float and double; the project's own targets (TSFM_COMPILED) take them from
// src/kernels_*.cpp, compiled once (ops/conv.hpp says more).
#define TSFM_BATCHNORM_KERNELS(EXTERN, T)                                                       \
  EXTERN template void batch_norm_forward<T>(Tensor<T>&, BatchNormSaved<T>&, const Tensor<T>&,  \
                                             const Tensor<T>&, const Tensor<T>&, Tensor<T>&,    \
                                             Tensor<T>&, Mode, double, double, const T*, bool); \
  EXTERN template void batch_norm_backward<T>(                                                  \
      Tensor<T>*, Tensor<T>*, Tensor<T>*, const Tensor<T>&, const BatchNormSaved<T>&,           \
      const Tensor<T>&, const Tensor<T>&, Mode, const T*, T*, bool, bool);
#if defined(TSFM_COMPILED) && !defined(TSFM_INSTANTIATE_BATCHNORM)
TSFM_BATCHNORM_KERNELS(extern, float)
TSFM_BATCHNORM_KERNELS(extern, double)
#endif

}  // namespace tsfm
