// Inference on a folder of thermal frames (no ground truth): depth from DispResNet and, with a
// PoseResNet, the camera trajectory. The frames go through exactly the training preprocessing
// (data/frame.hpp, the Dataset's defaults, no augmentation): raw counts resized to the network
// resolution by data::resample, clipped to τ (N_NC, thermal::thermal_representation), then
// (x - 0.45) / 0.225. An 8-bit frame (read only when allowed) stands in as values / 255.
//
// Outputs under the output folder, NAME being the input frame's file name without its extension
// (frame 000001.png gives depth/000001.npy):
//   depth/NAME.npy     float32 (H, W), depth = 1 / disp at scale 0, network units
//   depth/NAME.png     16-bit, round(depth · 1000) clamped to 65535 (millimetres if the units are
//                      metres); 0 where the depth is not a positive finite number
//   disp/NAME.png      disparity through magma, normalised as Monodepth2 does: vmin = its minimum,
//                      vmax = its 95th percentile (numpy's linear interpolation)
//   contact_sheet.png  a few frames: the clipped thermal image in grey beside its disparity
//   with a pose net:   trajectory_kitti.txt, trajectory_tum.txt (timestamp = frame index),
//                      trajectory.png (eval/trajectory.hpp); G_0 = I,
//                      G_{i+1} = G_i · inv(pose_vec2mat(pose_net(frame_i, frame_{i+1})))
//                      (chain_poses, pose_metrics.hpp)
//   with intrinsics:   cam.txt (K scaled to the network resolution, as the training data is) and
//                      point_cloud.ply (the first frame back-projected, X = D·K⁻¹[u, v, 1]ᵀ in
//                      camera coordinates, coloured by its N_CC jet thermal image)
// Every file is written atomically. Frames run through the networks a batch at a time under
// NoGradGuard, the networks in eval mode with batch norm folded into the convs (nn/fold_bn.hpp:
// the same function up to float rounding, one pass fewer a batch norm).
#pragma once
#include <Eigen/Core>
#include <Eigen/LU>
#include <algorithm>
#include <cctype>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <functional>
#include <istream>
#include <optional>
#include <ostream>
#include <string>
#include <vector>

#include "../core/error.hpp"
#include "../core/tape.hpp"
#include "../core/tensor.hpp"
#include "../data/augment.hpp"
#include "../data/calib.hpp"
#include "../data/frame.hpp"
#include "../data/yaml_intrinsics.hpp"
#include "../geometry/derotate.hpp"
#include "../geometry/pose.hpp"
#include "../io/detail/file.hpp"
#include "../io/image.hpp"
#include "../io/npy.hpp"
#include "../nn/disp_resnet.hpp"
#include "../nn/fold_bn.hpp"
#include "../nn/module.hpp"
#include "../nn/pose_resnet.hpp"
#include "../ops/conv.hpp"
#include "../thermal/colormap.hpp"
#include "../thermal/radiometry.hpp"
#include "../thermal/representation.hpp"
#include "pose_metrics.hpp"
#include "trajectory.hpp"

namespace tsfm::eval {

// ---- input -------------------------------------------------------------------------------------

// A folder's thermal frames, checked from their PNG headers: all one-channel, of one size and one
// bit depth (16, or 8 when allowed).
struct ThermalFolder {
  std::string dir;
  std::vector<std::string> paths;  // the .png files, sorted by name
  int width = 0, height = 0, bit_depth = 16;
};

inline ThermalFolder open_thermal_folder(const std::string& dir, bool allow_8bit = false) {
  namespace fs = std::filesystem;
  std::error_code ec;
  check(fs::is_directory(dir, ec), dir, ": not a folder (the input is a folder of 16-bit thermal ",
        "PNG frames)");
  ThermalFolder f;
  f.dir = dir;
  Index others = 0;
  std::string other;
  for (const auto& e : fs::directory_iterator(dir, ec)) {
    if (!e.is_regular_file()) continue;
    std::string ext = e.path().extension().string();
    for (char& c : ext) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
    if (ext == ".png") {
      f.paths.push_back(e.path().string());
    } else if (others++ == 0) {
      other = e.path().filename().string();
    }
  }
  check(!ec, dir, ": cannot list (", ec.message(), ")");
  check(!f.paths.empty(), dir, ": no .png frames",
        others ? tsfm::detail::cat(" (found ", others, " other file", others > 1 ? "s" : "",
                                   ", e.g. '", other, "')")
               : std::string(" (the folder is empty)"));
  std::sort(f.paths.begin(), f.paths.end());
  // The outputs take the frames' names, so two frames may not share one ("a.png", "a.PNG").
  std::vector<std::string> stems;
  for (const std::string& p : f.paths) stems.push_back(fs::path(p).stem().string());
  std::vector<std::string> sorted = stems;
  std::sort(sorted.begin(), sorted.end());
  const auto twin = std::adjacent_find(sorted.begin(), sorted.end());
  check(twin == sorted.end(), dir, ": two frames are named '", twin == sorted.end() ? "" : *twin,
        "' (the outputs take the frames' names)");
  for (std::size_t i = 0; i < f.paths.size(); ++i) {
    const std::string& p = f.paths[i];
    const io::PngInfo info = io::png_info(p);
    check(info.color_type == 0, p, ": thermal PNG must be one-channel greyscale, found ",
          io::detail::png_color_name(info.color_type), " (colour type ", info.color_type, ")");
    if (i == 0) {
      f.width = info.width, f.height = info.height, f.bit_depth = info.bit_depth;
      check(info.bit_depth == 16 || allow_8bit, p, ": thermal PNG is ", info.bit_depth,
            "-bit, expected 16-bit raw counts (an 8-bit thermal image has lost its radiometry; "
            "allow 8-bit thermal explicitly to read it anyway)");
    }
    check(info.width == f.width && info.height == f.height, p, ": frame is ", info.width, " x ",
          info.height, ", expected ", f.width, " x ", f.height, " like ", f.paths[0]);
    check(info.bit_depth == f.bit_depth, p, ": frame is ", info.bit_depth, "-bit, expected ",
          f.bit_depth, "-bit like ", f.paths[0]);
  }
  return f;
}

// The encoder halves the resolution five times: both sides must be positive multiples of 32.
inline void check_network_size(int height, int width) {
  const auto one = [](const char* field, int v) {
    const int lo = std::max(32, v / 32 * 32);
    check(v >= 32 && v % 32 == 0, "network ", field + 13, " (", field, ") must be a positive ",
          "multiple of 32, got ", v, " (try ", lo, " or ", lo + 32, ")");
  };
  one("InferOptions.height", height);
  one("InferOptions.width", width);
}

// A frame's clipped thermal image (N_NC, before normalisation) at the network resolution,
// (1, 1, H, W) in [0, 1]. As Dataset computes it: the raw counts resampled, then clipped to τ;
// 8-bit values / 255 clamped to [0, 1].
inline Tensor<float> clipped_thermal(const io::ThermalImage& th, int H, int W,
                                     const thermal::ThermalRange& range,
                                     const thermal::Camera& camera = {}) {
  return data::thermal_image(th, data::frame_map(th.width, th.height, W, H),
                             thermal::Representation::NarrowClip, range, camera, false);
}

// The network input of a frame, (1, 1, H, W): the clipped image, then (x - 0.45) / 0.225, or
// standardised (thermal::InputNorm).
inline Tensor<float> thermal_input(const io::ThermalImage& th, int H, int W,
                                   const thermal::ThermalRange& range,
                                   const thermal::Camera& camera = {},
                                   thermal::InputNorm norm = thermal::InputNorm::Fixed) {
  Tensor<float> x = clipped_thermal(th, H, W, range, camera);
  thermal::normalise_input(x.data(), x.numel(), norm);
  return x;
}

// Intrinsics of (in_w, in_h) images carried to the network resolution (W, H).
inline Eigen::Matrix3d scale_intrinsics(const Eigen::Matrix3d& K, int in_w, int in_h, int W,
                                        int H) {
  const data::FrameMap m = data::frame_map(in_w, in_h, W, H);
  return data::transform_intrinsics(K, m.x, m.y, false, W);
}

// A 3 x 3 intrinsics file for (width, height) images, cam.txt's 9 numbers or an OpenCV or ROS
// YAML file: read strictly (data::read_any_intrinsics), and the principal point inside the image
// (a K for another resolution usually fails here).
inline Eigen::Matrix3d read_input_intrinsics(const std::string& path, int width, int height) {
  const Eigen::Matrix3d K = data::read_any_intrinsics(path);
  check(K(0, 2) >= 0 && K(0, 2) <= width - 1 && K(1, 2) >= 0 && K(1, 2) <= height - 1, path,
        ": principal point (", K(0, 2), ", ", K(1, 2), ") lies outside the ", width, " x ", height,
        " input frames (expected cx in [0, ", width - 1, "], cy in [0, ", height - 1,
        "]; is this K for another resolution?)");
  return K;
}

// ---- output pictures ---------------------------------------------------------------------------

// numpy.percentile(v, q) with its default linear interpolation; v is reordered.
inline float percentile(std::vector<float>& v, double q) {
  check(!v.empty(), "percentile: no values");
  const double pos = q / 100 * static_cast<double>(v.size() - 1);
  const std::size_t lo = static_cast<std::size_t>(std::floor(pos));
  std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(lo), v.end());
  const float a = v[lo];
  if (lo + 1 >= v.size()) return a;
  const float b = *std::min_element(v.begin() + static_cast<std::ptrdiff_t>(lo) + 1, v.end());
  return static_cast<float>(a + (pos - static_cast<double>(lo)) * (b - a));
}

// disp (H·W values) through magma normalised between vmin and vmax: values above vmax take the
// last colour, bytes = floor(255 · colour); where `valid` is given and 0, black.
inline io::Image8 magma_between(const float* disp, int H, int W, float vmin, float vmax,
                                const std::vector<char>* valid = nullptr) {
  const std::size_t n = static_cast<std::size_t>(H) * W;
  const thermal::ColorTable& magma = thermal::color_table(thermal::Colormap::Magma);
  io::Image8 img{W, H, 3, std::vector<std::uint8_t>(n * 3, 0)};
  for (std::size_t i = 0; i < n; ++i) {
    if (valid && !(*valid)[i]) continue;
    const float x = vmax > vmin ? (disp[i] - vmin) / (vmax - vmin) : 0.0f;
    const int k = thermal::colormap_index(x);
    for (int c = 0; c < 3; ++c)
      img.data[3 * i + c] =
          k < 0 ? 0 : static_cast<std::uint8_t>(magma[static_cast<std::size_t>(k)][c] * 255);
  }
  return img;
}

// disp (H·W values) through magma as Monodepth2 draws it: Normalize(vmin = min, vmax = 95th
// percentile).
inline io::Image8 magma_disparity(const float* disp, int H, int W) {
  std::vector<float> v(disp, disp + static_cast<std::size_t>(H) * W);
  const float vmin = *std::min_element(v.begin(), v.end());
  const float vmax = percentile(v, 95);
  return magma_between(disp, H, W, vmin, vmax);
}

// depth (H·W values) as 16-bit: round(depth · 1000) clamped to 65535, 0 where not positive finite.
inline io::Image16 depth_png(const float* depth, int H, int W) {
  const std::size_t n = static_cast<std::size_t>(H) * W;
  io::Image16 img{W, H, 1, std::vector<std::uint16_t>(n, 0)};
  for (std::size_t i = 0; i < n; ++i) {
    const double d = depth[i];
    if (std::isfinite(d) && d > 0)
      img.data[i] = static_cast<std::uint16_t>(std::min(65535.0, std::round(d * 1000)));
  }
  return img;
}

// A clipped thermal image (H·W values in [0, 1]) as grey bytes.
inline io::Image8 grey_image(const float* x, int H, int W) {
  const std::size_t n = static_cast<std::size_t>(H) * W;
  io::Image8 img{W, H, 3, std::vector<std::uint8_t>(n * 3)};
  for (std::size_t i = 0; i < n; ++i) {
    const auto g = static_cast<std::uint8_t>(std::lround(255 * std::clamp(x[i], 0.0f, 1.0f)));
    img.data[3 * i] = img.data[3 * i + 1] = img.data[3 * i + 2] = g;
  }
  return img;
}

// A clipped thermal image (H·W values in [0, 1]) through jet, as bytes: the N_CC picture.
inline io::Image8 jet_image(const float* x, int H, int W) {
  const Index n = static_cast<Index>(H) * W;
  std::vector<float> planes(static_cast<std::size_t>(3 * n));
  thermal::apply_colormap(thermal::Colormap::Jet, x, n, planes.data());
  io::Image8 img{W, H, 3, std::vector<std::uint8_t>(static_cast<std::size_t>(3 * n))};
  for (Index i = 0; i < n; ++i)
    for (int c = 0; c < 3; ++c)
      img.data[static_cast<std::size_t>(3 * i + c)] =
          static_cast<std::uint8_t>(std::lround(255 * planes[static_cast<std::size_t>(c * n + i)]));
  return img;
}

// Pairs (thermal, disparity) of same-sized RGB pictures laid out two pairs a row, 4 px apart on
// dark grey.
inline io::Image8 contact_sheet(const std::vector<std::pair<io::Image8, io::Image8>>& pairs) {
  check(!pairs.empty(), "contact_sheet: no frames");
  const int W = pairs[0].first.width, H = pairs[0].first.height, gap = 4;
  const int cols = std::min<int>(2, static_cast<int>(pairs.size()));
  const int rows = (static_cast<int>(pairs.size()) + cols - 1) / cols;
  const int SW = cols * (2 * W + gap) + (cols + 1) * gap, SH = rows * H + (rows + 1) * gap;
  io::Image8 sheet{SW, SH, 3, std::vector<std::uint8_t>(static_cast<std::size_t>(SW) * SH * 3, 40)};
  const auto blit = [&](const io::Image8& img, int x0, int y0) {
    check(img.width == W && img.height == H && img.channels == 3,
          "contact_sheet: pictures must all be ", W, " x ", H, " RGB");
    for (int y = 0; y < H; ++y)
      std::copy_n(&img.data[static_cast<std::size_t>(y) * W * 3], static_cast<std::size_t>(W) * 3,
                  &sheet.data[(static_cast<std::size_t>(y0 + y) * SW + x0) * 3]);
  };
  for (std::size_t k = 0; k < pairs.size(); ++k) {
    const int r = static_cast<int>(k) / cols, c = static_cast<int>(k) % cols;
    const int x0 = gap + c * (2 * W + 2 * gap), y0 = gap + r * (H + gap);
    blit(pairs[k].first, x0, y0);
    blit(pairs[k].second, x0 + W + gap, y0);
  }
  return sheet;
}

// An ASCII PLY of depth (H·W values) back-projected through K (at that resolution), X = D·K⁻¹·
// [u, v, 1]ᵀ, one vertex a pixel of positive finite depth, coloured by rgb ((H, W, 3) bytes).
inline void write_point_cloud(const std::string& path, const float* depth, const io::Image8& rgb,
                              const Eigen::Matrix3d& K) {
  const int H = rgb.height, W = rgb.width;
  check(rgb.channels == 3, path, ": point colours must be RGB");
  const Eigen::Matrix3d Ki = K.inverse();
  std::string body;
  char line[128];
  Index count = 0;
  for (int v = 0; v < H; ++v)
    for (int u = 0; u < W; ++u) {
      const std::size_t i = static_cast<std::size_t>(v) * W + u;
      const double d = depth[i];
      if (!(std::isfinite(d) && d > 0)) continue;
      const Eigen::Vector3d X = d * (Ki * Eigen::Vector3d(u, v, 1));
      std::snprintf(line, sizeof line, "%.6g %.6g %.6g %d %d %d\n", X.x(), X.y(), X.z(),
                    rgb.data[3 * i], rgb.data[3 * i + 1], rgb.data[3 * i + 2]);
      body += line;
      ++count;
    }
  const std::string header = tsfm::detail::cat(
      "ply\nformat ascii 1.0\ncomment camera coordinates: x right, y down, z forward; network "
      "depth units\nelement vertex ",
      count,
      "\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nproperty "
      "uchar green\nproperty uchar blue\nend_header\n");
  io::detail::write_file_atomic(path, header + body);
}

// ---- the run -----------------------------------------------------------------------------------

struct InferOptions {
  int height = 256, width = 320;  // network resolution, multiples of 32
  thermal::ThermalRange range = thermal::ThermalRange::indoor();  // τ
  thermal::Camera camera;   // what the counts mean (--camera); agc8 reads 8-bit frames
  bool allow_8bit = false;  // 8-bit frames with another camera: values / 255
  bool eight_bit_ok() const { return allow_8bit || camera.bits() == 8; }
  int every = 1;           // use frames 0, every, 2·every, ...
  int batch = 4;           // frames per network call
  std::string intrinsics;  // 3 x 3 K of the input frames; empty: no cam.txt, no point cloud
  bool derotate = false;   // the pose net takes derotated pairs (needs intrinsics)
  // How the networks' input is normalised: as their files say (nn::input_norm_file)
  thermal::InputNorm input_norm = thermal::InputNorm::Fixed;
  int sheet_frames = 8;  // frames on the contact sheet (evenly spaced)
  PlotOptions plot;
};

struct InferResult {
  Index frames = 0;  // frames run through the networks
  int input_width = 0, input_height = 0, input_bits = 16;
  // Camera-to-world, one a frame; empty without a pose net.
  std::vector<Eigen::Matrix4d> trajectory;
  std::vector<std::string> files;  // written, relative to the output folder
  double seconds = 0;              // the whole call
  double frame_seconds = 0;        // from the first frame's read to the last file's write
  // Frames a second, decoding, the networks and writing included.
  double frames_per_second() const { return frame_seconds > 0 ? frames / frame_seconds : 0; }
};

namespace detail {
// Images lo..hi-1 of x (N, C, H, W) as their own batch.
inline Tensor<float> slice_n(const Tensor<float>& x, Index lo, Index hi) {
  Tensor<float> out({hi - lo, x.c(), x.h(), x.w()});
  const Index per = x.c() * x.h() * x.w();
  std::copy(x.data() + lo * per, x.data() + hi * per, out.data());
  return out;
}

// The motions frame i-1 -> frame i for a batch x (m, 1, H, W) of consecutive frames, starting at
// frame `first` of the batch; frame -1 is prev (1, 1, H, W), the previous batch's last.
// With derotate, K (3 × 3, at the network size) derotates each pair and the motion is R·residual.
inline void append_motions(const nn::FoldedPoseResNet<float>& pose, const Tensor<float>& prev,
                           const Tensor<float>& x, Index first, bool derotate,
                           const Eigen::Matrix3d& K, std::vector<Eigen::Matrix4d>& relative) {
  const Index m = x.n(), p = m - first, hw = x.h() * x.w();
  if (p <= 0) return;
  Tensor<float> tgt({p, 1, x.h(), x.w()});
  for (Index j = first; j < m; ++j) {
    const float* src = j == 0 ? prev.data() : x.data() + (j - 1) * hw;
    std::copy(src, src + hw, tgt.data() + (j - first) * hw);
  }
  Tensor<float> ref = slice_n(x, first, m);
  Tensor<float> R;
  if (derotate) {
    Tensor<float> Ks({p, 3, 3});
    for (Index j = 0; j < p; ++j)
      for (int i = 0; i < 9; ++i) Ks[j * 9 + i] = float(K(i / 3, i % 3));
    R = align_rotations(tgt, ref, Ks, derotation_options());
    ref = rotate_images(ref, Ks, R);
  }
  const Var<float> vec = pose(Var<float>(tgt), Var<float>(ref));  // (p, 6)
  const Tensor<float> mats = pose_vec2mat(vec).value();           // (p, 3, 4)
  for (Index j = 0; j < p; ++j) {
    Eigen::Matrix4d m4 = se3_at(mats, j).cast<double>();
    if (derotate) m4 = rotated_motion(R, j, m4);
    relative.push_back(m4);
  }
}

}  // namespace detail

// Runs the networks over the frames of folder `input` and writes the outputs under `out`
// (created). pose may be null. The networks are left as they are (their mode too): the run uses
// their folded copies. progress(done, total) is called after each batch.
inline InferResult infer_folder(const std::string& input, const std::string& out,
                                const nn::DispResNet<float>& disp,
                                const nn::PoseResNet<float>* pose, const InferOptions& opt,
                                const std::function<void(Index, Index)>& progress = {}) {
  namespace fs = std::filesystem;
  const auto t0 = std::chrono::steady_clock::now();
  const int H = opt.height, W = opt.width;
  check_network_size(H, W);
  check(opt.range.max_c > opt.range.min_c,
        "thermal range (InferOptions.range) must have min < max, got [", opt.range.min_c, ", ",
        opt.range.max_c, "] °C");
  check(opt.every >= 1, "InferOptions.every must be at least 1, got ", opt.every);
  check(opt.batch >= 1, "infer: batch must be at least 1, got ", opt.batch);
  check(disp.encoder.in_channels == 1, "the depth network takes ", disp.encoder.in_channels,
        " input channels; inference takes one-channel thermal input (an RGB network cannot "
        "run on thermal frames)");
  check(!pose || pose->image_channels == 1, "the pose network takes ",
        pose ? pose->image_channels : 0,
        " channels per image; inference takes one-channel thermal input");

  const ThermalFolder folder = open_thermal_folder(input, opt.eight_bit_ok());
  std::vector<Index> index;  // input frames used
  for (Index i = 0; i < static_cast<Index>(folder.paths.size()); i += opt.every) index.push_back(i);
  const Index n = static_cast<Index>(index.size());

  Eigen::Matrix3d K = Eigen::Matrix3d::Identity();
  const bool have_K = !opt.intrinsics.empty();
  check(!pose || !opt.derotate || have_K,
        "the pose network takes derotated pairs (it was trained with --derotate), which needs "
        "the camera's intrinsics: give --intrinsics");
  if (have_K)
    K = scale_intrinsics(read_input_intrinsics(opt.intrinsics, folder.width, folder.height),
                         folder.width, folder.height, W, H);

  std::error_code ec;
  for (const fs::path& d : {fs::path(out), fs::path(out) / "depth", fs::path(out) / "disp"}) {
    fs::create_directories(d, ec);
    check(fs::is_directory(d, ec), d.string(), ": cannot create the output folder");
  }
  InferResult res;
  res.input_width = folder.width, res.input_height = folder.height;
  res.input_bits = folder.bit_depth;
  const auto path = [&](const std::string& rel) {
    res.files.push_back(rel);
    return out + "/" + rel;
  };
  if (have_K) data::write_matrix(path("cam.txt"), K);

  // The contact sheet's frames, evenly spaced over the run.
  const Index ks = std::min<Index>(std::max(1, opt.sheet_frames), n);
  std::vector<Index> sheet_at;
  for (Index k = 0; k < ks; ++k)
    sheet_at.push_back(ks > 1 ? static_cast<Index>(std::llround(double(k) * (n - 1) / (ks - 1)))
                              : 0);
  std::vector<std::pair<io::Image8, io::Image8>> sheet;

  NoGradGuard no_grad;
  nn::FoldedDispResNet<float> fdisp = nn::fold_batch_norm(disp);
  std::optional<nn::FoldedPoseResNet<float>> fpose;
  if (pose) fpose = nn::fold_batch_norm(*pose);
  const FixedConvWeights<float> fixed(fpose ? nn::parameter_data<float>(fdisp, *fpose)
                                            : nn::parameter_data<float>(fdisp));
  const Index hw = static_cast<Index>(H) * W;
  const auto t_first_read = std::chrono::steady_clock::now();
  std::vector<Eigen::Matrix4d> relative;
  Tensor<float> prev;  // (1, 1, H, W) the previous batch's last input
  for (Index b0 = 0; b0 < n; b0 += opt.batch) {
    const Index b1 = std::min<Index>(n, b0 + opt.batch), m = b1 - b0;
    Tensor<float> clipped({m, 1, H, W});  // N_NC in [0, 1]
    for (Index j = 0; j < m; ++j) {
      const std::string& p = folder.paths[static_cast<std::size_t>(index[b0 + j])];
      const io::ThermalImage th = io::read_thermal_png(p, opt.eight_bit_ok());
      check(th.width == folder.width && th.height == folder.height &&
                th.bit_depth == folder.bit_depth,
            p, ": frame is ", th.width, " x ", th.height, " ", th.bit_depth, "-bit, expected ",
            folder.width, " x ", folder.height, " ", folder.bit_depth, "-bit like ",
            folder.paths[0]);
      const Tensor<float> c = clipped_thermal(th, H, W, opt.range, opt.camera);
      std::copy(c.data(), c.data() + hw, clipped.data() + j * hw);
    }
    Tensor<float> x = clipped;  // (m, 1, H, W) the network input, normalised image by image
    for (Index j = 0; j < m; ++j) thermal::normalise_input(x.data() + j * hw, hw, opt.input_norm);

    const Tensor<float> d = fdisp(Var<float>(x), 1)[0].value();  // (m, 1, H, W)
    for (Index j = 0; j < m; ++j) {
      const std::string name =
          std::filesystem::path(folder.paths[static_cast<std::size_t>(index[b0 + j])])
              .stem()
              .string();
      std::vector<float> depth(d.data() + j * hw, d.data() + (j + 1) * hw);
      for (float& v : depth) v = 1.0f / v;
      io::write_npy(path("depth/" + name + ".npy"), depth.data(), {H, W});
      io::write_png(path("depth/" + name + ".png"), depth_png(depth.data(), H, W));
      io::Image8 colour = magma_disparity(d.data() + j * hw, H, W);
      io::write_png(path("disp/" + name + ".png"), colour);
      if (std::find(sheet_at.begin(), sheet_at.end(), b0 + j) != sheet_at.end())
        sheet.emplace_back(grey_image(clipped.data() + j * hw, H, W), std::move(colour));
      if (b0 + j == 0 && have_K)
        write_point_cloud(path("point_cloud.ply"), depth.data(), jet_image(clipped.data(), H, W),
                          K);
    }
    if (fpose) {
      detail::append_motions(*fpose, prev, x, b0 == 0 ? 1 : 0, opt.derotate, K, relative);
      prev = detail::slice_n(x, m - 1, m);
    }
    if (progress) progress(b1, n);
  }
  res.frames = n;

  io::write_png(path("contact_sheet.png"), contact_sheet(sheet));
  if (pose) {
    res.trajectory = chain_poses(relative);
    std::vector<double> stamps(index.begin(), index.end());
    write_trajectory_kitti(path("trajectory_kitti.txt"), res.trajectory);
    write_trajectory_tum(path("trajectory_tum.txt"), res.trajectory, stamps);
    io::write_png(path("trajectory.png"), plot_trajectory(res.trajectory, opt.plot));
  }
  const auto t1 = std::chrono::steady_clock::now();
  res.frame_seconds = std::chrono::duration<double>(t1 - t_first_read).count();
  res.seconds = std::chrono::duration<double>(t1 - t0).count();
  return res;
}

// ---- streaming: raw frames in, depth frames out ----------------------------------------------

// What infer_stream reads and writes. A frame in is width x height little-endian values of `bits`
// bits (16: raw counts; 8: an 8-bit image, no radiometry), back to back with nothing between
// them. A frame out is the depth (1 / disp, network units) resized to the input's width x height,
// as float32 little-endian, written to `out` or, when out_dir is set, to out_dir/NNNNNN.npy.
struct StreamOptions {
  int width = 0, height = 0;  // of the input frames
  int bits = 16;
  std::string out_dir;          // empty: the depth frames go to the output stream
  double report_seconds = 1.0;  // how often progress(frames, frames/s) is called
};

struct StreamResult {
  Index frames = 0;
  double seconds = 0;
  double frames_per_second() const { return seconds > 0 ? frames / seconds : 0; }
};

// Runs the depth network over the frames of `in` until it ends (`in_name` for the messages). A
// stream that ends inside a frame is an error naming the frame and the bytes that came.
inline StreamResult infer_stream(std::istream& in, const std::string& in_name, std::ostream* out,
                                 const nn::DispResNet<float>& disp, const InferOptions& opt,
                                 const StreamOptions& so,
                                 const std::function<void(Index, double)>& progress = {}) {
  const int H = opt.height, W = opt.width;
  check_network_size(H, W);
  check(so.width >= 1 && so.height >= 1 && so.width <= 16384 && so.height <= 16384,
        "stream: the frame size must be 1 to 16384 on each side, got ", so.width, " x ", so.height);
  check(so.bits == 16 || so.bits == 8, "stream: frames must be 16- or 8-bit, got ", so.bits);
  check(so.bits == 16 || opt.eight_bit_ok(),
        "stream: 8-bit frames have no radiometry; allow 8-bit thermal explicitly to read them");
  check(!so.out_dir.empty() || out != nullptr, "stream: no output (a stream or a folder)");
  check(disp.encoder.in_channels == 1, "the depth network takes ", disp.encoder.in_channels,
        " input channels; inference takes one-channel thermal input");
  if (!so.out_dir.empty()) {
    std::error_code ec;
    std::filesystem::create_directories(so.out_dir, ec);
    check(std::filesystem::is_directory(so.out_dir, ec), so.out_dir,
          ": cannot create the output folder");
  }
  NoGradGuard no_grad;
  nn::FoldedDispResNet<float> fdisp = nn::fold_batch_norm(disp);
  const FixedConvWeights<float> fixed(nn::parameter_data<float>(fdisp));
  const std::size_t pixels = static_cast<std::size_t>(so.width) * so.height;
  const std::size_t frame_bytes = pixels * static_cast<std::size_t>(so.bits / 8);
  std::vector<unsigned char> buf(frame_bytes);
  std::vector<float> net_depth(static_cast<std::size_t>(H) * W), depth(pixels);
  io::ThermalImage th;
  th.width = so.width, th.height = so.height, th.bit_depth = so.bits;
  th.data.resize(pixels);
  StreamResult r;
  const auto t0 = std::chrono::steady_clock::now();
  auto last = t0;
  while (true) {
    in.read(reinterpret_cast<char*>(buf.data()), static_cast<std::streamsize>(frame_bytes));
    const std::size_t got = static_cast<std::size_t>(in.gcount());
    if (got == 0) break;
    check(got == frame_bytes, in_name, ": the stream ended ", got, " bytes into frame ", r.frames,
          " (a ", so.width, " x ", so.height, " ", so.bits, "-bit frame is ", frame_bytes,
          " bytes)");
    for (std::size_t i = 0; i < pixels; ++i)
      th.data[i] =
          so.bits == 16 ? static_cast<std::uint16_t>(buf[2 * i] | (buf[2 * i + 1] << 8)) : buf[i];
    Tensor<float> x = clipped_thermal(th, H, W, opt.range, opt.camera);
    thermal::normalise_input(x.data(), x.numel(), opt.input_norm);
    const Tensor<float> d = fdisp(Var<float>(x), 1)[0].value();  // (1, 1, H, W)
    for (std::size_t i = 0; i < net_depth.size(); ++i)
      net_depth[i] = 1.0f / d[static_cast<Index>(i)];
    data::resample(net_depth.data(), 1, H, W, false, depth.data(), so.height, so.width,
                   data::axis_map(W, so.width, 0, 0), data::axis_map(H, so.height, 0, 0), false);
    if (!so.out_dir.empty()) {
      char name[32];
      std::snprintf(name, sizeof name, "/%06lld.npy", static_cast<long long>(r.frames));
      io::write_npy(so.out_dir + name, depth.data(),
                    {static_cast<std::int64_t>(so.height), static_cast<std::int64_t>(so.width)});
    } else {
      out->write(reinterpret_cast<const char*>(depth.data()),
                 static_cast<std::streamsize>(pixels * sizeof(float)));
      out->flush();
      check(out->good(), "stream: writing the depth of frame ", r.frames, " failed");
    }
    ++r.frames;
    const auto now = std::chrono::steady_clock::now();
    if (progress && std::chrono::duration<double>(now - last).count() >= so.report_seconds) {
      last = now;
      progress(r.frames, r.frames / std::chrono::duration<double>(now - t0).count());
    }
  }
  r.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  return r;
}

}  // namespace tsfm::eval
