#include <tsfm/ops/activation.hpp>
#include <tsfm/ops/elementwise.hpp>
#include <tsfm/ops/reduce.hpp>

#include "test_util.hpp"

// Its own namespace: the tests of a layer compile as one translation unit.
namespace test_elementwise {

using namespace tsfm;
using test::check_fixture;

namespace {
// Random values kept at least `margin` away from each kink point.
Tensor<double> away_from(Tensor<double> t, std::initializer_list<double> kinks, double margin) {
  for (Index i = 0; i < t.numel(); ++i)
    for (double k : kinks)
      if (std::abs(t[i] - k) < margin) t[i] = k + (t[i] >= k ? margin : -margin);
  return t;
}
using V = Var<double>;
using Vs = std::vector<V>;
}  // namespace

TEST_CASE("elementwise binary ops: values and gradient checks, with channel broadcasting") {
  Rng rng(11);
  struct Op {
    const char* name;
    V (*f)(const V&, const V&);
    double (*ref)(double, double);
  };
  const Op ops[] = {
      {"add", [](const V& a, const V& b) { return a + b; },
       [](double a, double b) { return a + b; }},
      {"sub", [](const V& a, const V& b) { return a - b; },
       [](double a, double b) { return a - b; }},
      {"mul", [](const V& a, const V& b) { return a * b; },
       [](double a, double b) { return a * b; }},
      {"div", [](const V& a, const V& b) { return a / b; },
       [](double a, double b) { return a / b; }},
  };
  const std::pair<Shape, Shape> shapes[] = {{{2, 3, 4, 5}, {2, 3, 4, 5}},
                                            {{2, 3, 4, 5}, {2, 1, 4, 5}},
                                            {{2, 1, 4, 5}, {2, 3, 4, 5}},
                                            {{7}, {7}}};
  for (const Op& op : ops)
    for (const auto& [sa, sb] : shapes) {
      CAPTURE(op.name);
      CAPTURE(sa.str());
      CAPTURE(sb.str());
      Tensor<double> a = Tensor<double>::normal(sa, rng);
      Tensor<double> b = away_from(Tensor<double>::normal(sb, rng), {0.0}, 0.3);
      V out = op.f(V(a), V(b));
      const bool bb = sb.rank() == 4 && sb[1] == 1 && sa[1] != 1;
      const bool ab = sa.rank() == 4 && sa[1] == 1 && sb[1] != 1;
      const Index C = out.shape().rank() == 4 ? out.shape()[1] : 1,
                  HW = out.shape().numel() / (sa[0] * C);
      const Index n0 = out.shape().numel() - 1, nn = n0 / (C * HW), p = n0 % HW;
      const Index ia = ab ? nn * HW + p : n0, ib = bb ? nn * HW + p : n0;
      CHECK(out.value()[n0] == doctest::Approx(op.ref(a[ia], b[ib])));
      TSFM_CHECK_GRADCHECK(
          gradcheck([&](const Vs& v) { return Vs{op.f(v[0], v[1])}; }, {a, b}, {true, true}));
    }
}

TEST_CASE("elementwise unary ops, scalar forms and activations: gradient checks") {
  Rng rng(12);
  struct Op {
    const char* name;
    V (*f)(const V&);
    std::initializer_list<double> kinks;
  };
  const Op ops[] = {
      {"abs", [](const V& x) { return abs(x); }, {0.0}},
      {"clamp", [](const V& x) { return clamp(x, -0.5, 0.7); }, {-0.5, 0.7}},
      {"exp", [](const V& x) { return exp(x); }, {}},
      {"square", [](const V& x) { return square(x); }, {}},
      {"reciprocal", [](const V& x) { return reciprocal(x); }, {0.0}},
      {"x+s", [](const V& x) { return x + 2.5; }, {}},
      {"s-x", [](const V& x) { return 2.5 - x; }, {}},
      {"x*s", [](const V& x) { return x * -1.5; }, {}},
      {"x/s", [](const V& x) { return x / 4.0; }, {}},
      {"s/x", [](const V& x) { return 3.0 / x; }, {0.0}},
      {"-x", [](const V& x) { return -x; }, {}},
      {"relu", [](const V& x) { return relu(x); }, {0.0}},
      {"elu", [](const V& x) { return elu(x); }, {0.0}},
      {"sigmoid", [](const V& x) { return sigmoid(x); }, {}},
  };
  for (const Op& op : ops) {
    CAPTURE(op.name);
    Tensor<double> x = away_from(Tensor<double>::normal({2, 3, 4, 5}, rng), op.kinks, 0.05);
    TSFM_CHECK_GRADCHECK(gradcheck([&](const Vs& v) { return Vs{op.f(v[0])}; }, {x}, {true}));
  }
}

TEST_CASE("elementwise unary ops: values, and PyTorch's gradient at the kinks") {
  Tensor<double> t({5}, std::vector<double>{-2, -0.5, 0, 0.7, 3});
  auto x = parameter(t);
  CHECK(clamp(x, -0.5, 0.7)
            .value()
            .vec()
            .isApprox(Tensor<double>({5}, std::vector<double>{-0.5, -0.5, 0, 0.7, 0.7}).vec()));
  sum(clamp(x, -0.5, 0.7)).backward();  // bounds are inclusive
  CHECK(x.grad().vec().isApprox(Tensor<double>({5}, std::vector<double>{0, 1, 1, 1, 0}).vec()));
  x.zero_grad();
  sum(abs(x) + relu(x)).backward();  // abs'(0) = relu'(0) = 0
  CHECK(x.grad().vec().isApprox(Tensor<double>({5}, std::vector<double>{-1, -1, 0, 2, 2}).vec()));
  CHECK(elu(x).value()[0] == doctest::Approx(std::expm1(-2.0)));
  CHECK(sigmoid(x).value()[4] == doctest::Approx(1 / (1 + std::exp(-3.0))));
  CHECK(reciprocal(x).value()[4] == doctest::Approx(1 / 3.0));
}

TEST_CASE("elu matches the PyTorch fixture") {
  auto f = [](const auto& v) { return std::vector{elu(v[0])}; };
  check_fixture<double>("elu", {"x"}, {"x"}, {"out"}, f, 1e-12);
  check_fixture<float>("elu", {"x"}, {"x"}, {"out"}, f, 1e-6);
}

TEST_CASE("scale_by: a learned scalar scale, of all elements or of a leading part of each row") {
  Rng rng(41);
  const Tensor<double> x = Tensor<double>::normal({2, 1, 4, 5}, rng);
  const Tensor<double> s({1}, std::vector<double>{1.7});
  TSFM_CHECK_GRADCHECK(
      gradcheck([&](const Vs& v) { return Vs{scale_by(v[0], v[1])}; }, {x, s}, {true, true}));
  const Tensor<double> p = Tensor<double>::normal({3, 6}, rng);
  TSFM_CHECK_GRADCHECK(
      gradcheck([&](const Vs& v) { return Vs{scale_by(v[0], v[1], 6, 3)}; }, {p, s}, {true, true}));
  const V y = scale_by(V(p), V(s), 6, 3);
  CHECK(y.value()[2] == doctest::Approx(1.7 * p[2]));  // a translation
  CHECK(y.value()[3] == p[3]);                         // a rotation, passed through
  // Against PyTorch.
  const auto all = [](const auto& v) { return std::vector{scale_by(v[0], v[1])}; };
  check_fixture<double>("scale_by", {"x", "s"}, {"x", "s"}, {"out"}, all, 1e-12);
  check_fixture<float>("scale_by", {"x", "s"}, {"x", "s"}, {"out"}, all, 1e-6);
  const auto part = [](const auto& v) { return std::vector{scale_by(v[0], v[1], 6, 3)}; };
  check_fixture<double>("scale_by_translation", {"x", "s"}, {"x", "s"}, {"out"}, part, 1e-12);
  check_fixture<float>("scale_by_translation", {"x", "s"}, {"x", "s"}, {"out"}, part, 1e-6);
  // Bad shapes name the op.
  CHECK_THROWS_WITH(scale_by(V(p), V(p)),
                    "scale_by: the scale must hold one value, got shape (3, 6)");
  CHECK_THROWS_WITH(scale_by(V(p), V(s), 4, 3),
                    "scale_by: period 4 and count 3 do not divide 18 elements");
}

TEST_CASE("float elu's expm1 is within 2 ulp of the double one, and keeps -1, 0 and NaN") {
  // Every 2^-k down to 2^-140 (subnormals included), and a sweep of [-100, 0].
  auto ulps = [](float v) {
    const float got = detail::expm1_nonpositive(v);
    const float ref = static_cast<float>(std::expm1(static_cast<double>(v)));
    const double ulp = std::max(std::abs(std::nextafter(ref, 0.0f) - ref), 1e-45f);
    return std::abs(static_cast<double>(got) - std::expm1(static_cast<double>(v))) / ulp;
  };
  double worst = 0;
  for (int k = 0; k <= 140; ++k) worst = std::max(worst, ulps(-std::ldexp(1.0f, -k)));
  for (int i = 0; i <= 400000; ++i) worst = std::max(worst, ulps(-100.0f * i / 400000));
  CHECK(worst <= 2.0);
  CHECK(detail::expm1_nonpositive(-1000.0f) == -1.0f);
  CHECK(detail::expm1_nonpositive(-std::numeric_limits<float>::infinity()) == -1.0f);
  CHECK(detail::expm1_nonpositive(0.0f) == 0.0f);
  CHECK(std::isnan(detail::elu_value(std::numeric_limits<float>::quiet_NaN(), 1.0f)));
  CHECK(detail::elu_value(2.5f, 1.0f) == 2.5f);
  CHECK(detail::elu_value(-1.0f, 0.5f) == doctest::Approx(0.5 * std::expm1(-1.0)).epsilon(1e-7));
}

TEST_CASE("reductions: values and gradient checks") {
  Rng rng(13);
  Tensor<double> x = Tensor<double>::normal({2, 3, 4, 5}, rng);
  Tensor<double> mask({2, 1, 4, 5});
  for (Index i = 0; i < mask.numel(); ++i) mask[i] = rng.uniform() < 0.6 ? 1 : 0;
  Tensor<double> full_mask = Tensor<double>::uniform({2, 3, 4, 5}, rng);

  CHECK(sum(V(x)).value()[0] == doctest::Approx(x.vec().sum()));
  CHECK(mean(V(x)).value()[0] == doctest::Approx(x.vec().mean()));
  V mc = mean_channels(V(x));
  CHECK(mc.shape() == Shape{2, 1, 4, 5});
  CHECK(mc.value().at(1, 0, 2, 3) ==
        doctest::Approx((x.at(1, 0, 2, 3) + x.at(1, 1, 2, 3) + x.at(1, 2, 2, 3)) / 3));
  V mhw = mean_hw(V(x));
  CHECK(mhw.shape() == Shape{2, 3, 1, 1});
  CHECK(mhw.value().at(1, 2, 0, 0) == doctest::Approx(x.plane(1, 2).mean()));
  double num = 0, den = 0;
  for (Index n = 0; n < 2; ++n)
    for (Index c = 0; c < 3; ++c)
      for (Index i = 0; i < 20; ++i) {
        num += x[(n * 3 + c) * 20 + i] * mask[n * 20 + i];
        den += mask[n * 20 + i];
      }
  CHECK(masked_mean(V(x), mask).value()[0] == doctest::Approx(num / den));
  CHECK(masked_mean(V(x), mask, den).value()[0] == 0);  // at or below the minimum count: off
  CHECK(masked_mean(V(x), Tensor<double>(mask.shape())).value()[0] == 0);

  const std::pair<const char*, std::function<V(const V&)>> cases[] = {
      {"sum", [](const V& v) { return sum(v); }},
      {"mean", [](const V& v) { return mean(v); }},
      {"mean_channels", [](const V& v) { return mean_channels(v); }},
      {"mean_hw", [](const V& v) { return mean_hw(v); }},
      {"masked_mean broadcast", [&](const V& v) { return masked_mean(v, mask); }},
      {"masked_mean full", [&](const V& v) { return masked_mean(v, full_mask); }},
  };
  for (const auto& [name, f] : cases) {
    CAPTURE(name);
    TSFM_CHECK_GRADCHECK(gradcheck([&](const Vs& v) { return Vs{f(v[0])}; }, {x}, {true}));
  }
}

TEST_CASE("elementwise and reduction errors name the op and the shapes") {
  V a(Tensor<double>({2, 3, 4, 5})), b(Tensor<double>({2, 3, 4, 6})),
      m(Tensor<double>({2, 2, 4, 5}));
  CHECK_THROWS_WITH_AS(a + b,
                       "add: shapes (2, 3, 4, 5) and (2, 3, 4, 6) must be equal, or (N, C, H, W) "
                       "and (N, 1, H, W)",
                       Error);
  CHECK_THROWS_WITH_AS(a * m, doctest::Contains("mul: shapes (2, 3, 4, 5) and (2, 2, 4, 5)"),
                       Error);
  CHECK_THROWS_WITH_AS(clamp(a, 1.0, 0.0), "clamp: lower bound 1 is above upper bound 0", Error);
  CHECK_THROWS_WITH_AS(masked_mean(V(Tensor<double>({2, 1, 4, 5})), Tensor<double>({2, 3, 4, 5})),
                       "masked_mean: mask (2, 3, 4, 5) must broadcast to x (2, 1, 4, 5)", Error);
  CHECK_THROWS_WITH_AS(mean_channels(V(Tensor<double>({6}))),
                       "mean_channels: x must be (N, C, H, W), got (6)", Error);
}

}  // namespace test_elementwise
