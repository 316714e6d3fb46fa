// One stored thermal frame as the networks see it, shared by evaluation and inference so that both
// preprocess exactly as the Dataset does in training: the raw counts resampled to the network
// resolution (a plain resize), then the chosen representation; an 8-bit file gives its values / 255
// clamped to [0, 1].
#pragma once
#include <algorithm>
#include <vector>

#include "../core/error.hpp"
#include "../core/tensor.hpp"
#include "../data/augment.hpp"
#include "../io/image.hpp"
#include "../thermal/radiometry.hpp"
#include "../thermal/representation.hpp"

namespace tsfm::eval {

// The network resolution's transform of one axis: a plain resize, as in training without
// augmentation.
inline data::AxisMap resize_map(int stored, int network) {
  return data::axis_map(stored, network, 0, 0);
}

// (1, 1, H, W) in representation `rep` (a one-channel one), before normalisation.
inline Tensor<float> thermal_frame(const io::ThermalImage& th, int H, int W,
                                   thermal::Representation rep, const thermal::ThermalRange& range,
                                   const thermal::Planck& planck = {}) {
  check(th.width > 0 && th.height > 0 &&
            th.data.size() == static_cast<std::size_t>(th.width) * th.height,
        "thermal_frame: a ", th.width, " x ", th.height, " frame holds ", th.data.size(),
        " values");
  check(thermal::representation_channels(rep) == 1, "thermal_frame: the network input must be a ",
        "one-channel representation, got ", thermal::representation_name(rep));
  const Index n = static_cast<Index>(H) * W;
  std::vector<float> raw(static_cast<std::size_t>(n));
  data::resample(th.data.data(), 1, th.height, th.width, false, raw.data(), H, W,
                 resize_map(th.width, W), resize_map(th.height, H), false);
  Tensor<float> out({1, 1, H, W});
  if (th.bit_depth == 16) {
    thermal::thermal_representation(raw.data(), n, rep, range, planck, out.data());
  } else {
    for (Index i = 0; i < n; ++i)
      out[i] = std::clamp(raw[static_cast<std::size_t>(i)] / 255.0f, 0.0f, 1.0f);
  }
  return out;
}

}  // namespace tsfm::eval
