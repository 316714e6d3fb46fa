// A stored frame as the networks see it: the one preprocessing behind training (Dataset),
// evaluation and inference. The image is resampled onto the network grid (data::resample: a plain
// resize, or a sample's zoom, crop and flip; augment.hpp), then
//   thermal  raw counts -> a representation (thermal/representation.hpp) through the camera's
//            radiometry (thermal::Camera); an 8-bit file, which has none, gives its values / 255
//            in place of the clipped image, or with the agc8 camera its values stretched between
//            the frame's 1st and 99th percentiles (through jet for the three-channel N_CC)
//   RGB      rgb / 255
// and each is normalised (x - 0.45) / 0.225 when asked.
#pragma once
#include <algorithm>
#include <cmath>
#include <string>
#include <vector>

#include "../core/error.hpp"
#include "../core/tensor.hpp"
#include "../io/image.hpp"
#include "../thermal/colormap.hpp"
#include "../thermal/radiometry.hpp"
#include "../thermal/representation.hpp"
#include "augment.hpp"
#include "layout.hpp"

namespace tsfm::data {

// Where a stored image's pixels land on the network grid (height × width): one axis map each way
// and the flip.
struct FrameMap {
  int height = 0, width = 0;
  AxisMap x, y;
  bool flip = false;
};

// A stored_w × stored_h image onto the H × W grid under augmentation g (none: a plain resize).
inline FrameMap frame_map(int stored_w, int stored_h, int W, int H, const Augmentation& g = {}) {
  return {H, W, axis_map(stored_w, W, g.zoomed_w, g.crop_x),
          axis_map(stored_h, H, g.zoomed_h, g.crop_y), g.flip};
}

// A depth map of a frame of s: (H, W) with the thermal frames' aspect ratio. It may be larger
// than the frames: the published ViViD preparation resizes the images and copies the depth at the
// raw resolution.
inline void check_depth_shape(const Tensor<float>& gt, const Sequence& s, const std::string& path) {
  const bool two_d = gt.rank() == 2 && gt.dim(0) > 0 && gt.dim(1) > 0;
  const double aspect = two_d ? double(gt.dim(1)) / double(gt.dim(0)) : 0;
  const double frame_aspect = double(s.thermal_width) / s.thermal_height;
  check(two_d && std::abs(aspect - frame_aspect) <= 0.01 * frame_aspect, path, ": depth is ",
        gt.shape().str(), ", expected (", s.thermal_height, ", ", s.thermal_width,
        ") like the thermal frames, or a multiple of that size");
}

// Frame f of s, checked against the sequence's size.
inline io::ThermalImage read_thermal_frame(const Sequence& s, Index f, bool allow_8bit) {
  io::ThermalImage th = io::read_thermal_png(s.thermal_path(f), allow_8bit);
  check(th.width == s.thermal_width && th.height == s.thermal_height, s.thermal_path(f),
        ": frame is ", th.width, " x ", th.height, ", expected ", s.thermal_width, " x ",
        s.thermal_height);
  return th;
}

inline io::Image8 read_rgb_frame(const Sequence& s, Index f) {
  io::Image8 rgb = io::read_rgb_png(s.rgb_path(f));
  check(rgb.width == s.rgb_width && rgb.height == s.rgb_height, s.rgb_path(f), ": frame is ",
        rgb.width, " x ", rgb.height, ", expected ", s.rgb_width, " x ", s.rgb_height);
  return rgb;
}

// A thermal frame's raw counts on the grid, height·width values.
inline std::vector<float> resample_thermal(const io::ThermalImage& th, const FrameMap& m) {
  check(th.width > 0 && th.height > 0 &&
            th.data.size() == static_cast<std::size_t>(th.width) * th.height,
        "resample_thermal: a ", th.width, " x ", th.height, " frame holds ", th.data.size(),
        " values");
  std::vector<float> raw(static_cast<std::size_t>(m.height) * m.width);
  resample(th.data.data(), 1, th.height, th.width, false, raw.data(), m.height, m.width, m.x, m.y,
           m.flip);
  return raw;
}

// One representation of raw counts on the H × W grid, from a `bits`-bit file: (1, C, H, W),
// C = representation_channels(rep); normalised, if asked, as `norm` says (thermal::InputNorm).
inline Tensor<float> thermal_image(const std::vector<float>& raw, int bits, int H, int W,
                                   thermal::Representation rep, const thermal::ThermalRange& range,
                                   const thermal::Camera& camera, bool normalise,
                                   thermal::InputNorm norm = thermal::InputNorm::Fixed) {
  const Index n = static_cast<Index>(H) * W;
  check(static_cast<Index>(raw.size()) == n, "thermal_image: ", raw.size(), " raw values for a ", H,
        " x ", W, " image");
  const int C = thermal::representation_channels(rep);
  Tensor<float> out({1, C, H, W});
  if (bits == 16 && camera.radiometric()) {
    thermal::thermal_representation(raw.data(), n, rep, range, camera, out.data());
  } else {  // no radiometry: the 8-bit image stands in for the clipped one
    float* x = out.data() + (C - 1) * n;
    float lo = 0, hi = 255;
    if (camera.kind == thermal::Camera::Kind::Agc8 && n > 0) {
      // The frame's own gain: its 1st to 99th percentile onto [0, 1].
      const thermal::AgcStretch s = thermal::agc_stretch(raw.data(), raw.size());
      lo = static_cast<float>(s.lo);
      hi = static_cast<float>(s.hi);
    }
    for (Index i = 0; i < n; ++i)
      x[i] = std::clamp((raw[static_cast<std::size_t>(i)] - lo) / (hi - lo), 0.0f, 1.0f);
    if (C == 3) thermal::apply_colormap(thermal::Colormap::Jet, x, n, out.data());
  }
  if (normalise) thermal::normalise_input(out.data(), out.numel(), norm);
  return out;
}

// A thermal frame on the grid in one representation, (1, C, H, W).
inline Tensor<float> thermal_image(const io::ThermalImage& th, const FrameMap& m,
                                   thermal::Representation rep, const thermal::ThermalRange& range,
                                   const thermal::Camera& camera, bool normalise,
                                   thermal::InputNorm norm = thermal::InputNorm::Fixed) {
  return thermal_image(resample_thermal(th, m), th.bit_depth, m.height, m.width, rep, range, camera,
                       normalise, norm);
}

// An RGB frame on the grid, (1, 3, H, W).
inline Tensor<float> rgb_image(const io::Image8& rgb, const FrameMap& m, bool normalise) {
  check(
      rgb.channels == 3 && rgb.data.size() == static_cast<std::size_t>(rgb.width) * rgb.height * 3,
      "rgb_image: expected a ", rgb.width, " x ", rgb.height, " RGB image, got ", rgb.channels,
      " channels and ", rgb.data.size(), " values");
  Tensor<float> x({1, 3, m.height, m.width});
  resample(rgb.data.data(), 3, rgb.height, rgb.width, true, x.data(), m.height, m.width, m.x, m.y,
           m.flip);
  for (Index i = 0; i < x.numel(); ++i) x[i] /= 255.0f;
  if (normalise) thermal::normalise(x.data(), x.numel());
  return x;
}

}  // namespace tsfm::data
