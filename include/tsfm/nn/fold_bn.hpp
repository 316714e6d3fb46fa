// Batch norm folded into the convolutions, for inference: eval-only copies of DispResNet and
// PoseResNet (fold_batch_norm) that compute the eval-mode function with no batch-norm pass.
// In eval mode bn(y) = s·(y − running_mean) + β per channel, with s = γ / sqrt(running_var + eps),
// so bn(conv(x, w) + b) = conv(x, s·w) + (β + s·(b − running_mean)): each conv → bn pair is one
// conv with a bias (b = 0 for the encoder's convs, which have none). The encoder's fused ops become
//   relu(bn(conv(x)))             → conv2d_act(x, w', b', relu)       the stem, a block's conv1
//   relu(bn(conv(x)) + identity)  → relu(conv(x, w', b') + identity)  a block's tail
//   bn(conv1×1(x))                → conv1×1(x, w', b')                a block's downsample
// and the decoders are copied as they are. s and the bias are computed in double from the stored
// values, as batch_norm_forward computes its scale and shift, so the folded network equals the
// eval-mode one up to float rounding (tests/test_fold_bn.cpp). A copy owns its tensors (training
// the source later does not reach it) and they are plain values, not parameters: it records no
// tape. visit() names each tensor after the conv it came from.
#pragma once
#include <array>
#include <cmath>
#include <optional>
#include <string>
#include <vector>

#include "../ops/activation.hpp"
#include "../ops/elementwise.hpp"
#include "../ops/fused.hpp"
#include "../ops/pool.hpp"
#include "../ops/shape.hpp"
#include "disp_resnet.hpp"
#include "module.hpp"
#include "pose_resnet.hpp"
#include "resnet.hpp"

namespace tsfm::nn {

// A copy of conv that shares no storage with it, its tensors plain values.
template <class T>
Conv2d<T> copy_conv(const Conv2d<T>& conv) {
  Conv2d<T> c;
  c.weight = Var<T>(conv.weight.value());
  if (conv.bias.defined()) c.bias = Var<T>(conv.bias.value());
  c.args = conv.args;
  return c;
}

// bn(conv(·)) in eval mode as one conv with a bias: weight (Cout, Cin, k, k) scaled by s per
// output channel, bias β + s·(b − running_mean).
template <class T>
Conv2d<T> fold_conv_bn(const Conv2d<T>& conv, const BatchNorm2d<T>& bn) {
  const Tensor<T>& w = conv.weight.value();  // (Cout, Cin, k, k)
  const Index cout = w.dim(0), per = w.numel() / cout;
  const Shape sc{cout};
  check(bn.weight.shape() == sc && bn.bias.shape() == sc && bn.running_mean.shape() == sc &&
            bn.running_var.shape() == sc,
        "fold_batch_norm: conv weight ", w.shape().str(), " has ", cout,
        " output channels but the batch norm's gamma is ", bn.weight.shape().str(), ", beta ",
        bn.bias.shape().str(), ", running_mean ", bn.running_mean.shape().str(), ", running_var ",
        bn.running_var.shape().str());
  Tensor<T> wf = Tensor<T>::uninitialized(w.shape()), bf = Tensor<T>::uninitialized(sc);
  for (Index c = 0; c < cout; ++c) {
    const double s =
        double(bn.weight.value()[c]) / std::sqrt(double(bn.running_var[c]) + BatchNorm2d<T>::kEps);
    const double b = conv.bias.defined() ? double(conv.bias.value()[c]) : 0.0;
    for (Index i = c * per; i < (c + 1) * per; ++i) wf[i] = T(s * double(w[i]));
    bf[c] = T(double(bn.bias.value()[c]) + s * (b - double(bn.running_mean[c])));
  }
  Conv2d<T> f;
  f.weight = Var<T>(std::move(wf));
  f.bias = Var<T>(std::move(bf));
  f.args = conv.args;
  return f;
}

template <class T>
struct FoldedBasicBlock {
  Conv2d<T> conv1, conv2;         // bn1, bn2 folded in
  std::optional<Conv2d<T>> down;  // downsample.0 with downsample.1 folded in

  FoldedBasicBlock() = default;
  explicit FoldedBasicBlock(const BasicBlock<T>& b)
      : conv1(fold_conv_bn(b.conv1, b.bn1)), conv2(fold_conv_bn(b.conv2, b.bn2)) {
    if (b.down_conv) down = fold_conv_bn(*b.down_conv, *b.down_bn);
  }

  // relu(conv2(relu(conv1(x))) + identity), identity = x or down(x)
  Var<T> operator()(const Var<T>& x) const {
    const Var<T> h =
        conv2d_act(x, conv1.weight, conv1.bias,
                   {conv1.args.stride, conv1.args.pad, ConvPadding::Zeros, Activation::Relu});
    return relu(conv2(h) + (down ? (*down)(x) : x));
  }

  template <class F>
  void visit(const std::string& p, F&& f) {
    conv1.visit(p + "conv1.", f);
    conv2.visit(p + "conv2.", f);
    if (down) down->visit(p + "downsample.0.", f);
  }
};

template <class T>
struct FoldedResNet18Encoder {
  Index in_channels = 1;
  Conv2d<T> conv1;  // 7×7/2 with bn1 folded in
  std::array<std::array<FoldedBasicBlock<T>, 2>, 4> layers;

  FoldedResNet18Encoder() = default;
  explicit FoldedResNet18Encoder(const ResNet18Encoder<T>& e)
      : in_channels(e.in_channels), conv1(fold_conv_bn(e.conv1, e.bn1)) {
    for (int l = 0; l < 4; ++l)
      for (int b = 0; b < 2; ++b) layers[l][b] = FoldedBasicBlock<T>(e.layers[l][b]);
  }

  // x (N, in_channels, H, W), H and W multiples of 32 -> the five features of ResNet18Encoder
  std::array<Var<T>, 5> operator()(const Var<T>& x) const {
    check_encoder_input("FoldedResNet18Encoder", x.value(), in_channels);
    std::array<Var<T>, 5> f;
    f[0] = conv2d_act(x, conv1.weight, conv1.bias,
                      {conv1.args.stride, conv1.args.pad, ConvPadding::Zeros, Activation::Relu});
    Var<T> h = max_pool2d(f[0], 3, 2, 1);
    for (int l = 0; l < 4; ++l) {
      for (const auto& block : layers[l]) h = block(h);
      f[l + 1] = h;
    }
    return f;
  }

  template <class F>
  void visit(const std::string& p, F&& f) {
    conv1.visit(p + "conv1.", f);
    for (int l = 0; l < 4; ++l)
      for (int b = 0; b < 2; ++b)
        layers[l][b].visit(p + "layer" + std::to_string(l + 1) + "." + std::to_string(b) + ".", f);
  }
};

// DispResNet in eval mode, batch norm folded. x (N, in_ch, H, W) -> disparities at scales 0 ..
// scales - 1, as DispResNet's.
template <class T>
struct FoldedDispResNet {
  FoldedResNet18Encoder<T> encoder;
  std::vector<Conv3x3Reflect<T>> decoder;  // copies of DispResNet's

  std::vector<Var<T>> operator()(const Var<T>& x, int scales = 4) const {
    return DispResNet<T>::decode(decoder, encoder(x), scales);
  }

  template <class F>
  void visit(const std::string& p, F&& f) {
    encoder.visit(p + "encoder.encoder.", f);
    for (std::size_t k = 0; k < decoder.size(); ++k)
      decoder[k].visit(p + "decoder.decoder." + std::to_string(k) + (k < 10 ? ".conv." : "."), f);
  }
};

// PoseResNet in eval mode, batch norm folded. tgt, ref (N, image_channels, H, W) -> (N, 6).
template <class T>
struct FoldedPoseResNet {
  Index image_channels = 1;
  FoldedResNet18Encoder<T> encoder;
  std::vector<Conv2d<T>> net;  // copies of PoseResNet's
  double output_scale = PoseResNet<T>::kReferenceScale;

  Var<T> operator()(const Var<T>& tgt, const Var<T>& ref) const {
    check(tgt.shape() == ref.shape(), "FoldedPoseResNet: target ", tgt.shape().str(),
          " and reference ", ref.shape().str(), " differ");
    return PoseResNet<T>::head(net, encoder(concat_channels(std::vector<Var<T>>{tgt, ref}))[4],
                               output_scale);
  }

  template <class F>
  void visit(const std::string& p, F&& f) {
    encoder.visit(p + "encoder.encoder.", f);
    for (std::size_t k = 0; k < net.size(); ++k)
      net[k].visit(p + "decoder.net." + std::to_string(k) + ".", f);
  }
};

// The eval-mode network with its batch norms folded into the convs, whatever the source's mode.
template <class T>
FoldedDispResNet<T> fold_batch_norm(const DispResNet<T>& d) {
  FoldedDispResNet<T> f;
  f.encoder = FoldedResNet18Encoder<T>(d.encoder);
  for (const Conv3x3Reflect<T>& c : d.decoder) {
    f.decoder.emplace_back();
    f.decoder.back().conv = copy_conv(c.conv);
  }
  return f;
}

template <class T>
FoldedPoseResNet<T> fold_batch_norm(const PoseResNet<T>& p) {
  FoldedPoseResNet<T> f;
  f.image_channels = p.image_channels;
  f.encoder = FoldedResNet18Encoder<T>(p.encoder);
  for (const Conv2d<T>& c : p.net) f.net.push_back(copy_conv(c));
  f.output_scale = p.output_scale;
  return f;
}

}  // namespace tsfm::nn
