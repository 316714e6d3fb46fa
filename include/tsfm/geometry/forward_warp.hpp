// Forward depth warping, thermal → visible (reference-notes §3): the thermal camera's depth
// carried into the visible camera, as torch_ref.forward_warp_depth with pixel-exact sampling.
// For image n, with p = (j, i) and [R | t] the top rows of T_{T→V}:
//   1. rigid flow  F(p) = π(D_T(p)·A·[j, i, 1]ᵀ + b) - p,  A = K_V·R·K_T⁻¹, b = K_V·t,
//      π(q) = q_xy / max(q_z, 1e-3);
//   2. flow reversal of F along itself (flow_reversal.hpp): splat(n), weight(n);
//   3. pseudo backward flow F̃(n) = -splat(n) / max(weight(n), 1e-12) where weight(n) > 0, else 0;
//   4. D̃_V(n) = D_T sampled at n + F̃(n) (ops/sampler.hpp: bilinear, zeros padding, integer
//      coordinates at pixel centres).
// Everything is differentiable w.r.t. D_T, through the splat weights too. T_{T→V}, K_V, K_T get
// no gradient. K_V and K_T must be pinhole matrices (last row [0 0 1]), so q_z is the point's Z
// in the visible camera. A non-finite depth gives a non-finite flow, so that source lands
// nowhere (flow_reversal.hpp); samples that read the pixel itself still see its value.
//
// Options beyond the paper (ForwardWarpOptions, all off by default):
//  - mask_holes: `valid` is the hole mask (1 where some source landed, weight > 0) instead of
//    all ones; the loss multiplies it into its valid mask, so holes count as invalid.
//  - carried = CarriedDepth::Visible: sample Z_V(p) = max(q_z, 1e-3), the depth of the point in
//    the visible camera, instead of the thermal Z.
//  - depth_order: splat weights scaled by exp(-(ln Z_V(p) - ln z_near(n)) / σ), so the nearest
//    surface wins where several land on one pixel (softmax splatting with importance -ln Z / σ).
//    z_near(n) is the smallest Z_V among the sources hitting n, a constant: F̃ is the ratio of two
//    sums scaled alike, so it does not depend on z_near, which only keeps the winner's factor at 1
//    (nothing underflows, however far the background). Log depth makes it scale-invariant, as
//    monocular depth is. σ = 0.02 (default): a surface 10 % nearer takes > 99 % of the weight,
//    while neighbouring points of one surface (≲ 1 % apart) still average.
//  - detach_flow: the rigid flow (and the ordering depth) enter the splat as constants, so D_T
//    gets gradient only through the values sampled (the reference script's ablation).
//
// Implementations (ForwardWarpImpl): Fast — the fast splat, normalisation and the fast sampler;
// Naive — the naive splat and sampler, for tests. The rigid flow is one plain loop either way.
// Threading: the flow and normalisation loops run over N·H rows; splat and sampler as their
// headers say. Deterministic for a thread count.
#pragma once
#include <Eigen/Core>
#include <Eigen/LU>
#include <algorithm>
#include <cmath>
#include <memory>
#include <vector>

#include "../core/parallel.hpp"
#include "../core/tape.hpp"
#include "../ops/sampler.hpp"
#include "flow_reversal.hpp"
#include "pose.hpp"

namespace tsfm {

enum class CarriedDepth { Thermal, Visible };
enum class ForwardWarpImpl { Fast, Naive };

struct ForwardWarpOptions {
  bool mask_holes = false;                       // valid = hole mask (else all ones)
  CarriedDepth carried = CarriedDepth::Thermal;  // which Z D̃_V holds
  bool depth_order = false;                      // nearest surface wins in the splat
  double depth_order_sigma = 0.02;               // σ of the log-depth ordering
  bool detach_flow =
      false;  // no gradient through the reversed flow (only through the sampled depth)
};

template <class T>
struct ForwardWarpResult {
  Var<T> depth_v;       // (N, 1, H, W), D̃_V
  Tensor<T> hole_mask;  // (N, 1, H, W), 1 where weight > 0 (some source landed), else 0
  Tensor<T> valid;      // (N, 1, H, W), hole_mask with mask_holes, else all ones
};

namespace detail {

constexpr double kForwardWarpMinDepth = 1e-3;  // the clamp of q_z
constexpr double kForwardWarpMinWeight = 1e-12;

// Per image: q = D·A·[j, i, 1]ᵀ + b.
template <class T>
struct RigidCoeffs {
  T a[9], b[3];
};

template <class T>
std::vector<RigidCoeffs<T>> rigid_coeffs(const Tensor<T>& T_t2v, const Tensor<T>& K_v,
                                         const Tensor<T>& K_t) {
  using M3 = Eigen::Matrix<double, 3, 3, Eigen::RowMajor>;
  std::vector<RigidCoeffs<T>> co(static_cast<std::size_t>(K_t.dim(0)));
  for (Index n = 0; n < K_t.dim(0); ++n) {
    const M3 Kv = Eigen::Map<const Eigen::Matrix<T, 3, 3, Eigen::RowMajor>>(K_v.data() + n * 9)
                      .template cast<double>();
    const M3 Kt = Eigen::Map<const Eigen::Matrix<T, 3, 3, Eigen::RowMajor>>(K_t.data() + n * 9)
                      .template cast<double>();
    const Mat4<double> Tn = se3_at(T_t2v, n).template cast<double>();
    const M3 A = Kv * Tn.topLeftCorner<3, 3>() * Kt.inverse();
    const Eigen::Vector3d b = Kv * Tn.topRightCorner<3, 1>();
    RigidCoeffs<T>& c = co[static_cast<std::size_t>(n)];
    for (int r = 0; r < 3; ++r) {
      for (int k = 0; k < 3; ++k) c.a[r * 3 + k] = T(A(r, k));
      c.b[r] = T(b(r));
    }
  }
  return co;
}

// One source pixel in the visible camera: r = A·[j, i, 1]ᵀ, q = D·r + b, cz = max(q_z, 1e-3).
template <class T>
struct RigidPoint {
  T rx, ry, rz, qx, qy, qz, cz;
};
template <class T>
inline RigidPoint<T> rigid_point(const RigidCoeffs<T>& c, T j, T i, T d) {
  RigidPoint<T> p;
  p.rx = c.a[0] * j + c.a[1] * i + c.a[2];
  p.ry = c.a[3] * j + c.a[4] * i + c.a[5];
  p.rz = c.a[6] * j + c.a[7] * i + c.a[8];
  p.qx = d * p.rx + c.b[0];
  p.qy = d * p.ry + c.b[1];
  p.qz = d * p.rz + c.b[2];
  p.cz = std::max(p.qz, T(kForwardWarpMinDepth));  // NaN stays NaN, as torch.clamp
  return p;
}

enum class RigidOutput { Flow, Depth };

// depth (N, 1, H, W) -> flow (N, 2, H, W): (q_x/cz - j, q_y/cz - i); or depth: cz (N, 1, H, W)
template <class T>
void rigid_forward(Tensor<T>& out, const Tensor<T>& depth, const std::vector<RigidCoeffs<T>>& co,
                   RigidOutput what) {
  const Index H = depth.h(), W = depth.w(), HW = H * W;
  parallel_for(
      depth.n() * H,
      [&](Index row) {
        const Index n = row / H, i = row % H;
        const RigidCoeffs<T>& c = co[static_cast<std::size_t>(n)];
        const T* d = depth.data() + n * HW + i * W;
        if (what == RigidOutput::Depth) {
          T* z = out.data() + n * HW + i * W;
          for (Index j = 0; j < W; ++j) z[j] = rigid_point(c, T(j), T(i), d[j]).cz;
          return;
        }
        T* fx = out.data() + n * 2 * HW + i * W;
        T* fy = fx + HW;
        for (Index j = 0; j < W; ++j) {
          const RigidPoint<T> p = rigid_point(c, T(j), T(i), d[j]);
          fx[j] = p.qx / p.cz - T(j);
          fy[j] = p.qy / p.cz - T(i);
        }
      },
      depth.numel() * 30);
}

// Flow: dq_xy = dF/cz, dcz = -(dF_x·q_x + dF_y·q_y)/cz²; depth: dcz = dOut.
// Then dq_z = dcz where q_z ≥ 1e-3 (the clamp), and with q = D·r + b: dD += <dq, r>.
template <class T>
void rigid_backward(Tensor<T>& dDepth, const Tensor<T>& dOut, const Tensor<T>& depth,
                    const std::vector<RigidCoeffs<T>>& co, RigidOutput what) {
  const Index H = depth.h(), W = depth.w(), HW = H * W;
  parallel_for(
      depth.n() * H,
      [&](Index row) {
        const Index n = row / H, i = row % H;
        const RigidCoeffs<T>& c = co[static_cast<std::size_t>(n)];
        const T* d = depth.data() + n * HW + i * W;
        T* dd = dDepth.data() + n * HW + i * W;
        const bool flow = what == RigidOutput::Flow;
        const T* gx = dOut.data() + (flow ? n * 2 * HW : n * HW) + i * W;
        const T* gy = gx + HW;
        for (Index j = 0; j < W; ++j) {
          const RigidPoint<T> p = rigid_point(c, T(j), T(i), d[j]);
          T dqx = 0, dqy = 0, dcz = gx[j];
          if (flow) {
            dqx = gx[j] / p.cz;
            dqy = gy[j] / p.cz;
            dcz = -(dqx * p.qx + dqy * p.qy) / p.cz;
          }
          const T dqz = p.qz >= T(kForwardWarpMinDepth) ? dcz : T(0);
          dd[j] += dqx * p.rx + dqy * p.ry + dqz * p.rz;
        }
      },
      depth.numel() * 30);
}

template <class T>
Var<T> rigid_project(const Var<T>& depth, const std::vector<RigidCoeffs<T>>& co, RigidOutput what) {
  const Shape& s = depth.shape();
  Tensor<T> out(Shape{s[0], what == RigidOutput::Flow ? Index(2) : Index(1), s[2], s[3]});
  rigid_forward(out, depth.value(), co, what);
  const char* op = what == RigidOutput::Flow ? "forward_depth_warp.rigid_flow"
                                             : "forward_depth_warp.visible_depth";
  return record<T>(op, std::move(out), {depth}, [co, what](Node<T>& self) {
    rigid_backward(*input_grad(self, 0), self.grad, input_value(self, 0), co, what);
  });
}

// The sampling grid n + F̃(n) from the splat of the flow along itself.
// splat (N, 2, H, W), weight (N, 1, H, W) -> grid (N, H, W, 2), hole (N, 1, H, W)
template <class T>
void reverse_flow_forward(Tensor<T>& grid, Tensor<T>& hole, const Tensor<T>& splat,
                          const Tensor<T>& weight) {
  const Index H = weight.h(), W = weight.w(), HW = H * W;
  const T floor_w = T(kForwardWarpMinWeight);
  parallel_for(
      weight.n() * H,
      [&](Index row) {
        const Index n = row / H, i = row % H;
        const T* sx = splat.data() + n * 2 * HW + i * W;
        const T* sy = sx + HW;
        const T* w = weight.data() + n * HW + i * W;
        T* g = grid.data() + (n * HW + i * W) * 2;
        T* h = hole.data() + n * HW + i * W;
        for (Index j = 0; j < W; ++j) {
          const bool hit = w[j] > 0;
          const T m = hit ? std::max(w[j], floor_w) : T(1);
          g[2 * j] = T(j) - sx[j] / m;
          g[2 * j + 1] = T(i) - sy[j] / m;
          h[j] = hit ? T(1) : T(0);
        }
      },
      weight.numel() * 8);
}

// F̃ = -s/m with m = max(w, 1e-12) where w > 0, else F̃ = -s:
//   dSplat = -dGrid/m (-dGrid where w = 0);  dWeight = <dGrid, s>/m² where w ≥ 1e-12, else 0.
// In place: splat becomes dSplat and weight dWeight (the op needs them no further).
template <class T>
void reverse_flow_backward(Tensor<T>& splat, Tensor<T>& weight, const Tensor<T>& dGrid) {
  const Index H = weight.h(), W = weight.w(), HW = H * W;
  const T floor_w = T(kForwardWarpMinWeight);
  parallel_for(
      weight.n() * H,
      [&](Index row) {
        const Index n = row / H, i = row % H;
        T* sx = splat.data() + n * 2 * HW + i * W;
        T* sy = sx + HW;
        T* w = weight.data() + n * HW + i * W;
        const T* g = dGrid.data() + (n * HW + i * W) * 2;
        for (Index j = 0; j < W; ++j) {
          const bool hit = w[j] > 0;
          const T m = hit ? std::max(w[j], floor_w) : T(1);
          const T dw = w[j] >= floor_w ? (g[2 * j] * sx[j] + g[2 * j + 1] * sy[j]) / (m * m) : T(0);
          sx[j] = -g[2 * j] / m;
          sy[j] = -g[2 * j + 1] / m;
          w[j] = dw;
        }
      },
      weight.numel() * 10);
}

// flow (N, 2, H, W), z (N, 1, H, W) or undefined (no depth ordering) -> grid (N, H, W, 2) in
// pixels; `hole` gets the hole mask. One op: splat, normalisation and their backward.
template <class T>
Var<T> reverse_flow_grid(const Var<T>& flow, const Var<T>& z, T sigma, SplatImpl impl,
                         Tensor<T>& hole) {
  const Shape& s = flow.shape();
  const Shape s1{s[0], 1, s[2], s[3]};
  Tensor<T> splat(s), weight(s1), grid(Shape{s[0], s[2], s[3], 2});
  hole = Tensor<T>(s1);
  auto saved = std::make_shared<SplatSaved<T>>();
  const Tensor<T>* zv = z.defined() ? &z.value() : nullptr;
  if (impl == SplatImpl::Fast)
    splat_forward<T>(splat, weight, *saved, flow.value(), flow.value(), zv, sigma);
  else
    splat_forward_naive<T>(splat, weight, flow.value(), flow.value(), zv, sigma);
  reverse_flow_forward(grid, hole, splat, weight);
  std::vector<Var<T>> inputs{flow};
  if (zv) inputs.push_back(z);
  auto kept =
      std::make_shared<std::pair<Tensor<T>, Tensor<T>>>(std::move(splat), std::move(weight));
  return record<T>("forward_depth_warp.reverse_flow", std::move(grid), std::move(inputs),
                   [saved, kept, sigma, impl](Node<T>& self) {
                     Tensor<T>& dS =
                         kept->first;  // the splat and weight, turned into their gradients
                     Tensor<T>& dW = kept->second;
                     reverse_flow_backward(dS, dW, self.grad);
                     Tensor<T>* dF = input_grad(self, 0);
                     Tensor<T>* dZ = self.inputs.size() > 1 ? input_grad(self, 1) : nullptr;
                     const Tensor<T>& f = input_value(self, 0);
                     const Tensor<T>* zv = self.inputs.size() > 1 ? &input_value(self, 1) : nullptr;
                     if (impl == SplatImpl::Fast)
                       splat_backward<T>(dF, dF, dZ, &dS, &dW, f, f, zv, sigma, *saved);
                     else
                       splat_backward_naive<T>(dF, dF, dZ, &dS, &dW, f, f, zv, sigma);
                   });
}

// Throws unless K is (N, 3, 3) of finite, invertible pinhole matrices.
template <class T>
void check_pinhole(const Tensor<T>& K, Index N, const char* arg) {
  check(K.rank() == 3 && K.dim(0) == N && K.dim(1) == 3 && K.dim(2) == 3,
        "forward_depth_warp: ", arg, " must be (", N, ", 3, 3), got ", K.shape().str());
  for (Index n = 0; n < N; ++n) {
    const T* k = K.data() + n * 9;
    const Eigen::Map<const Eigen::Matrix<T, 3, 3, Eigen::RowMajor>> m(k);
    check(m.allFinite(), "forward_depth_warp: ", arg, "[", n, "] has a non-finite entry");
    check(k[6] == 0 && k[7] == 0 && k[8] == 1, "forward_depth_warp: ", arg, "[", n,
          "] must have last row [0, 0, 1], got [", k[6], ", ", k[7], ", ", k[8], "]");
    check(invertibility(m) > kSingular, "forward_depth_warp: ", arg, "[", n, "] is singular (det ",
          double(m.template cast<double>().determinant()), ")");
  }
}

}  // namespace detail

// depth_t (N, 1, H, W) thermal depth; T_t2v (N, 4, 4) thermal → visible; K_v, K_t (N, 3, 3);
// no gradient to the matrices.
template <class T>
ForwardWarpResult<T> forward_depth_warp(const Var<T>& depth_t, const Tensor<T>& T_t2v,
                                        const Tensor<T>& K_v, const Tensor<T>& K_t,
                                        ForwardWarpOptions opt = {},
                                        ForwardWarpImpl impl = ForwardWarpImpl::Fast) {
  const Shape& s = depth_t.shape();
  check(s.rank() == 4 && s[1] == 1, "forward_depth_warp: depth_t must be (N, 1, H, W), got ",
        s.str());
  const Index N = s[0];
  check(T_t2v.rank() == 3 && T_t2v.dim(0) == N && T_t2v.dim(1) == 4 && T_t2v.dim(2) == 4,
        "forward_depth_warp: T_t2v must be (", N, ", 4, 4), got ", T_t2v.shape().str());
  detail::check_rigid_batch(T_t2v, "forward_depth_warp");
  detail::check_pinhole(K_v, N, "K_v");
  detail::check_pinhole(K_t, N, "K_t");
  check(std::isfinite(opt.depth_order_sigma) && opt.depth_order_sigma > 0,
        "forward_depth_warp: depth_order_sigma must be positive, got ", opt.depth_order_sigma);

  const auto co = detail::rigid_coeffs(T_t2v, K_v, K_t);
  Var<T> flow = detail::rigid_project(depth_t, co, detail::RigidOutput::Flow);
  const bool need_z = opt.carried == CarriedDepth::Visible || opt.depth_order;
  const Var<T> z =
      need_z ? detail::rigid_project(depth_t, co, detail::RigidOutput::Depth) : Var<T>();
  Var<T> z_order = opt.depth_order ? z : Var<T>();
  if (opt.detach_flow) {  // constants: the grid then passes no gradient back to depth_t
    flow = Var<T>(flow.value());
    if (opt.depth_order) z_order = Var<T>(z.value());
  }
  const bool fast = impl == ForwardWarpImpl::Fast;
  ForwardWarpResult<T> r;
  const Var<T> grid =
      detail::reverse_flow_grid(flow, z_order, T(opt.depth_order_sigma),
                                fast ? SplatImpl::Fast : SplatImpl::Naive, r.hole_mask);
  r.depth_v = grid_sample(opt.carried == CarriedDepth::Visible ? z : depth_t, grid, Padding::Zeros,
                          fast ? SamplerImpl::Fast : SamplerImpl::Naive);
  r.valid = opt.mask_holes ? r.hole_mask : Tensor<T>(r.hole_mask.shape(), T(1));
  return r;
}

}  // namespace tsfm
