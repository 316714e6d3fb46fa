// The synthetic world written in ViViD's layout as distributed (data/vivid.hpp, docs/datasets.md),
// so that tsfm-prepare vivid runs, and is tested, on files laid out as ViViD ships them. The frames
// are rendered at twice the requested size, as ViViD's are larger than the prepared 320 x 256, so
// that preparing them resizes. Sequences take ViViD's scene names by group: the well-lit training
// ones indoor_robust_global, indoor_aggresive_global, ...; the dark ones indoor_robust_dark, ...;
// by day outdoor_robust_day1, 2; by night outdoor_robust_night1, 2. Written per scene: Thermal/data
// and RGB/data (%06d.png from 000001), Warped_Depth/data_THERMAL (float32 .npy), poses_thermal.txt
// and poses_RGB.txt (3 x 4 camera-to-world rows), avg_velocity_thermal.txt and timestamps.txt; and
// calibration/calib_ther_to_rgb.yaml. A speed is three times the camera's displacement from the
// previous frame in metres (the first frame repeats the second's): synthetic values on the scale of
// the published 0.15 threshold, so that frame selection keeps every second or third indoor frame
// and every outdoor one.
#pragma once
#include <Eigen/Core>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <functional>
#include <string>
#include <vector>

#include "../core/parallel.hpp"
#include "../data/pose.hpp"
#include "../data/vivid.hpp"
#include "../io/detail/file.hpp"
#include "../io/image.hpp"
#include "../io/npy.hpp"
#include "world.hpp"

namespace tsfm::synth {

// The ViViD scene name of each sequence of the world.
inline std::vector<SequenceSpec> vivid_sequences(const SynthOptions& o) {
  const std::vector<std::string> lit = {"indoor_robust_global", "indoor_aggresive_global",
                                        "indoor_robust_local", "indoor_unstable_global",
                                        "indoor_unstable_local"};
  const std::vector<std::string> dark = {"indoor_robust_dark", "indoor_aggresive_dark",
                                         "indoor_unstable_dark"};
  const std::vector<std::string> day = {"outdoor_robust_day1", "outdoor_robust_day2"};
  const std::vector<std::string> night = {"outdoor_robust_night1", "outdoor_robust_night2"};
  check_no_lit_tests(o, "vivid", "ViViD has no held-out well-lit or day test scenes");
  std::vector<SequenceSpec> specs = demo_sequences(o);
  std::size_t n[4] = {0, 0, 0, 0};
  for (SequenceSpec& s : specs) {
    const int g = (s.outdoor() ? 2 : 0) + (s.train ? 0 : 1);
    const std::vector<std::string>& names = g == 0 ? lit : g == 1 ? dark : g == 2 ? day : night;
    check(n[g] < names.size(), "tsfm-synth --layout vivid: ViViD has ", names.size(), " ",
          g == 0   ? "well-lit indoor"
          : g == 1 ? "dark indoor"
          : g == 2 ? "day"
                   : "night",
          " scenes; ask for at most that many");
    s.name = names[n[g]++];
  }
  return specs;
}

namespace detail {
inline std::string vivid_calib_text(const Rig& rig) {
  std::string t = "%YAML:1.0\ncalib_time: synthetic (tsfm-synth)\n";
  char b[64];
  const auto line = [&](const char* key, const double* v, int n) {
    t += key;
    t += ":";
    for (int i = 0; i < n; ++i) {
      std::snprintf(b, sizeof b, " %.17g", v[i]);
      t += b;
    }
    t += "\n";
  };
  const Eigen::Matrix<double, 3, 3, Eigen::RowMajor> KT = rig.thermal.K, KR = rig.rgb.K,
                                                     R = rig.T_T2RGB.topLeftCorner<3, 3>();
  const Eigen::Vector3d T = rig.T_T2RGB.topRightCorner<3, 1>();
  line("K_Thermal", KT.data(), 9);
  line("K_RGB", KR.data(), 9);
  line("R", R.data(), 9);
  line("T", T.data(), 3);
  return t;
}
}  // namespace detail

// Writes the world under root in ViViD's distributed layout.
inline std::vector<SequenceSpec> write_dataset_vivid(
    const std::string& root, const SynthOptions& o,
    const std::function<void(const SequenceSpec&, double)>& progress = {}) {
  namespace fs = std::filesystem;
  check_dataset_size(o, "write_dataset_vivid");
  const std::vector<SequenceSpec> specs = vivid_sequences(o);
  const Rig rig = make_rig(2 * o.width, 2 * o.height, o.seed);
  fs::create_directories(fs::path(root) / "calibration");
  io::detail::write_file_atomic(root + "/" + data::vivid::kCalibFile,
                                detail::vivid_calib_text(rig));
  const Eigen::Matrix4d rgb_to_thermal = data::rigid_inverse(rig.T_T2RGB);
  for (const SequenceSpec& s : specs) {
    const auto t0 = std::chrono::steady_clock::now();
    const fs::path dir = fs::path(root) / s.name;
    const fs::path th = dir / "Thermal" / "data", rgb = dir / "RGB" / "data";
    const fs::path depth = dir / "Warped_Depth" / "data_THERMAL";
    for (const fs::path& d : {th, rgb, depth}) fs::create_directories(d);
    const Scene sc = make_scene(s);
    const std::vector<Eigen::Matrix4d> poses = make_trajectory(sc, s);
    std::vector<data::Mat34> pt, pr;
    std::string speeds, stamps;
    char b[64];
    for (int f = 0; f < s.frames; ++f) {
      const Eigen::Matrix4d& P = poses[static_cast<std::size_t>(f)];
      pt.push_back(P.topRows<3>());
      pr.push_back((P * rgb_to_thermal).topRows<3>());
      const int a = f == 0 ? 1 : f, z = f == 0 ? 0 : f - 1;
      const double v = (poses[static_cast<std::size_t>(a)].topRightCorner<3, 1>() -
                        poses[static_cast<std::size_t>(z)].topRightCorner<3, 1>())
                           .norm();
      std::snprintf(b, sizeof b, "%.9e\n", 3 * v);
      speeds += b;
      std::snprintf(b, sizeof b, "%.6f\n", 0.1 * f);
      stamps += b;
    }
    data::write_poses((dir / "poses_thermal.txt").string(), pt);
    data::write_poses((dir / "poses_RGB.txt").string(), pr);
    io::detail::write_file_atomic((dir / "avg_velocity_thermal.txt").string(), speeds);
    io::detail::write_file_atomic((dir / "timestamps.txt").string(), stamps);
    parallel_for_items(s.frames, 1, [&](Index fi) {
      const int f = static_cast<int>(fi);
      const RenderedFrame fr = render_frame(sc, poses, s, rig, o.sensor, f);
      const std::string id = data::vivid::frame_id(f);
      write_thermal_png((th / (id + ".png")).string(), fr.thermal, o.sensor.camera, o.png());
      io::write_png((rgb / (id + ".png")).string(), fr.rgb, o.png());
      io::write_npy((depth / (id + ".npy")).string(), fr.depth.data(),
                    {static_cast<std::int64_t>(fr.thermal.height),
                     static_cast<std::int64_t>(fr.thermal.width)});
    });
    if (progress)
      progress(s, std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
  }
  io::detail::write_file_atomic(root + "/synth.json", describe(o, specs, rig).dump(2) + "\n");
  return specs;
}

}  // namespace tsfm::synth
