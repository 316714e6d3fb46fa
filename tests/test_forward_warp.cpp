#include <cmath>
#include <limits>
#include <tsfm/geometry/forward_warp.hpp>
#include <tsfm/ops/elementwise.hpp>

#include "test_util.hpp"

// Its own namespace: the tests of a layer compile as one translation unit.
namespace test_forward_warp {

using namespace tsfm;
using test::check_fixture;
using V = Var<double>;
using Vs = std::vector<V>;

namespace {
// Pinhole intrinsics as gen_fixtures.K_of: focal f, principal point at the centre plus an offset.
Tensor<double> intrinsics(Index N, Index H, Index W, double f, double cx_off, double cy_off) {
  Tensor<double> K({N, 3, 3});
  for (Index n = 0; n < N; ++n) {
    double* k = K.data() + n * 9;
    k[0] = f, k[2] = (W - 1) / 2.0 + cx_off, k[4] = f, k[5] = (H - 1) / 2.0 + cy_off, k[8] = 1;
  }
  return K;
}

// A rigid thermal → visible transform: R = Rx·Ry·Rz of the angles, then t.
Tensor<double> extrinsics(Index N, double rx, double ry, double rz, double tx, double ty,
                          double tz) {
  Tensor<double> T({N, 4, 4});
  const Mat3<double> R = euler_to_rotation(rx, ry, rz);
  const double t[3] = {tx, ty, tz};
  for (Index n = 0; n < N; ++n) {
    double* m = T.data() + n * 16;
    for (int r = 0; r < 3; ++r) {
      for (int c = 0; c < 3; ++c) m[r * 4 + c] = R(r, c);
      m[r * 4 + 3] = t[r];
    }
    m[15] = 1;
  }
  return T;
}

struct WarpScene {
  Tensor<double> depth, T, Kv, Kt;
};

// Nudges depths until every landing q = π(...) is at least 2e-3 (in pixels) from an integer
// along x and y, so gradient checks never cross a splat floor boundary.
void off_kinks(WarpScene& s) {
  for (int iter = 0; iter < 50; ++iter) {
    NoGradGuard ng;
    const auto co = detail::rigid_coeffs(s.T, s.Kv, s.Kt);
    const Tensor<double> flow =
        detail::rigid_project(V(s.depth), co, detail::RigidOutput::Flow).value();
    const Index H = s.depth.h(), W = s.depth.w(), HW = H * W;
    bool moved = false;
    for (Index n = 0; n < s.depth.n(); ++n)
      for (Index p = 0; p < HW; ++p) {
        const double qx = flow[n * 2 * HW + p] + double(p % W);
        const double qy = flow[n * 2 * HW + HW + p] + double(p / W);
        const double fx = qx - std::floor(qx), fy = qy - std::floor(qy);
        if (std::min(fx, 1 - fx) < 2e-3 || std::min(fy, 1 - fy) < 2e-3) {
          s.depth[n * HW + p] *= 1.013;
          moved = true;
        }
      }
    if (!moved) return;
  }
  FAIL("could not move the landings off the splat kinks");
}

WarpScene make_scene(Index N, Index H, Index W, double baseline, std::uint64_t seed) {
  Rng rng(seed);
  WarpScene s{Tensor<double>::uniform({N, 1, H, W}, rng, 1, 5),
              extrinsics(N, 0.01, -0.02, 0.015, baseline, -0.4 * baseline, 0.25 * baseline),
              intrinsics(N, H, W, 1.1 * W, -0.4, 0.5), intrinsics(N, H, W, 0.9 * W, 0.3, -0.2)};
  off_kinks(s);
  return s;
}

ForwardWarpOptions options(bool holes, CarriedDepth carried, bool order) {
  ForwardWarpOptions o;
  o.mask_holes = holes;
  o.carried = carried;
  o.depth_order = order;
  return o;
}
}  // namespace

TEST_CASE("forward_depth_warp matches the PyTorch fixture, fast and naive, in double and float") {
  for (ForwardWarpImpl impl : {ForwardWarpImpl::Fast, ForwardWarpImpl::Naive}) {
    CAPTURE(int(impl));
    check_fixture<double>(
        "forward_depth_warp", {"depth", "T_t2v", "Kv", "Kt"}, {"depth"}, {"depth_v"},
        [impl](const Vs& v) {
          return Vs{
              forward_depth_warp(v[0], v[1].value(), v[2].value(), v[3].value(), {}, impl).depth_v};
        },
        1e-10);
    check_fixture<float>(
        "forward_depth_warp", {"depth", "T_t2v", "Kv", "Kt"}, {"depth"}, {"depth_v"},
        [impl](const std::vector<Var<float>>& v) {
          return std::vector<Var<float>>{
              forward_depth_warp(v[0], v[1].value(), v[2].value(), v[3].value(), {}, impl).depth_v};
        },
        1e-5);
  }
}

TEST_CASE("forward_depth_warp: gradient checks for every option") {
  struct Case {
    const char* name;
    Index N, H, W;
    double baseline;  // metres; larger leaves holes and sends points outside
    ForwardWarpOptions opt;
    bool holes;  // the scene has pixels no source reaches
  };
  const Case cases[] = {
      {"paper", 2, 6, 8, 0.08, options(false, CarriedDepth::Thermal, false), false},
      {"paper, wide baseline, holes", 1, 7, 9, 0.6, options(false, CarriedDepth::Thermal, false),
       true},
      {"mask holes", 1, 7, 9, 0.6, options(true, CarriedDepth::Thermal, false), true},
      {"visible Z", 2, 6, 7, 0.3, options(false, CarriedDepth::Visible, false), false},
      {"depth order", 2, 7, 6, 0.4, options(false, CarriedDepth::Thermal, true), false},
      {"all options", 1, 8, 9, 0.5, options(true, CarriedDepth::Visible, true), true},
  };
  for (const Case& c : cases) {
    SUBCASE(c.name) {
      const WarpScene s = make_scene(c.N, c.H, c.W, c.baseline, 51);
      const ForwardWarpOptions opt = c.opt;
      if (c.holes)
        CHECK(forward_depth_warp(V(s.depth), s.T, s.Kv, s.Kt).hole_mask.vec().minCoeff() == 0);
      auto f = [&s, opt](const Vs& v) {
        const ForwardWarpResult<double> r = forward_depth_warp(v[0], s.T, s.Kv, s.Kt, opt);
        return Vs{r.depth_v * V(r.valid)};
      };
      TSFM_CHECK_GRADCHECK(gradcheck(f, {s.depth}, {true}));
    }
  }
}

TEST_CASE("forward_depth_warp: fast equals naive for every option") {
  const WarpScene s = make_scene(2, 13, 17, 0.5, 52);
  for (bool holes : {false, true})
    for (CarriedDepth carried : {CarriedDepth::Thermal, CarriedDepth::Visible})
      for (bool order : {false, true}) {
        CAPTURE(holes);
        CAPTURE(int(carried));
        CAPTURE(order);
        const ForwardWarpOptions opt = options(holes, carried, order);
        V a(s.depth, true), b(s.depth, true);
        const ForwardWarpResult<double> fa = forward_depth_warp(a, s.T, s.Kv, s.Kt, opt);
        const ForwardWarpResult<double> fb =
            forward_depth_warp(b, s.T, s.Kv, s.Kt, opt, ForwardWarpImpl::Naive);
        TSFM_CHECK_CLOSE(fa.depth_v.value(), fb.depth_v.value(), 1e-12);
        TSFM_CHECK_CLOSE(fa.hole_mask, fb.hole_mask, 0);
        TSFM_CHECK_CLOSE(fa.valid, fb.valid, 0);
        Rng rng(53);
        const Tensor<double> w = Tensor<double>::normal(fa.depth_v.shape(), rng);
        backward<double>({fa.depth_v, fb.depth_v}, {w, w});
        TSFM_CHECK_CLOSE(a.grad(), b.grad(), 1e-11);
      }
}

TEST_CASE("forward_depth_warp: a plane under translation, holes and the carried Z") {
  // Depth 2 everywhere, K_v = K_t with f = 8, t = (0.4, 0, 0): every point moves by the same flow
  // f·t_x / Z = 1.6 px, so F̃ = -1.6 wherever something lands, D̃_V = 2 where n + F̃ is inside,
  // column 1 samples x = -0.6 (zeros padding: 0.4·2), and column 0, which nothing reaches, is a
  // hole that samples D_T(n) itself (F̃ = 0).
  const Index H = 9, W = 12;
  const Tensor<double> K = intrinsics(1, H, W, 8, 0, 0);
  const V depth(Tensor<double>({1, 1, H, W}, 2.0));
  const Tensor<double> slide = extrinsics(1, 0, 0, 0, 0.4, 0, 0);
  const ForwardWarpResult<double> paper = forward_depth_warp(depth, slide, K, K);
  const ForwardWarpResult<double> masked =
      forward_depth_warp(depth, slide, K, K, options(true, CarriedDepth::Thermal, false));
  for (Index i = 0; i < H; ++i) {
    CAPTURE(i);
    CHECK(paper.hole_mask.at(0, 0, i, 0) == 0);
    CHECK(paper.valid.at(0, 0, i, 0) == 1);  // the paper does not mask holes
    CHECK(masked.valid.at(0, 0, i, 0) == 0);
    CHECK(paper.depth_v.value().at(0, 0, i, 0) == doctest::Approx(2.0).epsilon(1e-12));
    CHECK(paper.depth_v.value().at(0, 0, i, 1) == doctest::Approx(0.8).epsilon(1e-12));
    for (Index j = 1; j < W; ++j) {
      CAPTURE(j);
      CHECK(masked.valid.at(0, 0, i, j) == 1);
      if (j >= 2)
        CHECK(paper.depth_v.value().at(0, 0, i, j) == doctest::Approx(2.0).epsilon(1e-12));
    }
  }
  // t_z = 0.05 too: the visible camera sees the plane at Z = 2.05 (the flow now also zooms, so
  // check where the samples stay inside).
  const Tensor<double> closer = extrinsics(1, 0, 0, 0, 0.4, 0, 0.05);
  const ForwardWarpResult<double> thermal = forward_depth_warp(depth, closer, K, K);
  const ForwardWarpResult<double> visible =
      forward_depth_warp(depth, closer, K, K, options(false, CarriedDepth::Visible, false));
  for (Index i = 1; i + 1 < H; ++i)
    for (Index j = 3; j + 1 < W; ++j) {
      CAPTURE(i);
      CAPTURE(j);
      CHECK(thermal.depth_v.value().at(0, 0, i, j) == doctest::Approx(2.0).epsilon(1e-12));
      CHECK(visible.depth_v.value().at(0, 0, i, j) == doctest::Approx(2.05).epsilon(1e-12));
    }
}

TEST_CASE("forward_depth_warp: identity transform returns the depth itself") {
  Rng rng(54);
  const Tensor<double> d = Tensor<double>::uniform({2, 1, 5, 7}, rng, 1, 4);
  const Tensor<double> K = intrinsics(2, 5, 7, 6, 0.2, -0.1);
  const ForwardWarpResult<double> r =
      forward_depth_warp(V(d), extrinsics(2, 0, 0, 0, 0, 0, 0), K, K);
  TSFM_CHECK_CLOSE(r.depth_v.value(), d, 1e-12);
  CHECK(r.hole_mask.vec().minCoeff() == 1);
}

TEST_CASE("depth-ordered splatting: the nearest source wins a shared pixel") {
  // Sources (0, 0) and (0, 3) of a 1×4 image both land at x = 1.5; z = 1 and 1.3.
  Tensor<double> values({1, 1, 1, 4}), flow({1, 2, 1, 4}, 100.0), z({1, 1, 1, 4}, 1.0);
  values[0] = 10, values[3] = 20;
  flow[0] = 1.5, flow[3] = -1.5, flow[4] = flow[7] = 0;
  z[3] = 1.3;
  for (bool order : {false, true}) {
    CAPTURE(order);
    Tensor<double> splat({1, 1, 1, 4}), weight({1, 1, 1, 4});
    detail::SplatSaved<double> saved;
    detail::splat_forward<double>(splat, weight, saved, values, flow, order ? &z : nullptr, 0.02);
    const double mixed = splat[1] / weight[1];
    if (order)
      CHECK(mixed == doctest::Approx(10).epsilon(1e-5));  // 30 % nearer: e^(-ln 1.3 / 0.02) ≈ 2e-6
    else
      CHECK(mixed == doctest::Approx(15));
  }
}

TEST_CASE("forward_depth_warp errors name the op, the argument and what was wrong") {
  const V depth(Tensor<double>({2, 1, 4, 5}, 2.0));
  const Tensor<double> K = intrinsics(2, 4, 5, 5, 0, 0), T = extrinsics(2, 0, 0, 0, 0.1, 0, 0);
  CHECK_THROWS_WITH_AS(forward_depth_warp(V(Tensor<double>({2, 2, 4, 5})), T, K, K),
                       "forward_depth_warp: depth_t must be (N, 1, H, W), got (2, 2, 4, 5)", Error);
  CHECK_THROWS_WITH_AS(forward_depth_warp(depth, extrinsics(1, 0, 0, 0, 0, 0, 0), K, K),
                       "forward_depth_warp: T_t2v must be (2, 4, 4), got (1, 4, 4)", Error);
  CHECK_THROWS_WITH_AS(forward_depth_warp(depth, T, Tensor<double>({2, 3, 4}), K),
                       "forward_depth_warp: K_v must be (2, 3, 3), got (2, 3, 4)", Error);
  Tensor<double> bad = K;
  bad[9 + 4] = std::numeric_limits<double>::quiet_NaN();
  CHECK_THROWS_WITH_AS(forward_depth_warp(depth, T, K, bad),
                       "forward_depth_warp: K_t[1] has a non-finite entry", Error);
  Tensor<double> flat = K;
  flat[4] = 0;
  CHECK_THROWS_WITH_AS(forward_depth_warp(depth, T, K, flat),
                       doctest::Contains("forward_depth_warp: K_t[0] is singular (det 0"), Error);
  Tensor<double> affine = K;
  affine[6] = 0.5;
  CHECK_THROWS_WITH_AS(forward_depth_warp(depth, T, affine, K),
                       "forward_depth_warp: K_v[0] must have last row [0, 0, 1], got [0.5, 0, 1]",
                       Error);
  Tensor<double> singular = T;
  singular[0] = singular[5] = 0;
  CHECK_THROWS_WITH_AS(
      forward_depth_warp(depth, singular, K, K),
      doctest::Contains("forward_depth_warp: T_t2v[0] has a singular rotation block"), Error);
  Tensor<double> inf = T;
  inf[16 + 3] = std::numeric_limits<double>::infinity();
  CHECK_THROWS_WITH_AS(forward_depth_warp(depth, inf, K, K),
                       "forward_depth_warp: T_t2v[1] has a non-finite entry", Error);
  ForwardWarpOptions o;
  o.depth_order = true;
  o.depth_order_sigma = 0;
  CHECK_THROWS_WITH_AS(forward_depth_warp(depth, T, K, K, o),
                       "forward_depth_warp: depth_order_sigma must be positive, got 0", Error);
}

}  // namespace test_forward_warp
