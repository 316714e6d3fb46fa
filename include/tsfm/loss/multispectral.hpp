// The multi-spectral consistency loss (reference-notes §4):
//   L = λT·(α·L_rec^T + β·L_gc^T) + λV·(α·L_rec^V + β·L_gc^V) + s·L_smooth.
// For each reference r and each scale, the pairwise loss (pairwise.hpp) in both directions,
// pairwise(t, r, P_t→r) + pairwise(r, t, P_r→t), with P_r→t a second pose prediction; terms sum
// over references, directions and scales. At scale s the disparity is upsampled (nearest) to the
// image size, as SC-SfMLearner does, so every scale is compared at full resolution.
// The thermal terms warp the thermal loss images (N_CC) with the thermal depths and poses. The
// visible terms warp the RGB images with the thermal depths carried into the visible camera
// (forward_depth_warp: D̃_V) and the conjugated poses P_V = T_{T→V}·P_T·T_{V→T}; where the
// forward warp's valid mask is on (mask_holes), it joins the target's loss mask. Beyond the
// paper, visible_grad keeps the visible terms' gradient from the depths or from the poses.
// Modes: T (thermal terms only; λV ignored), MS (both), RGB (the baseline of Bian et al.: RGB
// input, the RGB images warped with their own depths and poses, λV = 1, K = K_RGB).
// Presets [γT, γV, λT, λV] by scene type (core/scene.hpp): indoor [0.15, 0.85, 0.25, 1.0],
// outdoor [0.85, 0.30, 1.0, 0.1].
#pragma once
#include <string>
#include <vector>

#include "../core/scene.hpp"
#include "../geometry/forward_warp.hpp"
#include "../geometry/pose.hpp"
#include "../ops/elementwise.hpp"
#include "../ops/upsample.hpp"
#include "pairwise.hpp"
#include "smoothness.hpp"

namespace tsfm::loss {

enum class LossMode { T, MS, RGB };

inline const char* mode_name(LossMode m) {
  return m == LossMode::T ? "T" : m == LossMode::MS ? "MS" : "RGB";
}

inline LossMode parse_mode(const std::string& s) {
  if (s == "T") return LossMode::T;
  if (s == "MS") return LossMode::MS;
  if (s == "RGB") return LossMode::RGB;
  throw Error("loss mode must be T, MS or RGB, got '" + s + "'");
}

// Which predictions the visible terms' gradient reaches: depth and poses (the paper's), or one of
// them, the other entering the visible terms as a constant.
enum class VisibleGrad { Both, Depth, Pose };

inline const char* visible_grad_name(VisibleGrad g) {
  return g == VisibleGrad::Both ? "both" : g == VisibleGrad::Depth ? "depth" : "pose";
}

inline VisibleGrad parse_visible_grad(const std::string& s) {
  if (s == "both") return VisibleGrad::Both;
  if (s == "depth") return VisibleGrad::Depth;
  if (s == "pose") return VisibleGrad::Pose;
  throw Error("visible gradient must be both, depth or pose, got '" + s + "'");
}

struct LossConfig {
  LossMode mode = LossMode::MS;
  double alpha = 1, beta = 0.5, smooth = 0;  // L_rec, L_gc and smoothness weights
  // Thermal and visible term weights and SSIM weights: the indoor preset's.
  double lambda_T = scene_defaults(Scene::Indoor).lambda_T;
  double lambda_V = scene_defaults(Scene::Indoor).lambda_V;
  double gamma_T = scene_defaults(Scene::Indoor).gamma_T;
  double gamma_V = scene_defaults(Scene::Indoor).gamma_V;
  bool with_ssim = true;
  bool thr_mask = true, rgb_mask = true;  // M_gc in the thermal and the visible terms
  bool auto_mask = true;                  // M_ns
  bool detach_weight_mask = false;        // M_gc passes no gradient (the paper: it does)
  // The pairwise terms' per-pixel chains as single ops (PairwiseOptions::fused): the same numbers
  // either way, so not among a run's settings; false is the reference, for tests and benchmarks.
  bool fused_pairwise = true;
  int num_scales = 1;  // 1-4
  double min_valid_fraction = 0.01;
  ForwardWarpOptions forward_warp;               // the paper's: all off
  VisibleGrad visible_grad = VisibleGrad::Both;  // what the visible terms teach (the paper: both)
  // Metres a unit of predicted depth and translation stands for (the paper: 1). The thermal terms
  // are blind to scale, the visible ones are not: the extrinsic's baseline is metric. A unit near
  // (scene depth) / (the depth net's initial 0.2) spares the networks a scale they must first reach.
  double depth_unit = 1;
  // MS: the visible terms cannot move the scale that depths and translations share (beyond the
  // paper). They read both times c / m, with m the mean target depth of the batch and c its value
  // held constant: the same numbers, but no gradient along (D, t) -> (kD, kt). The thermal terms
  // are blind to that scale, so it stays where the networks start, and the metric baseline cannot
  // pull it while the poses are still near zero. With a learned unit, the unit takes that pull.
  bool detach_visible_scale = false;
  // MS: the visible terms use the extrinsic's translation, the metric baseline (the paper). Off,
  // they use its rotation alone, as if the two cameras shared a centre: blind to scale like the
  // thermal terms, so no unit is needed, at a parallax error of f·b / Z (b the baseline).
  bool visible_baseline = true;

  // The scene type's [γT, γV, λT, λV] (core/scene.hpp); the RGB baseline's λ are [0, 1].
  static LossConfig preset(Scene scene, LossMode mode) {
    const SceneDefaults d = scene_defaults(scene);
    LossConfig c;
    c.mode = mode;
    c.gamma_T = d.gamma_T, c.gamma_V = d.gamma_V, c.lambda_T = d.lambda_T, c.lambda_V = d.lambda_V;
    if (mode == LossMode::RGB) c.lambda_T = 0, c.lambda_V = 1;
    return c;
  }

  void validate() const {
    check(num_scales >= 1 && num_scales <= 4, "loss: num_scales must be 1 to 4, got ", num_scales);
    for (double v : {alpha, beta, smooth, lambda_T, lambda_V})
      check(std::isfinite(v) && v >= 0, "loss: weights must be finite and non-negative, got ", v);
    check(gamma_T >= 0 && gamma_T <= 1 && gamma_V >= 0 && gamma_V <= 1,
          "loss: SSIM weights must be in [0, 1], got ", gamma_T, " and ", gamma_V);
    check(min_valid_fraction >= 0 && min_valid_fraction < 1,
          "loss: min_valid_fraction must be in [0, 1), got ", min_valid_fraction);
    check(std::isfinite(depth_unit) && depth_unit > 0, "loss: depth_unit must be positive, got ",
          depth_unit);
  }
};

// What the loss reads besides the predictions. View 0 is the target, views 1.. the references.
template <class T>
struct LossInputs {
  std::vector<Tensor<T>> thermal;  // [view] (N, C, H, W) thermal loss images
  std::vector<Tensor<T>> rgb;      // [view] (N, 3, H, W)
  Tensor<T> K_T, K_RGB;            // (N, 3, 3), at the image size
  Tensor<T> T_T2RGB;               // (N, 4, 4)
};

// The networks' outputs for one batch.
template <class T>
struct Predictions {
  std::vector<std::vector<Var<T>>> disp;  // [view][scale] (N, 1, H / 2^s, W / 2^s)
  std::vector<Var<T>> pose, pose_inv;     // [ref view - 1] (N, 6): t → r and r → t
  // Derotated pairs (geometry/derotate.hpp), or empty: [ref view - 1] (N, 3, 3) fixed rotations
  // R with the motion R·pose_vec2mat(pose) (and Rᵀ·pose_vec2mat(pose_inv) the other way).
  std::vector<Tensor<T>> pose_rot, pose_inv_rot;
  // MS with a learned unit: ln of the metres a network unit of depth and translation is, one
  // value; the visible terms read depths and translations times exp(log_unit) (in place of the
  // fixed LossConfig::depth_unit), so they learn the unit instead of pulling the depth's scale.
  // Undefined: depth_unit.
  Var<T> log_unit;
};

template <class T>
struct LossTerms {
  Var<T> total;  // (1)
  double rec_T = 0, gc_T = 0, rec_V = 0, gc_V = 0, smooth = 0;
  double valid_T = 0, valid_V = 0;  // mean valid fraction of the pairwise masks
};

namespace detail {
template <class T>
Var<T> depth_at_full(const Var<T>& disp, int scale) {
  Var<T> d = disp;
  for (int k = 0; k < scale; ++k) d = upsample_nearest2(d);
  return T(1) / d;
}

// Both directions for each reference at one scale: adds L_rec and L_gc sums to rec, gc.
template <class T>
void photo_geometry(Var<T>& rec, Var<T>& gc, double& valid, int& pairs,
                    const std::vector<Var<T>>& imgs, const std::vector<Var<T>>& depth,
                    const std::vector<Var<T>>& poses, const std::vector<Var<T>>& poses_inv,
                    const Tensor<T>& K, const PairwiseOptions& po,
                    const std::vector<const Tensor<T>*>& extra) {
  for (std::size_t r = 1; r < imgs.size(); ++r) {
    const PairwiseLoss<T> a =
        pairwise_loss(imgs[0], imgs[r], depth[0], depth[r], poses[r - 1], K, po, extra[0]);
    const PairwiseLoss<T> b =
        pairwise_loss(imgs[r], imgs[0], depth[r], depth[0], poses_inv[r - 1], K, po, extra[r]);
    const Var<T> p = a.photo + b.photo, g = a.geometry + b.geometry;
    rec = rec.defined() ? rec + p : p;
    gc = gc.defined() ? gc + g : g;
    valid += a.valid_fraction + b.valid_fraction;
    pairs += 2;
  }
}
}  // namespace detail

template <class T>
LossTerms<T> multispectral_loss(const Predictions<T>& pred, const LossInputs<T>& in,
                                const LossConfig& cfg) {
  cfg.validate();
  const std::size_t views = pred.disp.size();
  check(views >= 2 && pred.pose.size() == views - 1 && pred.pose_inv.size() == views - 1,
        "multispectral_loss: need a target and references with a pose each way, got ", views,
        " views and ", pred.pose.size(), " / ", pred.pose_inv.size(), " poses");
  for (const auto& d : pred.disp)
    check(int(d.size()) >= cfg.num_scales, "multispectral_loss: num_scales ", cfg.num_scales,
          " but the disparity net gave ", d.size(), " scales");
  const bool thermal = cfg.mode != LossMode::RGB && cfg.lambda_T > 0;
  const bool visible = cfg.mode == LossMode::RGB || (cfg.mode == LossMode::MS && cfg.lambda_V > 0);
  check(!thermal || in.thermal.size() == views, "multispectral_loss: ", views, " views but ",
        in.thermal.size(), " thermal loss images");
  check(!visible || in.rgb.size() == views, "multispectral_loss: ", views, " views but ",
        in.rgb.size(), " RGB images");

  check((pred.pose_rot.empty() && pred.pose_inv_rot.empty()) ||
            (pred.pose_rot.size() == views - 1 && pred.pose_inv_rot.size() == views - 1),
        "multispectral_loss: derotated poses need a rotation for each pose, got ",
        pred.pose_rot.size(), " / ", pred.pose_inv_rot.size(), " for ", views - 1, " references");
  // The motion of a derotated pair: its residual, then the rotation it was derotated by.
  const auto motion_mat = [](const Var<T>& vec, const std::vector<Tensor<T>>& rot, std::size_t r) {
    return rot.empty() ? pose_vec2mat(vec) : premultiply_rotation(pose_vec2mat(vec), rot[r]);
  };
  const auto motion = [&](const Var<T>& vec, const std::vector<Tensor<T>>& rot, std::size_t r) {
    return rot.empty() ? vec : motion_mat(vec, rot, r);  // the warps take vectors as they are
  };
  std::vector<Var<T>> poses, poses_inv;
  for (std::size_t r = 0; r + 1 < views; ++r) {
    poses.push_back(motion(pred.pose[r], pred.pose_rot, r));
    poses_inv.push_back(motion(pred.pose_inv[r], pred.pose_inv_rot, r));
  }

  std::vector<Var<T>> thr, rgb;
  for (const auto& t : in.thermal) thr.emplace_back(t);
  for (const auto& t : in.rgb) rgb.emplace_back(t);
  const std::vector<const Tensor<T>*> no_extra(views, nullptr);
  PairwiseOptions pt{cfg.with_ssim ? cfg.gamma_T : 0, cfg.thr_mask,           cfg.auto_mask,
                     cfg.min_valid_fraction,          cfg.detach_weight_mask, cfg.fused_pairwise};
  PairwiseOptions pv{cfg.with_ssim ? cfg.gamma_V : 0, cfg.rgb_mask,           cfg.auto_mask,
                     cfg.min_valid_fraction,          cfg.detach_weight_mask, cfg.fused_pairwise};

  Var<T> rec_T, gc_T, rec_V, gc_V;
  double valid_T = 0, valid_V = 0;
  int pairs_T = 0, pairs_V = 0;
  for (int s = 0; s < cfg.num_scales; ++s) {
    std::vector<Var<T>> depth;
    for (std::size_t v = 0; v < views; ++v)
      depth.push_back(detail::depth_at_full(pred.disp[v][s], s));
    if (thermal)
      detail::photo_geometry(rec_T, gc_T, valid_T, pairs_T, thr, depth, poses, poses_inv, in.K_T,
                             pt, no_extra);
    if (visible && cfg.mode == LossMode::RGB)
      detail::photo_geometry(rec_V, gc_V, valid_V, pairs_V, rgb, depth, poses, poses_inv, in.K_RGB,
                             pv, no_extra);
    else if (visible) {
      std::vector<Var<T>> depth_v, pose_v, pose_vi;
      std::vector<Tensor<T>> masks;
      // Depth and translation d units are d·depth_unit metres: the same warp as the baseline in
      // units, b / depth_unit (every projection and D_diff is blind to a common scale). A learned
      // unit scales the depths and translations instead, the baseline in metres.
      const bool learned = pred.log_unit.defined();
      const Var<T> unit = learned ? exp(pred.log_unit) : Var<T>();
      Tensor<T> E = in.T_T2RGB;
      if (!cfg.visible_baseline || (!learned && cfg.depth_unit != 1))
        for (Index n = 0; n < E.numel() / 16; ++n)
          for (int i = 0; i < 3; ++i)
            E[n * 16 + i * 4 + 3] =
                cfg.visible_baseline ? E[n * 16 + i * 4 + 3] / T(cfg.depth_unit) : T(0);
      // With visible_grad Pose (Depth) the depths (poses) enter as constants: the visible terms
      // then teach only the poses (depths), the other learning from the thermal terms alone.
      const auto taught = [](const Var<T>& x, bool grad) { return grad ? x : Var<T>(x.value()); };
      const bool depth_grad = cfg.visible_grad != VisibleGrad::Pose;
      const bool pose_grad = cfg.visible_grad != VisibleGrad::Depth;
      // What multiplies the depths and translations: the learned unit, and c / m (exactly 1 in
      // value) for a detached scale; undefined: nothing.
      Var<T> k = unit;
      if (cfg.detach_visible_scale) {
        const Var<T> m = mean(taught(depth[0], depth_grad));
        const Var<T> c_over_m = rdiv_scalar(m.value()[0], m);
        k = k.defined() ? k * c_over_m : c_over_m;
      }
      for (std::size_t v = 0; v < views; ++v) {
        Var<T> d = taught(depth[v], depth_grad);
        if (k.defined()) d = scale_by(d, k);
        ForwardWarpResult<T> f = forward_depth_warp(d, E, in.K_RGB, in.K_T, cfg.forward_warp);
        depth_v.push_back(f.depth_v);
        masks.push_back(std::move(f.valid));
      }
      // The translations [:, :3] of the (N, 6) pose vectors in metres, the rotations as they are.
      const auto in_metres = [&](const Var<T>& p) {
        return k.defined() ? scale_by(p, k, 6, 3) : p;
      };
      // R·[R₂ | s·t₂] = [R·R₂ | s·R·t₂]: the unit scales the residual's translation as the whole's.
      for (std::size_t r = 0; r + 1 < views; ++r) {
        pose_v.push_back(conjugate_pose(
            motion_mat(in_metres(taught(pred.pose[r], pose_grad)), pred.pose_rot, r), E));
        pose_vi.push_back(conjugate_pose(
            motion_mat(in_metres(taught(pred.pose_inv[r], pose_grad)), pred.pose_inv_rot, r), E));
      }
      std::vector<const Tensor<T>*> extra(views, nullptr);
      if (cfg.forward_warp.mask_holes)
        for (std::size_t v = 0; v < views; ++v) extra[v] = &masks[v];
      detail::photo_geometry(rec_V, gc_V, valid_V, pairs_V, rgb, depth_v, pose_v, pose_vi, in.K_RGB,
                             pv, extra);
    }
  }

  LossTerms<T> out;
  Var<T> total;
  const auto add = [&](const Var<T>& term, double w) {
    if (!term.defined() || w == 0) return;
    const Var<T> t = term * T(w);
    total = total.defined() ? total + t : t;
  };
  const double lT = cfg.mode == LossMode::RGB ? 0 : cfg.lambda_T;
  const double lV = cfg.mode == LossMode::RGB ? 1 : cfg.mode == LossMode::MS ? cfg.lambda_V : 0;
  add(rec_T, lT * cfg.alpha);
  add(gc_T, lT * cfg.beta);
  add(rec_V, lV * cfg.alpha);
  add(gc_V, lV * cfg.beta);
  if (cfg.smooth > 0) {
    const std::vector<Tensor<T>>& edges = cfg.mode == LossMode::RGB ? in.rgb : in.thermal;
    for (std::size_t v = 0; v < views; ++v) {
      const Var<T> sm = smoothness_loss(pred.disp[v][0], edges[v]);
      out.smooth += double(sm.value()[0]);
      add(sm, cfg.smooth);
    }
  }
  check(total.defined(), "multispectral_loss: every term has weight 0 (mode ", mode_name(cfg.mode),
        ")");
  const auto val = [](const Var<T>& v) { return v.defined() ? double(v.value()[0]) : 0.0; };
  out.total = total;
  out.rec_T = val(rec_T), out.gc_T = val(gc_T), out.rec_V = val(rec_V), out.gc_V = val(gc_V);
  out.valid_T = pairs_T ? valid_T / pairs_T : 0;
  out.valid_V = pairs_V ? valid_V / pairs_V : 0;
  return out;
}

// ---- explicit instantiations -----------------------------------------------------------------
// The loss in float and double; the project's own targets (TSFM_COMPILED) take it from
// src/kernels_loss.cpp, compiled once (ops/conv.hpp says more).
#define TSFM_LOSS_KERNELS(EXTERN, T)                                                              \
  EXTERN template LossTerms<T> multispectral_loss<T>(const Predictions<T>&, const LossInputs<T>&, \
                                                     const LossConfig&);
#if defined(TSFM_COMPILED) && !defined(TSFM_INSTANTIATE_LOSS)
TSFM_LOSS_KERNELS(extern, float)
TSFM_LOSS_KERNELS(extern, double)
#endif

}  // namespace tsfm::loss
