// The pairwise loss's two per-pixel chains (loss/pairwise.hpp), each as one node, for memory. As a
// composite of elementwise ops every intermediate map stays alive until backward, since each
// node keeps its inputs: about 8 maps of the image's size for each target–reference pair, the
// largest part of the loss's memory in a training step. These ops compute the same values with
// the same operations in the same order, and keep only their inputs (and what is noted below):
//   depth_inconsistency(c, p) = clamp(|c - p| / (c + p), 0, 1)
//   photometric_mean(t, w, dd, m, γ, min) = masked_mean(e·(1 - dd), m, min),
//     e = (1 - γ)·clamp(|t - w|, 0, 1) + γ·ssim_loss(t, w)   (e = clamp(|t - w|, 0, 1) at γ = 0)
// with dd (N, 1, H, W) broadcast over the channels of t, w (N, C, H, W), or no dd at all (no
// weight mask). photometric_mean keeps e (N, C, H, W) where dd needs a gradient (de·(1-dd)/d dd
// = -e), and a copy of the mask, as masked_mean does.
// Values and gradients equal the composite's bit for bit (tests compare them with ==): each
// element's gradient is the product of the same factors in the same order, and wherever a
// gradient gains two contributions they are added once each, which commutes.
// Threading: elementwise passes over N·C planes (the weight mask's gradient over N, summing the
// channels in order); the masked sums serial in double, as masked_mean's.
#pragma once
#include <algorithm>
#include <cmath>
#include <optional>

#include "../core/parallel.hpp"
#include "../core/tape.hpp"
#include "elementwise.hpp"
#include "reduce.hpp"
#include "ssim.hpp"

namespace tsfm {

namespace detail {
template <class T>
T clamp01(T v) {
  return std::min(std::max(v, T(0)), T(1));
}
// abs's and clamp's derivatives at their inputs, as ops/elementwise.hpp writes them.
template <class T>
T abs_grad(T v, T g) {
  return v > 0 ? g : (v < 0 ? -g : T(0));
}
template <class T>
T clamp01_grad(T v, T g) {
  return (v >= 0 && v <= 1) ? g : T(0);
}
}  // namespace detail

// c, p (N, 1, H, W) (or any one shape) -> clamp(|c - p| / (c + p), 0, 1), the same shape.
// With d = c - p, a = |d|, s = c + p, q = a / s and g the upstream gradient:
//   g_q = g·[0 <= q <= 1];  g_a = g_q / s,  g_s = -g_q·a / s²;  g_d = g_a·sign(d);
//   dc += g_d + g_s,  dp += -g_d + g_s.
template <class T>
Var<T> depth_inconsistency(const Var<T>& c, const Var<T>& p) {
  check(c.shape() == p.shape(), "depth_inconsistency: computed depth ", c.shape().str(),
        " and projected depth ", p.shape().str(), " differ");
  Tensor<T> out = Tensor<T>::uninitialized(c.shape());  // written in full
  const T* pc = c.value().data();
  const T* pp = p.value().data();
  T* po = out.data();
  const Index n = out.numel();
  detail::for_chunks(
      n, [&](Index i) { po[i] = detail::clamp01(std::abs(pc[i] - pp[i]) / (pc[i] + pp[i])); });
  return detail::record<T>("depth_inconsistency", std::move(out), {c, p}, [](Node<T>& self) {
    Tensor<T>* dC = detail::input_grad(self, 0);
    Tensor<T>* dP = detail::input_grad(self, 1);
    const T* pc = detail::input_value(self, 0).data();
    const T* pp = detail::input_value(self, 1).data();
    const T* g = self.grad.data();
    T* dc = dC ? dC->data() : nullptr;
    T* dp = dP ? dP->data() : nullptr;
    detail::for_chunks(self.value.numel(), [&](Index i) {
      const T d = pc[i] - pp[i], a = std::abs(d), s = pc[i] + pp[i], q = a / s;
      const T gq = detail::clamp01_grad(q, g[i]);
      const T ga = gq / s, gs = -gq * a / (s * s);
      const T gd = detail::abs_grad(d, ga);
      if (dc) dc[i] += gd, dc[i] += gs;
      if (dp) dp[i] += -gd, dp[i] += gs;
    });
  });
}

// t, w (N, C, H, W) the target and the warped reference; dd (N, 1, H, W) or null (no weight
// mask); mask (N, 1, H, W), no gradient; ssim_weight γ in [0, 1]; min_count as masked_mean's.
// Returns shape (1). With e' = e·(1 - dd), G the upstream gradient and g = G / Σm:
//   g_e' = g·m;  g_e = g_e'·(1 - dd),  d dd += -Σ_c g_e'·e;
//   g_l1 = g_e·(1 - γ) through clamp and abs to dt += g_d, dw += -g_d;  g_ssim = g_e·γ through
//   ssim_loss's backward into dt, dw.
template <class T>
Var<T> photometric_mean(const Var<T>& t, const Var<T>& w, const std::optional<Var<T>>& dd,
                        const Tensor<T>& mask, double ssim_weight, double min_count = 0) {
  check(t.shape() == w.shape(), "photometric_mean: target ", t.shape().str(), " and warped ",
        w.shape().str(), " differ");
  check_rank4(t.value(), "photometric_mean", "target");
  check(ssim_weight >= 0 && ssim_weight <= 1,
        "photometric_mean: ssim_weight must be in [0, 1], got ", ssim_weight);
  const Shape one{t.shape()[0], 1, t.shape()[2], t.shape()[3]};
  if (dd)
    check(dd->shape() == one, "photometric_mean: the weight mask must be ", one.str(), ", got ",
          dd->shape().str());
  const detail::Broadcast bc = detail::broadcast("photometric_mean", t.shape(), mask.shape());
  check(bc.out == t.shape(), "photometric_mean: mask ", mask.shape().str(), " must broadcast to ",
        t.shape().str());
  const bool ssim = ssim_weight > 0;
  const T a1 = T(1 - ssim_weight), a2 = T(ssim_weight);
  Tensor<T> s;  // the SSIM map (N, C, H, W)
  if (ssim) {
    detail::check_ssim<T>(t.shape(), w.shape());
    s = Tensor<T>::uninitialized(t.shape());
    detail::ssim_forward(s, t.value(), w.value());
  }
  // e, then e' = e·(1 - dd) into `weighted` for the sums.
  const Index NC = bc.n * bc.c, HW = bc.hw;
  Tensor<T> e = Tensor<T>::uninitialized(t.shape()), weighted;
  const T* pt = t.value().data();
  const T* pw = w.value().data();
  const T* pd = dd ? dd->value().data() : nullptr;
  const T* ps = ssim ? s.data() : nullptr;
  T* pe = e.data();
  if (pd) weighted = Tensor<T>::uninitialized(t.shape());
  T* pv = pd ? weighted.data() : nullptr;
  // Products and sums in separate passes, as the composite's ops make them: a product that
  // fed an add in one expression could be contracted into a fused multiply-add, rounded once.
  parallel_for(
      NC,
      [&](Index nc) {
        for (Index i = nc * HW; i < (nc + 1) * HW; ++i) {
          const T l1 = detail::clamp01(std::abs(pt[i] - pw[i]));
          pe[i] = ssim ? l1 * a1 : l1;
        }
        if (!ssim) return;
        T* q = s.data() + nc * HW;
        for (Index i = 0; i < HW; ++i) q[i] = q[i] * a2;
      },
      NC * HW);
  parallel_for(
      NC,
      [&](Index nc) {
        const Index n = nc / bc.c;
        for (Index i = 0; i < HW; ++i) {
          const Index k = nc * HW + i;
          if (ssim) pe[k] = pe[k] + ps[k];
          if (pv) pv[k] = pe[k] * (T(1) - pd[n * HW + i]);
        }
      },
      NC * HW);
  s = Tensor<T>();
  const detail::MaskedSums ms =
      detail::masked_sums(pd ? weighted.data() : e.data(), mask.data(), bc, min_count);
  weighted = Tensor<T>();
  const bool keep_e = dd && dd->requires_grad();
  if (!keep_e) e = Tensor<T>();
  std::vector<Var<T>> inputs{t, w};
  if (dd) inputs.push_back(*dd);
  return detail::record<T>(
      "photometric_mean", Tensor<T>(Shape{1}, ms.on ? T(ms.num / ms.den) : T(0)), std::move(inputs),
      [bc, m = mask, e = std::move(e), on = ms.on, den = ms.den, ssim, a1, a2](Node<T>& self) {
        if (!on) return;
        Tensor<T>* dT = detail::input_grad(self, 0);
        Tensor<T>* dW = detail::input_grad(self, 1);
        Tensor<T>* dD = self.inputs.size() > 2 ? detail::input_grad(self, 2) : nullptr;
        const Tensor<T>& tv = detail::input_value(self, 0);
        const Tensor<T>& wv = detail::input_value(self, 1);
        const T* pt = tv.data();
        const T* pw = wv.data();
        const T* pd = self.inputs.size() > 2 ? detail::input_value(self, 2).data() : nullptr;
        const T* pe = e.numel() ? e.data() : nullptr;
        const T* pm = m.data();
        const T g = T(self.grad[0] / den);
        const Index C = bc.c, HW = bc.hw, NC = bc.n * C;
        // Pass 1: g_e' = g·m, g_e = g_e'·(1 - dd), and their shares g_e·(1 - γ), g_e·γ, each
        // product stored (rounded) before any sum reads it, as the composite's ops store them.
        // g_e' is kept only for dd's gradient.
        Tensor<T> gw, gl = Tensor<T>::uninitialized(tv.shape());
        if (dD) gw = Tensor<T>::uninitialized(tv.shape());
        Tensor<T> gs;  // upstream of ssim_loss (N, C, H, W)
        if (ssim) gs = Tensor<T>::uninitialized(tv.shape());
        T* pgw = dD ? gw.data() : nullptr;
        T* pgl = gl.data();
        T* pgs = ssim ? gs.data() : nullptr;
        parallel_for(
            NC,
            [&](Index nc) {
              const Index n = nc / C, im = (bc.b_bc ? n : nc) * HW;
              for (Index i = 0; i < HW; ++i) {
                const Index k = nc * HW + i;
                const T ge = g * pm[im + i];
                if (pgw) pgw[k] = ge;
                pgl[k] = pd ? ge * (T(1) - pd[n * HW + i]) : ge;
              }
              if (!ssim) return;
              for (Index i = nc * HW; i < (nc + 1) * HW; ++i) {
                pgs[i] = pgl[i] * a2;
                pgl[i] = pgl[i] * a1;
              }
            },
            NC * HW);
        // SSIM's share first, then the L1's, the order in which the composite's backward adds them.
        if (ssim && (dT || dW)) detail::ssim_backward(dT, dW, gs, tv, wv);
        gs = Tensor<T>();
        T* dt = dT ? dT->data() : nullptr;
        T* dw = dW ? dW->data() : nullptr;
        if (dt || dw)
          parallel_for(
              NC,
              [&](Index nc) {
                for (Index k = nc * HW; k < (nc + 1) * HW; ++k) {
                  const T d = pt[k] - pw[k];
                  const T gd = detail::abs_grad(d, detail::clamp01_grad(std::abs(d), pgl[k]));
                  if (dt) dt[k] += gd;
                  if (dw) dw[k] += -gd;
                }
              },
              NC * HW);
        if (!dD) return;
        // d dd += -Σ_c g_e'·e, summed over the channels in order as the broadcast mul's backward.
        T* dd = dD->data();
        parallel_for(
            bc.n,
            [&](Index n) {
              std::vector<T> acc(static_cast<std::size_t>(HW), T(0));
              for (Index c = 0; c < C; ++c) {
                const T* a = pgw + (n * C + c) * HW;
                const T* b = pe + (n * C + c) * HW;
                for (Index i = 0; i < HW; ++i) acc[static_cast<std::size_t>(i)] += a[i] * b[i];
              }
              for (Index i = 0; i < HW; ++i) dd[n * HW + i] += -acc[static_cast<std::size_t>(i)];
            },
            NC * HW);
      });
}

}  // namespace tsfm
