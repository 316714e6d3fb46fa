// The pairwise loss of SC-SfMLearner as the paper uses it (reference-notes §4), target t seen
// from reference r:
//   warped, valid, proj_d, comp_d = inverse_warp(ref, D_t, D_r, P_t→r, K)
//   diff   = clamp(|tgt - warped|, 0, 1)                         (N, C, H, W)
//   D_diff = clamp(|comp_d - proj_d| / (comp_d + proj_d), 0, 1)   (N, 1, H, W)
//   M      = valid · [mean_c diff < mean_c |tgt - ref|] · extra   (auto-mask M_ns; no gradient)
//   diff   = (1 - γ)·diff + γ·SSIM(tgt, warped);  diff = diff·(1 - D_diff)  (M_gc, with gradient)
//   L_rec  = masked mean of diff (M over the channels),  L_gc = masked mean of D_diff.
// Each masked mean is 0 with no gradient when M holds at most min_valid_fraction of its
// elements (the reference's "> 10,000 pixels", as a fraction; 10,000 is about 1 % at 256 × 320,
// B = 4, 3 channels). `extra` is an optional further mask, e.g. forward warping's hole mask.
// The two per-pixel chains run as single ops by default (ops/photometric.hpp: the same values and
// gradients bit for bit, without the intermediate maps a composite keeps until backward).
// Through M_gc a pixel's loss α·e·(1 - D_diff) + β·D_diff falls as D_diff rises wherever its
// photometric error e exceeds β/α: the depths are paid to disagree there. detach_weight_mask
// (beyond the paper) keeps M_gc as a weight only, so that D_diff learns from L_gc alone.
#pragma once
#include "../geometry/inverse_warp.hpp"
#include "../ops/elementwise.hpp"
#include "../ops/photometric.hpp"
#include "../ops/reduce.hpp"
#include "../ops/ssim.hpp"

namespace tsfm::loss {

struct PairwiseOptions {
  double ssim_weight = 0.15;         // γ; 0 turns SSIM off
  bool weight_mask = true;           // M_gc: diff · (1 - D_diff)
  bool auto_mask = true;             // M_ns
  double min_valid_fraction = 0.01;  // of the masked elements
  bool detach_weight_mask = false;   // M_gc passes no gradient (beyond the paper)
  // The two chains as single ops (ops/photometric.hpp: the same numbers, a fraction of the
  // memory); false: composed of elementwise ops, the reference they are tested against.
  bool fused = true;
};

template <class T>
struct PairwiseLoss {
  Var<T> photo;           // (1) L_rec
  Var<T> geometry;        // (1) L_gc
  double valid_fraction;  // of the pixels in M
};

namespace detail {
// [mean_c |tgt - warped| < mean_c |tgt - ref|] · valid · extra, from values only.
template <class T>
Tensor<T> loss_mask(const Tensor<T>& tgt, const Tensor<T>& ref, const Tensor<T>& warped,
                    const Tensor<T>& valid, const Tensor<T>* extra, bool auto_mask) {
  const Index N = tgt.n(), C = tgt.c(), HW = tgt.h() * tgt.w();
  Tensor<T> m = valid;
  if (extra) m.vec() = m.vec().cwiseProduct(extra->vec());
  if (!auto_mask) return m;
  // Each pixel on its own: blocks of pixels split between threads.
  constexpr Index kBlock = 4096;
  const Index blocks = (HW + kBlock - 1) / kBlock;
  parallel_for(
      N * blocks,
      [&](Index nb) {
        const Index n = nb / blocks, i0 = nb % blocks * kBlock, i1 = std::min(HW, i0 + kBlock);
        for (Index i = i0; i < i1; ++i) {
          double warp_err = 0, static_err = 0;
          for (Index c = 0; c < C; ++c) {
            const Index k = (n * C + c) * HW + i;
            warp_err += std::min<double>(std::abs(double(tgt[k]) - double(warped[k])), 1.0);
            static_err += std::abs(double(tgt[k]) - double(ref[k]));
          }
          if (!(warp_err < static_err)) m[n * HW + i] = T(0);
        }
      },
      N * HW * C * 8);
  return m;
}
}  // namespace detail

// tgt, ref (N, C, H, W) loss images; tgt_depth, ref_depth (N, 1, H, W); pose (N, 6) or (N, 3, 4)
// t → r; K (N, 3, 3); extra (N, 1, H, W) or null.
template <class T>
PairwiseLoss<T> pairwise_loss(const Var<T>& tgt, const Var<T>& ref, const Var<T>& tgt_depth,
                              const Var<T>& ref_depth, const Var<T>& pose, const Tensor<T>& K,
                              const PairwiseOptions& opt = {}, const Tensor<T>* extra = nullptr) {
  check(opt.ssim_weight >= 0 && opt.ssim_weight <= 1,
        "pairwise_loss: ssim_weight must be in [0, 1], got ", opt.ssim_weight);
  check(opt.min_valid_fraction >= 0 && opt.min_valid_fraction < 1,
        "pairwise_loss: min_valid_fraction must be in [0, 1), got ", opt.min_valid_fraction);
  check(tgt.shape() == ref.shape(), "pairwise_loss: tgt ", tgt.shape().str(), " and ref ",
        ref.shape().str(), " differ");
  if (extra)
    check(extra->shape() == tgt_depth.shape(), "pairwise_loss: extra mask must be ",
          tgt_depth.shape().str(), ", got ", extra->shape().str());
  const WarpResult<T> w = inverse_warp(ref, tgt_depth, ref_depth, pose, K);
  const Tensor<T> m =
      detail::loss_mask(tgt.value(), ref.value(), w.warped.value(), w.valid, extra, opt.auto_mask);
  const double count = m.vec().template cast<double>().sum();
  const double px = double(m.numel());
  const double min_photo = opt.min_valid_fraction * px * double(tgt.shape()[1]);
  const double min_geometry = opt.min_valid_fraction * px;
  if (opt.fused) {
    const Var<T> ddiff = depth_inconsistency(w.computed_depth, w.projected_depth);
    std::optional<Var<T>> weight;
    if (opt.weight_mask) weight = opt.detach_weight_mask ? Var<T>(ddiff.value()) : ddiff;
    return {photometric_mean(tgt, w.warped, weight, m, opt.ssim_weight, min_photo),
            masked_mean(ddiff, m, min_geometry), count / px};
  }
  Var<T> diff = clamp(abs(tgt - w.warped), T(0), T(1));
  const Var<T> ddiff =
      clamp(abs(w.computed_depth - w.projected_depth) / (w.computed_depth + w.projected_depth),
            T(0), T(1));
  if (opt.ssim_weight > 0)
    diff = diff * T(1 - opt.ssim_weight) + ssim_loss(tgt, w.warped) * T(opt.ssim_weight);
  if (opt.weight_mask)
    diff = diff * (T(1) - (opt.detach_weight_mask ? Var<T>(ddiff.value()) : ddiff));
  return {masked_mean(diff, m, min_photo), masked_mean(ddiff, m, min_geometry), count / px};
}

}  // namespace tsfm::loss
