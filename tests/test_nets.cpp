#include <fstream>
#include <sstream>
#include <tsfm/nn/disp_resnet.hpp>
#include <tsfm/nn/pose_resnet.hpp>

#include "net_util.hpp"
#include "test_util.hpp"

// Its own namespace: the tests of a layer compile as one translation unit.
namespace test_nets {

using namespace tsfm;
using nn::DispResNet;
using nn::PoseResNet;

namespace {
// "name [d0,d1,...]" for every entry of the network, in visit order.
template <class T, class Net>
std::vector<std::string> keys_of(Net& net) {
  std::vector<std::string> ks;
  net.visit("", [&](const std::string& name, nn::StateRef<T> r) {
    std::string s = name + " [";
    for (int i = 0; i < r.tensor->rank(); ++i)
      s += (i ? "," : "") + std::to_string(r.tensor->dim(i));
    ks.push_back(s + "]");
  });
  return ks;
}

std::vector<std::string> reference_keys(const std::string& network) {
  std::ifstream in(test::data_path("fixtures/state_dict_keys.txt"));
  REQUIRE(in.is_open());
  std::vector<std::string> ks;
  std::string line;
  while (std::getline(in, line)) {
    if (line.empty() || line[0] == '#') continue;
    std::istringstream ls(line);
    std::string net, key, shape;
    ls >> net >> key >> shape;
    if (net == network) ks.push_back(key + " " + shape);
  }
  return ks;
}

template <class T>
std::string worst(const Tensor<T>& a, const Tensor<double>& b, double rtol) {
  return test::mismatch(a, b, rtol);
}
}  // namespace

TEST_CASE("networks: parameter names, shapes, order and counts are the reference's") {
  DispResNet<float> disp(1, 1);
  PoseResNet<float> pose(1, 2);
  CHECK(keys_of<float>(disp) == reference_keys("DispResNet"));
  CHECK(keys_of<float>(pose) == reference_keys("PoseResNet"));
  CHECK(nn::parameter_count<float>(disp) == 14322964);
  CHECK(nn::parameter_count<float>(pose) == 12486406);
  // Other input channel counts change conv1 only.
  DispResNet<float> rgb(3, 1);
  PoseResNet<float> rgb_pose(3, 1);
  CHECK(rgb.encoder.conv1.weight.shape() == Shape{64, 3, 7, 7});
  CHECK(rgb_pose.encoder.conv1.weight.shape() == Shape{64, 6, 7, 7});
  CHECK(nn::parameter_count<float>(rgb) == 14322964 + 64 * 49 * 2);
}

TEST_CASE("networks: initialisation follows the reference and the seed") {
  DispResNet<float> a(1, 5), b(1, 5), c(1, 6);
  CHECK((a.encoder.conv1.weight.value().vec() == b.encoder.conv1.weight.value().vec()).all());
  CHECK(!(a.encoder.conv1.weight.value().vec() == c.encoder.conv1.weight.value().vec()).all());
  // Kaiming normal, fan_out: std = sqrt(2 / (64·3·3)) for layer1 convs.
  const auto& w = a.encoder.layers[0][0].conv1.weight.value();
  const double sd = std::sqrt((w.vec().template cast<double>().square()).mean());
  CHECK(sd == doctest::Approx(std::sqrt(2.0 / 576)).epsilon(0.02));
  CHECK((a.encoder.layers[0][0].bn1.weight.value().vec() == 1).all());
  CHECK((a.encoder.layers[0][0].bn1.bias.value().vec() == 0).all());
  // Decoder convs: PyTorch's default, U(±1/sqrt(fan_in)).
  const auto& d = a.decoder[0].conv.weight.value();
  const double bound = 1 / std::sqrt(512.0 * 9);
  CHECK(d.vec().maxCoeff() <= bound);
  CHECK(d.vec().minCoeff() >= -bound);
  CHECK(d.vec().abs().maxCoeff() > 0.98 * bound);
}

TEST_CASE("networks: set_initial_depth starts every disparity scale at 1 / d") {
  DispResNet<double> net(1, 3);
  net.set_initial_depth(4.0);
  for (int k = 10; k < 14; ++k) {
    const double b = net.decoder[k].conv.bias.value()[0];
    CHECK(10 / (1 + std::exp(-b)) + 0.01 == doctest::Approx(0.25).epsilon(1e-12));
    net.decoder[k].conv.weight.mutable_value().vec().setZero();  // the bias alone remains
  }
  Rng rng(8);
  NoGradGuard ng;
  const std::vector<Var<double>> ds = net(Var<double>(Tensor<double>::normal({1, 1, 64, 64}, rng)));
  for (const auto& d : ds) {
    CHECK(d.value().vec().minCoeff() == doctest::Approx(0.25).epsilon(1e-12));
    CHECK(d.value().vec().maxCoeff() == doctest::Approx(0.25).epsilon(1e-12));
  }
  CHECK_THROWS_WITH_AS(net.set_initial_depth(0.05),
                       "DispResNet: initial depth must be in (0.0999001, 100) m, got 0.05", Error);
  CHECK_THROWS_AS(net.set_initial_depth(std::nan("")), Error);
}

TEST_CASE("networks: forward shapes at 64x96 and 256x320, and a clear error off the 32 grid") {
  Rng rng(3);
  DispResNet<float> disp(1, 1);
  PoseResNet<float> pose(1, 1);
  NoGradGuard ng;
  for (auto [H, W] : {std::pair<Index, Index>{64, 96}, {256, 320}}) {
    CAPTURE(H);
    Var<float> x(Tensor<float>::normal({2, 1, H, W}, rng));
    const std::vector<Var<float>> ds = disp(x);
    REQUIRE(ds.size() == 4);
    for (int s = 0; s < 4; ++s) {
      CHECK(ds[s].shape() == Shape{2, 1, H >> s, W >> s});
      CHECK(ds[s].value().vec().minCoeff() >= 0.01f);
      CHECK(ds[s].value().vec().maxCoeff() <= 10.01f);
    }
    CHECK(pose(x, x).shape() == Shape{2, 6});
  }
  Var<float> bad(Tensor<float>({1, 1, 64, 100}));
  CHECK_THROWS_WITH_AS(
      disp(bad),
      "ResNet18Encoder: input (1, 1, 64, 100) must have H and W that are multiples of 32", Error);
  CHECK_THROWS_WITH_AS(disp(Var<float>(Tensor<float>({1, 3, 64, 96}))),
                       "ResNet18Encoder: input (1, 3, 64, 96) has 3 channels, the encoder takes 1",
                       Error);
}

TEST_CASE("networks: batch norm in train and eval modes") {
  Rng rng(4);
  DispResNet<double> net(1, 2);
  Var<double> x(Tensor<double>::normal({2, 1, 64, 64}, rng));
  auto& bn = net.encoder.bn1;
  const Tensor<double> rm0 = bn.running_mean;
  net.mode = Mode::Eval;
  const Tensor<double> e1 = net(x)[0].value();
  CHECK((bn.running_mean.vec() == rm0.vec()).all());  // eval leaves the stats alone
  net.mode = Mode::Train;
  const Tensor<double> t1 = net(x)[0].value();
  CHECK(!(bn.running_mean.vec() == rm0.vec()).all());  // training moves them
  CHECK(!test::mismatch(e1, t1, 1e-6).empty());        // and normalises differently
  net.mode = Mode::Eval;
  const Tensor<double> e2 = net(x)[0].value();
  CHECK(!test::mismatch(e1, e2, 1e-9).empty());  // eval now sees the updated stats
}

TEST_CASE("networks: ModeGuard sets a mode for its scope and gives each net its own back") {
  DispResNet<float> disp;
  PoseResNet<float> pose;
  pose.mode = Mode::Eval;
  {
    const nn::ModeGuard eval(Mode::Eval, &disp, &pose, static_cast<PoseResNet<float>*>(nullptr));
    CHECK(disp.mode == Mode::Eval);
    CHECK(pose.mode == Mode::Eval);
  }
  CHECK(disp.mode == Mode::Train);
  CHECK(pose.mode == Mode::Eval);
  // An exception out of the scope: the modes before it, each net its own.
  const auto fail = [&] {
    const nn::ModeGuard train(Mode::Train, &disp, &pose);
    CHECK(pose.mode == Mode::Train);
    const nn::ModeGuard eval(Mode::Eval, &disp);
    CHECK(disp.mode == Mode::Eval);
    throw Error("inside the scope");
  };
  CHECK_THROWS_WITH_AS(fail(), "inside the scope", Error);
  CHECK(disp.mode == Mode::Train);
  CHECK(pose.mode == Mode::Eval);
  {  // one net twice: the mode it had before the guard
    const nn::ModeGuard twice(Mode::Train, &pose, &pose);
  }
  CHECK(pose.mode == Mode::Eval);
}

TEST_CASE("networks: gradient checks through both whole networks on random parameters") {
  Rng rng(5);
  const Tensor<double> x0 = Tensor<double>::normal({2, 1, 64, 64}, rng);
  const Tensor<double> x1 = Tensor<double>::normal({2, 1, 64, 64}, rng);
  GradcheckOptions opt;
  opt.max_elements = 3;
  // A whole network is far from linear at a step of 1e-5, and its many ReLUs and max pools put
  // kinks close to any input: a small step and a tolerance of 1e-4.
  opt.step = 1e-6;
  opt.rtol = 1e-4;
  opt.atol = 1e-6;
  for (Mode mode : {Mode::Train, Mode::Eval}) {
    CAPTURE(mode == Mode::Train);
    SUBCASE("DispResNet") {
      DispResNet<double> net(1, 7);
      net.mode = mode;
      test::formula_init<double>(net, 11);
      auto x = parameter(x0);
      std::vector<Var<double>*> leaves{&x,
                                       &net.encoder.conv1.weight,
                                       &net.encoder.bn1.bias,
                                       &net.encoder.layers[1][0].down_conv->weight,
                                       &net.encoder.layers[3][1].bn2.weight,
                                       &net.decoder[3].conv.weight,
                                       &net.decoder[7].conv.bias,
                                       &net.decoder[10].conv.weight,
                                       &net.decoder[13].conv.bias};
      const auto fixed = test::fixed_except(leaves, net);
      TSFM_CHECK_GRADCHECK(gradcheck_leaves([&] { return net(x); }, leaves, opt));
    }
    SUBCASE("PoseResNet") {
      PoseResNet<double> net(1, 8);
      net.mode = mode;
      test::formula_init<double>(net, 12);
      auto a = parameter(x0), b = parameter(x1);
      std::vector<Var<double>*> leaves{&a,
                                       &b,
                                       &net.encoder.conv1.weight,
                                       &net.encoder.layers[2][0].bn1.weight,
                                       &net.encoder.layers[3][0].conv2.weight,
                                       &net.net[0].weight,
                                       &net.net[2].bias,
                                       &net.net[3].weight};
      const auto fixed = test::fixed_except(leaves, net);
      TSFM_CHECK_GRADCHECK(gradcheck_leaves([&] { return std::vector{net(a, b)}; }, leaves, opt));
    }
  }
}

namespace {
// One whole-network fixture: outputs and the stored gradients.
template <class T>
void check_net_fixture(const std::string& name, bool pose_net, double tol, double grad_tol) {
  CAPTURE(name);
  const io::SafeTensors st = test::fixture(name);
  const std::uint64_t seed = std::uint64_t(st.int64s("formula_seed").at(0));
  const Mode mode = name.find("_train") != std::string::npos ? Mode::Train : Mode::Eval;
  std::vector<Var<T>> outs;
  std::vector<std::string> out_names;
  auto x0 = parameter(st.tensor<T>("x0"));
  Var<T> x1;
  std::vector<std::pair<std::string, Var<T>*>> params;
  auto run = [&](auto& net) {
    net.mode = mode;
    test::formula_init<T>(net, seed);
    net.visit("", [&](const std::string& k, nn::StateRef<T> r) {
      if (r.is_param() && st.has("d_param." + k)) params.emplace_back(k, r.param);
    });
  };
  DispResNet<T> disp;
  PoseResNet<T> pose;
  if (pose_net) {
    pose = PoseResNet<T>(1, 0);
    run(pose);
    x1 = parameter(st.tensor<T>("x1"));
    outs = {pose(x0, x1)};
    out_names = {"pose"};
  } else {
    disp = DispResNet<T>(1, 0);
    run(disp);
    outs = disp(x0);
    out_names = {"disp0", "disp1", "disp2", "disp3"};
  }
  REQUIRE(params.size() == 3);
  std::vector<Tensor<T>> seeds;
  for (std::size_t i = 0; i < outs.size(); ++i) {
    CAPTURE(out_names[i]);
    TSFM_CHECK_CLOSE(outs[i].value(), st.tensor<double>(out_names[i]), tol);
    seeds.push_back(st.tensor<T>("w_" + out_names[i]));
  }
  backward(outs, seeds);
  TSFM_CHECK_CLOSE(x0.grad(), st.tensor<double>("d_x0"), grad_tol);
  if (pose_net) TSFM_CHECK_CLOSE(x1.grad(), st.tensor<double>("d_x1"), grad_tol);
  for (auto& [k, p] : params) {
    CAPTURE(k);
    TSFM_CHECK_CLOSE(p->grad(), st.tensor<double>("d_param." + k), grad_tol);
  }
}
}  // namespace

// --precision bf16 rounds the conv GEMMs' operands to bfloat16, 8 bits of mantissa where float
// has 24. A training forward and backward of DispResNet, against double:
// - the outputs stay within 1 % of their norm;
// - each parameter's gradient stays within 4 × 2^16 times float's own error (the ratio of the
//   two unit roundoffs), plus 1 %. Float's error is itself 10-100 times its unit roundoff in the
//   encoder's gradients, where batch norm's backward subtracts nearly equal terms, so bfloat16's
//   is tens of percent there and a plain bound would say nothing;
// - the whole gradient points the same way: cosine above 0.95.
TEST_CASE("networks: DispResNet forward and backward in bfloat16 against float and double") {
  if (!detail::bf16_supported()) {
    MESSAGE("no AVX512_BF16 on this CPU or in this build: bfloat16 is not tested here");
    return;
  }
  Rng rng(12);
  const Tensor<double> x0 = Tensor<double>::normal({2, 1, 64, 96}, rng);
  std::vector<Tensor<double>> seeds;
  for (int s = 0; s < 4; ++s)
    seeds.push_back(Tensor<double>::normal({2, 1, 64 >> s, 96 >> s}, rng));
  // Outputs, then parameter gradients, in double; the same initial weights in every precision.
  auto run = [&](auto zero, MatmulPrecision p) {
    using T = decltype(zero);
    MatmulPrecisionGuard guard(p);
    DispResNet<T> net(1, 3);
    const std::vector<Var<T>> ds = net(Var<T>(x0.cast<T>()));
    std::vector<Tensor<T>> sd;
    for (const auto& s : seeds) sd.push_back(s.cast<T>());
    backward(ds, sd);
    std::vector<Tensor<double>> r;
    for (const auto& d : ds) r.push_back(d.value().template cast<double>());
    for (Var<T>* v : nn::parameters<T>(net)) r.push_back(v->grad().template cast<double>());
    return r;
  };
  const auto d64 = run(0.0, MatmulPrecision::Float32);
  const auto f32 = run(0.f, MatmulPrecision::Float32);
  const auto b16 = run(0.f, MatmulPrecision::BFloat16);
  auto rel = [](const Tensor<double>& a, const Tensor<double>& b) {
    return (a.vec() - b.vec()).matrix().norm() / (b.vec().matrix().norm() + 1e-300);
  };
  double worst_out = 0, worst_ratio = 0, dot = 0, n16 = 0, n64 = 0;
  for (std::size_t i = 0; i < d64.size(); ++i) {
    const double e16 = rel(b16[i], d64[i]), e32 = rel(f32[i], d64[i]);
    if (i < 4) {
      worst_out = std::max(worst_out, e16);
      continue;
    }
    CAPTURE(i);
    CHECK(e16 <= 4 * 65536 * e32 + 1e-2);
    worst_ratio = std::max(worst_ratio, e16 / (e32 + 1e-300));
    dot += (b16[i].vec() * d64[i].vec()).sum();
    n16 += b16[i].vec().square().sum();
    n64 += d64[i].vec().square().sum();
  }
  const double cosine = dot / std::sqrt(n16 * n64);
  MESSAGE("bfloat16: outputs within ", worst_out, " of double; gradients' error up to ",
          worst_ratio, " times float's; cosine ", cosine);
  CHECK(worst_out <= 1e-2);
  CHECK(cosine >= 0.95);
}

TEST_CASE("whole networks match the PyTorch formula-weight fixtures") {
  for (const char* mode : {"train", "eval"}) {
    const std::string m = mode;
    // In training mode, two of the PoseResNet fixture's layer-4 pre-ReLU values lie within 5e-6
    // of zero (2·2×3 values per batch-norm channel there), below float32's forward error at that
    // depth (2e-5 to 4e-5 here and in PyTorch's own float32 run). The float run can land on the other
    // side of those kinks, and through the batch statistics that moves every input gradient by
    // about 2% of its largest value. Its outputs are still held to 1e-4; its gradients to 5e-2.
    const double pose_grad_tol = m == "train" ? 5e-2 : 1e-4;
    // DispResNet's training-mode fixture has a kink of the same kind: with im2col + GEMM convs,
    // scaling the float input by 1 ± 3e-7 (about one ulp) moves conv1.weight's gradient from
    // 188.47 to 193.48 (scale 542), and the Winograd convs' rounding lands on that side
    // unperturbed, where single input-gradient entries move by up to 3% of their scale. Outputs
    // stay within 1e-6 either way, and the double run matches to 1e-9.
    const double disp_grad_tol = m == "train" ? 5e-2 : 1e-4;
    SUBCASE(("DispResNet " + m + " double").c_str()) {
      check_net_fixture<double>("dispresnet_formula_" + m, false, 1e-9, 1e-9);
    }
    SUBCASE(("PoseResNet " + m + " double").c_str()) {
      check_net_fixture<double>("poseresnet_formula_" + m, true, 1e-9, 1e-9);
    }
    SUBCASE(("DispResNet " + m + " float").c_str()) {
      check_net_fixture<float>("dispresnet_formula_" + m, false, 1e-4, disp_grad_tol);
    }
    SUBCASE(("PoseResNet " + m + " float").c_str()) {
      check_net_fixture<float>("poseresnet_formula_" + m, true, 1e-4, pose_grad_tol);
    }
  }
}

}  // namespace test_nets
