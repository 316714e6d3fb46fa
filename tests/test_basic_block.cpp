// A torchvision ResNet BasicBlock (4 -> 8, stride 2, 1x1 downsample) composed from the core ops,
// against PyTorch: its output and the gradient of every parameter and of the input.
#include <tsfm/nn/resnet.hpp>

#include "test_util.hpp"

// Its own namespace: the tests of a layer compile as one translation unit.
namespace test_basic_block {

using namespace tsfm;

namespace {
template <class T>
void check_block(double tol) {
  const io::SafeTensors st = test::fixture("basic_block_s2");
  const char* names[] = {"conv1.weight",        "bn1.weight",          "bn1.bias",
                         "conv2.weight",        "bn2.weight",          "bn2.bias",
                         "downsample.0.weight", "downsample.1.weight", "downsample.1.bias"};
  std::vector<Var<T>> p;
  for (const char* n : names) p.push_back(parameter(st.tensor<T>(std::string("param.") + n)));
  auto x = parameter(st.tensor<T>("x"));
  Tensor<T> rm[3] = {Tensor<T>({8}), Tensor<T>({8}), Tensor<T>({8})};
  Tensor<T> rv[3] = {Tensor<T>({8}, T(1)), Tensor<T>({8}, T(1)), Tensor<T>({8}, T(1))};
  Var<T> h = relu(batch_norm2d(conv2d(x, p[0], {2, 1}), p[1], p[2], rm[0], rv[0], Mode::Train));
  h = batch_norm2d(conv2d(h, p[3], {1, 1}), p[4], p[5], rm[1], rv[1], Mode::Train);
  Var<T> id = batch_norm2d(conv2d(x, p[6], {2, 0}), p[7], p[8], rm[2], rv[2], Mode::Train);
  Var<T> out = relu(h + id);
  TSFM_CHECK_CLOSE(out.value(), st.tensor<double>("out"), tol);
  backward<T>({out}, {st.tensor<T>("w_out")});
  TSFM_CHECK_CLOSE(x.grad(), st.tensor<double>("d_x"), tol);
  for (std::size_t i = 0; i < p.size(); ++i) {
    CAPTURE(names[i]);
    TSFM_CHECK_CLOSE(p[i].grad(), st.tensor<double>(std::string("d_param.") + names[i]), tol);
  }
}
}  // namespace

TEST_CASE("basic block (stride 2, downsample) matches PyTorch: output and every gradient") {
  SUBCASE("double") { check_block<double>(1e-10); }
  SUBCASE("float") { check_block<float>(1e-4); }
}

TEST_CASE("basic block fixture through the encoder's own block type, loaded by name") {
  const io::SafeTensors st = test::fixture("basic_block_s2");
  Rng rng(1);
  nn::BasicBlock<double> block(4, 8, 2, rng);
  block.visit("", [&](const std::string& name, nn::StateRef<double> r) {
    if (r.is_param()) *r.tensor = st.tensor<double>("param." + name);
  });
  auto x = parameter(st.tensor<double>("x"));
  Var<double> out = block(x, Mode::Train);
  TSFM_CHECK_CLOSE(out.value(), st.tensor<double>("out"), 1e-10);
  backward<double>({out}, {st.tensor<double>("w_out")});
  TSFM_CHECK_CLOSE(x.grad(), st.tensor<double>("d_x"), 1e-10);
  block.visit("", [&](const std::string& name, nn::StateRef<double> r) {
    if (!r.is_param()) return;
    CAPTURE(name);
    TSFM_CHECK_CLOSE(r.param->grad(), st.tensor<double>("d_param." + name), 1e-10);
  });
}

}  // namespace test_basic_block
