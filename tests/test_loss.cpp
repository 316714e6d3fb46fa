// The loss layer: the pairwise loss against its PyTorch fixture, edge-aware smoothness, and the
// whole multi-spectral loss through both networks, each gradient-checked in double.
#include <doctest/doctest.h>

#include <tsfm/loss/multispectral.hpp>
#include <tsfm/nn/disp_resnet.hpp>
#include <tsfm/nn/pose_resnet.hpp>

#include "net_util.hpp"
#include "test_util.hpp"

// Its own namespace: the tests of a layer compile as one translation unit.
namespace test_loss {

using namespace tsfm;
using namespace tsfm::loss;

namespace {

// Smooth images in [0.2, 0.8] (no clamp at 1 is reached), N × C × H × W.
Tensor<double> smooth_image(Index N, Index C, Index H, Index W, double phase) {
  Tensor<double> t({N, C, H, W});
  for (Index n = 0; n < N; ++n)
    for (Index c = 0; c < C; ++c)
      for (Index i = 0; i < H; ++i)
        for (Index j = 0; j < W; ++j)
          t.at(n, c, i, j) = 0.5 + 0.15 * std::sin(0.37 * j + 0.23 * i + phase + c) +
                             0.15 * std::cos(0.19 * i - 0.11 * j + 2 * phase + n);
  return t;
}

Tensor<double> intrinsics(Index N, Index H, Index W, double f_scale, double dx) {
  Tensor<double> K({N, 3, 3});
  for (Index n = 0; n < N; ++n) {
    double* k = K.data() + n * 9;
    k[0] = f_scale * W, k[2] = W / 2.0 + dx, k[4] = f_scale * W * 1.02, k[5] = H / 2.0 - dx;
    k[8] = 1;
  }
  return K;
}

Tensor<double> extrinsic(Index N) {
  Tensor<double> T({N, 4, 4});
  const Mat3<double> R = euler_to_rotation<double>(0.01, -0.015, 0.005);
  for (Index n = 0; n < N; ++n) {
    double* t = T.data() + n * 16;
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) t[i * 4 + j] = R(i, j);
    t[3] = 0.06, t[7] = -0.02, t[11] = 0.01, t[15] = 1;
  }
  return T;
}

}  // namespace

TEST_CASE("pairwise_loss matches the PyTorch fixture (auto-mask, SSIM 0.15, weight mask)") {
  auto f = [](const auto& v) {
    using VT = std::decay_t<decltype(v[0])>;
    PairwiseOptions o;
    o.min_valid_fraction = 0;  // the fixture has no minimum
    auto r = pairwise_loss(v[0], v[1], v[2], v[3], v[4], v[5].value(), o);
    return std::vector<VT>{r.photo, r.geometry};
  };
  const std::vector<std::string> in{"tgt", "ref", "tgt_depth", "ref_depth", "pose", "K"};
  const std::vector<std::string> grads{"tgt_depth", "ref_depth", "pose"};
  test::check_fixture<double>("pairwise_loss", in, grads, {"photo", "geometry"}, f, 1e-10);
  test::check_fixture<float>("pairwise_loss", in, grads, {"photo", "geometry"}, f, 2e-5);
}

TEST_CASE("pairwise_loss: gradient check in double over depths and pose, each option") {
  const Index N = 2, C = 3, H = 12, W = 14;
  Rng rng(3);
  const Tensor<double> K = intrinsics(N, H, W, 0.9, 0.5);
  const std::vector<Tensor<double>> inputs{smooth_image(N, C, H, W, 0),
                                           smooth_image(N, C, H, W, 0.3),
                                           Tensor<double>::uniform({N, 1, H, W}, rng, 2, 3),
                                           Tensor<double>::uniform({N, 1, H, W}, rng, 2, 3),
                                           Tensor<double>::normal({N, 6}, rng, 0, 0.02)};
  for (const bool ssim : {false, true})
    for (const bool weight_mask : {false, true}) {
      CAPTURE(ssim);
      CAPTURE(weight_mask);
      PairwiseOptions o;
      o.ssim_weight = ssim ? 0.85 : 0;
      o.weight_mask = weight_mask;
      o.auto_mask = false;  // a step function of the inputs: checked by the fixture instead
      auto f = [&](const std::vector<Var<double>>& v) {
        auto r = pairwise_loss(v[0], v[1], v[2], v[3], v[4], K, o);
        return std::vector<Var<double>>{r.photo, r.geometry};
      };
      GradcheckOptions g;
      g.rtol = 1e-5, g.atol = 1e-8;
      TSFM_CHECK_GRADCHECK(gradcheck(f, inputs, {false, false, true, true, true}, g));
    }
}

TEST_CASE("pairwise_loss: identity motion with equal images and depths costs nothing") {
  const Index N = 1, H = 10, W = 12;
  const Tensor<double> img = smooth_image(N, 3, H, W, 0.1);
  const Var<double> a(img), d(Tensor<double>({N, 1, H, W}, 2.0)), pose(Tensor<double>({N, 6}));
  PairwiseOptions o;
  o.auto_mask = false;
  o.ssim_weight = 0;  // SSIM windows at the border see the zeros sampled outside
  const auto r = pairwise_loss(a, a, d, d, pose, intrinsics(N, H, W, 0.9, 0), o);
  CHECK(std::abs(r.photo.value()[0]) < 1e-12);
  CHECK(std::abs(r.geometry.value()[0]) < 1e-12);
  CHECK(r.valid_fraction > 0.8);  // u = j up to rounding: border pixels may fall either side
  // With the auto-mask, a pixel whose warp error does not beat the static error is masked; for
  // identical images both are 0, so everything is masked and the loss is off (0, no gradient).
  const auto m = pairwise_loss(a, a, d, d, pose, intrinsics(N, H, W, 0.9, 0));
  CHECK(m.valid_fraction == 0.0);
  CHECK(m.photo.value()[0] == 0.0);
}

TEST_CASE("pairwise_loss: detach_weight_mask keeps M_gc's value and drops its gradient") {
  // With no motion the warp samples the reference where the target pixel is, whatever the depth,
  // so L_rec reaches the depths only through M_gc = 1 - D_diff:
  //   ∂L_rec/∂d_t(p) = -(Σ_c e_c(p)) / (C · count) · ∂D_diff/∂d_t,  ∂D_diff/∂d_t = 2·d_r / (d_t + d_r)²
  // for d_t > d_r. Detached, that gradient is 0, and the values are unchanged.
  const Index N = 1, C = 3, H = 8, W = 9;
  Rng rng(12);
  const Var<double> tgt(smooth_image(N, C, H, W, 0)), ref(smooth_image(N, C, H, W, 0.6));
  const Tensor<double> dt = Tensor<double>::uniform({N, 1, H, W}, rng, 3, 4),
                       dr = Tensor<double>::uniform({N, 1, H, W}, rng, 1, 2);
  PairwiseOptions o;
  o.auto_mask = false;
  o.ssim_weight = 0;
  o.min_valid_fraction = 0;
  const auto run = [&](bool detach) {
    o.detach_weight_mask = detach;
    Var<double> a(dt, true), b(dr, true);
    const auto r = pairwise_loss(tgt, ref, a, b, Var<double>(Tensor<double>({N, 6})),
                                 intrinsics(N, H, W, 0.9, 0), o);
    r.photo.backward();
    return std::make_tuple(r.photo.value()[0], r.geometry.value()[0], a.grad(), r.valid_fraction);
  };
  const auto [photo, geo, grad, valid] = run(false);
  const auto [photo_d, geo_d, grad_d, valid_d] = run(true);
  CHECK(photo_d == photo);
  CHECK(geo_d == geo);
  CHECK(valid_d == valid);
  CHECK(grad_d.vec().cwiseAbs().maxCoeff() < 1e-12);
  const double count = valid * N * H * W;
  for (Index i = 1; i + 1 < H; ++i)
    for (Index j = 1; j + 1 < W; ++j) {
      double e = 0;
      for (Index c = 0; c < C; ++c)
        e += std::min(std::abs(tgt.value().at(0, c, i, j) - ref.value().at(0, c, i, j)), 1.0);
      const double a = dt.at(0, 0, i, j), b = dr.at(0, 0, i, j);
      CHECK(grad.at(0, 0, i, j) ==
            doctest::Approx(-e / (C * count) * 2 * b / ((a + b) * (a + b))).epsilon(1e-9));
    }
}

TEST_CASE("pairwise_loss: the minimum valid fraction switches a nearly empty mask off") {
  const Index N = 1, H = 10, W = 10;
  const Var<double> tgt(smooth_image(N, 3, H, W, 0)), ref(smooth_image(N, 3, H, W, 0.5));
  const Var<double> d(Tensor<double>({N, 1, H, W}, 2.0));
  Tensor<double> p({N, 6});
  p[0] = 1.7;  // 1.7 m sideways at 2 m: most of the target falls outside the reference
  const Var<double> pose(p);
  PairwiseOptions o;
  o.auto_mask = false;
  o.min_valid_fraction = 0;
  const auto r0 = pairwise_loss(tgt, ref, d, d, pose, intrinsics(N, H, W, 0.9, 0), o);
  REQUIRE(r0.valid_fraction > 0);
  REQUIRE(r0.valid_fraction < 0.3);
  CHECK(r0.photo.value()[0] > 0);
  o.min_valid_fraction = 0.3;
  const auto r1 = pairwise_loss(tgt, ref, d, d, pose, intrinsics(N, H, W, 0.9, 0), o);
  CHECK(r1.photo.value()[0] == 0.0);
  CHECK(r1.geometry.value()[0] == 0.0);
  CHECK_THROWS_WITH(pairwise_loss(tgt, ref, d, d, pose, intrinsics(N, H, W, 0.9, 0),
                                  PairwiseOptions{1.5, true, true, 0.01}),
                    "pairwise_loss: ssim_weight must be in [0, 1], got 1.5");
}

TEST_CASE("smoothness_loss: values by hand, gradient check, bad shapes") {
  // A ramp along W of slope 1 on a flat image: |∂x d̂| = 1/mean, no ∂y; mean over H·(W-1).
  const Index H = 3, W = 4;
  Tensor<double> d({1, 1, H, W});
  for (Index i = 0; i < H; ++i)
    for (Index j = 0; j < W; ++j) d.at(0, 0, i, j) = 1 + j;
  const Tensor<double> flat({1, 3, H, W}, 0.5);
  const double mean = 2.5;
  CHECK(smoothness_loss(Var<double>(d), flat).value()[0] ==
        doctest::Approx(1 / (mean + 1e-7)).epsilon(1e-12));
  // Edges: an image step of 0.3 in every channel between columns 1 and 2 weights that term e^-0.3.
  Tensor<double> edge = flat;
  for (Index c = 0; c < 3; ++c)
    for (Index i = 0; i < H; ++i)
      for (Index j = 2; j < W; ++j) edge.at(0, c, i, j) = 0.8;
  CHECK(smoothness_loss(Var<double>(d), edge).value()[0] ==
        doctest::Approx((2 + std::exp(-0.3)) / 3 / (mean + 1e-7)).epsilon(1e-12));
  // Scale-invariant: 5·d costs the same.
  Tensor<double> d5 = d;
  d5.vec() *= 5.0;
  CHECK(smoothness_loss(Var<double>(d5), edge).value()[0] ==
        doctest::Approx(smoothness_loss(Var<double>(d), edge).value()[0]).epsilon(1e-6));

  Rng rng(9);
  const Tensor<double> img = smooth_image(2, 3, 7, 9, 0.2);
  auto f = [&](const std::vector<Var<double>>& v) {
    return std::vector<Var<double>>{smoothness_loss(v[0], img)};
  };
  TSFM_CHECK_GRADCHECK(gradcheck(f, {Tensor<double>::uniform({2, 1, 7, 9}, rng, 0.1, 1)}, {true}));
  CHECK_THROWS_WITH(smoothness_loss(Var<double>(Tensor<double>({1, 2, 4, 4})), flat),
                    "smoothness_loss: disp must be (N, 1, H, W) with H, W >= 2, got (1, 2, 4, 4)");
}

namespace {
struct LossRig {
  static constexpr Index N = 2, H = 64, W = 64;
  nn::DispResNet<double> disp;
  nn::PoseResNet<double> pose;
  std::vector<Tensor<double>> inputs;  // network input [view]
  LossInputs<double> in;

  explicit LossRig(Index in_ch) : disp(in_ch, 21), pose(in_ch, 22) {
    for (int v = 0; v < 3; ++v) {
      inputs.push_back(smooth_image(N, in_ch, H, W, 0.2 * v));
      in.thermal.push_back(smooth_image(N, 3, H, W, 0.2 * v + 0.05));
      in.rgb.push_back(smooth_image(N, 3, H, W, 0.2 * v + 0.1));
    }
    in.K_T = intrinsics(N, H, W, 0.8, 0.5);
    in.K_RGB = intrinsics(N, H, W, 0.85, -1);
    in.T_T2RGB = extrinsic(N);
  }

  Predictions<double> predict(int scales) {
    Predictions<double> p;
    for (const auto& x : inputs) {
      auto d = disp(Var<double>(x));
      d.resize(std::size_t(scales));
      p.disp.push_back(d);
    }
    for (int r = 1; r < 3; ++r) {
      p.pose.push_back(pose(Var<double>(inputs[0]), Var<double>(inputs[std::size_t(r)])));
      p.pose_inv.push_back(pose(Var<double>(inputs[std::size_t(r)]), Var<double>(inputs[0])));
    }
    return p;
  }
};
}  // namespace

// One test case a mode, so that ctest runs them side by side.
void check_loss_gradients(LossMode mode) {
  GradcheckOptions g;
  g.max_elements = 3;
  g.step = 1e-6;
  g.rtol = 1e-4;
  g.atol = 1e-7;
  {
    CAPTURE(mode_name(mode));
    LossRig rig(mode == LossMode::RGB ? 3 : 1);
    LossConfig cfg = LossConfig::preset(Scene::Indoor, mode);
    cfg.auto_mask = false;  // a step function: see the pairwise fixture
    cfg.num_scales = 2;
    cfg.smooth = 0.1;
    if (mode == LossMode::MS) cfg.forward_warp.mask_holes = true;
    std::vector<Var<double>*> leaves{&rig.disp.encoder.conv1.weight, &rig.disp.decoder[7].conv.bias,
                                     &rig.disp.decoder[11].conv.weight, &rig.pose.net[3].weight,
                                     &rig.pose.net[3].bias};
    auto f = [&] {
      return std::vector<Var<double>>{multispectral_loss(rig.predict(2), rig.in, cfg).total};
    };
    const auto fixed = test::fixed_except(leaves, rig.disp, rig.pose);
    TSFM_CHECK_GRADCHECK(gradcheck_leaves(f, leaves, g));
  }
}

TEST_CASE("multispectral_loss: gradient check through both networks (MS)") {
  check_loss_gradients(LossMode::MS);
}
TEST_CASE("multispectral_loss: gradient check through both networks (T)") {
  check_loss_gradients(LossMode::T);
}
TEST_CASE("multispectral_loss: gradient check through both networks (RGB)") {
  check_loss_gradients(LossMode::RGB);
}

TEST_CASE(
    "multispectral_loss: visible_grad keeps the visible terms' gradient from the depths or poses") {
  // Visible terms only (λT = 0): with visible_grad Depth the poses get no gradient and the depths
  // the same as with Both; with Pose the other way round. The loss value is the same in all three.
  LossRig rig(1);
  Predictions<double> p0;
  {
    NoGradGuard ng;
    p0 = rig.predict(1);
  }
  LossConfig cfg = LossConfig::preset(Scene::Indoor, LossMode::MS);
  cfg.lambda_T = 0;
  cfg.forward_warp.mask_holes = true;
  struct Grads {
    double loss;
    std::vector<Tensor<double>> disp, pose;
  };
  const auto run = [&](VisibleGrad g) {
    Predictions<double> p;
    for (const auto& d : p0.disp) p.disp.push_back({Var<double>(d[0].value(), true)});
    for (std::size_t r = 0; r < p0.pose.size(); ++r) {
      p.pose.emplace_back(p0.pose[r].value(), true);
      p.pose_inv.emplace_back(p0.pose_inv[r].value(), true);
    }
    cfg.visible_grad = g;
    const LossTerms<double> t = multispectral_loss(p, rig.in, cfg);
    t.total.backward();
    Grads out{t.total.value()[0], {}, {}};
    const auto grad = [](const Var<double>& v) {
      return v.has_grad() ? v.grad() : Tensor<double>(v.shape());
    };
    for (const auto& d : p.disp) out.disp.push_back(grad(d[0]));
    for (std::size_t r = 0; r < p.pose.size(); ++r) {
      out.pose.push_back(grad(p.pose[r]));
      out.pose.push_back(grad(p.pose_inv[r]));
    }
    return out;
  };
  const Grads both = run(VisibleGrad::Both), depth = run(VisibleGrad::Depth),
              pose = run(VisibleGrad::Pose);
  CHECK(depth.loss == both.loss);
  CHECK(pose.loss == both.loss);
  for (std::size_t v = 0; v < both.disp.size(); ++v) {
    CHECK(both.disp[v].vec().cwiseAbs().maxCoeff() > 0);
    CHECK((depth.disp[v].vec() == both.disp[v].vec()).all());
    CHECK(pose.disp[v].vec().isZero(0));
  }
  for (std::size_t k = 0; k < both.pose.size(); ++k) {
    CHECK(both.pose[k].vec().cwiseAbs().maxCoeff() > 0);
    CHECK((pose.pose[k].vec() == both.pose[k].vec()).all());
    CHECK(depth.pose[k].vec().isZero(0));
  }
  CHECK(parse_visible_grad("depth") == VisibleGrad::Depth);
  CHECK(std::string(visible_grad_name(VisibleGrad::Pose)) == "pose");
  CHECK_THROWS_WITH(parse_visible_grad("x"),
                    "visible gradient must be both, depth or pose, got 'x'");
}

TEST_CASE("multispectral_loss: depth_unit k is the same loss as depths and translations times k") {
  // Every term is blind to a common scale of depths, translations and baseline, so predictions
  // read in units of k metres (depth_unit k) cost what the predictions times k cost in metres.
  LossRig rig(1);
  Predictions<double> p;
  {
    NoGradGuard ng;
    p = rig.predict(1);
  }
  const double k = 7.5;
  Predictions<double> q;
  for (const auto& d : p.disp) {
    Tensor<double> t = d[0].value();
    t.vec() /= k;  // depth × k
    q.disp.push_back({Var<double>(t)});
  }
  const auto metres = [&](const Var<double>& v) {
    Tensor<double> t = v.value();
    for (Index n = 0; n < t.dim(0); ++n)
      for (int i = 0; i < 3; ++i) t[n * 6 + i] *= k;
    return Var<double>(t);
  };
  for (std::size_t r = 0; r < p.pose.size(); ++r) {
    q.pose.push_back(metres(p.pose[r]));
    q.pose_inv.push_back(metres(p.pose_inv[r]));
  }
  for (const bool options : {false, true}) {
    CAPTURE(options);
    LossConfig cfg = LossConfig::preset(Scene::Indoor, LossMode::MS);
    cfg.forward_warp.mask_holes = cfg.forward_warp.depth_order = options;
    if (options) cfg.forward_warp.carried = CarriedDepth::Visible;
    const LossTerms<double> metres = multispectral_loss(q, rig.in, cfg);
    const LossTerms<double> plain = multispectral_loss(p, rig.in, cfg);
    cfg.depth_unit = k;
    const LossTerms<double> units = multispectral_loss(p, rig.in, cfg);  // p in units of k m
    CHECK(metres.rec_V > 0);
    CHECK(units.rec_V == doctest::Approx(metres.rec_V).epsilon(1e-9));
    CHECK(units.gc_V == doctest::Approx(metres.gc_V).epsilon(1e-9));
    CHECK(units.rec_T == doctest::Approx(metres.rec_T).epsilon(1e-9));
    CHECK(std::abs(units.rec_V - plain.rec_V) > 1e-6);  // the unit matters to the visible terms
    CHECK(units.rec_T == plain.rec_T);                  // and not to the thermal ones
  }
  LossConfig bad;
  bad.depth_unit = 0;
  CHECK_THROWS_WITH(bad.validate(), "loss: depth_unit must be positive, got 0");
}

TEST_CASE("multispectral_loss: a learned unit at k is depth_unit k, with its gradient") {
  LossRig rig(1);
  Predictions<double> p;
  {
    NoGradGuard ng;
    p = rig.predict(1);
  }
  const double k = 7.5;
  LossConfig cfg = LossConfig::preset(Scene::Indoor, LossMode::MS);
  cfg.depth_unit = k;
  const LossTerms<double> fixed = multispectral_loss(p, rig.in, cfg);
  cfg.depth_unit = 1;  // the learned unit takes its place
  Var<double> log_unit(Tensor<double>({1}, std::vector<double>{std::log(k)}), true);
  p.log_unit = log_unit;
  const LossTerms<double> learned = multispectral_loss(p, rig.in, cfg);
  CHECK(learned.rec_V == doctest::Approx(fixed.rec_V).epsilon(1e-9));
  CHECK(learned.gc_V == doctest::Approx(fixed.gc_V).epsilon(1e-9));
  CHECK(learned.rec_T == fixed.rec_T);
  // Its gradient: only the visible terms reach it.
  GradcheckOptions g;
  g.step = 1e-6;
  g.rtol = 1e-4;
  g.atol = 1e-8;
  auto f = [&] { return std::vector<Var<double>>{multispectral_loss(p, rig.in, cfg).total}; };
  TSFM_CHECK_GRADCHECK(gradcheck_leaves(f, {&log_unit}, g));
  log_unit.zero_grad();
  multispectral_loss(p, rig.in, cfg).total.backward();
  CHECK(std::abs(log_unit.grad()[0]) > 1e-9);
  LossConfig thermal = LossConfig::preset(Scene::Indoor, LossMode::T);
  log_unit.zero_grad();
  multispectral_loss(p, rig.in, thermal).total.backward();
  CHECK(log_unit.grad()[0] == 0);
}

TEST_CASE(
    "multispectral_loss: a detached visible scale keeps every value and no gradient along "
    "(D, t) -> (kD, kt)") {
  LossRig rig(1);
  Predictions<double> p;
  {
    NoGradGuard ng;
    p = rig.predict(1);
  }
  // Leaves, so that the gradients reach the predictions themselves.
  for (auto& d : p.disp) d[0] = Var<double>(d[0].value(), true);
  for (auto& v : p.pose) v = Var<double>(v.value(), true);
  for (auto& v : p.pose_inv) v = Var<double>(v.value(), true);
  // d/dk of the loss at k = 1 with every depth and translation times k (disparities over k), and
  // the sum of the magnitudes of its parts, which a zero must be small against.
  const auto along_scale = [&](const LossConfig& cfg, double* size) {
    for (auto& d : p.disp) d[0].zero_grad();
    for (auto& v : p.pose) v.zero_grad();
    for (auto& v : p.pose_inv) v.zero_grad();
    multispectral_loss(p, rig.in, cfg).total.backward();
    double sum = 0;
    *size = 0;
    for (const auto& d : p.disp)
      for (Index i = 0; i < d[0].value().numel(); ++i) {
        sum -= d[0].grad()[i] * d[0].value()[i];
        *size += std::abs(d[0].grad()[i] * d[0].value()[i]);
      }
    for (const auto* poses : {&p.pose, &p.pose_inv})
      for (const auto& v : *poses)
        for (Index n = 0; n < v.value().dim(0); ++n)
          for (int i = 0; i < 3; ++i) {
            sum += v.grad()[n * 6 + i] * v.value()[n * 6 + i];
            *size += std::abs(v.grad()[n * 6 + i] * v.value()[n * 6 + i]);
          }
    return sum;
  };
  for (const bool learned : {false, true}) {
    for (const double lambda_T : {0.0, 0.25}) {
      CAPTURE(learned);
      CAPTURE(lambda_T);
      LossConfig cfg = LossConfig::preset(Scene::Indoor, LossMode::MS);
      cfg.lambda_T = lambda_T;
      p.log_unit = learned
                       ? Var<double>(Tensor<double>({1}, std::vector<double>{std::log(7.5)}), true)
                       : Var<double>();
      if (!learned) cfg.depth_unit = 7.5;
      const LossTerms<double> plain = multispectral_loss(p, rig.in, cfg);
      double size_plain = 0, size_detached = 0;
      const double pull = along_scale(cfg, &size_plain);
      cfg.detach_visible_scale = true;
      const LossTerms<double> detached = multispectral_loss(p, rig.in, cfg);
      CHECK(detached.total.value()[0] == plain.total.value()[0]);  // bit for bit
      CHECK(detached.rec_V == plain.rec_V);
      CHECK(detached.gc_V == plain.gc_V);
      const double rest = along_scale(cfg, &size_detached);
      // The metric baseline pulls the common scale, unless it is detached.
      CHECK(std::abs(pull) > 1e-5 * size_plain);
      CHECK(std::abs(rest) < 1e-10 * size_detached);
      if (learned) {  // the unit takes the pull instead: its gradient is the scale's derivative
        CHECK(std::abs(p.log_unit.grad()[0]) > 1e-6);
      }
    }
  }
}

TEST_CASE("multispectral_loss: without the baseline the visible terms are blind to scale") {
  LossRig rig(1);
  Predictions<double> p;
  {
    NoGradGuard ng;
    p = rig.predict(1);
  }
  LossConfig cfg = LossConfig::preset(Scene::Indoor, LossMode::MS);
  const LossTerms<double> metric = multispectral_loss(p, rig.in, cfg);
  cfg.visible_baseline = false;
  const LossTerms<double> none = multispectral_loss(p, rig.in, cfg);
  // The same as an extrinsic whose translation is zero.
  LossConfig with = LossConfig::preset(Scene::Indoor, LossMode::MS);
  LossInputs<double> zeroed = rig.in;
  for (Index n = 0; n < zeroed.T_T2RGB.dim(0); ++n)
    for (int i = 0; i < 3; ++i) zeroed.T_T2RGB[n * 16 + i * 4 + 3] = 0;
  const LossTerms<double> by_hand = multispectral_loss(p, zeroed, with);
  CHECK(none.rec_V == by_hand.rec_V);
  CHECK(none.gc_V == by_hand.gc_V);
  CHECK(none.rec_T == metric.rec_T);
  CHECK(std::abs(none.rec_V - metric.rec_V) > 1e-6);
  // No unit changes it, fixed or learned: the learned one gets no gradient.
  cfg.depth_unit = 7.5;
  const LossTerms<double> unit = multispectral_loss(p, rig.in, cfg);
  CHECK(unit.rec_V == doctest::Approx(none.rec_V).epsilon(1e-12));
  CHECK(unit.gc_V == doctest::Approx(none.gc_V).epsilon(1e-12));
  cfg.depth_unit = 1;
  Var<double> log_unit(Tensor<double>({1}, std::vector<double>{std::log(7.5)}), true);
  p.log_unit = log_unit;
  const LossTerms<double> learned = multispectral_loss(p, rig.in, cfg);
  CHECK(learned.rec_V == doctest::Approx(none.rec_V).epsilon(1e-12));
  learned.total.backward();
  CHECK(std::abs(log_unit.grad()[0]) < 1e-12);
}

TEST_CASE("multispectral_loss: the terms, weights and modes") {
  LossRig rig(1);
  NoGradGuard ng;
  const Predictions<double> p = rig.predict(1);
  LossConfig ms = LossConfig::preset(Scene::Indoor, LossMode::MS);
  const LossTerms<double> a = multispectral_loss(p, rig.in, ms);
  CHECK(a.rec_T > 0);
  CHECK(a.gc_T > 0);
  CHECK(a.rec_V > 0);
  CHECK(a.gc_V > 0);
  CHECK(a.valid_T > 0);
  CHECK(a.valid_V > 0);
  CHECK(a.total.value()[0] ==
        doctest::Approx(0.25 * (a.rec_T + 0.5 * a.gc_T) + 1.0 * (a.rec_V + 0.5 * a.gc_V))
            .epsilon(1e-12));
  // T: the same thermal terms, no visible ones; its images are never read.
  LossConfig t = LossConfig::preset(Scene::Indoor, LossMode::T);
  LossInputs<double> no_rgb = rig.in;
  no_rgb.rgb.clear();
  const LossTerms<double> b = multispectral_loss(p, no_rgb, t);
  CHECK(b.rec_T == a.rec_T);
  CHECK(b.rec_V == 0);
  CHECK(b.total.value()[0] == doctest::Approx(0.25 * (a.rec_T + 0.5 * a.gc_T)).epsilon(1e-12));
  // Outdoor preset: γT 0.85, λT 1, λV 0.1.
  const LossConfig o = LossConfig::preset(Scene::Outdoor, LossMode::MS);
  CHECK(o.gamma_T == 0.85);
  CHECK(o.gamma_V == 0.30);
  CHECK(o.lambda_T == 1.0);
  CHECK(o.lambda_V == 0.1);
  // Bad configuration and inputs.
  LossConfig bad = ms;
  bad.num_scales = 5;
  CHECK_THROWS_WITH(multispectral_loss(p, rig.in, bad), "loss: num_scales must be 1 to 4, got 5");
  CHECK_THROWS_WITH(multispectral_loss(p, no_rgb, ms),
                    "multispectral_loss: 3 views but 0 RGB images");
  bad = ms;
  bad.num_scales = 2;
  CHECK_THROWS_WITH(multispectral_loss(p, rig.in, bad),
                    "multispectral_loss: num_scales 2 but the disparity net gave 1 scales");
  CHECK_THROWS_WITH(parse_mode("X"), "loss mode must be T, MS or RGB, got 'X'");
}

}  // namespace test_loss
