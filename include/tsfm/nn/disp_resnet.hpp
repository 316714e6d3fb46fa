// DispResNet: the ResNet-18 encoder and the Monodepth2 depth decoder (reference-notes §2).
// For level i = 4..0: y = ELU(conv3x3_reflect(y)) → nearest ×2 → concat encoder feature i-1
// (i > 0) → ELU(conv3x3_reflect). Channels 256, 128, 64, 32, 16. At levels 3..0 a
// conv3x3_reflect to one channel gives disp = 10·sigmoid(·) + 0.01. Returns the disparities
// [scale 0 (full resolution), 1, 2, 3], or the first of them that the caller asks for (training
// with one scale, evaluation and inference); depth = 1 / disp.
// Parameter names: encoder.encoder.*, decoder.decoder.{0..9}.conv.conv.*, decoder.decoder.{10..13}.conv.*
#pragma once
#include <vector>

#include "../ops/activation.hpp"
#include "../ops/fused.hpp"
#include "../ops/shape.hpp"
#include "../ops/upsample.hpp"
#include "resnet.hpp"

namespace tsfm::nn {

// Reflection pad 1, then a 3×3 convolution with bias (PyTorch's default init). elu() adds the ELU;
// up_elu(x, skip) first upsamples x by 2 and concatenates skip (undefined: none). Each runs as one
// fused op (ops/fused.hpp) that keeps neither the copies nor the pre-activation.
template <class T>
struct Conv3x3Reflect {
  Conv2d<T> conv;
  Conv3x3Reflect() = default;
  Conv3x3Reflect(Index cin, Index cout, Rng& rng)
      : conv(cin, cout, 3, 1, 0, true, Init::TorchDefault, rng) {}
  // conv(reflection_pad(x, 1))
  Var<T> operator()(const Var<T>& x) const {
    return conv2d_act(x, conv.weight, conv.bias, {1, 1, ConvPadding::Reflect, Activation::None});
  }
  // elu(conv(reflection_pad(x, 1)))
  Var<T> elu(const Var<T>& x) const { return conv2d_reflect_elu(x, conv.weight, conv.bias, 1); }
  // elu(conv(reflection_pad(concat_channels({upsample_nearest2(x), skip}), 1)))
  Var<T> up_elu(const Var<T>& x, const Var<T>& skip) const {
    return conv2d_act(x, skip, conv.weight, conv.bias,
                      {1, 1, ConvPadding::Reflect, Activation::Elu, true});
  }
  template <class F>
  void visit(const std::string& p, F&& f) {
    conv.visit(p + "conv.", f);
  }
};

template <class T>
struct DispResNet {
  static constexpr Index kDec[5] = {16, 32, 64, 128, 256};
  static constexpr double kDispScale = 10, kDispMin = 0.01;  // disp = 10·sigmoid(·) + 0.01
  Mode mode = Mode::Train;
  ResNet18Encoder<T> encoder;
  std::vector<Conv3x3Reflect<T>> decoder;  // 10 conv blocks (ELU after each), then 4 disp convs

  DispResNet() = default;
  explicit DispResNet(Index in_ch, std::uint64_t seed = 0) {
    Rng rng(seed);
    encoder = ResNet18Encoder<T>(in_ch, rng);
    const Index* enc = ResNet18Encoder<T>::kChannels;
    for (int i = 4; i >= 0; --i) {
      decoder.emplace_back(i == 4 ? enc[4] : kDec[i + 1], kDec[i], rng);
      decoder.emplace_back(kDec[i] + (i > 0 ? enc[i - 1] : 0), kDec[i], rng);
    }
    for (int s = 0; s < 4; ++s) decoder.emplace_back(kDec[s], 1, rng);
  }

  // x (N, in_ch, H, W) -> disparities (N, 1, H / 2^s, W / 2^s) for s = 0 .. scales - 1
  // (scales 1 to 4): the heads of the other scales are not run.
  std::vector<Var<T>> operator()(const Var<T>& x, int scales = 4) {
    return decode(decoder, encoder(x, mode), scales);
  }

  // The decoder on the encoder's five features f -> the disparities at scales 0 .. scales - 1.
  static std::vector<Var<T>> decode(const std::vector<Conv3x3Reflect<T>>& decoder,
                                    const std::array<Var<T>, 5>& f, int scales = 4) {
    check(scales >= 1 && scales <= 4, "DispResNet: scales must be 1 to 4, got ", scales);
    std::vector<Var<T>> disp(static_cast<std::size_t>(scales));
    Var<T> y = f[4];
    for (int k = 0, i = 4; i >= 0; ++k, --i) {
      y = decoder[2 * k + 1].up_elu(decoder[2 * k].elu(y), i > 0 ? f[i - 1] : Var<T>());
      if (i < scales)
        disp[static_cast<std::size_t>(i)] =
            sigmoid(decoder[10 + i](y)) * T(kDispScale) + T(kDispMin);
    }
    return disp;
  }

  // Sets the four disparity convs' biases so that a zero pre-activation gives the depth d (m):
  // 10·sigmoid(b) + 0.01 = 1 / d. The paper's init gives about 0.2 m.
  void set_initial_depth(double d) {
    const double lo = 1 / (kDispScale + kDispMin), hi = 1 / kDispMin;
    check(std::isfinite(d) && d > lo && d < hi, "DispResNet: initial depth must be in (", lo, ", ",
          hi, ") m, got ", d);
    const double s = (1 / d - kDispMin) / kDispScale;
    const T b = T(std::log(s / (1 - s)));
    for (int k = 10; k < 14; ++k) decoder[k].conv.bias.mutable_value().vec().setConstant(b);
  }

  template <class F>
  void visit(const std::string& p, F&& f) {
    encoder.visit(p + "encoder.encoder.", f);
    for (std::size_t k = 0; k < decoder.size(); ++k)
      decoder[k].visit(p + "decoder.decoder." + std::to_string(k) + (k < 10 ? ".conv." : "."), f);
  }
};

}  // namespace tsfm::nn
