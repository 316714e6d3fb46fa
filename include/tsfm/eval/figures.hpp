// A picture that compares models on one frame (scripts/demo's dark_frame.png): side by side, each
// under its label, the RGB image, the thermal input (the clipped N_NC image in grey), the
// ground-truth depth and each model's depth. Every depth is drawn as disparity through magma with
// the ground truth's normalisation (vmin its smallest disparity, vmax its 95th percentile, as
// Monodepth2 draws), each model's depth median-scaled to the ground truth first, as evaluation
// scales it; pixels without ground truth (0, or past the cap) are black in its panel.
#pragma once
#include <algorithm>
#include <cmath>
#include <string>
#include <vector>

#include "../core/error.hpp"
#include "../core/tape.hpp"
#include "../data/dataset.hpp"
#include "../io/image.hpp"
#include "../io/npy.hpp"
#include "../nn/disp_resnet.hpp"
#include "../nn/module.hpp"
#include "evaluate.hpp"
#include "infer.hpp"
#include "plot.hpp"

namespace tsfm::eval {

struct FigureModel {
  std::string label;
  nn::DispResNet<float>* disp = nullptr;  // its conv1 says thermal (1) or RGB (3) input
  thermal::InputNorm input_norm = thermal::InputNorm::Fixed;  // its thermal input's, as trained
};

struct FrameFigureOptions {
  data::DatasetOptions data;  // height, width, camera, range (the split's scene type if unset)
  double depth_cap = 10;      // GT beyond it counts as none
  int zoom = 2;               // each panel at zoom x the network size
  bool with_rgb = true;       // the RGB image first
};

namespace detail {
// img scaled up by an integer factor, nearest.
inline io::Image8 zoomed(const io::Image8& img, int z) {
  io::Image8 out{img.width * z, img.height * z, 3,
                 std::vector<std::uint8_t>(img.data.size() * static_cast<std::size_t>(z * z))};
  for (int y = 0; y < out.height; ++y)
    for (int x = 0; x < out.width; ++x)
      for (int c = 0; c < 3; ++c)
        out.data[(static_cast<std::size_t>(y) * out.width + x) * 3 + c] =
            img.data[(static_cast<std::size_t>(y / z) * img.width + x / z) * 3 + c];
  return out;
}
}  // namespace detail

// The figure of frame `frame` of sequence `sequence` (a folder under root) with each model's depth.
inline io::Image8 frame_figure(const std::string& root, const std::string& sequence, Index frame,
                               const std::vector<FigureModel>& models,
                               const FrameFigureOptions& o) {
  check(o.zoom >= 1 && o.zoom <= 8, "frame_figure: zoom must be 1 to 8, got ", o.zoom);
  check_network_size(o.data.height, o.data.width);
  const int H = o.data.height, W = o.data.width;
  const data::Sequence s =
      data::open_sequence(root + "/" + sequence, sequence, data::eight_bit_ok(o.data));
  check(frame >= 0 && frame < s.size(), "frame_figure: ", s.dir, " has ", s.size(),
        " frames, there is no frame ", frame);
  check(s.has_depth[static_cast<std::size_t>(frame)], "frame_figure: ", s.depth_path(frame),
        ": missing (the figure needs the frame's ground-truth depth)");
  const thermal::ThermalRange range = data::thermal_range(o.data);
  // Ground truth on the network grid, nearest, as the Dataset resamples it.
  const Tensor<float> gt_full = io::read_npy<float>(s.depth_path(frame));
  data::check_depth_shape(gt_full, s, s.depth_path(frame));
  const int gh = int(gt_full.dim(0)), gw = int(gt_full.dim(1));
  std::vector<float> gt(static_cast<std::size_t>(H) * W);
  const data::FrameMap gm = data::frame_map(gw, gh, W, H);
  data::resample_nearest(gt_full.data(), gh, gw, gt.data(), H, W, gm.x, gm.y, false);
  std::vector<char> valid(gt.size());
  std::vector<float> gt_disp(gt.size(), 0.0f), valid_disp, valid_gt;
  for (std::size_t i = 0; i < gt.size(); ++i) {
    valid[i] = gt[i] > 0.001f && gt[i] <= o.depth_cap;
    if (!valid[i]) continue;
    gt_disp[i] = 1.0f / gt[i];
    valid_disp.push_back(gt_disp[i]);
    valid_gt.push_back(gt[i]);
  }
  check(!valid_disp.empty(), "frame_figure: ", s.depth_path(frame),
        ": no ground-truth depth in (0.001, ", o.depth_cap, "] m");
  const float vmin = *std::min_element(valid_disp.begin(), valid_disp.end());
  const float vmax = percentile(valid_disp, 95);
  const float gt_median = percentile(valid_gt, 50);

  std::vector<std::pair<std::string, io::Image8>> panels;
  if (o.with_rgb) {
    const Tensor<float> rgb = data::rgb_image(data::read_rgb_frame(s, frame),
                                              data::frame_map(s.rgb_width, s.rgb_height, W, H),
                                              false);  // (1, 3, H, W) in [0, 1]
    io::Image8 img{W, H, 3, std::vector<std::uint8_t>(gt.size() * 3)};
    const Index n = Index(H) * W;
    for (Index i = 0; i < n; ++i)
      for (int c = 0; c < 3; ++c)
        img.data[static_cast<std::size_t>(3 * i + c)] = static_cast<std::uint8_t>(
            std::lround(255 * std::clamp(rgb.data()[c * n + i], 0.0f, 1.0f)));
    panels.emplace_back("RGB", std::move(img));
  }
  {
    const Tensor<float> th = clipped_thermal(
        data::read_thermal_frame(s, frame, data::eight_bit_ok(o.data)), H, W, range, o.data.camera);
    panels.emplace_back("thermal input", grey_image(th.data(), H, W));
  }
  panels.emplace_back("ground truth", magma_between(gt_disp.data(), H, W, vmin, vmax, &valid));
  const NoGradGuard no_grad;
  for (const FigureModel& m : models) {
    check(m.disp != nullptr, "frame_figure: model '", m.label, "' has no network");
    const bool rgb = m.disp->encoder.in_channels == 3;
    data::DatasetOptions d = o.data;
    d.input_norm = m.input_norm;
    const nn::ModeGuard eval_mode(Mode::Eval, m.disp);
    const Tensor<float> x = frame_input(s, frame, d, range, rgb);
    const Tensor<float> disp = (*m.disp)(Var<float>(x), 1)[0].value();  // (1, 1, H, W)
    std::vector<float> pred_valid;
    for (std::size_t i = 0; i < gt.size(); ++i)
      if (valid[i]) pred_valid.push_back(1.0f / disp.data()[i]);
    const float scale = gt_median / percentile(pred_valid, 50);
    std::vector<float> shown(gt.size());
    for (std::size_t i = 0; i < gt.size(); ++i) shown[i] = disp.data()[i] / scale;
    panels.emplace_back(m.label, magma_between(shown.data(), H, W, vmin, vmax));
  }
  // Side by side, each label above its panel, on dark grey.
  const int z = o.zoom, gap = 8, ts = 2, label_h = detail::kGlyphHeight * ts + 10;
  const int PW = W * z, PH = H * z;
  const int n = static_cast<int>(panels.size());
  detail::Canvas cv =
      detail::Canvas::blank(n * PW + (n + 1) * gap, PH + label_h + 2 * gap, Rgb8{40, 40, 40});
  for (int k = 0; k < n; ++k) {
    const int x0 = gap + k * (PW + gap);
    std::string label = panels[static_cast<std::size_t>(k)].first;
    const int max_chars = PW / ((detail::kGlyphWidth + 1) * ts);
    if (static_cast<int>(label.size()) > max_chars) label = label.substr(0, std::max(0, max_chars));
    cv.text(x0, gap, label, Rgb8{235, 235, 235}, ts);
    const io::Image8 big = detail::zoomed(panels[static_cast<std::size_t>(k)].second, z);
    for (int y = 0; y < PH; ++y)
      std::copy_n(
          &big.data[static_cast<std::size_t>(y) * PW * 3], static_cast<std::size_t>(PW) * 3,
          &cv.img.data[(static_cast<std::size_t>(gap + label_h + y) * cv.img.width + x0) * 3]);
  }
  return std::move(cv.img);
}

}  // namespace tsfm::eval
