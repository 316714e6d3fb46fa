// Batch norm folded into the convs (nn/fold_bn.hpp): one conv → bn pair, with and without a conv
// bias, and whole DispResNet and PoseResNet against their eval-mode forward, on random running
// statistics, γ and β, in float and double; the copy owns its tensors and records no tape; errors.
#include <doctest/doctest.h>

#include <algorithm>
#include <cmath>
#include <string>
#include <tsfm/nn/fold_bn.hpp>
#include <tsfm/ops/batchnorm.hpp>
#include <tsfm/ops/conv.hpp>
#include <type_traits>
#include <vector>

#include "test_util.hpp"

// Its own namespace: the tests of a layer compile as one translation unit.
namespace test_fold_bn {

using namespace tsfm;

namespace {
bool ends_with(const std::string& s, const std::string& suffix) {
  return s.size() >= suffix.size() &&
         s.compare(s.size() - suffix.size(), suffix.size(), suffix) == 0;
}

// Every batch norm of a network (found by its state_dict names: the running statistics, and the
// vectors outside the decoders, γ and β) given running statistics, γ and β far from their initial
// 0, 1, 1, 0, γ of either sign, so that folding changes every weight and bias. Works on a
// BatchNorm2d alone too.
template <class T, class Net>
void randomise_bns(Net& net, std::uint64_t seed) {
  Rng rng(seed);
  net.visit("", [&](const std::string& name, nn::StateRef<T> r) {
    Tensor<T>& t = *r.tensor;
    if (t.rank() != 1 || name.find("decoder") != std::string::npos) return;
    for (Index i = 0; i < t.numel(); ++i) {
      double v;
      if (ends_with(name, "running_mean"))
        v = rng.uniform(-0.5, 0.5);
      else if (ends_with(name, "running_var"))
        v = rng.uniform(0.25, 4);
      else if (ends_with(name, "weight"))
        v = rng.uniform(0.5, 1.5) * (rng.uniform(0, 1) < 0.2 ? -1 : 1);
      else
        v = rng.uniform(-0.3, 0.3);
      t[i] = T(v);
    }
  });
}

// max |a - b| / max |b|
template <class T>
double rel_error(const Tensor<T>& a, const Tensor<T>& b) {
  REQUIRE(a.shape() == b.shape());
  double err = 0, scale = 0;
  for (Index i = 0; i < a.numel(); ++i) {
    err = std::max(err, std::abs(double(a[i]) - double(b[i])));
    scale = std::max(scale, std::abs(double(b[i])));
  }
  REQUIRE(scale > 0);
  return err / scale;
}

template <class T>
constexpr double tol() {
  return std::is_same<T, float>::value ? 1e-4 : 1e-12;
}
}  // namespace

TEST_CASE_TEMPLATE("fold_batch_norm: one conv and its batch norm are one conv with a bias", T,
                   float, double) {
  Rng rng(1);
  for (const bool with_bias : {false, true}) {
    CAPTURE(with_bias);
    const nn::Conv2d<T> conv(3, 5, 3, 2, 1, with_bias, nn::Init::TorchDefault, rng);
    nn::BatchNorm2d<T> bn(5);
    randomise_bns<T>(bn, 2);
    const Var<T> x(Tensor<T>::normal({2, 3, 9, 7}, rng));
    const Tensor<T> want = batch_norm2d(conv(x), bn.weight, bn.bias, bn.running_mean,
                                        bn.running_var, Mode::Eval, 0.1, 1e-5)
                               .value();
    const nn::Conv2d<T> folded = nn::fold_conv_bn(conv, bn);
    REQUIRE(folded.bias.defined());
    CHECK(rel_error(folded(x).value(), want) < tol<T>());
    // By hand for one output channel: w' = s·w, b' = β + s·(b - mean).
    const double s = double(bn.weight.value()[2]) / std::sqrt(double(bn.running_var[2]) + 1e-5);
    const double b = with_bias ? double(conv.bias.value()[2]) : 0;
    CHECK(double(folded.weight.value().at(2, 1, 0, 2)) ==
          doctest::Approx(s * double(conv.weight.value().at(2, 1, 0, 2))).epsilon(1e-6));
    CHECK(double(folded.bias.value()[2]) ==
          doctest::Approx(double(bn.bias.value()[2]) + s * (b - double(bn.running_mean[2])))
              .epsilon(1e-6));
  }
}

TEST_CASE_TEMPLATE("fold_batch_norm: DispResNet equals its eval-mode forward up to rounding", T,
                   float, double) {
  nn::DispResNet<T> net(1, 3);  // in train mode: folding gives the eval-mode function regardless
  randomise_bns<T>(net, 4);
  Rng rng(5);
  const Var<T> x(Tensor<T>::normal({2, 1, 64, 96}, rng));
  const nn::FoldedDispResNet<T> folded = nn::fold_batch_norm(net);
  CHECK(net.mode == Mode::Train);

  std::array<Var<T>, 5> f_want;
  std::vector<Var<T>> d_want;
  {
    NoGradGuard ng;
    const nn::ModeGuard eval(Mode::Eval, &net);
    f_want = net.encoder(x, Mode::Eval);
    d_want = net(x);
  }
  // No NoGradGuard: the folded network's tensors are not parameters, so nothing is recorded.
  const std::array<Var<T>, 5> f = folded.encoder(x);
  const std::vector<Var<T>> d = folded(x);
  CHECK_FALSE(d[0].requires_grad());
  for (int i = 0; i < 5; ++i) {
    CAPTURE(i);
    CHECK(rel_error(f[static_cast<std::size_t>(i)].value(),
                    f_want[static_cast<std::size_t>(i)].value()) < tol<T>());
    // The features are not all cut off by the relus.
    CHECK(f[static_cast<std::size_t>(i)].value().vec().maxCoeff() > 0);
  }
  REQUIRE(d.size() == 4);
  for (std::size_t s = 0; s < 4; ++s) {
    CAPTURE(s);
    CHECK(rel_error(d[s].value(), d_want[s].value()) < tol<T>());
  }

  // The copy owns its tensors: changing the source afterwards does not reach it.
  const Tensor<T> before = d[0].value();
  net.encoder.conv1.weight.mutable_value().vec() *= T(2);
  net.decoder[12].conv.bias.mutable_value().vec() += T(1);
  net.encoder.bn1.running_mean.vec() += T(1);
  CHECK(test::mismatch(folded(x)[0].value(), before, 0).empty());
}

TEST_CASE_TEMPLATE("fold_batch_norm: PoseResNet equals its eval-mode forward up to rounding", T,
                   float, double) {
  nn::PoseResNet<T> net(1, 6);
  net.set_output_scale(0.05);  // a reparametrised last conv folds as it is
  randomise_bns<T>(net, 7);
  Rng rng(8);
  const Var<T> a(Tensor<T>::normal({2, 1, 64, 64}, rng)), b(Tensor<T>::normal({2, 1, 64, 64}, rng));
  const nn::FoldedPoseResNet<T> folded = nn::fold_batch_norm(net);
  Tensor<T> want;
  {
    NoGradGuard ng;
    const nn::ModeGuard eval(Mode::Eval, &net);
    want = net(a, b).value();
  }
  const Tensor<T> got = folded(a, b).value();
  REQUIRE(got.shape() == Shape{2, 6});
  CHECK(rel_error(got, want) < tol<T>());
}

TEST_CASE("fold_batch_norm: the folded tensors carry the conv names; errors name what is wrong") {
  nn::DispResNet<float> net(1, 9);
  nn::FoldedDispResNet<float> folded = nn::fold_batch_norm(net);
  std::vector<std::string> names;
  folded.visit("", [&](const std::string& n, nn::StateRef<float>) { names.push_back(n); });
  CHECK(names.front() == "encoder.encoder.conv1.weight");
  CHECK(names[1] == "encoder.encoder.conv1.bias");
  CHECK(std::find(names.begin(), names.end(), "encoder.encoder.layer2.0.downsample.0.bias") !=
        names.end());
  CHECK(names.back() == "decoder.decoder.13.conv.bias");
  // Every conv of the source, each with a bias now; no batch-norm entries.
  Index convs = 0;
  net.visit("", [&](const std::string& n, nn::StateRef<float> r) {
    convs += ends_with(n, "weight") && r.tensor->rank() == 4;
  });
  CHECK(Index(names.size()) == 2 * convs);

  const Var<float> rgb(Tensor<float>({1, 3, 64, 64}));
  CHECK_THROWS_WITH_AS(folded(rgb),
                       "FoldedResNet18Encoder: input (1, 3, 64, 64) has 3 channels, the encoder "
                       "takes 1",
                       Error);
  Rng rng(2);
  const nn::Conv2d<float> conv(3, 4, 1, 1, 0, false, nn::Init::TorchDefault, rng);
  CHECK_THROWS_WITH_AS(nn::fold_conv_bn(conv, nn::BatchNorm2d<float>(5)),
                       doctest::Contains("fold_batch_norm: conv weight (4, 3, 1, 1) has 4 output "
                                         "channels but the batch norm's gamma is (5)"),
                       Error);
}

}  // namespace test_fold_bn
