// PoseResNet: the ResNet-18 encoder on the target and reference stacked along channels, then
// relu(conv1×1 512→256) → relu(conv3×3 256→256) → relu(conv3×3) → conv1×1 256→6 → mean over H
// and W → × 0.01. Output (N, 6) = [tx, ty, tz, rx, ry, rz], the motion from the target camera to
// the reference camera. Parameter names: encoder.encoder.*, decoder.net.{0..3}.*
//
// The output scale (the reference's 0.01) can be raised for training, as a reparametrisation of
// the last conv: set_output_scale(s) divides its weight and bias by s / 0.01, so the network
// computes the same function, but Adam's steps, bounded by lr in weight space, then move the pose
// s / 0.01 times as fast. Weights files always hold the reference's parametrisation
// (reference_last_conv gives it).
#pragma once
#include <cmath>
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
  static constexpr double kReferenceScale = 0.01;
  double output_scale = kReferenceScale;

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
    check(tgt.shape() == ref.shape(), "PoseResNet: target ", tgt.shape().str(), " and reference ",
          ref.shape().str(), " differ");
    return head(net, encoder(concat_channels(std::vector<Var<T>>{tgt, ref}), mode)[4],
                output_scale);
  }

  // The decoder on the encoder's last feature f (N, 512, H/32, W/32) -> (N, 6).
  static Var<T> head(const std::vector<Conv2d<T>>& net, const Var<T>& f, double output_scale) {
    Var<T> o = relu(net[0](f));
    o = relu(net[1](o));
    o = relu(net[2](o));
    o = mean_hw(net[3](o)) * T(output_scale);
    return reshape(o, {f.value().n(), 6});
  }

  // Rescales the last conv so that the output is unchanged, and uses scale s from now on.
  void set_output_scale(double s) {
    check(std::isfinite(s) && s > 0, "PoseResNet: the output scale must be positive, got ", s);
    const T f = T(output_scale / s);
    net[3].weight.mutable_value().vec() *= f;
    if (net[3].bias.defined()) net[3].bias.mutable_value().vec() *= f;
    output_scale = s;
  }
  // The last conv's weight (which = 0) or bias (1) as at the reference's scale of 0.01.
  Tensor<T> reference_last_conv(int which) const {
    Tensor<T> t = which == 0 ? net[3].weight.value() : net[3].bias.value();
    if (output_scale != kReferenceScale) t.vec() *= T(output_scale / kReferenceScale);
    return t;
  }

  template <class F>
  void visit(const std::string& p, F&& f) {
    encoder.visit(p + "encoder.encoder.", f);
    for (std::size_t k = 0; k < net.size(); ++k)
      net[k].visit(p + "decoder.net." + std::to_string(k) + ".", f);
  }
};

}  // namespace tsfm::nn
