// The fused ops of ops/fused.hpp against the unfused compositions they replace: values, every
// gradient and the running statistics bit for bit (float and double), gradient checks, what each
// keeps alive, their errors; and the networks built from them against the networks composed of
// the unfused ops.
#include <tsfm/nn/disp_resnet.hpp>
#include <tsfm/nn/pose_resnet.hpp>
#include <tsfm/ops/activation.hpp>
#include <tsfm/ops/elementwise.hpp>
#include <tsfm/ops/fused.hpp>

#include "net_util.hpp"
#include "test_util.hpp"

// Its own namespace: the tests of a layer compile as one translation unit.
namespace test_fused {

using namespace tsfm;

namespace {

std::string mode_name(Mode m) { return m == Mode::Train ? "train" : "eval"; }
std::string act_name(Activation a) {
  return a == Activation::Relu ? "relu" : a == Activation::Elu ? "elu" : "none";
}

template <class T>
Var<T> activate(const Var<T>& y, Activation act, double alpha) {
  if (act == Activation::Relu) return relu(y);
  if (act == Activation::Elu) return elu(y, T(alpha));
  return y;
}

template <class T>
double min_abs(const Tensor<T>& t) {
  double m = 1e300;
  for (Index i = 0; i < t.numel(); ++i) m = std::min(m, std::abs(double(t[i])));
  return m;
}

// ---- batch norm + relu -----------------------------------------------------------------------

struct BnCase {
  Index N, C, H, W;
  double momentum, eps;
};
const BnCase kBnCases[] = {{2, 3, 4, 5, 0.1, 1e-5},
                           {1, 4, 7, 3, 0.1, 1e-5},
                           {3, 2, 1, 1, 0.3, 1e-3},
                           {4, 16, 24, 20, 0.1, 1e-5}};

template <class T>
struct BnInputs {
  Tensor<T> x, identity, gamma, beta, mean, var, seed;
  BnInputs(const BnCase& c, Rng& rng)
      : x(Tensor<T>::normal({c.N, c.C, c.H, c.W}, rng, 0.3, 2)),
        identity(Tensor<T>::normal({c.N, c.C, c.H, c.W}, rng)),
        gamma(Tensor<T>::normal({c.C}, rng, 1, 0.5)),
        beta(Tensor<T>::normal({c.C}, rng, 0, 0.3)),
        mean(Tensor<T>::normal({c.C}, rng, 0, 0.2)),
        var(Tensor<T>::uniform({c.C}, rng, 0.5, 1.5)),
        seed(Tensor<T>::normal({c.N, c.C, c.H, c.W}, rng)) {}
};

// The unfused ops (fused = false) or the fused one on the same inputs; returns the output, the
// gradients of x, identity, gamma, beta and the running statistics.
template <class T>
std::vector<Tensor<T>> run_bn(const BnInputs<T>& in, const BnCase& c, Mode mode, bool add,
                              bool fused) {
  auto x = parameter(in.x), id = parameter(in.identity), g = parameter(in.gamma),
       b = parameter(in.beta);
  Tensor<T> rm = in.mean, rv = in.var;
  Var<T> y;
  if (fused)
    y = add ? batch_norm2d_add_relu(x, id, g, b, rm, rv, mode, c.momentum, c.eps)
            : batch_norm2d_relu(x, g, b, rm, rv, mode, c.momentum, c.eps);
  else if (add)
    y = relu(batch_norm2d(x, g, b, rm, rv, mode, c.momentum, c.eps) + id);
  else
    y = relu(batch_norm2d(x, g, b, rm, rv, mode, c.momentum, c.eps));
  const Tensor<T> out = y.value();
  backward<T>({y}, {in.seed});
  return {out, x.grad(), id.grad(), g.grad(), b.grad(), rm, rv};
}

template <class T>
void check_bn_identical(Rng& rng) {
  const char* names[] = {"out",   "dx",           "didentity",  "dgamma",
                         "dbeta", "running_mean", "running_var"};
  for (const BnCase& c : kBnCases)
    for (Mode mode : {Mode::Train, Mode::Eval})
      for (bool add : {false, true}) {
        const std::string shape = Shape{c.N, c.C, c.H, c.W}.str();
        CAPTURE(shape);
        const std::string mode_s = mode_name(mode);
        CAPTURE(mode_s);
        CAPTURE(add);
        const BnInputs<T> in(c, rng);
        const std::vector<Tensor<T>> ref = run_bn(in, c, mode, add, false);
        const std::vector<Tensor<T>> got = run_bn(in, c, mode, add, true);
        for (std::size_t k = 0; k < ref.size(); ++k) {
          CAPTURE(names[k]);
          CHECK_IDENTICAL(got[k], ref[k]);
        }
      }
}

// ---- conv + activation -----------------------------------------------------------------------

struct ConvCase {
  Index N, Cx, Cs, Hx, Wx, Cout, k;
  FusedConvArgs a;
  bool bias;
};
// Hx, Wx: of x, before any upsampling. The last cases are past conv2d's stacked-batch limit
// (Ho·Wo > 1024), so they take its banded path; N = 1 never stacks.
const ConvCase kConvCases[] = {
    {2, 3, 0, 6, 7, 4, 3, {1, 1, ConvPadding::Reflect, Activation::Elu, false}, true},
    {2, 3, 5, 4, 5, 4, 3, {1, 1, ConvPadding::Reflect, Activation::Elu, true}, true},
    {1, 2, 0, 5, 4, 3, 3, {1, 1, ConvPadding::Reflect, Activation::None, true}, true},
    {3, 2, 3, 6, 6, 2, 3, {1, 2, ConvPadding::Reflect, Activation::Relu, false}, true},
    {2, 3, 0, 7, 6, 4, 3, {2, 1, ConvPadding::Reflect, Activation::Elu, false}, false},
    {2, 4, 0, 9, 8, 5, 3, {2, 1, ConvPadding::Zeros, Activation::Relu, false}, false},
    {2, 3, 0, 8, 8, 4, 1, {1, 0, ConvPadding::Zeros, Activation::Relu, false}, true},
    {2, 3, 2, 5, 4, 4, 3, {1, 1, ConvPadding::Zeros, Activation::Elu, true}, true},
    {2, 3, 0, 9, 7, 4, 7, {2, 3, ConvPadding::Zeros, Activation::None, false}, false},
    {2, 3, 0, 5, 5, 4, 3, {1, 0, ConvPadding::Reflect, Activation::Elu, false, 0.7}, true},
    {4, 8, 8, 20, 24, 8, 3, {1, 1, ConvPadding::Reflect, Activation::Elu, true}, true},
    {1, 4, 4, 20, 24, 6, 3, {1, 1, ConvPadding::Reflect, Activation::Relu, true}, true},
    {3, 6, 0, 36, 34, 5, 3, {1, 1, ConvPadding::Reflect, Activation::Elu, false}, true},
};

template <class T>
struct ConvInputs {
  Tensor<T> x, skip, w, b;
  ConvInputs(const ConvCase& c, Rng& rng) {
    const Index s = c.a.upsample ? 2 : 1;
    x = Tensor<T>::normal({c.N, c.Cx, c.Hx, c.Wx}, rng);
    if (c.Cs) skip = Tensor<T>::normal({c.N, c.Cs, s * c.Hx, s * c.Wx}, rng);
    w = Tensor<T>::normal({c.Cout, c.Cx + c.Cs, c.k, c.k}, rng, 0, 0.3);
    b = Tensor<T>::normal({c.Cout}, rng);
  }
};

// act(conv2d(pad(concat(upsample?(x), skip?)))) from the unfused ops.
template <class T>
Var<T> conv_unfused(const Var<T>& x, const Var<T>& skip, const Var<T>& w, const Var<T>& b,
                    const FusedConvArgs& a) {
  Var<T> in = a.upsample ? upsample_nearest2(x) : x;
  if (skip.defined()) in = concat_channels(std::vector<Var<T>>{in, skip});
  const bool reflect = a.padding == ConvPadding::Reflect && a.pad > 0;
  if (reflect) in = reflection_pad(in, a.pad);
  return activate(conv2d(in, w, b, Conv2dArgs{a.stride, reflect ? 0 : a.pad}), a.act, a.alpha);
}

template <class T>
Var<T> conv_fused(const Var<T>& x, const Var<T>& skip, const Var<T>& w, const Var<T>& b,
                  const FusedConvArgs& a) {
  return skip.defined() ? conv2d_act(x, skip, w, b, a) : conv2d_act(x, w, b, a);
}

// Output and the gradients of x, skip, w, b.
template <class T>
std::vector<Tensor<T>> run_conv(const ConvInputs<T>& in, const ConvCase& c, bool fused) {
  auto x = parameter(in.x), w = parameter(in.w);
  Var<T> skip = c.Cs ? parameter(in.skip) : Var<T>();
  Var<T> b = c.bias ? parameter(in.b) : Var<T>();
  Var<T> y = fused ? conv_fused(x, skip, w, b, c.a) : conv_unfused(x, skip, w, b, c.a);
  Rng seed_rng(99);  // the same upstream gradient for both runs
  const Tensor<T> out = y.value();
  backward<T>({y}, {Tensor<T>::normal(y.shape(), seed_rng)});
  return {out, x.grad(), skip.defined() ? skip.grad() : Tensor<T>(), w.grad(),
          b.defined() ? b.grad() : Tensor<T>()};
}

template <class T>
void check_conv_identical(Rng& rng) {
  const char* names[] = {"out", "dx", "dskip", "dw", "db"};
  for (const ConvCase& c : kConvCases) {
    const std::string shape = Shape{c.N, c.Cx, c.Hx, c.Wx}.str();
    CAPTURE(shape);
    CAPTURE(c.Cs);
    CAPTURE(c.k);
    CAPTURE(c.a.stride);
    CAPTURE(c.a.pad);
    CAPTURE(c.a.padding == ConvPadding::Reflect);
    const std::string act_s = act_name(c.a.act);
    CAPTURE(act_s);
    CAPTURE(c.a.upsample);
    const ConvInputs<T> in(c, rng);
    const std::vector<Tensor<T>> ref = run_conv(in, c, false);
    const std::vector<Tensor<T>> got = run_conv(in, c, true);
    for (std::size_t k = 0; k < ref.size(); ++k) {
      CAPTURE(names[k]);
      CHECK_IDENTICAL(got[k], ref[k]);
    }
  }
}
}  // namespace

TEST_CASE("batch_norm2d_relu and batch_norm2d_add_relu equal the unfused ops bit for bit") {
  Rng rng(71);
  SUBCASE("double") { check_bn_identical<double>(rng); }
  SUBCASE("float") { check_bn_identical<float>(rng); }
}

TEST_CASE("conv2d_act equals act(conv2d(pad(concat(upsample(x), skip)))) bit for bit") {
  Rng rng(72);
  SUBCASE("double") { check_conv_identical<double>(rng); }
  SUBCASE("float") { check_conv_identical<float>(rng); }
}

TEST_CASE("fused ops with inputs that need no gradient equal the unfused ops") {
  // Each input in turn a constant: the fused backward skips its gradient and computes the rest.
  Rng rng(78);
  const ConvCase& c = kConvCases[1];  // upsample, skip, reflection, elu, bias
  const ConvInputs<float> in(c, rng);
  const Tensor<float> seed = Tensor<float>::normal({c.N, c.Cout, 2 * c.Hx, 2 * c.Wx}, rng);
  for (int frozen = 0; frozen < 4; ++frozen) {
    CAPTURE(frozen);
    std::vector<Tensor<float>> grads[2];
    for (int fused = 0; fused < 2; ++fused) {
      Var<float> v[4] = {Var<float>(in.x, frozen != 0), Var<float>(in.skip, frozen != 1),
                         Var<float>(in.w, frozen != 2), Var<float>(in.b, frozen != 3)};
      Var<float> y = fused ? conv_fused(v[0], v[1], v[2], v[3], c.a)
                           : conv_unfused(v[0], v[1], v[2], v[3], c.a);
      backward<float>({y}, {seed});
      for (int k = 0; k < 4; ++k)
        grads[fused].push_back(v[k].has_grad() ? v[k].grad() : Tensor<float>());
    }
    for (int k = 0; k < 4; ++k) {
      CAPTURE(k);
      CHECK(grads[1][k].empty() == (k == frozen));
      CHECK_IDENTICAL(grads[1][k], grads[0][k]);
    }
  }
  const BnCase& bc = kBnCases[0];
  const BnInputs<float> bn(bc, rng);
  for (int frozen = 0; frozen < 4; ++frozen) {
    CAPTURE(frozen);
    std::vector<Tensor<float>> grads[2];
    for (int fused = 0; fused < 2; ++fused) {
      Var<float> v[4] = {Var<float>(bn.x, frozen != 0), Var<float>(bn.identity, frozen != 1),
                         Var<float>(bn.gamma, frozen != 2), Var<float>(bn.beta, frozen != 3)};
      Tensor<float> rm = bn.mean, rv = bn.var;
      Var<float> y = fused ? batch_norm2d_add_relu(v[0], v[1], v[2], v[3], rm, rv, Mode::Train)
                           : relu(batch_norm2d(v[0], v[2], v[3], rm, rv, Mode::Train) + v[1]);
      backward<float>({y}, {bn.seed});
      for (int k = 0; k < 4; ++k)
        grads[fused].push_back(v[k].has_grad() ? v[k].grad() : Tensor<float>());
    }
    for (int k = 0; k < 4; ++k) {
      CAPTURE(k);
      CHECK(grads[1][k].empty() == (k == frozen));
      CHECK_IDENTICAL(grads[1][k], grads[0][k]);
    }
  }
}

TEST_CASE("fused batch norm: gradient checks off the relu kink") {
  Rng rng(73);
  GradcheckOptions opt;
  opt.atol = 1e-6;
  opt.rtol = 1e-5;
  for (Mode mode : {Mode::Train, Mode::Eval})
    for (bool add : {false, true}) {
      const std::string mode_s = mode_name(mode);
      CAPTURE(mode_s);
      CAPTURE(add);
      // Inputs whose pre-relu values all lie 1e-3 or more from the kink.
      Tensor<double> x, id, g, b;
      const Tensor<double> rm = Tensor<double>::normal({3}, rng, 0, 0.2);
      const Tensor<double> rv = Tensor<double>::uniform({3}, rng, 0.5, 1.5);
      bool found = false;
      for (int tries = 0; tries < 100 && !found; ++tries) {
        x = Tensor<double>::normal({2, 3, 4, 5}, rng);
        id = Tensor<double>::normal({2, 3, 4, 5}, rng);
        g = Tensor<double>::normal({3}, rng, 1, 0.3);
        b = Tensor<double>::normal({3}, rng, 0, 0.3);
        Tensor<double> m = rm, v = rv;
        NoGradGuard ng;
        Var<double> y = batch_norm2d(Var<double>(x), Var<double>(g), Var<double>(b), m, v, mode);
        if (add) y = y + Var<double>(id);
        found = min_abs(y.value()) > 1e-3;
      }
      REQUIRE(found);
      auto f = [&](const std::vector<Var<double>>& v) {
        Tensor<double> m = rm, s = rv;
        return std::vector<Var<double>>{
            add ? batch_norm2d_add_relu(v[0], v[3], v[1], v[2], m, s, mode)
                : batch_norm2d_relu(v[0], v[1], v[2], m, s, mode)};
      };
      TSFM_CHECK_GRADCHECK(gradcheck(f, {x, g, b, id}, {true, true, true, add}, opt));
    }
}

TEST_CASE("conv2d_act: gradient checks off the relu kink") {
  Rng rng(74);
  GradcheckOptions opt;
  opt.atol = 1e-6;
  opt.rtol = 1e-5;
  for (const ConvCase& c : kConvCases) {
    if (c.N * c.Cx * c.Hx * c.Wx > 400) continue;  // the small cases: every element is checked
    const std::string shape = Shape{c.N, c.Cx, c.Hx, c.Wx}.str();
    CAPTURE(shape);
    CAPTURE(c.Cs);
    const std::string act_s = act_name(c.a.act);
    CAPTURE(act_s);
    CAPTURE(c.a.upsample);
    ConvInputs<double> in(c, rng);
    for (int tries = 0; tries < 100; ++tries) {
      NoGradGuard ng;
      FusedConvArgs pre = c.a;
      pre.act = Activation::None;
      const Var<double> b = c.bias ? Var<double>(in.b) : Var<double>();
      const Var<double> skip = c.Cs ? Var<double>(in.skip) : Var<double>();
      if (c.a.act != Activation::Relu ||
          min_abs(conv_fused(Var<double>(in.x), skip, Var<double>(in.w), b, pre).value()) > 1e-3)
        break;
      in = ConvInputs<double>(c, rng);
    }
    auto f = [&](const std::vector<Var<double>>& v) {
      return std::vector<Var<double>>{
          conv_fused(v[0], c.Cs ? v[1] : Var<double>(), v[2], c.bias ? v[3] : Var<double>(), c.a)};
    };
    const Tensor<double> skip = c.Cs ? in.skip : Tensor<double>({1}, 0.0);
    TSFM_CHECK_GRADCHECK(
        gradcheck(f, {in.x, skip, in.w, in.b}, {true, c.Cs > 0, true, c.bias}, opt));
  }
}

TEST_CASE("fused ops keep only their output beyond their inputs") {
  Rng rng(75);
  auto x = parameter(Tensor<float>::normal({2, 6, 10, 12}, rng));
  auto skip = parameter(Tensor<float>::normal({2, 4, 20, 24}, rng));
  auto w = parameter(Tensor<float>::normal({5, 10, 3, 3}, rng));
  auto b = parameter(Tensor<float>::normal({5}, rng));
  auto g = parameter(Tensor<float>({6}, 1.0f)), beta = parameter(Tensor<float>({6}, 0.0f));
  Tensor<float> rm({6}), rv({6}, 1.0f);
  const auto bytes = [](const Var<float>& v) {
    return std::int64_t(v.value().numel() * sizeof(float));
  };
  std::int64_t before = live_tensor_bytes();
  Var<float> y = conv2d_act(x, skip, w, b, {1, 1, ConvPadding::Reflect, Activation::Elu, true});
  CHECK(live_tensor_bytes() - before == bytes(y));
  // The unfused chain keeps the upsampled copy, the concatenation, the padded copy and the
  // pre-activation as well.
  before = live_tensor_bytes();
  Var<float> y_ref =
      conv_unfused(x, skip, w, b, {1, 1, ConvPadding::Reflect, Activation::Elu, true});
  CHECK(live_tensor_bytes() - before > 3 * bytes(y_ref));
  before = live_tensor_bytes();
  Var<float> z = batch_norm2d_relu(x, g, beta, rm, rv, Mode::Train);
  CHECK(live_tensor_bytes() - before == bytes(z));
  before = live_tensor_bytes();
  Var<float> z2 = batch_norm2d_add_relu(x, z, g, beta, rm, rv, Mode::Train);
  CHECK(live_tensor_bytes() - before == bytes(z2));
}

TEST_CASE("fused ops: errors name the op and the shapes") {
  using V = Var<double>;
  V x(Tensor<double>({2, 3, 4, 4})), g(Tensor<double>({3}, 1.0)), b(Tensor<double>({3}));
  Tensor<double> rm({3}), rv({3}, 1.0), rm4({4}), rv4({4}, 1.0);
  CHECK_THROWS_WITH_AS(
      batch_norm2d_relu(x, V(Tensor<double>({4})), V(Tensor<double>({4})), rm4, rv4, Mode::Train),
      "batch_norm2d_relu: input (2, 3, 4, 4) has 3 channels but gamma is (4), beta "
      "(4), running_mean (4), running_var (4)",
      Error);
  CHECK_THROWS_WITH_AS(batch_norm2d_relu(V(Tensor<double>({3, 4})), g, b, rm, rv, Mode::Eval),
                       "batch_norm2d_relu: x must be (N, C, H, W), got (3, 4)", Error);
  CHECK_THROWS_WITH_AS(
      batch_norm2d_relu(V(Tensor<double>({1, 3, 1, 1})), g, b, rm, rv, Mode::Train),
      "batch_norm2d_relu: training needs more than one value per channel, got input (1, 3, 1, 1)",
      Error);
  CHECK_THROWS_WITH_AS(
      batch_norm2d_add_relu(x, V(Tensor<double>({2, 3, 4, 5})), g, b, rm, rv, Mode::Train),
      "batch_norm2d_add_relu: identity (2, 3, 4, 5) must match input (2, 3, 4, 4)", Error);
  CHECK_THROWS_WITH_AS(batch_norm2d_add_relu(x, x, g, V(Tensor<double>({2})), rm, rv, Mode::Train),
                       "batch_norm2d_add_relu: input (2, 3, 4, 4) has 3 channels but gamma is (3), "
                       "beta (2), running_mean (3), running_var (3)",
                       Error);

  V w(Tensor<double>({5, 3, 3, 3})), bias(Tensor<double>({5}));
  const FusedConvArgs reflect{1, 1, ConvPadding::Reflect, Activation::Elu};
  CHECK_THROWS_WITH_AS(conv2d_act(x, V(Tensor<double>({5, 4, 3, 3})), bias, reflect),
                       "conv2d_act: input has 3 channels but weight (5, 4, 3, 3) expects 4", Error);
  CHECK_THROWS_WITH_AS(conv2d_act(x, w, V(Tensor<double>({4})), reflect),
                       "conv2d_act: bias (4) must be (5) for weight (5, 3, 3, 3)", Error);
  CHECK_THROWS_WITH_AS(conv2d_act(x, w, bias, {0, 1}),
                       "conv2d_act: stride 0 must be >= 1 and padding 1 >= 0", Error);
  CHECK_THROWS_WITH_AS(conv2d_act(x, w, bias, {1, 4, ConvPadding::Reflect}),
                       "conv2d_act: reflection padding 4 must be below H and W of the input, 4×4",
                       Error);
  CHECK_THROWS_WITH_AS(
      conv2d_act(V(Tensor<double>({1, 3, 2, 2})), w, bias, {1, 0}),
      "conv2d_act: input of 2×2 with padding 0 is smaller than the kernel of weight (5, 3, 3, 3)",
      Error);
  CHECK_THROWS_WITH_AS(
      conv2d_act(x, w, bias, {1, 1, ConvPadding::Zeros, Activation::Elu, false, -0.5}),
      "conv2d_act: elu's alpha must be positive (its derivative is read from the output), got -0.5",
      Error);
  CHECK_THROWS_WITH_AS(conv2d_act(V(Tensor<double>({3, 4, 4})), w, bias, reflect),
                       "conv2d_act: input must be (N, C, H, W), got (3, 4, 4)", Error);
  // With a skip: its N, H, W against the (upsampled) input, and the channels of both.
  FusedConvArgs up = reflect;
  up.upsample = true;
  CHECK_THROWS_WITH_AS(
      conv2d_act(x, V(Tensor<double>({2, 2, 4, 4})), w, bias, up),
      "conv2d_act: skip (2, 2, 4, 4) does not match input (2, 3, 4, 4) upsampled in N, H or W",
      Error);
  CHECK_THROWS_WITH_AS(conv2d_act(x, V(Tensor<double>({2, 2, 8, 8})), w, bias, up),
                       "conv2d_act: input has 5 channels but weight (5, 3, 3, 3) expects 3", Error);
  CHECK_THROWS_WITH_AS(conv2d_act(x, V(Tensor<double>({2, 8})), w, bias, up),
                       "conv2d_act: skip must be (N, C, H, W), got (2, 8)", Error);
}

// ---- the networks ----------------------------------------------------------------------------

namespace {
// The networks' forward passes as they were composed before fusion, on the same modules.
template <class T>
Var<T> block_unfused(nn::BasicBlock<T>& b, const Var<T>& x, Mode mode) {
  Var<T> h = relu(b.bn1(b.conv1(x), mode));
  h = b.bn2(b.conv2(h), mode);
  return relu(h + (b.down_conv ? (*b.down_bn)((*b.down_conv)(x), mode) : x));
}

template <class T>
std::array<Var<T>, 5> encoder_unfused(nn::ResNet18Encoder<T>& e, const Var<T>& x, Mode mode) {
  std::array<Var<T>, 5> f;
  f[0] = relu(e.bn1(e.conv1(x), mode));
  Var<T> h = max_pool2d(f[0], 3, 2, 1);
  for (int l = 0; l < 4; ++l) {
    for (auto& block : e.layers[l]) h = block_unfused(block, h, mode);
    f[l + 1] = h;
  }
  return f;
}

template <class T>
std::vector<Var<T>> disp_unfused(nn::DispResNet<T>& net, const Var<T>& x) {
  const std::array<Var<T>, 5> f = encoder_unfused(net.encoder, x, net.mode);
  auto conv = [&](std::size_t k, const Var<T>& y) {
    return net.decoder[k].conv(reflection_pad(y, 1));
  };
  std::vector<Var<T>> disp(4);
  Var<T> y = f[4];
  for (int k = 0, i = 4; i >= 0; ++k, --i) {
    y = upsample_nearest2(elu(conv(2 * k, y)));
    if (i > 0) y = concat_channels(std::vector<Var<T>>{y, f[i - 1]});
    y = elu(conv(2 * k + 1, y));
    if (i < 4) disp[i] = sigmoid(conv(10 + i, y)) * T(10) + T(0.01);
  }
  return disp;
}

template <class T>
Var<T> pose_unfused(nn::PoseResNet<T>& net, const Var<T>& a, const Var<T>& b) {
  Var<T> f = encoder_unfused(net.encoder, concat_channels(std::vector<Var<T>>{a, b}), net.mode)[4];
  Var<T> o = relu(net.net[0](f));
  o = relu(net.net[1](o));
  o = relu(net.net[2](o));
  o = mean_hw(net.net[3](o)) * T(0.01);
  return reshape(o, {a.value().n(), 6});
}

// Every state entry of the network (parameters, their gradients, running statistics).
template <class T, class Net>
std::vector<std::pair<std::string, Tensor<T>>> state_and_grads(Net& net) {
  std::vector<std::pair<std::string, Tensor<T>>> s;
  net.visit("", [&](const std::string& name, nn::StateRef<T> r) {
    s.emplace_back(name, *r.tensor);
    if (r.is_param()) s.emplace_back("d " + name, r.param->grad());
  });
  return s;
}

// Two networks from one seed, one run fused and one unfused: outputs, every gradient and the
// running statistics bit for bit. (The gradient of a tensor with several consumers is a sum whose
// order follows the tape; the fused tape is the unfused one with chains contracted, and each
// fused backward adds into its inputs' gradients as the chain's first op did.)
template <class T, class Net, class Fused, class Unfused>
void check_net(Net& a, Net& b, Fused fused, Unfused unfused, const std::vector<Tensor<T>>& inputs) {
  std::vector<Var<T>> xa, xb;
  for (const auto& t : inputs) xa.push_back(parameter(t)), xb.push_back(parameter(t));
  const std::vector<Var<T>> oa = fused(a, xa), ob = unfused(b, xb);
  REQUIRE(oa.size() == ob.size());
  Rng rng(76);
  std::vector<Tensor<T>> seeds;
  for (std::size_t i = 0; i < oa.size(); ++i) {
    CAPTURE(i);
    CHECK_IDENTICAL(oa[i].value(), ob[i].value());
    seeds.push_back(Tensor<T>::normal(oa[i].shape(), rng));
  }
  backward(oa, seeds);
  backward(ob, seeds);
  for (std::size_t i = 0; i < xa.size(); ++i) {
    CAPTURE(i);
    CHECK_IDENTICAL(xa[i].grad(), xb[i].grad());
  }
  const auto sa = state_and_grads<T>(a), sb = state_and_grads<T>(b);
  REQUIRE(sa.size() == sb.size());
  for (std::size_t k = 0; k < sa.size(); ++k) {
    CAPTURE(sa[k].first);
    CHECK_IDENTICAL(sa[k].second, sb[k].second);
  }
}

template <class T>
void check_nets() {
  Rng rng(77);
  const Tensor<T> x0 = Tensor<T>::normal({2, 1, 64, 96}, rng);
  const Tensor<T> x1 = Tensor<T>::normal({2, 1, 64, 96}, rng);
  for (Mode mode : {Mode::Train, Mode::Eval}) {
    const std::string mode_s = mode_name(mode);
    CAPTURE(mode_s);
    SUBCASE("DispResNet") {
      nn::DispResNet<T> a(1, 9), b(1, 9);
      test::formula_init<T>(a, 13);
      test::formula_init<T>(b, 13);
      a.mode = b.mode = mode;
      check_net<T>(
          a, b, [](auto& n, const auto& x) { return n(x[0]); },
          [](auto& n, const auto& x) { return disp_unfused(n, x[0]); }, {x0});
    }
    SUBCASE("PoseResNet") {
      nn::PoseResNet<T> a(1, 10), b(1, 10);
      test::formula_init<T>(a, 14);
      test::formula_init<T>(b, 14);
      a.mode = b.mode = mode;
      check_net<T>(
          a, b, [](auto& n, const auto& x) { return std::vector<Var<T>>{n(x[0], x[1])}; },
          [](auto& n, const auto& x) { return std::vector<Var<T>>{pose_unfused(n, x[0], x[1])}; },
          {x0, x1});
    }
  }
}
}  // namespace

TEST_CASE("networks built from the fused ops equal the unfused compositions bit for bit") {
  SUBCASE("double") { check_nets<double>(); }
  SUBCASE("float") { check_nets<float>(); }
}

}  // namespace test_fused
