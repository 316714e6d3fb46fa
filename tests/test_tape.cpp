#include <tsfm/core/recompute.hpp>
#include <tsfm/ops/activation.hpp>
#include <tsfm/ops/batchnorm.hpp>
#include <tsfm/ops/conv.hpp>
#include <tsfm/ops/elementwise.hpp>
#include <tsfm/ops/pool.hpp>
#include <tsfm/ops/reduce.hpp>

#include "test_util.hpp"

// Its own namespace: the tests of a layer compile as one translation unit.
namespace test_tape {

using namespace tsfm;

TEST_CASE("tape: gradients of a small graph, accumulation and zero_grad") {
  auto a = parameter(Tensor<double>({3}, std::vector<double>{1, 2, 3}));
  auto b = parameter(Tensor<double>({3}, std::vector<double>{4, 5, 6}));
  // L = sum(a·b + a²) -> dL/da = b + 2a, dL/db = a
  auto loss = [&] { return sum(a * b + square(a)); };
  Var<double> l = loss();
  CHECK(l.value()[0] == doctest::Approx(4 + 10 + 18 + 1 + 4 + 9));
  l.backward();
  CHECK(a.grad()[0] == 6);
  CHECK(a.grad()[2] == 12);
  CHECK(b.grad()[1] == 2);
  loss().backward();  // accumulates
  CHECK(a.grad()[0] == 12);
  CHECK(b.grad()[1] == 4);
  a.zero_grad();
  b.zero_grad();
  loss().backward();
  CHECK(a.grad()[0] == 6);
  CHECK(b.grad()[1] == 2);
}

TEST_CASE("tape: a value used twice receives both gradients") {
  auto x = parameter(Tensor<double>({2}, std::vector<double>{3, -1}));
  Var<double> y = exp(x);
  sum(y * y + y).backward();  // d/dx (e^2x + e^x) = 2e^2x + e^x
  CHECK(x.grad()[0] == doctest::Approx(2 * std::exp(6.0) + std::exp(3.0)));
  CHECK(x.grad()[1] == doctest::Approx(2 * std::exp(-2.0) + std::exp(-1.0)));
}

TEST_CASE("tape: constants get no gradient and record nothing") {
  Var<double> c(Tensor<double>({2}, 1.0));
  auto p = parameter(Tensor<double>({2}, 2.0));
  Var<double> k = c * c;
  CHECK(!k.requires_grad());
  CHECK(k.node()->inputs.empty());
  Var<double> m = k * p;
  CHECK(m.requires_grad());
  CHECK(m.node()->inputs.size() == 2);
  sum(m).backward();
  CHECK(!c.has_grad());
  CHECK(p.grad()[0] == 1);
}

TEST_CASE("tape: no-grad mode records nothing and saves nothing") {
  auto p = parameter(Tensor<double>({4}, 0.5));
  {
    NoGradGuard guard;
    CHECK(!grad_enabled());
    Var<double> y = sigmoid(p * p);
    CHECK(!y.requires_grad());
    CHECK(y.node()->inputs.empty());
    CHECK(!y.node()->backward);
  }
  CHECK(grad_enabled());
  CHECK(sigmoid(p).requires_grad());
}

TEST_CASE("tape: backward frees the graph and needs a one-element root") {
  auto p = parameter(Tensor<double>({1, 1, 4, 4}, 0.5));
  Var<double> h = relu(p * p);
  Var<double> l = mean(h);
  CHECK(h.node()->backward);
  l.backward();
  CHECK(!h.node()->backward);
  CHECK(h.node()->inputs.empty());
  CHECK(!h.has_grad());
  CHECK(p.has_grad());
  CHECK_THROWS_WITH_AS(h.backward(), "backward: needs a one-element result, got (1, 1, 4, 4)",
                       Error);
}

TEST_CASE("tape: 100 training steps keep memory flat") {
  Rng rng(3);
  auto w = parameter(Tensor<float>::normal({8, 3, 3, 3}, rng, 0, 0.1));
  auto g = parameter(Tensor<float>({8}, 1.f));
  auto b = parameter(Tensor<float>({8}, 0.f));
  Tensor<float> rm({8}), rv({8}, 1.f);
  const Tensor<float> x = Tensor<float>::normal({2, 3, 16, 16}, rng);
  auto step = [&] {
    Var<float> h = conv2d(Var<float>(x), w, {1, 1});
    h = relu(batch_norm2d(h, g, b, rm, rv, Mode::Train));
    Var<float> l = mean(square(max_pool2d(h)));
    l.backward();
    for (Var<float>* p : {&w, &g, &b}) {
      p->mutable_value().vec() -= 0.01f * p->grad().vec();
      p->zero_grad();
    }
    return l.value()[0];
  };
  step();
  const auto base = live_tensor_bytes();
  float first = step(), last = 0;
  for (int i = 0; i < 100; ++i) {
    last = step();
    REQUIRE(live_tensor_bytes() == base);
  }
  CHECK(last < first);  // and it learns
}

TEST_CASE("tape: recompute gives the direct gradients, with several outputs and unused ones") {
  auto w = parameter(Tensor<double>({3}, std::vector<double>{0.5, -1.5, 2}));
  auto x = parameter(Tensor<double>({3}, std::vector<double>{1, 2, -0.25}));
  Var<double> c(Tensor<double>({3}, 0.75));  // an input that needs no gradient
  // Three outputs from the inputs and a captured parameter; the third is never used.
  const auto f = [&](const std::vector<Var<double>>& in) {
    Var<double> h = sigmoid(in[0] * w) + in[1];
    return std::vector<Var<double>>{square(h), exp(h * w), h};
  };
  const auto loss = [](const std::vector<Var<double>>& o) { return sum(o[0] * o[1]) + sum(o[1]); };
  loss(f({x, c})).backward();
  const Tensor<double> gw = w.grad(), gx = x.grad();
  w.zero_grad();
  x.zero_grad();
  const std::vector<Var<double>> r = recompute<double>("f", {x, c}, f);
  REQUIRE(r.size() == 3);
  CHECK(r[0].node()->inputs.size() == 2);  // only the inputs are kept, not h
  CHECK(test::mismatch(r[2].value(), f({x, c})[2].value(), 0).empty());
  loss(r).backward();
  CHECK(test::mismatch(w.grad(), gw, 0).empty());
  CHECK(test::mismatch(x.grad(), gx, 0).empty());
  CHECK(!c.has_grad());
  {
    NoGradGuard off;
    CHECK(!recompute<double>("f", {x, c}, f)[0].requires_grad());
  }
}

}  // namespace test_tape
