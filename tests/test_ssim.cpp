#include <tsfm/ops/ssim.hpp>

#include "test_util.hpp"

// Its own namespace: the tests of a layer compile as one translation unit.
namespace test_ssim {

using namespace tsfm;
using test::check_fixture;
using V = Var<double>;
using Vs = std::vector<V>;

namespace {
Vs ssim_of(const Vs& v, SsimImpl impl) { return Vs{ssim_loss(v[0], v[1], impl)}; }
}  // namespace

TEST_CASE("ssim_loss matches the PyTorch fixture, fused and composite, in double and float") {
  for (SsimImpl impl : {SsimImpl::Fused, SsimImpl::Composite}) {
    CAPTURE(int(impl));
    check_fixture<double>(
        "ssim", {"x", "y"}, {"x", "y"}, {"loss_map"},
        [impl](const Vs& v) { return ssim_of(v, impl); }, 1e-10);
    check_fixture<float>(
        "ssim", {"x", "y"}, {"x", "y"}, {"loss_map"},
        [impl](const std::vector<Var<float>>& v) {
          return std::vector<Var<float>>{ssim_loss(v[0], v[1], impl)};
        },
        1e-5);
  }
}

TEST_CASE("ssim_loss: fused equals the composite of core ops, values and gradients") {
  struct Case {
    const char* name;
    Shape shape;
  };
  // 2 and 3 exercise both reflections at once; 70 rows cross three row bands.
  const Case cases[] = {{"2x2", {1, 1, 2, 2}},
                        {"2x7", {1, 2, 2, 7}},
                        {"3x3", {2, 1, 3, 3}},
                        {"6x8", {2, 3, 6, 8}},
                        {"33x5 band edge", {1, 1, 33, 5}},
                        {"70x9", {1, 2, 70, 9}},
                        {"64x3", {2, 1, 64, 3}}};
  for (const Case& c : cases) {
    SUBCASE(c.name) {
      CAPTURE(c.shape);
      Rng rng(31);
      const Tensor<double> x = Tensor<double>::uniform(c.shape, rng);
      const Tensor<double> y = Tensor<double>::uniform(c.shape, rng);
      const Tensor<double> w = Tensor<double>::normal(c.shape, rng);
      V xf(x, true), yf(y, true), xc(x, true), yc(y, true);
      const V f = ssim_loss(xf, yf), r = ssim_loss(xc, yc, SsimImpl::Composite);
      TSFM_CHECK_CLOSE(f.value(), r.value(), 1e-12);
      backward<double>({f, r}, {w, w});
      TSFM_CHECK_CLOSE(xf.grad(), xc.grad(), 1e-11);
      TSFM_CHECK_CLOSE(yf.grad(), yc.grad(), 1e-11);
    }
  }
}

TEST_CASE("ssim_loss: gradient check of the fused op") {
  struct Case {
    const char* name;
    Shape shape;
    double noise;  // y = x + noise·u: small noise puts SSIM near 1, the map near its floor
  };
  const Case cases[] = {{"2x2 independent", {1, 1, 2, 2}, -1},
                        {"5x4 independent", {2, 2, 5, 4}, -1},
                        {"37x6 independent", {1, 1, 37, 6}, -1},
                        {"6x8 correlated", {1, 2, 6, 8}, 0.05}};
  for (const Case& c : cases) {
    SUBCASE(c.name) {
      Rng rng(32);
      const Tensor<double> x = Tensor<double>::uniform(c.shape, rng);
      Tensor<double> y = Tensor<double>::uniform(c.shape, rng);
      if (c.noise > 0) y.vec() = x.vec() + c.noise * y.vec();
      TSFM_CHECK_GRADCHECK(
          gradcheck([](const Vs& v) { return ssim_of(v, SsimImpl::Fused); }, {x, y}, {true, true}));
    }
  }
}

TEST_CASE("ssim_loss: identical images give a zero map; results ignore the thread count") {
  Rng rng(33);
  const Tensor<float> x = Tensor<float>::uniform({2, 3, 50, 41}, rng);
  const Tensor<float> y = Tensor<float>::uniform({2, 3, 50, 41}, rng);
  NoGradGuard ng;
  const Tensor<float> same = ssim_loss(Var<float>(x), Var<float>(x)).value();
  CHECK(same.vec().abs().maxCoeff() < 1e-6f);
  const int threads = max_threads();
  set_threads(1);
  const Tensor<float> one = ssim_loss(Var<float>(x), Var<float>(y)).value();
  set_threads(2);
  const Tensor<float> two = ssim_loss(Var<float>(x), Var<float>(y)).value();
  set_threads(threads);
  CHECK((one.vec() == two.vec()).all());
  CHECK(one.vec().minCoeff() >= 0.0f);
  CHECK(one.vec().maxCoeff() <= 1.0f);
}

TEST_CASE("ssim_loss errors name the op and the shapes") {
  const V x(Tensor<double>({2, 3, 4, 5})), y(Tensor<double>({2, 3, 4, 6}));
  CHECK_THROWS_WITH_AS(ssim_loss(x, y),
                       "ssim_loss: x (2, 3, 4, 5) and y (2, 3, 4, 6) must have the same shape",
                       Error);
  CHECK_THROWS_WITH_AS(ssim_loss(V(Tensor<double>({3, 4})), V(Tensor<double>({3, 4}))),
                       "ssim_loss: x must be (N, C, H, W), got (3, 4)", Error);
  const V t(Tensor<double>({1, 1, 1, 5}));
  CHECK_THROWS_WITH_AS(ssim_loss(t, t),
                       "ssim_loss: H and W must be at least 2 for the reflection, got (1, 1, 1, 5)",
                       Error);
}

}  // namespace test_ssim
