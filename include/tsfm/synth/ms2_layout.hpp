// The synthetic world written in MS2's layout (data/ms2.hpp, docs/datasets.md), so that the MS2
// path (tsfm-prepare ms2, then training and evaluation) runs end to end on files laid out as MS2
// distributes them. Only what that path reads is written: the left thermal and RGB images,
// calib.npy (np.save's bytes; the stereo partners and the NIR camera are made up around the rig,
// and the rig's thermal -> RGB extrinsic is stored only through the NIR camera, as in MS2),
// depth_filtered (uint16, metres x 256; beyond 255.99 m or sky: 0), the odometry relative to the
// first frame, and the list files. The world has no rain, so there is no test_rainy_list.txt;
// every second outdoor test sequence is rendered by day for test_day_list.txt.
#pragma once
#include <Eigen/Core>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <functional>
#include <string>
#include <utility>
#include <vector>

#include "../core/parallel.hpp"
#include "../data/ms2.hpp"
#include "../data/pose.hpp"
#include "../io/detail/file.hpp"
#include "../io/image.hpp"
#include "../io/npy_dict.hpp"
#include "world.hpp"

namespace tsfm::synth {

namespace detail {
inline io::PickledArray as_array(const Eigen::MatrixXd& m) {
  io::PickledArray a;
  a.shape = {m.rows(), m.cols()};
  for (Index r = 0; r < m.rows(); ++r)
    for (Index c = 0; c < m.cols(); ++c) a.values.push_back(m(r, c));
  return a;
}

// calib.npy for the rig: the keys MS2's calibration has, in its units (pixels, millimetres).
inline std::vector<std::pair<std::string, io::PickledArray>> ms2_calib(const Rig& rig) {
  // The NIR camera sits between the other two; MS2 stores thermal and RGB relative to it.
  Eigen::Matrix4d nir2thr = Eigen::Matrix4d::Identity();
  nir2thr.topLeftCorner<3, 3>() = data::rotation_xyz(0.004, -0.006, 0.002);
  nir2thr.topRightCorner<3, 1>() = Eigen::Vector3d(-0.031, 0.004, 0.002);
  const Eigen::Matrix4d nir2rgb = rig.T_T2RGB * nir2thr;
  Eigen::Matrix3d K_nir = rig.rgb.K;
  Eigen::Vector3d stereo(-0.30, 0.001, -0.002);  // the right camera of each pair, 30 cm away
  const Eigen::Matrix3d R_stereo = data::rotation_xyz(0.001, 0.002, -0.001);
  const auto mm = [](const Eigen::Vector3d& t) { return Eigen::MatrixXd(t * 1000.0); };
  return {{"K_rgbL", as_array(rig.rgb.K)},
          {"K_rgbR", as_array(rig.rgb.K)},
          {"K_nirL", as_array(K_nir)},
          {"K_nirR", as_array(K_nir)},
          {"K_thrL", as_array(rig.thermal.K)},
          {"K_thrR", as_array(rig.thermal.K)},
          {"R_rgbR", as_array(R_stereo)},
          {"T_rgbR", as_array(mm(stereo))},
          {"R_nirR", as_array(R_stereo)},
          {"T_nirR", as_array(mm(stereo))},
          {"R_thrR", as_array(R_stereo)},
          {"T_thrR", as_array(mm(stereo))},
          {"R_nir2thr", as_array(nir2thr.topLeftCorner<3, 3>())},
          {"T_nir2thr", as_array(mm(nir2thr.topRightCorner<3, 1>()))},
          {"R_nir2rgb", as_array(nir2rgb.topLeftCorner<3, 3>())},
          {"T_nir2rgb", as_array(mm(nir2rgb.topRightCorner<3, 1>()))}};
}

inline std::string odom_text(const Eigen::Matrix4d& P) {
  std::string s;
  char b[40];
  for (int r = 0; r < 4; ++r)
    for (int c = 0; c < 4; ++c) {
      std::snprintf(b, sizeof b, "%.18e%c", P(r, c), c == 3 ? '\n' : ' ');
      s += b;
    }
  return s;
}
}  // namespace detail

// The sequences of the MS2 layout: the world's, each outdoor test sequence of odd index by day.
inline std::vector<SequenceSpec> ms2_sequences(const SynthOptions& o) {
  check_no_lit_tests(o, "ms2", "MS2's day test scenes are the odd outdoor test sequences");
  std::vector<SequenceSpec> specs = demo_sequences(o);
  int outdoor_test = 0;
  for (SequenceSpec& s : specs) {
    if (s.outdoor() && !s.train && outdoor_test++ % 2 == 1) {
      s.lighting = Lighting::Day;
      s.name = std::string("outdoor_") + lighting_name(s.lighting) + "_" + motion_name(s.motion) +
               s.name.substr(s.name.size() - 3);
    }
    s.name = "_" + s.name;
  }
  return specs;
}

inline bool night_like(const SequenceSpec& s) {
  return s.lighting == Lighting::Night || s.lighting == Lighting::Dark;
}

// Writes the world under root in MS2's layout.
inline std::vector<SequenceSpec> write_dataset_ms2(
    const std::string& root, const SynthOptions& o,
    const std::function<void(const SequenceSpec&, double)>& progress = {}) {
  namespace fs = std::filesystem;
  check_dataset_size(o, "write_dataset_ms2");
  const std::vector<SequenceSpec> specs = ms2_sequences(o);
  const Rig rig = make_rig(o.width, o.height, o.seed);
  const auto calib = detail::ms2_calib(rig);
  for (const SequenceSpec& s : specs) {
    const auto t0 = std::chrono::steady_clock::now();
    const fs::path sync = fs::path(root) / "sync_data" / s.name;
    const fs::path thr = sync / "thr" / "img_left", rgb = sync / "rgb" / "img_left";
    const fs::path depth = fs::path(root) / "proj_depth" / s.name / "thr" / "depth_filtered";
    const fs::path odom = fs::path(root) / "odom" / s.name / "thr";
    for (const fs::path& d : {thr, rgb, depth, odom}) fs::create_directories(d);
    io::write_npy_dict((sync / "calib.npy").string(), calib);
    const Scene sc = make_scene(s);
    const std::vector<Eigen::Matrix4d> poses = make_trajectory(sc, s);
    const Eigen::Matrix4d first_inv = data::rigid_inverse(poses[0]);
    parallel_for_items(s.frames, 1, [&](Index fi) {
      const int f = static_cast<int>(fi);
      const RenderedFrame fr = render_frame(sc, poses, s, rig, o.sensor, f);
      const std::string stem = frame_stem(f);
      write_thermal_png((thr / (stem + ".png")).string(), fr.thermal, o.sensor.camera, o.png());
      io::write_png((rgb / (stem + ".png")).string(), fr.rgb, o.png());
      io::Image16 d{fr.thermal.width, fr.thermal.height, 1, {}};
      d.data.reserve(fr.depth.size());
      for (float m : fr.depth) {
        const double v = std::round(m * data::ms2::kDepthScale);
        d.data.push_back(m > 0 && v <= 65535 ? static_cast<std::uint16_t>(v) : 0);
      }
      io::write_png((depth / (stem + ".png")).string(), d, o.png());
      io::detail::write_file_atomic(
          (odom / (stem + ".txt")).string(),
          detail::odom_text(first_inv * poses[static_cast<std::size_t>(f)]));
    });
    if (progress)
      progress(s, std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
  }
  std::string train, val, day, night;
  for (const SequenceSpec& s : specs) {
    (s.train ? train : val) += s.name + "\n";
    if (!s.train) (night_like(s) ? night : day) += s.name + "\n";
  }
  const std::pair<const char*, const std::string*> lists[] = {{"train_list.txt", &train},
                                                              {"val_list.txt", &val},
                                                              {"test_day_list.txt", &day},
                                                              {"test_night_list.txt", &night}};
  for (const auto& [file, text] : lists)
    if (!text->empty()) io::detail::write_file_atomic(root + "/" + file, *text);
  io::detail::write_file_atomic(root + "/synth.json", describe(o, specs, rig).dump(2) + "\n");
  return specs;
}

}  // namespace tsfm::synth
