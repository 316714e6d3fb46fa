// Training samples from sequences in the prepared ViViD layout. A sample is a target frame t and
// its references t - k and t + k (sequence length 3 and interval k; length 2d + 1 gives
// t - dk .. t + dk), every view resized to the training resolution with the intrinsics scaled
// and, when augmenting, flipped and zoom-cropped identically in both cameras (augment.hpp). A
// Batch holds N samples as tensors, NCHW; a single sample is a batch of one.
//
// Thermal frames become the network input (the N_NC image, one channel) and the thermal loss image
// (N_CC, jet-colourised, three channels), both normalised (x - 0.45) / 0.225 by default; RGB
// becomes (rgb / 255 - 0.45) / 0.225 (frame.hpp). An 8-bit thermal file, read only when allowed,
// has no radiometry: its values / 255 stand in for the clipped image of every representation.
#pragma once
#include <Eigen/Core>
#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "../core/error.hpp"
#include "../core/rng.hpp"
#include "../core/scene.hpp"
#include "../core/tensor.hpp"
#include "../io/image.hpp"
#include "../io/npy.hpp"
#include "../thermal/loss_image.hpp"
#include "../thermal/radiometry.hpp"
#include "../thermal/representation.hpp"
#include "augment.hpp"
#include "frame.hpp"
#include "layout.hpp"
#include "pose.hpp"

namespace tsfm::data {

struct DatasetOptions {
  std::string split = "train_indoor.txt";  // a split file under the root
  int height = 256, width = 320;           // training resolution
  int sequence_length = 3;                 // odd: the target and sequence_length - 1 references
  int interval = 1;                        // k
  bool augment = false;                    // flip and zoom-crop (only where a Rng is given)
  double flip_probability = 0.5;
  double max_zoom = 1.15;
  // τ, set by a caller who knows the scene type (ThermalRange::of); unset: the scene type that
  // the split's name says (scene_of_split)
  std::optional<thermal::ThermalRange> range;
  thermal::Camera camera;  // what the thermal counts mean (--camera)
  thermal::Representation input = thermal::Representation::NarrowClip;
  thermal::Representation loss = thermal::Representation::ClipColour;
  // The thermal loss image: Raw is `loss`'s representation; rearranged and clahe are made from
  // the sample's frames together (thermal/loss_image.hpp).
  thermal::LossImageOptions loss_image;
  bool normalise_input = true, normalise_loss = true;
  // How the thermal network input is normalised (the RGB images keep the fixed normalisation)
  thermal::InputNorm input_norm = thermal::InputNorm::Fixed;
  bool allow_8bit_thermal = false;            // 8-bit thermal without the agc8 camera: values / 255
  bool load_depth = true, load_poses = true;  // ground truth, where present
};

// Whether 8-bit thermal frames are read: allowed, or the camera gives 8 bits (agc8).
inline bool eight_bit_ok(const DatasetOptions& o) {
  return o.allow_8bit_thermal || o.camera.bits() == 8;
}

// The τ the options give: theirs, or that of the split's scene type.
inline thermal::ThermalRange thermal_range(const DatasetOptions& o) {
  return o.range ? *o.range : thermal::ThermalRange::of(scene_of_split(o.split));
}

// Where one batch item came from.
struct SampleInfo {
  int sequence = 0;
  std::vector<Index> frames;  // [view]: target, then references
  Augmentation augmentation;
};

struct Batch {
  // Per view: 0 is the target t, then the references t - k, t + k (in that order).
  std::vector<Tensor<float>> thermal;       // [view] (N, 1, H, W) network input
  std::vector<Tensor<float>> thermal_loss;  // [view] (N, C, H, W) loss image (C = 3 for N_CC)
  std::vector<Tensor<float>> rgb;           // [view] (N, 3, H, W)
  std::vector<Tensor<float>> depth;         // [view] (N, 1, H, W) GT metres, 0 = none; or empty
  std::vector<Tensor<float>> pose;          // [view] (N, 3, 4) GT camera-to-world; or empty
  Tensor<float> K_T, K_RGB;                 // (N, 3, 3)
  Tensor<float> T_T2RGB;                    // (N, 4, 4) thermal -> RGB
  std::vector<SampleInfo> info;             // [N]

  Index size() const { return static_cast<Index>(info.size()); }
  int views() const { return static_cast<int>(thermal.size()); }
  bool has_depth() const { return !depth.empty(); }
  bool has_poses() const { return !pose.empty(); }
};

// GT motion target -> reference `view` as (N, 6) [tx, ty, tz, rx, ry, rz], R = Rx·Ry·Rz.
inline Tensor<float> gt_relative_pose(const Batch& b, int view) {
  check(b.has_poses(), "gt_relative_pose: the batch has no ground-truth poses");
  check(view > 0 && view < b.views(), "gt_relative_pose: view must be 1 to ", b.views() - 1,
        ", got ", view);
  Tensor<float> out({b.size(), 6});
  for (Index n = 0; n < b.size(); ++n) {
    Mat34 P[2];
    for (int v = 0; v < 2; ++v)
      for (int i = 0; i < 12; ++i)
        P[v](i / 4, i % 4) = b.pose[static_cast<std::size_t>(v ? view : 0)][n * 12 + i];
    const Vec6 p = relative_pose_vec(P[0], P[1]);
    for (int i = 0; i < 6; ++i) out[n * 6 + i] = static_cast<float>(p(i));
  }
  return out;
}

namespace detail {
inline Tensor<float> concat_n(const std::vector<const Tensor<float>*>& parts) {
  const Shape& s = parts[0]->shape();
  Index n = 0;
  for (const auto* p : parts) {
    check(p->rank() == s.rank(), "collate: items of different ranks");
    for (int d = 1; d < s.rank(); ++d)
      check(p->dim(d) == s[d], "collate: item of shape ", p->shape().str(), " after ", s.str());
    n += p->dim(0);
  }
  Tensor<float> out =
      s.rank() == 3 ? Tensor<float>({n, s[1], s[2]}) : Tensor<float>({n, s[1], s[2], s[3]});
  Index off = 0;
  for (const auto* p : parts) {
    std::copy(p->data(), p->data() + p->numel(), out.data() + off);
    off += p->numel();
  }
  return out;
}
}  // namespace detail

// Stacks batches along N (they must agree in views, sizes and which ground truth they hold).
inline Batch collate(const std::vector<Batch>& items) {
  check(!items.empty(), "collate: no items");
  const Batch& f = items[0];
  for (const Batch& b : items)
    check(
        b.views() == f.views() && b.has_depth() == f.has_depth() && b.has_poses() == f.has_poses(),
        "collate: items differ in views or in the ground truth they hold");
  const auto cat = [&](auto member) {
    std::vector<const Tensor<float>*> parts;
    for (const Batch& b : items) parts.push_back(&(b.*member));
    return detail::concat_n(parts);
  };
  const auto cat_views = [&](auto member) {
    std::vector<Tensor<float>> out;
    for (std::size_t v = 0; v < (f.*member).size(); ++v) {
      std::vector<const Tensor<float>*> parts;
      for (const Batch& b : items) parts.push_back(&(b.*member)[v]);
      out.push_back(detail::concat_n(parts));
    }
    return out;
  };
  Batch out;
  out.thermal = cat_views(&Batch::thermal);
  out.thermal_loss = cat_views(&Batch::thermal_loss);
  out.rgb = cat_views(&Batch::rgb);
  out.depth = cat_views(&Batch::depth);
  out.pose = cat_views(&Batch::pose);
  out.K_T = cat(&Batch::K_T);
  out.K_RGB = cat(&Batch::K_RGB);
  out.T_T2RGB = cat(&Batch::T_T2RGB);
  for (const Batch& b : items) out.info.insert(out.info.end(), b.info.begin(), b.info.end());
  return out;
}

class Dataset {
 public:
  // The sequences a split file under `root` lists.
  static Dataset open(const std::string& root, const DatasetOptions& opt) {
    std::vector<Sequence> seqs;
    for (const std::string& name : read_split(root, opt.split))
      seqs.push_back(open_sequence(root + "/" + name, name, eight_bit_ok(opt)));
    return Dataset(std::move(seqs), opt);
  }

  Dataset(std::vector<Sequence> sequences, const DatasetOptions& opt)
      : seqs_(std::move(sequences)), opt_(opt) {
    opt_.range = thermal_range(opt_);
    check(opt.sequence_length >= 3 && opt.sequence_length % 2 == 1,
          "Dataset: sequence_length must be odd and at least 3, got ", opt.sequence_length);
    check(opt.interval >= 1, "Dataset: interval must be at least 1, got ", opt.interval);
    check(opt.height > 0 && opt.width > 0, "Dataset: training size must be positive, got ",
          opt.height, " x ", opt.width);
    check(opt.max_zoom >= 1, "Dataset: max_zoom must be at least 1, got ", opt.max_zoom);
    opt.loss_image.check_valid("Dataset: loss_image");
    check(opt.loss_image.kind != thermal::LossImage::Clahe ||
              (opt.width >= opt.loss_image.clahe_tiles && opt.height >= opt.loss_image.clahe_tiles),
          "Dataset: the clahe loss image needs at least ", opt.loss_image.clahe_tiles,
          " pixels a side for its tiles, got ", opt.width, " x ", opt.height);
    const Index reach = static_cast<Index>(opt.sequence_length / 2) * opt.interval;
    for (std::size_t s = 0; s < seqs_.size(); ++s)
      for (Index t = reach; t < seqs_[s].size() - reach; ++t)
        index_.push_back({static_cast<int>(s), t});
  }

  Index size() const { return static_cast<Index>(index_.size()); }
  const std::vector<Sequence>& sequences() const { return seqs_; }
  const DatasetOptions& options() const { return opt_; }
  // (sequence, target frame) of sample i.
  std::pair<int, Index> locate(Index i) const { return index_.at(static_cast<std::size_t>(i)); }

  // Sample i without augmentation.
  Batch get(Index i) const { return make(i, Augmentation{}); }
  // Sample i, augmented with draws from `rng` when options().augment.
  Batch get(Index i, Rng& rng) const {
    return make(i, opt_.augment ? Augmentation::draw(rng, opt_.width, opt_.height, opt_.max_zoom,
                                                     opt_.flip_probability)
                                : Augmentation{});
  }

  // Sample i under a given augmentation.
  Batch make(Index i, const Augmentation& g) const {
    check(i >= 0 && i < size(), "Dataset: sample ", i, " out of range (", size(), " samples)");
    const auto [si, t] = index_[static_cast<std::size_t>(i)];
    const Sequence& s = seqs_[static_cast<std::size_t>(si)];
    const int H = opt_.height, W = opt_.width;
    const int half = opt_.sequence_length / 2;
    SampleInfo info{si, {t}, g};
    for (int d = half; d >= 1; --d) info.frames.push_back(t - Index(d) * opt_.interval);
    for (int d = 1; d <= half; ++d) info.frames.push_back(t + Index(d) * opt_.interval);

    const FrameMap tm = frame_map(s.thermal_width, s.thermal_height, W, H, g);
    const FrameMap cm = frame_map(s.rgb_width, s.rgb_height, W, H, g);

    Batch b;
    const bool depth = opt_.load_depth && s.any_depth(), poses = opt_.load_poses && s.has_poses();
    const int ic = thermal::representation_channels(opt_.input);
    check(ic == 1, "Dataset: the network input must be a one-channel representation, got ",
          thermal::representation_name(opt_.input));
    const bool joint_loss = opt_.loss_image.kind != thermal::LossImage::Raw;
    std::vector<std::vector<float>> raws;  // with a joint loss image: each view's raw counts
    for (Index f : info.frames) {
      // Thermal: raw counts resampled once, then the input and the loss image.
      const io::ThermalImage th = read_thermal_frame(s, f, eight_bit_ok(opt_));
      std::vector<float> raw = resample_thermal(th, tm);
      b.thermal.push_back(thermal_image(raw, th.bit_depth, H, W, opt_.input, *opt_.range,
                                        opt_.camera, opt_.normalise_input, opt_.input_norm));
      if (joint_loss)
        raws.push_back(std::move(raw));
      else
        b.thermal_loss.push_back(thermal_image(raw, th.bit_depth, H, W, opt_.loss, *opt_.range,
                                               opt_.camera, opt_.normalise_loss));
      b.rgb.push_back(rgb_image(read_rgb_frame(s, f), cm, opt_.normalise_loss));

      if (depth) {
        Tensor<float> d({1, 1, H, W});
        if (s.has_depth[static_cast<std::size_t>(f)]) {
          const std::string p = s.depth_path(f);
          const Tensor<float> gt = io::read_npy<float>(p);
          check_depth_shape(gt, s, p);
          const FrameMap dm = frame_map(int(gt.dim(1)), int(gt.dim(0)), W, H, g);
          resample_nearest(gt.data(), int(gt.dim(0)), int(gt.dim(1)), d.data(), H, W, dm.x, dm.y,
                           g.flip);
        }
        b.depth.push_back(std::move(d));
      }
      if (poses) {
        Eigen::Matrix4d P = homogeneous(s.poses[static_cast<std::size_t>(f)]);
        if (g.flip) P = mirror_x(P);
        Tensor<float> pt({1, 3, 4});
        for (int i = 0; i < 12; ++i) pt[i] = static_cast<float>(P(i / 4, i % 4));
        b.pose.push_back(std::move(pt));
      }
    }
    if (joint_loss) {
      std::vector<const float*> ptr;
      for (const auto& r : raws) ptr.push_back(r.data());
      const std::vector<std::vector<float>> li = thermal::loss_images(ptr, H, W, opt_.loss_image);
      for (const auto& im : li) {
        Tensor<float> t({1, 1, H, W});
        std::copy(im.begin(), im.end(), t.data());
        if (opt_.normalise_loss) thermal::normalise(t.data(), t.numel());
        b.thermal_loss.push_back(std::move(t));
      }
    }
    const Eigen::Matrix3d KT = transform_intrinsics(s.K_T, tm.x, tm.y, g.flip, W);
    const Eigen::Matrix3d KC = transform_intrinsics(s.K_RGB, cm.x, cm.y, g.flip, W);
    const Eigen::Matrix4d T = g.flip ? mirror_x(s.T_T2RGB) : s.T_T2RGB;
    b.K_T = Tensor<float>({1, 3, 3});
    b.K_RGB = Tensor<float>({1, 3, 3});
    b.T_T2RGB = Tensor<float>({1, 4, 4});
    for (int i = 0; i < 9; ++i) {
      b.K_T[i] = static_cast<float>(KT(i / 3, i % 3));
      b.K_RGB[i] = static_cast<float>(KC(i / 3, i % 3));
    }
    for (int i = 0; i < 16; ++i) b.T_T2RGB[i] = static_cast<float>(T(i / 4, i % 4));
    b.info.push_back(std::move(info));
    return b;
  }

 private:
  std::vector<Sequence> seqs_;
  DatasetOptions opt_;
  std::vector<std::pair<int, Index>> index_;
};

}  // namespace tsfm::data
