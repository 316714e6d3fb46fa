// Batch norm over (N, H, W) per channel (PyTorch BatchNorm2d).
// Training: y = (x - μ) / sqrt(σ² + eps) · γ + β with the batch mean μ and biased variance σ²;
// the running stats move by momentum m: r_μ ← (1 - m) r_μ + m μ, r_σ² ← (1 - m) r_σ² + m σ² M/(M-1)
// (M = N·H·W, the unbiased variance), except under FreezeRunningStats. Eval: the same formula
// with the running stats, which stay.
// Statistics accumulate in double. Threading: over channels, which are independent.
#pragma once
#include <cmath>
#include <vector>

#include "../core/parallel.hpp"
#include "../core/recompute.hpp"
#include "../core/tape.hpp"

namespace tsfm {

enum class Mode { Train, Eval };

template <class T>
struct BatchNormSaved {
  std::vector<T> mean, invstd;  // (C): the statistics the output was normalised with
};

// x (N, C, H, W); gamma, beta (C); running_mean, running_var (C), updated in training.
template <class T>
void batch_norm_forward(Tensor<T>& out, BatchNormSaved<T>& saved, const Tensor<T>& x,
                        const Tensor<T>& gamma, const Tensor<T>& beta, Tensor<T>& running_mean,
                        Tensor<T>& running_var, Mode mode, double momentum, double eps) {
  const Index N = x.n(), C = x.c(), HW = x.h() * x.w(), M = N * HW;
  saved.mean.assign(static_cast<std::size_t>(C), T(0));
  saved.invstd.assign(static_cast<std::size_t>(C), T(0));
  const bool update = !running_stats_frozen();  // read here: the flag is per thread
  parallel_for(
      C,
      [&](Index c) {
        double mu, var;
        if (mode == Mode::Train) {
          double s = 0;
          for (Index n = 0; n < N; ++n) {
            const T* p = x.data() + (n * C + c) * HW;
            for (Index i = 0; i < HW; ++i) s += p[i];
          }
          mu = s / M;
          double ss = 0;
          for (Index n = 0; n < N; ++n) {
            const T* p = x.data() + (n * C + c) * HW;
            for (Index i = 0; i < HW; ++i) ss += (p[i] - mu) * (p[i] - mu);
          }
          var = ss / M;
          if (update) {
            running_mean[c] = T((1 - momentum) * running_mean[c] + momentum * mu);
            running_var[c] = T((1 - momentum) * running_var[c] + momentum * ss / (M - 1));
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
          const T* p = x.data() + (n * C + c) * HW;
          T* q = out.data() + (n * C + c) * HW;
          for (Index i = 0; i < HW; ++i) q[i] = p[i] * scale + shift;
        }
      },
      x.numel() * 3);
}

// With x̂ = (x - μ)·invstd and g the upstream gradient, per channel:
//   dβ += Σ g,  dγ += Σ g·x̂;
//   training (μ, σ² depend on x): dx += γ·invstd/M · (M·g - Σ g - x̂·Σ g·x̂);
//   eval: dx += γ·invstd·g.
template <class T>
void batch_norm_backward(Tensor<T>* dX, Tensor<T>* dGamma, Tensor<T>* dBeta, const Tensor<T>& dOut,
                         const BatchNormSaved<T>& saved, const Tensor<T>& x, const Tensor<T>& gamma,
                         Mode mode) {
  const Index N = x.n(), C = x.c(), HW = x.h() * x.w(), M = N * HW;
  parallel_for(
      C,
      [&](Index c) {
        const double mu = saved.mean[static_cast<std::size_t>(c)];
        const double inv = saved.invstd[static_cast<std::size_t>(c)];
        double sg = 0, sgx = 0;
        for (Index n = 0; n < N; ++n) {
          const T* p = x.data() + (n * C + c) * HW;
          const T* g = dOut.data() + (n * C + c) * HW;
          for (Index i = 0; i < HW; ++i) {
            sg += g[i];
            sgx += g[i] * ((p[i] - mu) * inv);
          }
        }
        if (dBeta) (*dBeta)[c] += T(sg);
        if (dGamma) (*dGamma)[c] += T(sgx);
        if (!dX) return;
        const double k = gamma[c] * inv;
        for (Index n = 0; n < N; ++n) {
          const T* p = x.data() + (n * C + c) * HW;
          const T* g = dOut.data() + (n * C + c) * HW;
          T* d = dX->data() + (n * C + c) * HW;
          if (mode == Mode::Train) {
            const T a = T(k), b = T(k * sg / M), cc = T(k * inv * sgx / M);
            const T m = T(mu);
            for (Index i = 0; i < HW; ++i) d[i] += a * g[i] - b - (p[i] - m) * cc;
          } else {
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
  return detail::record<T>("batch_norm2d", std::move(out), {x, gamma, beta},
                           [saved = std::move(saved), mode](Node<T>& self) {
                             batch_norm_backward(
                                 detail::input_grad(self, 0), detail::input_grad(self, 1),
                                 detail::input_grad(self, 2), self.grad, saved,
                                 detail::input_value(self, 0), detail::input_value(self, 1), mode);
                           });
}

// ---- explicit instantiations -----------------------------------------------------------------
// The kernels in float and double; the project's own targets (TSFM_COMPILED) take them from
// src/kernels_*.cpp, compiled once (ops/conv.hpp says more).
#define TSFM_BATCHNORM_KERNELS(EXTERN, T)                                                      \
  EXTERN template void batch_norm_forward<T>(Tensor<T>&, BatchNormSaved<T>&, const Tensor<T>&, \
                                             const Tensor<T>&, const Tensor<T>&, Tensor<T>&,   \
                                             Tensor<T>&, Mode, double, double);                \
  EXTERN template void batch_norm_backward<T>(Tensor<T>*, Tensor<T>*, Tensor<T>*,              \
                                              const Tensor<T>&, const BatchNormSaved<T>&,      \
                                              const Tensor<T>&, const Tensor<T>&, Mode);
#if defined(TSFM_COMPILED) && !defined(TSFM_INSTANTIATE_BATCHNORM)
TSFM_BATCHNORM_KERNELS(extern, float)
TSFM_BATCHNORM_KERNELS(extern, double)
#endif

}  // namespace tsfm
