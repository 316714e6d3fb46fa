// Builds a tiny graph and prints the gradient of sum(relu(conv(x))) w.r.t. the weight.
#include <iostream>
#include <tsfm/tsfm.hpp>

int main() {
  tsfm::Rng rng(1);
  tsfm::Var<float> x(tsfm::Tensor<float>::normal({1, 2, 8, 8}, rng));
  auto w = tsfm::parameter(tsfm::Tensor<float>::normal({4, 2, 3, 3}, rng));
  tsfm::Var<float> loss = tsfm::sum(tsfm::relu(tsfm::conv2d(x, w, {1, 1})));
  loss.backward();
  std::cout << "loss " << loss.value()[0] << " grad-norm " << w.grad().vec().matrix().norm()
            << "\n";
  return w.grad().vec().matrix().norm() > 0 ? 0 : 1;
}
