#include <cmath>
#include <limits>
#include <tsfm/geometry/inverse_warp.hpp>

#include "test_util.hpp"

// Its own namespace: the tests of a layer compile as one translation unit.
namespace test_inverse_warp {

using namespace tsfm;
using test::check_fixture;
using V = Var<double>;
using Vs = std::vector<V>;

namespace {

std::string name(WarpImpl impl) { return impl == WarpImpl::Fused ? "fused" : "composite"; }

// K (N, 3, 3) like the fixtures: f_x = 0.9·W (f_y 5 % more), principal point off the centre.
Tensor<double> intrinsics(Index N, Index H, Index W) {
  Tensor<double> K({N, 3, 3});
  for (Index n = 0; n < N; ++n) {
    double* k = K.data() + n * 9;
    k[0] = 0.9 * double(W), k[2] = double(W - 1) / 2 + 0.3;
    k[4] = 0.9 * double(W) * 1.05, k[5] = double(H - 1) / 2 - 0.2;
    k[8] = 1;
  }
  return K;
}

struct WarpScene {
  Tensor<double> img, depth, ref_depth, pose, K;  // (N,C,H,W), (N,1,H,W) ×2, (N,6), (N,3,3)
};

// u, v and X'_z of every target pixel, straight from the formulas (nothing shared with the op).
struct Raw {
  std::vector<double> u, v, z;
};
Raw raw_projection(const Tensor<double>& depth, const Tensor<double>& pose,
                   const Tensor<double>& K) {
  const Index N = depth.n(), H = depth.h(), W = depth.w();
  Raw r;
  for (Index n = 0; n < N; ++n) {
    const double* p = pose.data() + n * 6;
    const Mat3<double> R = euler_to_rotation(p[3], p[4], p[5]);
    const Eigen::Vector3d t(p[0], p[1], p[2]);
    Mat3<double> Kn;
    for (int a = 0; a < 3; ++a)
      for (int b = 0; b < 3; ++b) Kn(a, b) = K[n * 9 + a * 3 + b];
    for (Index i = 0; i < H; ++i)
      for (Index j = 0; j < W; ++j) {
        const Eigen::Vector3d X =
            depth.at(n, 0, i, j) * (Kn.inverse() * Eigen::Vector3d(double(j), double(i), 1));
        const Eigen::Vector3d Xr = R * X + t, q = Kn * Xr;
        const double z = std::max(Xr(2), 1e-3);
        r.u.push_back(q(0) / z), r.v.push_back(q(1) / z), r.z.push_back(Xr(2));
      }
  }
  return r;
}

double kink_distance(double x) { return std::abs(x - std::round(x)); }

// Redraws the target depth of pixels whose u or v lies within 1e-3 of an integer (cell edges
// and the validity bounds) or whose X'_z lies within 1e-4 of the 1e-3 clamp.
void move_off_kinks(WarpScene& s, Rng& rng, double lo, double hi) {
  for (int round = 0; round < 100; ++round) {
    const Raw r = raw_projection(s.depth, s.pose, s.K);
    bool moved = false;
    for (std::size_t p = 0; p < r.u.size(); ++p)
      if (kink_distance(r.u[p]) < 1e-3 || kink_distance(r.v[p]) < 1e-3 ||
          std::abs(r.z[p] - 1e-3) < 1e-4) {
        s.depth[Index(p)] = rng.uniform(lo, hi);
        moved = true;
      }
    if (!moved) return;
  }
  FAIL("could not move the scene off the kinks");
}

// Motion scales: translation t·N(0,1), rotation r·N(0,1); tz_shift moves the scene towards the
// camera (negative: some points end up behind it, where the depth clamp acts).
WarpScene make_scene(Index N, Index C, Index H, Index W, double t, double r, double tz_shift,
                     Rng& rng, bool off_kinks = true) {
  WarpScene s;
  s.img = Tensor<double>::uniform({N, C, H, W}, rng);
  s.depth = Tensor<double>::uniform({N, 1, H, W}, rng, 1, 5);
  s.ref_depth = Tensor<double>::uniform({N, 1, H, W}, rng, 1, 5);
  s.pose = Tensor<double>({N, 6});
  for (Index n = 0; n < N; ++n)
    for (int k = 0; k < 6; ++k)
      s.pose[n * 6 + k] = rng.normal() * (k < 3 ? t : r) + (k == 2 ? tz_shift : 0);
  s.K = intrinsics(N, H, W);
  if (off_kinks) move_off_kinks(s, rng, 1, 5);
  return s;
}

template <class T>
struct WarpRun {
  Tensor<T> warped, valid, projected, computed;
  Tensor<T> dimg, ddepth, dref, dpose;
};

// Outputs and the gradients of Σ <w, outputs> for seeds drawn from `seed`.
template <class T>
WarpRun<T> run_warp(const WarpScene& s, WarpImpl impl, std::uint64_t seed) {
  Var<T> img = parameter(s.img.template cast<T>()), depth = parameter(s.depth.template cast<T>()),
         ref = parameter(s.ref_depth.template cast<T>()),
         pose = parameter(s.pose.template cast<T>());
  WarpResult<T> r = inverse_warp(img, depth, ref, pose, s.K.template cast<T>(), impl);
  Rng rng(seed);
  backward<T>({r.warped, r.projected_depth, r.computed_depth},
              {Tensor<double>::normal(r.warped.shape(), rng).template cast<T>(),
               Tensor<double>::normal(r.projected_depth.shape(), rng).template cast<T>(),
               Tensor<double>::normal(r.computed_depth.shape(), rng).template cast<T>()});
  return {r.warped.value(),
          r.valid,
          r.projected_depth.value(),
          r.computed_depth.value(),
          img.grad(),
          depth.grad(),
          ref.grad(),
          pose.grad()};
}

template <class A, class B>
void check_runs_close(const WarpRun<A>& a, const WarpRun<B>& b, double rtol) {
  TSFM_CHECK_CLOSE(a.warped, b.warped, rtol);
  TSFM_CHECK_CLOSE(a.valid, b.valid, 0.0);
  TSFM_CHECK_CLOSE(a.projected, b.projected, rtol);
  TSFM_CHECK_CLOSE(a.computed, b.computed, rtol);
  TSFM_CHECK_CLOSE(a.dimg, b.dimg, rtol);
  TSFM_CHECK_CLOSE(a.ddepth, b.ddepth, rtol);
  TSFM_CHECK_CLOSE(a.dref, b.dref, rtol);
  TSFM_CHECK_CLOSE(a.dpose, b.dpose, rtol);
}

struct Case {
  const char* what;
  Index N, C, H, W;
  double t, r, tz_shift;
};
const Case kCases[] = {
    {"small motion", 2, 3, 6, 8, 0.1, 0.02, 0},
    {"large motion, many points outside", 2, 2, 7, 9, 0.8, 0.1, 0},
    {"points behind the camera (depth clamp)", 2, 1, 6, 7, 0.3, 0.05, -2.5},
    {"towards the camera, near the border", 1, 4, 8, 6, 0.2, 0.05, -0.6},
    {"more channels than one pass takes", 2, 9, 5, 6, 0.2, 0.05, 0},
};

}  // namespace

TEST_CASE("inverse_warp matches the PyTorch fixture, fused and composite, double and float") {
  for (WarpImpl impl : {WarpImpl::Fused, WarpImpl::Composite}) {
    CAPTURE(name(impl));
    auto f = [impl](const auto& v) {
      using VT = std::decay_t<decltype(v[0])>;
      auto r = inverse_warp(v[0], v[1], v[2], v[3], v[4].value(), impl);
      return std::vector<VT>{r.warped, VT(r.valid), r.projected_depth, r.computed_depth};
    };
    const std::vector<std::string> in{"img", "depth", "ref_depth", "pose", "K"};
    const std::vector<std::string> grads{"img", "depth", "ref_depth", "pose"};
    const std::vector<std::string> out{"warped", "valid", "projected_depth", "computed_depth"};
    check_fixture<double>("inverse_warp", in, grads, out, f, 1e-10);
    check_fixture<float>("inverse_warp", in, grads, out, f, 1e-5);
  }
}

TEST_CASE("inverse_warp: identity motion returns the reference image and depths") {
  Rng rng(61);
  WarpScene s = make_scene(2, 3, 9, 11, 0, 0, 0, rng, false);
  s.pose.set_zero();
  const WarpRun<double> r = run_warp<double>(s, WarpImpl::Fused, 1);
  TSFM_CHECK_CLOSE(r.computed, s.depth, 1e-14);
  for (Index n = 0; n < 2; ++n)
    for (Index i = 1; i < 8; ++i)
      for (Index j = 1; j < 10; ++j) {  // u = j up to rounding: the border may fall either side
        CAPTURE(n);
        CAPTURE(i);
        CAPTURE(j);
        CHECK(r.valid.at(n, 0, i, j) == 1);
        CHECK(r.projected.at(n, 0, i, j) ==
              doctest::Approx(s.ref_depth.at(n, 0, i, j)).epsilon(1e-12));
        for (Index c = 0; c < 3; ++c)
          CHECK(r.warped.at(n, c, i, j) == doctest::Approx(s.img.at(n, c, i, j)).epsilon(1e-12));
      }
}

TEST_CASE("inverse_warp: a sideways translation shifts by 1.5 pixels, the last 2 columns invalid") {
  const Index H = 5, W = 8;
  Rng rng(62);
  WarpScene s;
  s.img = Tensor<double>::uniform({1, 2, H, W}, rng);
  s.depth = Tensor<double>({1, 1, H, W}, 2.0);
  s.ref_depth = Tensor<double>::uniform({1, 1, H, W}, rng, 1, 5);
  s.K = intrinsics(1, H, W);
  s.pose = Tensor<double>({1, 6});
  s.pose[0] = 1.5 * 2.0 / s.K[0];  // u = j + f·tx / D
  for (WarpImpl impl : {WarpImpl::Fused, WarpImpl::Composite}) {
    CAPTURE(name(impl));
    const WarpRun<double> r = run_warp<double>(s, impl, 2);
    for (Index i = 1; i + 1 < H; ++i)  // v = i up to rounding: rows 0 and H-1 may fall outside
      for (Index j = 0; j < W; ++j) {
        CAPTURE(i);
        CAPTURE(j);
        const bool inside = j + 2 <= W - 1;
        CHECK(r.valid.at(0, 0, i, j) == (inside ? 1 : 0));
        CHECK(r.computed.at(0, 0, i, j) == doctest::Approx(2.0));
        for (Index c = 0; c < 2; ++c) {
          const double expect =
              inside ? (s.img.at(0, c, i, j + 1) + s.img.at(0, c, i, j + 2)) / 2 : 0;
          CHECK(r.warped.at(0, c, i, j) == doctest::Approx(expect).epsilon(1e-12));
        }
        const double pd =
            inside ? (s.ref_depth.at(0, 0, i, j + 1) + s.ref_depth.at(0, 0, i, j + 2)) / 2 : 0;
        CHECK(r.projected.at(0, 0, i, j) == doctest::Approx(pd).epsilon(1e-12));
      }
  }
}

TEST_CASE("inverse_warp: fused equals composite over shapes × motions, double and float") {
  Rng rng(63);
  const Case big[] = {{"larger images", 3, 3, 24, 32, 0.3, 0.05, 0}};
  std::vector<Case> cases(std::begin(kCases), std::end(kCases));
  cases.insert(cases.end(), std::begin(big), std::end(big));
  for (const Case& c : cases) {
    CAPTURE(c.what);
    const WarpScene s = make_scene(c.N, c.C, c.H, c.W, c.t, c.r, c.tz_shift, rng);
    const auto fd = run_warp<double>(s, WarpImpl::Fused, 3);
    const auto cd = run_warp<double>(s, WarpImpl::Composite, 3);
    check_runs_close(fd, cd, 1e-11);
    const auto ff = run_warp<float>(s, WarpImpl::Fused, 3);
    const auto cf = run_warp<float>(s, WarpImpl::Composite, 3);
    check_runs_close(ff, cf, 2e-4);
    check_runs_close(ff, fd, 2e-4);
    // Every regime exercises what it is meant to.
    const double nvalid = fd.valid.vec().sum();
    CHECK(nvalid > 0);
    if (c.t >= 0.2 || c.tz_shift < 0) CHECK(nvalid < double(fd.valid.numel()));
    if (c.tz_shift < -1) CHECK((fd.computed.vec() == 1e-3).any());
  }
}

TEST_CASE("inverse_warp: gradient checks, fused and composite") {
  Rng rng(64);
  for (const Case& c : kCases)
    for (WarpImpl impl : {WarpImpl::Fused, WarpImpl::Composite}) {
      CAPTURE(c.what);
      CAPTURE(name(impl));
      const WarpScene s = make_scene(c.N, c.C, c.H, c.W, c.t, c.r, c.tz_shift, rng);
      auto f = [&s, impl](const Vs& v) {
        WarpResult<double> r = inverse_warp(v[0], v[1], v[2], v[3], s.K, impl);
        return Vs{r.warped, r.projected_depth, r.computed_depth};
      };
      TSFM_CHECK_GRADCHECK(
          gradcheck(f, {s.img, s.depth, s.ref_depth, s.pose}, {true, true, true, true}));
      // Only some outputs used, as the losses do.
      auto g = [&s, impl](const Vs& v) {
        WarpResult<double> r = inverse_warp(v[0], v[1], v[2], v[3], s.K, impl);
        return Vs{r.projected_depth};
      };
      TSFM_CHECK_GRADCHECK(
          gradcheck(g, {s.img, s.depth, s.ref_depth, s.pose}, {false, true, true, true}));
    }
}

TEST_CASE("inverse_warp: a (N, 3, 4) pose matrix, with gradient to its entries") {
  Rng rng(65);
  const WarpScene s = make_scene(2, 2, 6, 7, 0.2, 0.05, 0, rng);
  V mat = pose_vec2mat(V(s.pose));
  const Tensor<double> P = mat.value();
  for (WarpImpl impl : {WarpImpl::Fused, WarpImpl::Composite}) {
    CAPTURE(name(impl));
    // Same outputs as the pose vector.
    const WarpResult<double> a =
        inverse_warp(V(s.img), V(s.depth), V(s.ref_depth), V(s.pose), s.K, impl);
    const WarpResult<double> b =
        inverse_warp(V(s.img), V(s.depth), V(s.ref_depth), V(P), s.K, impl);
    TSFM_CHECK_CLOSE(a.warped.value(), b.warped.value(), 1e-14);
    TSFM_CHECK_CLOSE(a.computed_depth.value(), b.computed_depth.value(), 1e-14);
    auto f = [&s, impl](const Vs& v) {
      WarpResult<double> r = inverse_warp(V(s.img), v[0], V(s.ref_depth), v[1], s.K, impl);
      return Vs{r.warped, r.projected_depth, r.computed_depth};
    };
    TSFM_CHECK_GRADCHECK(gradcheck(f, {s.depth, P}, {true, true}));
  }
}

TEST_CASE("inverse_warp: invalid points sample 0 and pass no gradient to u") {
  Rng rng(66);
  const WarpScene s = make_scene(2, 3, 8, 10, 0.8, 0.1, 0, rng);
  for (WarpImpl impl : {WarpImpl::Fused, WarpImpl::Composite}) {
    CAPTURE(name(impl));
    V img = parameter(s.img), depth = parameter(s.depth), pose = parameter(s.pose);
    WarpResult<double> r = inverse_warp(img, depth, V(s.ref_depth), pose, s.K, impl);
    REQUIRE(r.valid.vec().sum() < double(r.valid.numel()));
    // Upstream only at the invalid pixels, on warped and projected_depth.
    Tensor<double> gw = Tensor<double>::normal(r.warped.shape(), rng);
    Tensor<double> gp = Tensor<double>::normal(r.projected_depth.shape(), rng);
    for (Index n = 0; n < 2; ++n)
      for (Index p = 0; p < 80; ++p) {
        const bool invalid = r.valid[n * 80 + p] == 0;
        if (invalid) {
          CHECK(r.projected_depth.value()[n * 80 + p] == 0);
          for (Index c = 0; c < 3; ++c) CHECK(r.warped.value()[(n * 3 + c) * 80 + p] == 0);
        }
        if (!invalid) {
          gp[n * 80 + p] = 0;
          for (Index c = 0; c < 3; ++c) gw[(n * 3 + c) * 80 + p] = 0;
        }
      }
    backward<double>({r.warped, r.projected_depth}, {gw, gp});
    CHECK(img.grad().vec().cwiseAbs().maxCoeff() == 0);
    CHECK(depth.grad().vec().cwiseAbs().maxCoeff() == 0);
    CHECK(pose.grad().vec().cwiseAbs().maxCoeff() == 0);
  }
  // The composite grid marks invalid points with NaN.
  Projection<double> pr = project_pixels(V(s.depth), pose_vec2mat(V(s.pose)), s.K);
  for (Index p = 0; p < pr.valid.numel(); ++p) {
    CAPTURE(p);
    CHECK(std::isnan(pr.grid.value()[2 * p]) == (pr.valid[p] == 0));
    CHECK(std::isnan(pr.grid.value()[2 * p + 1]) == (pr.valid[p] == 0));
  }
}

TEST_CASE("inverse_warp: results do not depend on the thread count") {
  Rng rng(67);
  const WarpScene s = make_scene(3, 3, 30, 40, 0.3, 0.05, 0, rng);
  const int threads = max_threads();
  set_threads(1);
  const auto one = run_warp<float>(s, WarpImpl::Fused, 4);
  set_threads(std::max(2, threads));
  const auto two = run_warp<float>(s, WarpImpl::Fused, 4);
  set_threads(threads);
  check_runs_close(one, two, 0.0);
}

TEST_CASE("inverse_warp errors name the op, the expected and the actual") {
  Rng rng(68);
  const WarpScene s = make_scene(2, 3, 6, 8, 0.1, 0.02, 0, rng);
  const V img(s.img), depth(s.depth), ref(s.ref_depth), pose(s.pose);
  CHECK_THROWS_WITH_AS(
      inverse_warp(V(Tensor<double>({3, 6, 8})), depth, ref, pose, s.K),
      "inverse_warp: img must be (N, C, H, W) with 1 to 2^31 - 1 pixels per plane, got (3, 6, 8)",
      Error);
  CHECK_THROWS_WITH_AS(
      inverse_warp(img, V(Tensor<double>({2, 1, 6, 7})), ref, pose, s.K),
      "inverse_warp: depth must be (2, 1, 6, 8) for img (2, 3, 6, 8), got (2, 1, 6, 7)", Error);
  CHECK_THROWS_WITH_AS(
      inverse_warp(img, depth, V(Tensor<double>({2, 3, 6, 8})), pose, s.K),
      "inverse_warp: ref_depth must be (2, 1, 6, 8) for img (2, 3, 6, 8), got (2, 3, 6, 8)", Error);
  CHECK_THROWS_WITH_AS(inverse_warp(img, depth, ref, V(Tensor<double>({2, 5})), s.K),
                       "inverse_warp: pose must be (2, 6) or (2, 3, 4), got (2, 5)", Error);
  CHECK_THROWS_WITH_AS(inverse_warp(img, depth, ref, V(Tensor<double>({1, 6})), s.K),
                       "inverse_warp: pose must be (2, 6) or (2, 3, 4), got (1, 6)", Error);
  CHECK_THROWS_WITH_AS(inverse_warp(img, depth, ref, pose, Tensor<double>({3, 3})),
                       "inverse_warp: K must be (2, 3, 3), got (3, 3)", Error);
  Tensor<double> K = s.K;
  K[9 + 4] = std::numeric_limits<double>::quiet_NaN();
  CHECK_THROWS_WITH_AS(inverse_warp(img, depth, ref, pose, K),
                       "inverse_warp: K[1] has a non-finite entry", Error);
  K = s.K;
  K[0] = std::numeric_limits<double>::infinity();
  CHECK_THROWS_WITH_AS(inverse_warp(img, depth, ref, pose, K),
                       "inverse_warp: K[0] has a non-finite entry", Error);
  K = s.K;
  K[9 + 4] = 0;  // f_y = 0: singular
  CHECK_THROWS_WITH_AS(inverse_warp(img, depth, ref, pose, K),
                       "inverse_warp: K[1] is singular (det 0), expected invertible intrinsics",
                       Error);
  K = s.K;
  K[8] = 2;
  CHECK_THROWS_WITH_AS(inverse_warp(img, depth, ref, pose, K),
                       "inverse_warp: K[0] must have last row [0, 0, 1], got [0, 0, 2]", Error);
  CHECK_THROWS_WITH_AS(project_pixels(depth, pose, s.K),
                       "project_pixels: P must be (2, 3, 4), got (2, 6)", Error);
}

}  // namespace test_inverse_warp
