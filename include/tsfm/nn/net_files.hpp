// DispResNet and PoseResNet from weight files (load_state's safetensors, PyTorch names), built
// with the input channel count the file's conv1 holds: 1 thermal or 3 RGB per image.
#pragma once
#include <string>

#include "disp_resnet.hpp"
#include "pose_resnet.hpp"
#include "weights.hpp"

namespace tsfm::nn {

namespace detail {
constexpr const char* kConv1 = "encoder.encoder.conv1.weight";

// conv1's input channels, checked to be one of `allowed`.
inline Index conv1_channels(const io::SafeTensors& st, const std::string& path, const char* net,
                            std::initializer_list<Index> allowed) {
  check(st.has(kConv1), path, ": not a ", net, " weight file (no tensor '", kConv1, "')");
  const auto& s = st.info(kConv1).shape;
  check(s.size() == 4, path, ": '", kConv1, "' must have rank 4, got rank ", s.size());
  for (Index c : allowed)
    if (s[1] == c) return c;
  throw Error(tsfm::detail::cat(path, ": ", net, " conv1 takes ", s[1],
                                " input channels, expected one of those of 1 or 3 channels per "
                                "image"));
}
}  // namespace detail

// In eval mode; in_ch from the file. input_norm, if given: how the file says its thermal input
// is normalised (kInputNormKey).
template <class T>
DispResNet<T> open_disp_net(const std::string& path, thermal::InputNorm* input_norm = nullptr) {
  const io::SafeTensors st = io::SafeTensors::read(path);
  DispResNet<T> net(detail::conv1_channels(st, path, "DispResNet", {1, 3}));
  load_state<T>(net, st, path);
  if (input_norm) *input_norm = input_norm_file(st, path);
  net.mode = Mode::Eval;
  return net;
}

// In eval mode; image channels from the file (conv1 takes two images). derotated, if given:
// whether the file says the net takes derotated pairs (kDerotatedPoseKey); input_norm as for
// open_disp_net.
template <class T>
PoseResNet<T> open_pose_net(const std::string& path, bool* derotated = nullptr,
                            thermal::InputNorm* input_norm = nullptr) {
  const io::SafeTensors st = io::SafeTensors::read(path);
  PoseResNet<T> net(detail::conv1_channels(st, path, "PoseResNet", {2, 6}) / 2);
  load_state<T>(net, st, path);
  if (derotated) *derotated = derotated_pose_file(st);
  if (input_norm) *input_norm = input_norm_file(st, path);
  net.mode = Mode::Eval;
  return net;
}

}  // namespace tsfm::nn
