// Network weights in safetensors with PyTorch's state_dict names, both ways.
// - load_state: a checkpoint exported by `safetensors.torch.save_file(model.state_dict(), path)`.
//   fc.* and *.num_batches_tracked are ignored; every other key must match a parameter or
//   buffer of the network by name and shape, and every one of those must be present. Otherwise
//   the error lists the missing, unexpected and mis-shaped keys. Values convert from any float
//   dtype the reader takes.
// - save_state: every parameter and buffer, as F32 (float networks) or F64.
// - init_encoder_from_imagenet: torchvision's resnet18 names (conv1.weight, layer1.0...). conv1
//   becomes the mean over the RGB filters when images have one channel, is repeated for each
//   input image and divided by their number (reference-notes §2).
#pragma once
#include <algorithm>
#include <map>
#include <sstream>
#include <string>
#include <vector>

#include "../io/safetensors.hpp"
#include "../thermal/representation.hpp"
#include "module.hpp"
#include "pose_resnet.hpp"
#include "resnet.hpp"

namespace tsfm::nn {

inline bool ignored_key(const std::string& k) {
  const std::string nbt = "num_batches_tracked";
  const bool is_nbt =
      k.size() >= nbt.size() && k.compare(k.size() - nbt.size(), nbt.size(), nbt) == 0;
  return is_nbt || k.rfind("fc.", 0) == 0 || k.find(".fc.") != std::string::npos;
}

namespace detail {
inline std::string shape_of(const std::vector<std::int64_t>& s) {
  std::string r = "(";
  for (std::size_t i = 0; i < s.size(); ++i) r += (i ? ", " : "") + std::to_string(s[i]);
  return r + ")";
}

inline void append_list(std::ostringstream& os, const char* what,
                        const std::vector<std::string>& ks) {
  if (ks.empty()) return;
  os << "\n  " << what << " (" << ks.size() << "):";
  for (std::size_t i = 0; i < ks.size() && i < 20; ++i) os << " " << ks[i];
  if (ks.size() > 20) os << " ...";
}

// Copies st[name] into every entry that `visit` walks, strictly; `convert` may reshape a value
// before the shape check. Keys starting with `other_prefix` belong to someone else and are not
// unexpected. Nothing changes unless everything matches.
template <class T, class Visit, class Convert>
void load_strict(const io::SafeTensors& st, const std::string& file, Visit&& visit,
                 Convert&& convert, const std::string& other_prefix = "") {
  std::vector<std::string> missing, misshaped, unexpected;
  std::vector<std::string> used;
  std::vector<std::pair<Tensor<T>*, Tensor<T>>> staged;
  visit([&](const std::string& key, StateRef<T> r) {
    if (!st.has(key)) {
      missing.push_back(key);
      return;
    }
    used.push_back(key);
    const io::TensorInfo& info = st.info(key);
    if (info.shape.size() > 4 || info.dtype == io::DType::I64) {
      misshaped.push_back(key + " " + shape_of(info.shape) + " " + dtype_name(info.dtype));
      return;
    }
    Tensor<T> v = convert(key, st.tensor<T>(key));
    if (v.shape() != r.tensor->shape()) {
      misshaped.push_back(key + " " + v.shape().str() + " (expected " + r.tensor->shape().str() +
                          ")");
      return;
    }
    staged.emplace_back(r.tensor, std::move(v));
  });
  std::sort(used.begin(), used.end());
  for (const std::string& k : st.keys())
    if (!ignored_key(k) && !std::binary_search(used.begin(), used.end(), k) &&
        (other_prefix.empty() || k.rfind(other_prefix, 0) != 0))
      unexpected.push_back(k);
  if (!missing.empty() || !misshaped.empty() || !unexpected.empty()) {
    std::ostringstream os;
    os << file << ": does not match the network";
    append_list(os, "missing", missing);
    append_list(os, "unexpected", unexpected);
    append_list(os, "mis-shaped", misshaped);
    throw Error(os.str());
  }
  for (auto& [dst, v] : staged) *dst = std::move(v);  // only once everything matched
}
}  // namespace detail

// Loads every parameter and buffer of `net` (a DispResNet, PoseResNet or any module with visit);
// `file` names the source in errors.
template <class T, class Net>
void load_state(Net& net, const io::SafeTensors& st, const std::string& file) {
  detail::load_strict<T>(
      st, file, [&](auto&& f) { net.visit("", f); },
      [](const std::string&, Tensor<T> v) { return v; });
}

template <class T, class Net>
void load_state(Net& net, const std::string& path) {
  load_state<T>(net, io::SafeTensors::read(path), path);
}

// The network's entries (with `prefix` before each name) for io::write_safetensors.
template <class T, class Net>
std::vector<io::WriteEntry> state_entries(Net& net, const std::string& prefix = "") {
  std::vector<io::WriteEntry> es;
  net.visit(prefix, [&](const std::string& name, StateRef<T> r) {
    es.push_back(io::WriteEntry::of(name, *r.tensor));
  });
  return es;
}

// A PoseResNet trained at another output scale is written as at the reference's.
template <class T>
std::vector<io::WriteEntry> state_entries(PoseResNet<T>& net, const std::string& prefix = "") {
  std::vector<io::WriteEntry> es;
  net.visit(prefix, [&](const std::string& name, StateRef<T> r) {
    if (r.param == &net.net[3].weight)
      es.push_back(io::WriteEntry::of(name, net.reference_last_conv(0)));
    else if (r.param == &net.net[3].bias)
      es.push_back(io::WriteEntry::of(name, net.reference_last_conv(1)));
    else
      es.push_back(io::WriteEntry::of(name, *r.tensor));
  });
  return es;
}

// A pose net's file saying that the net predicts the residual motion of a derotated pair
// (geometry/derotate.hpp; tsfm-train --derotate): its value "1". The tools that run the net read it.
inline constexpr const char* kDerotatedPoseKey = "tsfm.derotate";
inline bool derotated_pose_file(const io::SafeTensors& st) {
  const auto it = st.metadata().find(kDerotatedPoseKey);
  return it != st.metadata().end() && it->second == "1";
}

// A net's file saying how its thermal input is normalised (thermal::InputNorm): "image", or
// absent for the reference's fixed normalisation. The tools that run the net read it.
inline constexpr const char* kInputNormKey = "tsfm.input_norm";
inline thermal::InputNorm input_norm_file(const io::SafeTensors& st, const std::string& path) {
  const auto it = st.metadata().find(kInputNormKey);
  if (it == st.metadata().end()) return thermal::InputNorm::Fixed;
  return thermal::parse_input_norm(it->second, path + ": metadata " + kInputNormKey);
}

// That the net in `path`, trained on input normalised `found`, matches `want`, which `what`
// names ("TrainConfig.input_norm is", "X.safetensors was trained on").
inline void check_input_norm(thermal::InputNorm found, const std::string& path,
                             thermal::InputNorm want, const std::string& what) {
  check(found == want, path, ": a net trained on input normalised '",
        thermal::input_norm_name(found), "', but ", what, " '", thermal::input_norm_name(want),
        "' (they must match)");
}

// metadata: more entries for the header's __metadata__ beside {"format": "pt"}.
template <class T, class Net>
void save_state(Net& net, const std::string& path,
                const std::map<std::string, std::string>& metadata = {}) {
  std::map<std::string, std::string> m = metadata;
  m["format"] = "pt";
  io::write_safetensors(path, state_entries<T>(net), m);
}

// encoder: a ResNet18Encoder whose input is n images of image_channels each (1 or 3); st: the
// parsed file (`path` names it in the messages).
template <class T>
void init_encoder_from_imagenet(ResNet18Encoder<T>& encoder, const io::SafeTensors& st,
                                const std::string& path, Index image_channels) {
  check(image_channels == 1 || image_channels == 3, path,
        ": images must have 1 or 3 channels, got ", image_channels);
  check(encoder.in_channels % image_channels == 0, path, ": encoder input of ", encoder.in_channels,
        " channels is not a whole number of ", image_channels, "-channel images");
  const Index images = encoder.in_channels / image_channels;
  auto convert = [&](const std::string& key, Tensor<T> v) {
    if (key != "conv1.weight" || v.rank() != 4 || v.dim(1) != 3) return v;
    const Index O = v.dim(0), K = v.dim(2) * v.dim(3);
    Tensor<T> w({O, encoder.in_channels, v.dim(2), v.dim(3)});
    for (Index o = 0; o < O; ++o)
      for (Index c = 0; c < encoder.in_channels; ++c)
        for (Index k = 0; k < K; ++k) {
          const T* src = v.data() + o * 3 * K + k;
          const T val =
              image_channels == 1 ? (src[0] + src[K] + src[2 * K]) / T(3) : src[(c % 3) * K];
          w.data()[(o * encoder.in_channels + c) * K + k] = val / T(images);
        }
    return w;
  };
  detail::load_strict<T>(
      st, path, [&](auto&& f) { encoder.visit("", f); }, convert);
}

template <class T>
void init_encoder_from_imagenet(ResNet18Encoder<T>& encoder, const std::string& path,
                                Index image_channels) {
  init_encoder_from_imagenet(encoder, io::SafeTensors::read(path), path, image_channels);
}

}  // namespace tsfm::nn
