// The pairwise loss's fused chains (ops/photometric.hpp) against the composite of elementwise ops
// they replace: values and every gradient bit for bit in float and double, for each option;
// gradient checks of both ops on their own, over the images too; what they keep alive; errors.
#include <doctest/doctest.h>

#include <tsfm/loss/pairwise.hpp>
#include <tsfm/ops/photometric.hpp>

#include "test_util.hpp"

// Its own namespace: the tests of a layer compile as one translation unit.
namespace test_photometric {

using namespace tsfm;
using namespace tsfm::loss;

namespace {

// Images in [0, 1] with some values past 1 (the clamp's flat part reached), N × C × H × W.
template <class T>
Tensor<T> image(Index N, Index C, Index H, Index W, double phase) {
  Tensor<T> t({N, C, H, W});
  for (Index n = 0; n < N; ++n)
    for (Index c = 0; c < C; ++c)
      for (Index i = 0; i < H; ++i)
        for (Index j = 0; j < W; ++j)
          t.at(n, c, i, j) = T(0.5 + 0.3 * std::sin(0.37 * j + 0.23 * i + phase + c) +
                               0.25 * std::cos(0.19 * i - 0.11 * j + 2 * phase + n));
  return t;
}

template <class T>
Tensor<T> intrinsics(Index N, Index H, Index W) {
  Tensor<T> K({N, 3, 3});
  for (Index n = 0; n < N; ++n) {
    T* k = K.data() + n * 9;
    k[0] = T(0.9 * W), k[2] = T(W / 2.0 + 0.5), k[4] = T(0.92 * W), k[5] = T(H / 2.0 - 0.5);
    k[8] = 1;
  }
  return K;
}

struct Run {
  std::vector<Tensor<double>> values;  // photo, geometry, valid fraction
  std::vector<Tensor<double>> grads;   // of tgt, ref, tgt depth, ref depth, pose (empty: none)
};

template <class T>
Run run(bool fused, const PairwiseOptions& base, Index C, bool image_grads, bool with_extra) {
  const Index N = 2, H = 11, W = 13;
  Rng rng(7);
  Var<T> tgt(image<T>(N, C, H, W, 0), image_grads), ref(image<T>(N, C, H, W, 0.4), image_grads);
  Var<T> dt(Tensor<T>::uniform({N, 1, H, W}, rng, 2, 3), true);
  Var<T> dr(Tensor<T>::uniform({N, 1, H, W}, rng, 2, 3), true);
  Var<T> pose(Tensor<T>::normal({N, 6}, rng, 0, 0.03), true);
  Tensor<T> extra({N, 1, H, W}, T(1));
  for (Index i = 0; i < extra.numel(); i += 5) extra[i] = 0;
  PairwiseOptions o = base;
  o.fused = fused;
  const PairwiseLoss<T> r = pairwise_loss(tgt, ref, dt, dr, pose, intrinsics<T>(N, H, W), o,
                                          with_extra ? &extra : nullptr);
  // Weights other than 1, so that the two terms' gradients do not enter alike.
  backward<T>({r.photo, r.geometry}, {Tensor<T>(Shape{1}, T(0.7)), Tensor<T>(Shape{1}, T(1.3))});
  auto d = [](const Tensor<T>& t) {
    Tensor<double> o(t.shape());
    for (Index i = 0; i < t.numel(); ++i) o[i] = double(t[i]);
    return o;
  };
  Run out;
  out.values = {d(r.photo.value()), d(r.geometry.value()),
                Tensor<double>(Shape{1}, r.valid_fraction)};
  for (const Var<T>* v : {&tgt, &ref, &dt, &dr, &pose})
    out.grads.push_back(v->requires_grad() ? d(v->grad()) : Tensor<double>());
  return out;
}

template <class T>
void check_same_as_composite() {
  for (const double ssim : {0.0, 0.15, 1.0})
    for (const bool weight_mask : {false, true})
      for (const bool detach : {false, true})
        for (const bool auto_mask : {false, true})
          for (const Index C : {1, 3})
            for (const bool image_grads : {false, true}) {
              if (detach && !weight_mask) continue;
              CAPTURE(ssim);
              CAPTURE(weight_mask);
              CAPTURE(detach);
              CAPTURE(auto_mask);
              CAPTURE(C);
              CAPTURE(image_grads);
              PairwiseOptions o;
              o.ssim_weight = ssim, o.weight_mask = weight_mask, o.detach_weight_mask = detach;
              o.auto_mask = auto_mask;
              o.min_valid_fraction = 0.01;
              const bool extra = C == 3;
              const Run a = run<T>(true, o, C, image_grads, extra);
              const Run b = run<T>(false, o, C, image_grads, extra);
              for (std::size_t i = 0; i < a.values.size(); ++i)
                CHECK_IDENTICAL(a.values[i], b.values[i]);
              for (std::size_t i = 0; i < a.grads.size(); ++i) {
                CAPTURE(i);
                CHECK_IDENTICAL(a.grads[i], b.grads[i]);
              }
              CHECK(a.values[0][0] > 0);
            }
}

}  // namespace

TEST_CASE("pairwise_loss: the fused chains equal the composite bit for bit, every option") {
  SUBCASE("double") { check_same_as_composite<double>(); }
  SUBCASE("float") { check_same_as_composite<float>(); }
}

TEST_CASE("pairwise_loss: a nearly empty mask switches the fused terms off, as the composite") {
  PairwiseOptions o;
  o.min_valid_fraction = 0.99;
  const Run a = run<double>(true, o, 3, true, true);
  const Run b = run<double>(false, o, 3, true, true);
  CHECK(a.values[0][0] == 0);
  CHECK(a.values[1][0] == 0);
  for (std::size_t i = 0; i < a.grads.size(); ++i) CHECK_IDENTICAL(a.grads[i], b.grads[i]);
}

TEST_CASE("depth_inconsistency and photometric_mean: gradient checks in double") {
  const Index N = 2, C = 3, H = 7, W = 9;
  Rng rng(11);
  // Off the kinks: |t - w| away from 0 and 1, depths positive and unequal.
  const Tensor<double> t = Tensor<double>::uniform({N, C, H, W}, rng, 0.1, 0.9);
  Tensor<double> w = t;
  for (Index i = 0; i < w.numel(); ++i) w[i] += (i % 2 ? 0.05 : -0.05) + 0.1 * rng.uniform();
  Tensor<double> c = Tensor<double>::uniform({N, 1, H, W}, rng, 1, 2);
  Tensor<double> p = Tensor<double>::uniform({N, 1, H, W}, rng, 2.5, 4);
  Tensor<double> m({N, 1, H, W}, 1.0);
  for (Index i = 0; i < m.numel(); i += 4) m[i] = 0;
  GradcheckOptions g;
  g.rtol = 1e-6, g.atol = 1e-9;
  SUBCASE("depth_inconsistency") {
    auto f = [](const std::vector<Var<double>>& v) {
      return std::vector<Var<double>>{depth_inconsistency(v[0], v[1])};
    };
    TSFM_CHECK_GRADCHECK(gradcheck(f, {c, p}, {true, true}, g));
    TSFM_CHECK_GRADCHECK(gradcheck(f, {p, c}, {true, true}, g));
  }
  for (const double ssim : {0.0, 0.15})
    for (const bool weight : {false, true}) {
      CAPTURE(ssim);
      CAPTURE(weight);
      auto f = [&](const std::vector<Var<double>>& v) {
        std::optional<Var<double>> dd;
        if (weight) dd = depth_inconsistency(v[2], v[3]);
        return std::vector<Var<double>>{photometric_mean(v[0], v[1], dd, m, ssim)};
      };
      TSFM_CHECK_GRADCHECK(gradcheck(f, {t, w, c, p}, {true, true, weight, weight}, g));
    }
}

TEST_CASE("photometric_mean keeps its inputs and the error map only") {
  const Index N = 2, C = 3, H = 32, W = 40;
  Rng rng(5);
  const Index map = N * C * H * W * Index(sizeof(float));
  Var<float> t(image<float>(N, C, H, W, 0)), w(image<float>(N, C, H, W, 0.5), true);
  Var<float> c(Tensor<float>::uniform({N, 1, H, W}, rng, 1, 2), true);
  Var<float> p(Tensor<float>::uniform({N, 1, H, W}, rng, 2, 3), true);
  const Tensor<float> m({N, 1, H, W}, 1.f);
  const std::int64_t before = live_tensor_bytes();
  std::int64_t fused = 0, composite = 0;
  {
    const Var<float> dd = depth_inconsistency(c, p);
    const Var<float> l = photometric_mean(t, w, std::optional<Var<float>>(dd), m, 0.15);
    fused = live_tensor_bytes() - before;
  }
  {
    const Var<float> dd = clamp(abs(c - p) / (c + p), 0.f, 1.f);
    const Var<float> e = clamp(abs(t - w), 0.f, 1.f) * 0.85f + ssim_loss(t, w) * 0.15f;
    const Var<float> l = masked_mean(e * (1.f - dd), m);
    composite = live_tensor_bytes() - before;
  }
  // Fused: dd (a third of a map), the error map and the mask's copy (a third each).
  CHECK(fused <= map + map);
  CHECK(composite >= 8 * map);
}

TEST_CASE("photometric_mean and depth_inconsistency: errors name the op and the shapes") {
  const Var<float> a(Tensor<float>({1, 3, 4, 5})), b(Tensor<float>({1, 3, 4, 6}));
  const Var<float> d1(Tensor<float>({1, 1, 4, 5})), d2(Tensor<float>({1, 1, 4, 6}));
  const Tensor<float> m({1, 1, 4, 5}, 1.f), bad_m({1, 2, 4, 5}, 1.f);
  CHECK_THROWS_WITH(depth_inconsistency(d1, d2),
                    "depth_inconsistency: computed depth (1, 1, 4, 5) and projected depth "
                    "(1, 1, 4, 6) differ");
  CHECK_THROWS_WITH(photometric_mean(a, b, std::optional<Var<float>>(), m, 0.15),
                    "photometric_mean: target (1, 3, 4, 5) and warped (1, 3, 4, 6) differ");
  CHECK_THROWS_WITH(photometric_mean(a, a, std::optional<Var<float>>(d2), m, 0.15),
                    "photometric_mean: the weight mask must be (1, 1, 4, 5), got (1, 1, 4, 6)");
  CHECK_THROWS_WITH(photometric_mean(a, a, std::optional<Var<float>>(), m, 1.5),
                    "photometric_mean: ssim_weight must be in [0, 1], got 1.5");
  CHECK_THROWS_AS(photometric_mean(a, a, std::optional<Var<float>>(), bad_m, 0.15), Error);
}

}  // namespace test_photometric
