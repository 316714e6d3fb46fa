// ResNet-18 encoder (torchvision layout) with any number of input channels: 1 (thermal), 2
// (thermal pair), 3 (RGB), 6 (RGB pair). Returns the five feature maps of reference-notes §2:
// relu(bn1(conv1)) (64, /2), layer1 after the 3×3/2 max pool (64, /4), layer2 (128, /8),
// layer3 (256, /16), layer4 (512, /32). Input sides must be multiples of 32.
// Each batch norm and the relu after it (with the residual add between them at a block's tail)
// run as one fused op (ops/fused.hpp), which keeps the conv output and not the batch-norm output.
#pragma once
#include <array>
#include <optional>

#include "../ops/activation.hpp"
#include "../ops/fused.hpp"
#include "../ops/pool.hpp"
#include "module.hpp"

namespace tsfm::nn {

// relu(bn(x)) and relu(bn(x) + identity), with BatchNorm2d's momentum and eps.
template <class T>
Var<T> bn_relu(BatchNorm2d<T>& bn, const Var<T>& x, Mode mode) {
  return batch_norm2d_relu(x, bn.weight, bn.bias, bn.running_mean, bn.running_var, mode,
                           BatchNorm2d<T>::kMomentum, BatchNorm2d<T>::kEps);
}
template <class T>
Var<T> bn_add_relu(BatchNorm2d<T>& bn, const Var<T>& x, const Var<T>& identity, Mode mode) {
  return batch_norm2d_add_relu(x, identity, bn.weight, bn.bias, bn.running_mean, bn.running_var,
                               mode, BatchNorm2d<T>::kMomentum, BatchNorm2d<T>::kEps);
}

// The encoder's input: (N, in_channels, H, W) with H and W positive multiples of 32.
template <class T>
void check_encoder_input(const char* op, const Tensor<T>& x, Index in_channels) {
  check_rank4(x, op, "input");
  check(x.c() == in_channels, op, ": input ", x.shape().str(), " has ", x.c(),
        " channels, the encoder takes ", in_channels);
  check(x.h() % 32 == 0 && x.w() % 32 == 0 && x.h() > 0 && x.w() > 0, op, ": input ",
        x.shape().str(), " must have H and W that are multiples of 32");
}

template <class T>
struct BasicBlock {
  Conv2d<T> conv1, conv2;
  BatchNorm2d<T> bn1, bn2;
  std::optional<Conv2d<T>> down_conv;     // downsample.0: 1×1, stride s
  std::optional<BatchNorm2d<T>> down_bn;  // downsample.1

  BasicBlock() = default;
  BasicBlock(Index cin, Index cout, Index stride, Rng& rng)
      : conv1(cin, cout, 3, stride, 1, false, Init::KaimingNormalFanOut, rng),
        conv2(cout, cout, 3, 1, 1, false, Init::KaimingNormalFanOut, rng),
        bn1(cout),
        bn2(cout) {
    if (stride != 1 || cin != cout) {
      down_conv.emplace(cin, cout, 1, stride, 0, false, Init::KaimingNormalFanOut, rng);
      down_bn.emplace(cout);
    }
  }

  // relu(bn2(conv2(relu(bn1(conv1(x))))) + identity), identity = x or bn(conv1x1(x))
  Var<T> operator()(const Var<T>& x, Mode mode) {
    const Var<T> h = conv2(bn_relu(bn1, conv1(x), mode));
    return bn_add_relu(bn2, h, down_conv ? (*down_bn)((*down_conv)(x), mode) : x, mode);
  }

  template <class F>
  void visit(const std::string& p, F&& f) {
    conv1.visit(p + "conv1.", f);
    bn1.visit(p + "bn1.", f);
    conv2.visit(p + "conv2.", f);
    bn2.visit(p + "bn2.", f);
    if (down_conv) {
      down_conv->visit(p + "downsample.0.", f);
      down_bn->visit(p + "downsample.1.", f);
    }
  }
};

template <class T>
struct ResNet18Encoder {
  static constexpr Index kChannels[5] = {64, 64, 128, 256, 512};
  Index in_channels = 1;
  Conv2d<T> conv1;
  BatchNorm2d<T> bn1;
  std::array<std::array<BasicBlock<T>, 2>, 4> layers;

  ResNet18Encoder() = default;
  ResNet18Encoder(Index in_ch, Rng& rng)
      : in_channels(in_ch),
        conv1(in_ch, 64, 7, 2, 3, false, Init::KaimingNormalFanOut, rng),
        bn1(64) {
    Index cin = 64;
    for (int l = 0; l < 4; ++l) {
      const Index cout = kChannels[l + 1];
      layers[l][0] = BasicBlock<T>(cin, cout, l == 0 ? 1 : 2, rng);
      layers[l][1] = BasicBlock<T>(cout, cout, 1, rng);
      cin = cout;
    }
  }

  // x (N, in_channels, H, W), H and W multiples of 32 -> five features
  std::array<Var<T>, 5> operator()(const Var<T>& x, Mode mode) {
    check_encoder_input("ResNet18Encoder", x.value(), in_channels);
    std::array<Var<T>, 5> f;
    f[0] = bn_relu(bn1, conv1(x), mode);
    Var<T> h = max_pool2d(f[0], 3, 2, 1);
    for (int l = 0; l < 4; ++l) {
      for (auto& block : layers[l]) h = block(h, mode);
      f[l + 1] = h;
    }
    return f;
  }

  template <class F>
  void visit(const std::string& p, F&& f) {
    conv1.visit(p + "conv1.", f);
    bn1.visit(p + "bn1.", f);
    for (int l = 0; l < 4; ++l)
      for (int b = 0; b < 2; ++b)
        layers[l][b].visit(p + "layer" + std::to_string(l + 1) + "." + std::to_string(b) + ".", f);
  }
};

}  // namespace tsfm::nn
