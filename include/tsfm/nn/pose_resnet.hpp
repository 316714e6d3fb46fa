// PoseResNet: the ResNet-18 encoder on the target and reference stacked along channels, then
// relu(conv1×1 512→256) → relu(conv3×3 256→256) → relu(conv3×3) → conv1×1 256→6 → mean over H
// and W → × 0.01. Output (N, 6) = [tx, ty, tz, rx, ry, rz], the motion from the target camera to
// the reference camera. Parameter names: encoder.encoder.*, decoder.net.{0..3}.*
#pragma once
#include <vector>

#include "../ops/activation.hpp"
#include "../ops/reduce.hpp"
#include "../ops/shape.hpp"
#include "resnet.hpp"

namespace tsfm::nn {

template <class T>
struct PoseResNet {
  Mode mode = Mode::Train;
  Index image_channels = 1;
  ResNet18Encoder<T> encoder;
  std::vector<Conv2d<T>> net;

  PoseResNet() = default;
  // image_channels: of one image (1 thermal, 3 RGB); the encoder takes two.
  explicit PoseResNet(Index image_ch, std::uint64_t seed = 0) : image_channels(image_ch) {
    Rng rng(seed);
    encoder = ResNet18Encoder<T>(2 * image_ch, rng);
    net.emplace_back(512, 256, 1, 1, 0, true, Init::TorchDefault, rng);
    net.emplace_back(256, 256, 3, 1, 1, true, Init::TorchDefault, rng);
    net.emplace_back(256, 256, 3, 1, 1, true, Init::TorchDefault, rng);
    net.emplace_back(256, 6, 1, 1, 0, true, Init::TorchDefault, rng);
  }

  // tgt, ref (N, image_ch, H, W) -> (N, 6)
  Var<T> operator()(const Var<T>& tgt, const Var<T>& ref) {
    check(tgt.shape() == ref.shape(), "PoseResNet: target ", tgt.shape().str(),
          " and reference ", ref.shape().str(), " differ");
    Var<T> f = encoder(concat_channels(std::vector<Var<T>>{tgt, ref}), mode)[4];
    Var<T> o = relu(net[0](f));
    o = relu(net[1](o));
    o = relu(net[2](o));
    o = mean_hw(net[3](o)) * T(0.01);
    return reshape(o, {tgt.value().n(), 6});
  }

  template <class F>
  void visit(const std::string& p, F&& f) {
    encoder.visit(p + "encoder.encoder.", f);
    for (std::size_t k = 0; k < net.size(); ++k) net[k].visit(p + "decoder.net." + std::to_string(k) + ".", f);
  }
};

}  // namespace tsfm::nn
