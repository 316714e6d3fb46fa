#include <tsfm/ops/batchnorm.hpp>
#include <tsfm/ops/pad.hpp>
#include <tsfm/ops/pool.hpp>
#include <tsfm/ops/reduce.hpp>
#include <tsfm/ops/shape.hpp>
#include <tsfm/ops/upsample.hpp>

#include "test_util.hpp"

// Its own namespace: the tests of a layer compile as one translation unit.
namespace test_layers {

using namespace tsfm;
using test::check_fixture;
using V = Var<double>;
using Vs = std::vector<V>;

TEST_CASE("reflection pad, max pool and nearest upsampling match the PyTorch fixtures") {
  auto pad = [](const auto& v) { return std::vector{reflection_pad(v[0], 1)}; };
  auto pool = [](const auto& v) { return std::vector{max_pool2d(v[0], 3, 2, 1)}; };
  auto up = [](const auto& v) { return std::vector{upsample_nearest2(v[0])}; };
  check_fixture<double>("reflection_pad1", {"x"}, {"x"}, {"out"}, pad, 1e-12);
  check_fixture<double>("maxpool_k3s2p1", {"x"}, {"x"}, {"out"}, pool, 1e-12);
  check_fixture<double>("upsample_nearest2", {"x"}, {"x"}, {"out"}, up, 1e-12);
  check_fixture<float>("reflection_pad1", {"x"}, {"x"}, {"out"}, pad, 1e-6);
  check_fixture<float>("maxpool_k3s2p1", {"x"}, {"x"}, {"out"}, pool, 1e-6);
  check_fixture<float>("upsample_nearest2", {"x"}, {"x"}, {"out"}, up, 1e-6);
}

TEST_CASE(
    "max pool's vectorised 3x3 stride-2 kernel gives the bounds-checked scan's values and "
    "indices") {
  // Small integer values, so that windows hold ties (the first is kept), and a few NaN.
  Rng rng(5);
  for (Index H : {1, 2, 3, 5, 8, 11})
    for (Index W : {1, 2, 3, 4, 7, 10, 13})
      for (Index p : {0, 1}) {
        if (H + 2 * p < 3 || W + 2 * p < 3) continue;
        Tensor<float> x({2, 3, H, W});
        for (Index i = 0; i < x.numel(); ++i)
          x[i] = rng.uniform() < 0.03 ? std::numeric_limits<float>::quiet_NaN()
                                      : static_cast<float>(std::floor(rng.uniform(0, 4)));
        const Index Ho = pool_out_size(H, 3, 2, p), Wo = pool_out_size(W, 3, 2, p);
        Tensor<float> out({2, 3, Ho, Wo});
        PoolIndices arg;
        max_pool_forward(out, arg, x, 3, 2, p);
        int mismatches = 0;
        for (Index nc = 0; nc < 6; ++nc)
          for (Index oi = 0; oi < Ho; ++oi)
            for (Index oj = 0; oj < Wo; ++oj) {
              float best;
              std::int32_t at;
              detail::max_pool_window(x.data() + nc * H * W, H, W, 3, 2, p, oi, oj, best, at);
              const Index o = (nc * Ho + oi) * Wo + oj;
              const bool same = arg[static_cast<std::size_t>(o)] == at &&
                                (out[o] == best || (std::isnan(out[o]) && std::isnan(best)));
              mismatches += !same;
            }
        CHECK_MESSAGE(mismatches == 0, "H ", H, " W ", W, " p ", p);
      }
}

TEST_CASE("batch norm in training matches the PyTorch fixture, running stats included") {
  for (int precision = 0; precision < 2; ++precision) {
    auto run = [](auto tag) {
      using T = decltype(tag);
      Tensor<T> rm({3}, T(0)), rv({3}, T(1));
      auto f = [&](const std::vector<Var<T>>& v) {
        Var<T> out = batch_norm2d(v[0], v[1], v[2], rm, rv, Mode::Train);
        return std::vector<Var<T>>{out, Var<T>(rm), Var<T>(rv)};
      };
      const double tol = std::is_same_v<T, double> ? 1e-12 : 1e-5;
      check_fixture<T>("batchnorm_train", {"x", "gamma", "beta"}, {"x", "gamma", "beta"},
                       {"out", "running_mean", "running_var"}, f, tol);
    };
    if (precision == 0)
      run(double{});
    else
      run(float{});
  }
}

TEST_CASE("batch norm: eval uses the running stats and leaves them alone") {
  Rng rng(21);
  Tensor<double> x = Tensor<double>::normal({2, 3, 4, 5}, rng, 1, 2);
  Tensor<double> rm({3}, std::vector<double>{0.1, -0.2, 0.3}),
      rv({3}, std::vector<double>{1.5, 0.5, 2});
  V g(Tensor<double>({3}, std::vector<double>{1.1, 0.9, 1.0})),
      b(Tensor<double>({3}, std::vector<double>{0.1, 0, -0.1}));
  V y = batch_norm2d(V(x), g, b, rm, rv, Mode::Eval);
  CHECK(rm[1] == -0.2);
  CHECK(rv[2] == 2);
  CHECK(y.value().at(1, 1, 2, 3) ==
        doctest::Approx((x.at(1, 1, 2, 3) + 0.2) / std::sqrt(0.5 + 1e-5) * 0.9));
  // Training normalises with the batch: each channel has mean β and std ≈ γ.
  V t = batch_norm2d(V(x), g, b, rm, rv, Mode::Train);
  CHECK(t.value().plane(0, 0).mean() + t.value().plane(1, 0).mean() == doctest::Approx(0.2));
  CHECK(rm[1] != -0.2);
}

TEST_CASE("layer ops: gradient checks") {
  Rng rng(22);
  const Tensor<double> x = Tensor<double>::normal({2, 3, 7, 9}, rng);
  const Tensor<double> y = Tensor<double>::normal({2, 2, 7, 9}, rng);
  const Tensor<double> gamma = Tensor<double>::uniform({3}, rng, 0.5, 1.5);
  const Tensor<double> beta = Tensor<double>::normal({3}, rng);
  struct Case {
    const char* name;
    std::function<Vs(const Vs&)> f;
  };
  const Case cases[] = {
      {"reflection_pad 1", [](const Vs& v) { return Vs{reflection_pad(v[0], 1)}; }},
      {"reflection_pad 3", [](const Vs& v) { return Vs{reflection_pad(v[0], 3)}; }},
      {"max_pool 3/2/1", [](const Vs& v) { return Vs{max_pool2d(v[0], 3, 2, 1)}; }},
      {"max_pool 2/2/0", [](const Vs& v) { return Vs{max_pool2d(v[0], 2, 2, 0)}; }},
      {"upsample_nearest2", [](const Vs& v) { return Vs{upsample_nearest2(v[0])}; }},
      {"concat",
       [](const Vs& v) {
         return Vs{concat_channels(Vs{v[0], v[1], v[0]})};
       }},
      {"slice C", [](const Vs& v) { return Vs{slice(v[0], 1, 1, 2)}; }},
      {"slice H", [](const Vs& v) { return Vs{slice(v[0], 2, 2, 3)}; }},
      {"slice W",
       [](const Vs& v) {
         return Vs{slice(v[0], 3, 0, 4), slice(v[0], 3, 5, 4)};
       }},
      {"reshape",
       [](const Vs& v) {
         return Vs{reshape(v[0], {6, 63})};
       }},
      {"batch_norm train",
       [](const Vs& v) {
         Tensor<double> rm({3}), rv({3}, 1.0);
         return Vs{batch_norm2d(v[0], v[2], v[3], rm, rv, Mode::Train)};
       }},
      {"batch_norm eval",
       [](const Vs& v) {
         Tensor<double> rm({3}, 0.2), rv({3}, 1.7);
         return Vs{batch_norm2d(v[0], v[2], v[3], rm, rv, Mode::Eval)};
       }},
  };
  for (const Case& c : cases) {
    CAPTURE(c.name);
    TSFM_CHECK_GRADCHECK(gradcheck(c.f, {x, y, gamma, beta}, {true, true, true, true}));
  }
}

TEST_CASE("layer ops: values of concat and slice") {
  Tensor<double> a({1, 1, 2, 2}, std::vector<double>{1, 2, 3, 4});
  Tensor<double> b({1, 2, 2, 2}, std::vector<double>{5, 6, 7, 8, 9, 10, 11, 12});
  V c = concat_channels(Vs{V(a), V(b)});
  CHECK(c.shape() == Shape{1, 3, 2, 2});
  CHECK(c.value()[4] == 5);
  CHECK(c.value()[11] == 12);
  V s = slice(c, 3, 1, 1);
  CHECK(s.shape() == Shape{1, 3, 2, 1});
  CHECK(s.value()[0] == 2);
  CHECK(s.value()[5] == 12);
}

TEST_CASE("layer op errors name the op and the shapes") {
  V x(Tensor<double>({2, 3, 4, 5}));
  Tensor<double> rm({3}), rv({3}, 1.0), r4({4});
  V g(Tensor<double>({3}, 1.0)), b(Tensor<double>({3})), g4(Tensor<double>({4}));
  CHECK_THROWS_WITH_AS(
      reflection_pad(x, 4),
      "reflection_pad: padding 4 must be non-negative and below H and W of (2, 3, 4, 5)", Error);
  CHECK_THROWS_WITH_AS(
      concat_channels(Vs{x, V(Tensor<double>({2, 1, 4, 6}))}),
      "concat_channels: input (2, 1, 4, 6) does not match (2, 3, 4, 5) in N, H or W", Error);
  CHECK_THROWS_WITH_AS(slice(x, 2, 3, 2), "slice: range [3, 5) is outside dim 2 of (2, 3, 4, 5)",
                       Error);
  CHECK_THROWS_WITH_AS(slice(x, 0, 0, 1), "slice: dim must be 1 (C), 2 (H) or 3 (W), got 0", Error);
  CHECK_THROWS_WITH_AS(
      batch_norm2d(x, g4, b, rm, rv, Mode::Train),
      doctest::Contains("batch_norm2d: input (2, 3, 4, 5) has 3 channels but gamma is (4)"), Error);
  CHECK_THROWS_WITH_AS(batch_norm2d(V(Tensor<double>({1, 3, 1, 1})), g, b, rm, rv, Mode::Train),
                       doctest::Contains("more than one value per channel"), Error);
  CHECK_THROWS_WITH_AS(max_pool2d(x, 3, 0, 1), doctest::Contains("max_pool2d: kernel 3, stride 0"),
                       Error);
  CHECK_THROWS_WITH_AS(upsample_nearest2(V(Tensor<double>({3, 4}))),
                       "upsample_nearest2: x must be (N, C, H, W), got (3, 4)", Error);
}

}  // namespace test_layers
