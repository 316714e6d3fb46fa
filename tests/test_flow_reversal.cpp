#include <algorithm>
#include <cmath>
#include <limits>
#include <tsfm/geometry/flow_reversal.hpp>

#include "test_util.hpp"

// Its own namespace: the tests of a layer compile as one translation unit.
namespace test_flow_reversal {

using namespace tsfm;
using test::check_fixture;
using V = Var<double>;
using Vs = std::vector<V>;

namespace {
// Moves every q = p + flow off the splat's kinks: its fractional part at least 1e-3 from 0 and 1.
void off_kinks(Tensor<double>& flow) {
  for (Index e = 0; e < flow.numel(); ++e) {
    const double f = flow[e] - std::floor(flow[e]);
    if (f < 2e-3) flow[e] += 3e-3;
    if (f > 1 - 2e-3) flow[e] -= 3e-3;
  }
}

Vs both(const SplatResult<double>& r) { return Vs{r.splat, r.weight}; }

// Fast against naive kernels (optionally depth-ordered), forward and backward with random
// upstream gradients on both outputs.
template <class T>
void check_fast_vs_naive(const Tensor<T>& values, const Tensor<T>& flow, const Tensor<T>* z,
                         double rtol) {
  const Index N = values.n(), H = values.h(), W = values.w();
  const T sigma = T(0.05);
  Tensor<T> sf(values.shape()), wf(Shape{N, 1, H, W}), sn(values.shape()), wn(Shape{N, 1, H, W});
  detail::SplatSaved<T> saved;
  detail::splat_forward(sf, wf, saved, values, flow, z, sigma);
  detail::splat_forward_naive(sn, wn, values, flow, z, sigma);
  TSFM_CHECK_CLOSE(sf, sn, rtol);
  TSFM_CHECK_CLOSE(wf, wn, rtol);
  Rng rng(44);
  const Tensor<T> gs = Tensor<T>::normal(values.shape(), rng);
  const Tensor<T> gw = Tensor<T>::normal(wf.shape(), rng);
  Tensor<T> dvf(values.shape()), dff(flow.shape()), dzf(wf.shape());
  Tensor<T> dvn(values.shape()), dfn(flow.shape()), dzn(wf.shape());
  detail::splat_backward(&dvf, &dff, z ? &dzf : nullptr, &gs, &gw, values, flow, z, sigma, saved);
  detail::splat_backward_naive(&dvn, &dfn, z ? &dzn : nullptr, &gs, &gw, values, flow, z, sigma);
  TSFM_CHECK_CLOSE(dvf, dvn, rtol);
  TSFM_CHECK_CLOSE(dff, dfn, rtol);
  TSFM_CHECK_CLOSE(dzf, dzn, rtol);
}
}  // namespace

TEST_CASE("flow_reversal matches the PyTorch fixture, fast and naive, in double and float") {
  for (SplatImpl impl : {SplatImpl::Fast, SplatImpl::Naive}) {
    CAPTURE(int(impl));
    check_fixture<double>(
        "flow_reversal", {"img", "flow"}, {"img", "flow"}, {"splat", "weight"},
        [impl](const Vs& v) { return both(flow_reversal(v[0], v[1], impl)); }, 1e-10);
    check_fixture<float>(
        "flow_reversal", {"img", "flow"}, {"img", "flow"}, {"splat", "weight"},
        [impl](const std::vector<Var<float>>& v) {
          const SplatResult<float> r = flow_reversal(v[0], v[1], impl);
          return std::vector<Var<float>>{r.splat, r.weight};
        },
        1e-5);
  }
}

TEST_CASE("flow_reversal helpers: the branch-free exp and floor match the library's") {
  double worst_f = 0, worst_d = 0;
  for (int e = 0; e <= 80000; ++e) {
    const double x = -e * 1e-3 - (e % 7) * 1.3e-7;  // [-80, 0], off the grid of round numbers
    const double ref = std::exp(x);
    worst_d = std::max(worst_d, std::abs(detail::exp_nonpositive(x) - ref) / ref);
    const float xf = float(x);
    const double ref_f = std::exp(double(xf));
    worst_f = std::max(worst_f, std::abs(double(detail::exp_nonpositive(xf)) - ref_f) / ref_f);
  }
  CHECK(worst_d < 4e-16);
  CHECK(worst_f < 1.2e-7);
  CHECK(detail::exp_nonpositive(0.0) == 1.0);
  CHECK(detail::exp_nonpositive(-0.0f) == 1.0f);
  for (double x : {-3.0, -2.5, -1e-9, 0.0, 1e-9, 0.5, 2.0, 7.999999, -321.25}) {
    CAPTURE(x);
    CHECK(detail::floor_small(x) == std::floor(x));
    CHECK(detail::floor_small(float(x)) == std::floor(float(x)));
  }
}

TEST_CASE("flow_reversal: one source pixel splats exp(-d²) onto its four neighbours") {
  Tensor<double> values({1, 1, 3, 4}), flow({1, 2, 3, 4});
  values.at(0, 0, 0, 1) = 2;
  flow.at(0, 0, 0, 1) = 1.25;  // q = (2.25, 0.5)
  flow.at(0, 1, 0, 1) = 0.5;
  for (Index e = 0; e < 12; ++e)
    if (e != 1) flow[e] = flow[12 + e] = 100;  // all other sources land outside
  const SplatResult<double> r = flow_reversal(V(values), V(flow));
  const double w00 = std::exp(-(0.25 + 0.0625)), w01 = std::exp(-(0.25 + 0.5625));
  CHECK(r.weight.value().at(0, 0, 0, 2) == doctest::Approx(w00));
  CHECK(r.weight.value().at(0, 0, 0, 3) == doctest::Approx(w01));
  CHECK(r.weight.value().at(0, 0, 1, 2) == doctest::Approx(w00));
  CHECK(r.weight.value().at(0, 0, 1, 3) == doctest::Approx(w01));
  CHECK(r.splat.value().at(0, 0, 1, 3) == doctest::Approx(2 * w01));
  CHECK(r.weight.value().vec().sum() == doctest::Approx(2 * (w00 + w01)));
}

TEST_CASE("flow_reversal: fast equals naive, with and without depth ordering, for 1-3 threads") {
  struct Case {
    const char* name;
    Shape values;
    double scale;     // flow = scale·N(0, 1)
    bool non_finite;  // some flows NaN or ±inf
  };
  const Case cases[] = {{"small flow", {2, 3, 6, 8}, 0.7, false},
                        {"large flow, many outside", {2, 2, 7, 5}, 4, false},
                        {"one image, sliced", {1, 2, 33, 17}, 2.5, false},
                        {"three images", {3, 1, 9, 11}, 1.5, true},
                        {"non-finite flows", {2, 2, 8, 8}, 2, true}};
  const int threads = max_threads();
  for (const Case& c : cases) {
    SUBCASE(c.name) {
      Rng rng(41);
      const Shape& s = c.values;
      const Tensor<double> values = Tensor<double>::normal(s, rng);
      Tensor<double> flow = Tensor<double>::normal({s[0], 2, s[2], s[3]}, rng, 0, c.scale);
      if (c.non_finite) {
        flow[3] = std::numeric_limits<double>::quiet_NaN();
        flow[flow.numel() - 5] = std::numeric_limits<double>::infinity();
        flow[s[2] * s[3] + 7] = -std::numeric_limits<double>::infinity();
      }
      const Tensor<double> z = Tensor<double>::uniform({s[0], 1, s[2], s[3]}, rng, 1, 3);
      for (int t : {1, 2, 3}) {
        CAPTURE(t);
        set_threads(t);
        check_fast_vs_naive<double>(values, flow, nullptr, 1e-12);
        check_fast_vs_naive<double>(values, flow, &z, 1e-12);
        check_fast_vs_naive<float>(values.cast<float>(), flow.cast<float>(), nullptr, 1e-5);
      }
      set_threads(threads);
    }
  }
}

TEST_CASE("flow_reversal: gradient checks") {
  struct Case {
    const char* name;
    Shape values;
    double shift, scale;  // flow = shift + scale·N(0, 1), along x and y
    bool same;            // values = flow, as the forward depth warp splats it
  };
  const Case cases[] = {{"inside", {2, 2, 5, 6}, 0, 0.8, false},
                        {"near and over the borders", {1, 3, 5, 6}, 2.5, 1.5, false},
                        {"mostly outside, holes", {2, 1, 4, 5}, 0, 6, false},
                        {"values = flow", {2, 2, 6, 5}, 0, 1.7, true}};
  for (const Case& c : cases) {
    SUBCASE(c.name) {
      Rng rng(42);
      const Shape& s = c.values;
      const Tensor<double> values = Tensor<double>::normal(s, rng);
      Tensor<double> flow = Tensor<double>::normal({s[0], 2, s[2], s[3]}, rng, c.shift, c.scale);
      off_kinks(flow);
      if (c.same) {
        TSFM_CHECK_GRADCHECK(
            gradcheck([](const Vs& v) { return both(flow_reversal(v[0], v[0])); }, {flow}, {true}));
      } else {
        TSFM_CHECK_GRADCHECK(gradcheck([](const Vs& v) { return both(flow_reversal(v[0], v[1])); },
                                       {values, flow}, {true, true}));
        TSFM_CHECK_GRADCHECK(
            gradcheck([](const Vs& v) { return Vs{flow_reversal(v[0], v[1]).weight}; },
                      {values, flow}, {false, true}));
        TSFM_CHECK_GRADCHECK(gradcheck(
            [](const Vs& v) { return Vs{flow_reversal(v[0], v[1], SplatImpl::Naive).splat}; },
            {values, flow}, {true, true}));
      }
    }
  }
}

TEST_CASE("flow_reversal: a NaN or infinite flow lands outside, with zero gradient") {
  Rng rng(43);
  Tensor<double> values = Tensor<double>::normal({1, 2, 5, 6}, rng);
  Tensor<double> flow = Tensor<double>::normal({1, 2, 5, 6}, rng, 0, 1);
  off_kinks(flow);
  const double nan = std::numeric_limits<double>::quiet_NaN();
  const double inf = std::numeric_limits<double>::infinity();
  struct Case {
    const char* name;
    double dx, dy;
  };
  const Case cases[] = {{"NaN dx", nan, 0.3},
                        {"NaN dy", 0.2, nan},
                        {"+inf", inf, 0.1},
                        {"-inf dy", 0.4, -inf},
                        {"huge", 1e30, -1e30}};
  const Index p = 2 * 6 + 3;  // source pixel (2, 3)
  for (const Case& c : cases) {
    SUBCASE(c.name) {
      for (SplatImpl impl : {SplatImpl::Fast, SplatImpl::Naive}) {
        CAPTURE(int(impl));
        Tensor<double> bad = flow;
        bad[p] = c.dx;
        bad[30 + p] = c.dy;
        // The reference: the same source sent far outside with zero values.
        Tensor<double> far = flow, quiet = values;
        far[p] = far[30 + p] = 50;
        quiet[p] = quiet[30 + p] = 0;
        V v(values, true), f(bad, true);
        const SplatResult<double> r = flow_reversal(v, f, impl);
        const SplatResult<double> e = flow_reversal(V(quiet), V(far), impl);
        TSFM_CHECK_CLOSE(r.splat.value(), e.splat.value(), 1e-15);
        TSFM_CHECK_CLOSE(r.weight.value(), e.weight.value(), 1e-15);
        const Tensor<double> one_s(r.splat.shape(), 1.0), one_w(r.weight.shape(), 1.0);
        backward<double>({r.splat, r.weight}, {one_s, one_w});
        CHECK(v.grad()[p] == 0);
        CHECK(v.grad()[30 + p] == 0);
        CHECK(f.grad()[p] == 0);
        CHECK(f.grad()[30 + p] == 0);
        CHECK(v.grad().vec().allFinite());
        CHECK(f.grad().vec().allFinite());
      }
    }
  }
}

TEST_CASE("flow_reversal: results repeat exactly run to run") {
  Rng rng(45);
  const Tensor<float> values = Tensor<float>::normal({1, 2, 40, 30}, rng);
  const Tensor<float> flow = Tensor<float>::normal({1, 2, 40, 30}, rng, 0, 3);
  auto run = [&] {
    Var<float> v(values, true), f(flow, true);
    const SplatResult<float> r = flow_reversal(v, f);
    backward<float>({r.splat, r.weight}, {values, Tensor<float>(r.weight.shape(), 1.0f)});
    return std::vector<Tensor<float>>{r.splat.value(), r.weight.value(), v.grad(), f.grad()};
  };
  const auto a = run(), b = run();
  for (std::size_t k = 0; k < a.size(); ++k) CHECK((a[k].vec() == b[k].vec()).all());
}

TEST_CASE("flow_reversal errors name the op and the shapes") {
  const V values(Tensor<double>({2, 3, 4, 5}));
  CHECK_THROWS_WITH_AS(
      flow_reversal(values, V(Tensor<double>({2, 3, 4, 5}))),
      "flow_reversal: flow must be (N, 2, H, W) for values (2, 3, 4, 5), got (2, 3, 4, 5)", Error);
  CHECK_THROWS_WITH_AS(
      flow_reversal(values, V(Tensor<double>({1, 2, 4, 5}))),
      "flow_reversal: flow must be (N, 2, H, W) for values (2, 3, 4, 5), got (1, 2, 4, 5)", Error);
  CHECK_THROWS_WITH_AS(flow_reversal(V(Tensor<double>({3, 4, 5})), V(Tensor<double>({3, 2, 4, 5}))),
                       "flow_reversal: values must be (N, C, H, W), got (3, 4, 5)", Error);
}

}  // namespace test_flow_reversal
