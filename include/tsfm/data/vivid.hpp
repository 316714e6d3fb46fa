// ViViD as its authors distribute it, into the prepared layout of layout.hpp, doing what the
// published preparation (ThermalSfMLearner-MS, common/data_prepare/prepare_train_data_VIVID.py
// with VIVID_raw_loader.py, run with --width 320 --height 256 --with-depth --with-pose) does.
// docs/datasets.md gives each fact with its source, and each difference. The input:
//   <root>/calibration/calib_ther_to_rgb.yaml   "key: numbers" lines: K_Thermal, K_RGB, R, T
//   <root>/<scene>/Thermal/data/%06d.png        16-bit raw counts, numbered from 000001
//   <root>/<scene>/RGB/data/%06d.png            8-bit colour
//   <root>/<scene>/Warped_Depth/data_THERMAL/%06d.npy   depth in the thermal camera
//   <root>/<scene>/poses_thermal.txt, poses_RGB.txt      a 3 x 4 pose (12 numbers) a frame
//   <root>/<scene>/avg_velocity_thermal.txt     a speed a frame; its line count is the frame count
// What is done, as published:
//   - the 14 scenes the script names, each in its split files (the scenes that are absent are
//     left out of them, where the script would stop);
//   - frame selection: cum += speed; a frame is kept when |cum| > 0.15, and cum restarts at 0;
//     kept frames keep their ids;
//   - images resized to width x height as cv::resize does (cv_resize.hpp); the intrinsics' first
//     row scaled by width / w and the second by height / h, w x h taken from frame 000002;
//   - Depth_T copied as it is (not resized), poses_T.txt the kept frames' rows.
#pragma once
#include <Eigen/Core>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <functional>
#include <map>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "../core/error.hpp"
#include "../core/parallel.hpp"
#include "../io/detail/file.hpp"
#include "../io/image.hpp"
#include "../io/npy.hpp"
#include "calib.hpp"
#include "cv_resize.hpp"
#include "layout.hpp"

namespace tsfm::data::vivid {

// The scenes of the published script, in its order, with its spelling ("aggresive").
inline const std::vector<std::string>& scenes() {
  static const std::vector<std::string> s = {
      "indoor_aggresive_global", "indoor_robust_dark",     "indoor_robust_varying",
      "indoor_unstable_local",   "outdoor_robust_night1",  "indoor_aggresive_dark",
      "indoor_robust_global",    "indoor_unstable_dark",   "outdoor_robust_day1",
      "outdoor_robust_night2",   "indoor_aggresive_local", "indoor_robust_local",
      "indoor_unstable_global",  "outdoor_robust_day2"};
  return s;
}

struct SplitList {
  std::string file;
  std::vector<std::string> scenes;
};
inline const std::vector<SplitList>& splits() {
  static const std::vector<SplitList> s = {
      {"train_indoor.txt",
       {"indoor_aggresive_global", "indoor_unstable_local", "indoor_robust_global",
        "indoor_robust_local", "indoor_unstable_global"}},
      {"val_indoor.txt", {"indoor_robust_dark", "indoor_aggresive_local"}},
      {"test_indoor.txt",
       {"indoor_robust_dark", "indoor_robust_varying", "indoor_aggresive_dark",
        "indoor_unstable_dark", "indoor_aggresive_local"}},
      {"train_outdoor.txt", {"outdoor_robust_day1", "outdoor_robust_day2"}},
      {"val_outdoor.txt", {"outdoor_robust_night1"}},
      {"test_outdoor.txt", {"outdoor_robust_night1", "outdoor_robust_night2"}}};
  return s;
}

inline constexpr double kMinSpeed = 0.15;
inline constexpr const char* kCalibFile = "calibration/calib_ther_to_rgb.yaml";

struct Calib {
  Eigen::Matrix3d K_T, K_RGB;  // at the raw image sizes
  Eigen::Matrix4d T_T2RGB;     // [R T; 0 0 0 1]
};

// The "key: numbers" lines of the calibration file. A line whose value is not all numbers (a
// date, a YAML tag) is skipped, as the published parser skips it; a non-blank line without a
// colon, or a key given twice, is an error naming the line.
inline std::map<std::string, std::vector<double>> parse_key_numbers(const std::string& text,
                                                                    const std::string& name) {
  std::map<std::string, std::vector<double>> out;
  detail::for_each_line(text, [&](int lineno, std::string_view line) {
    const auto b = line.find_first_not_of(" \t\r");
    if (b == std::string_view::npos || line[b] == '#') return;
    const auto colon = line.find(':');
    check(colon != std::string_view::npos, name, ": line ", lineno,
          ": expected 'key: numbers', found no ':' in '", line.substr(0, 80), "'");
    std::string key(line.substr(b, colon > b ? colon - b : 0));
    while (!key.empty() && (key.back() == ' ' || key.back() == '\t')) key.pop_back();
    std::vector<double> values;
    bool numbers = true;
    detail::for_each_token(line.substr(colon + 1), [&](std::string_view tok) {
      const std::optional<double> v = detail::finite_number(tok);
      numbers = v.has_value();
      if (numbers) values.push_back(*v);
      return numbers;
    });
    if (!numbers) return;
    check(!out.count(key), name, ": line ", lineno, ": the key '", key, "' is given twice");
    out[key] = std::move(values);
  });
  return out;
}

inline Calib parse_calib(const std::string& text, const std::string& name) {
  const auto kv = parse_key_numbers(text, name);
  const auto get = [&](const char* key, std::size_t n) {
    const auto it = kv.find(key);
    check(it != kv.end(), name, ": no '", key, ": ...' line of ", n,
          " numbers (the file needs K_Thermal, K_RGB, R and T)");
    check(it->second.size() == n, name, ": '", key, "' has ", it->second.size(),
          " numbers, expected ", n);
    return it->second;
  };
  Calib c;
  const auto K_T = get("K_Thermal", 9), K_RGB = get("K_RGB", 9), R = get("R", 9), T = get("T", 3);
  c.K_T = Eigen::Map<const Eigen::Matrix<double, 3, 3, Eigen::RowMajor>>(K_T.data());
  c.K_RGB = Eigen::Map<const Eigen::Matrix<double, 3, 3, Eigen::RowMajor>>(K_RGB.data());
  check_intrinsics(c.K_T, name + " ('K_Thermal')");
  check_intrinsics(c.K_RGB, name + " ('K_RGB')");
  c.T_T2RGB = Eigen::Matrix4d::Identity();
  c.T_T2RGB.topLeftCorner<3, 3>() =
      Eigen::Map<const Eigen::Matrix<double, 3, 3, Eigen::RowMajor>>(R.data());
  c.T_T2RGB.topRightCorner<3, 1>() = Eigen::Vector3d(T[0], T[1], T[2]);
  check_rigid(c.T_T2RGB, name + " ('R', 'T')");
  return c;
}

// The frames the published script keeps, by index (0-based; frame ids are index + 1).
inline std::vector<int> select_frames(const std::vector<double>& speed,
                                      double min_speed = kMinSpeed) {
  std::vector<int> kept;
  double cum = 0;
  for (std::size_t i = 0; i < speed.size(); ++i) {
    cum += speed[i];
    if (std::abs(cum) > min_speed) {
      kept.push_back(static_cast<int>(i));
      cum = 0;
    }
  }
  return kept;
}

inline std::string frame_id(int index) {
  char b[16];
  std::snprintf(b, sizeof b, "%06d", index + 1);
  return b;
}

// Intrinsics at the resized size, as published: rows scaled by the zoom (see docs/datasets.md).
inline Eigen::Matrix3d zoom_intrinsics(const Eigen::Matrix3d& K, double zoom_x, double zoom_y) {
  Eigen::Matrix3d Z = K;
  Z.row(0) *= zoom_x;
  Z.row(1) *= zoom_y;
  return Z;
}

struct PrepareOptions {
  int width = 320, height = 256;
  bool with_depth = true, with_pose = true;
};

struct PreparedScene {
  std::string name;
  int frames = 0, kept = 0, depth_frames = 0;
  bool written = false;  // false: fewer than 3 frames kept, removed as published
};

struct PrepareResult {
  std::vector<PreparedScene> scenes;
  std::vector<std::string> absent;  // named by the script, not in the folder
};

namespace detail {
inline std::vector<double> read_speeds(const std::string& path) {
  std::vector<double> v;
  for (const NumberLine& l : read_number_lines(path, kMaxPosesFile)) {
    check(l.values.size() == 1, path, ": line ", l.line, " has ", l.values.size(),
          " numbers, expected one speed a line");
    v.push_back(l.values[0]);
  }
  check(!v.empty(), path, ": no speeds (one line a frame)");
  return v;
}

inline std::vector<Mat34> read_pose_rows(const std::string& path, std::size_t frames,
                                         const std::string& speeds) {
  std::vector<Mat34> p = read_poses(path);
  check(p.size() == frames, path, ": holds ", p.size(), " poses, but ", speeds, " holds ", frames,
        " speeds (one of each a frame)");
  return p;
}
}  // namespace detail

// Converts the ViViD folder `raw` into the prepared layout under `out`.
inline PrepareResult prepare(const std::string& raw, const std::string& out,
                             const PrepareOptions& opt = {},
                             const std::function<void(const PreparedScene&)>& progress = {}) {
  namespace fs = std::filesystem;
  std::error_code ec;
  check(fs::is_directory(raw, ec), raw, ": missing folder (expected ViViD's root)");
  check(opt.width >= 16 && opt.height >= 16,
        "prepare vivid: the size must be at least 16 x 16, got ", opt.width, " x ", opt.height);
  const std::string calib_path = raw + "/" + kCalibFile;
  check(fs::is_regular_file(calib_path, ec), calib_path, ": missing calibration file");
  const Calib calib =
      parse_calib(io::detail::read_text(calib_path, kMaxCalibFile, "calibration file"), calib_path);
  PrepareResult result;
  for (const std::string& name : scenes()) {
    const fs::path src = fs::path(raw) / name;
    if (!fs::is_directory(src, ec)) {
      result.absent.push_back(name);
      continue;
    }
    const std::string speeds_path = (src / "avg_velocity_thermal.txt").string();
    check(fs::is_regular_file(speeds_path, ec), speeds_path,
          ": missing (its line count is the "
          "scene's frame count)");
    const std::vector<double> speeds = detail::read_speeds(speeds_path);
    const std::size_t n = speeds.size();
    std::vector<Mat34> poses_T, poses_RGB;
    if (opt.with_pose) {
      poses_T = detail::read_pose_rows((src / "poses_thermal.txt").string(), n, speeds_path);
      poses_RGB = detail::read_pose_rows((src / "poses_RGB.txt").string(), n, speeds_path);
    }
    const fs::path th_dir = src / "Thermal" / "data", rgb_dir = src / "RGB" / "data";
    const fs::path depth_dir = src / "Warped_Depth" / "data_THERMAL";
    for (const fs::path& d : {th_dir, rgb_dir})
      check(fs::is_directory(d, ec), d.string(), ": missing folder");
    const std::vector<std::string> th_frames = data::detail::list_stems(th_dir, ".png");
    const std::vector<std::string> rgb_frames = data::detail::list_stems(rgb_dir, ".png");
    for (const auto* list : {&th_frames, &rgb_frames})
      check(list->size() == n, (list == &th_frames ? th_dir : rgb_dir).string(), ": holds ",
            list->size(), " frames, but ", speeds_path, " holds ", n, " speeds (one a frame)");
    check(n >= 2, speeds_path, ": the script takes the image size from frame 000002; ", n,
          " frame");
    const io::PngInfo t2 = io::png_info((th_dir / (frame_id(1) + ".png")).string());
    const io::PngInfo c2 = io::png_info((rgb_dir / (frame_id(1) + ".png")).string());

    // Every frame's header, kept or not: a frame of another size or kind is named at once.
    for (std::size_t i = 0; i < n; ++i) {
      for (const bool thermal : {true, false}) {
        const fs::path p = (thermal ? th_dir : rgb_dir) / (frame_id(static_cast<int>(i)) + ".png");
        check(fs::is_regular_file(p, ec), p.string(), ": missing (", speeds_path, " holds ", n,
              " speeds, one a frame)");
        const io::PngInfo info = io::png_info(p.string());
        const io::PngInfo& ref = thermal ? t2 : c2;
        check(info.width == ref.width && info.height == ref.height, p.string(), ": frame is ",
              info.width, " x ", info.height, ", frame 000002 is ", ref.width, " x ", ref.height);
        check(thermal ? info.bit_depth == 16 && info.channels == 1 : info.bit_depth == 8,
              p.string(), ": ",
              thermal ? "thermal frames must be 16-bit one-channel raw counts"
                      : "RGB frames must be 8-bit",
              ", found ", info.bit_depth, "-bit with ", info.channels, " channel(s)");
      }
    }

    PreparedScene s;
    s.name = name;
    s.frames = static_cast<int>(n);
    const std::vector<int> kept = select_frames(speeds);
    s.kept = static_cast<int>(kept.size());
    const fs::path dst = fs::path(out) / name;
    std::vector<int> has_depth(kept.size(), 0);
    if (kept.size() >= 3) {
      const bool depth = opt.with_depth && fs::is_directory(depth_dir, ec);
      for (const char* sub : {layout::kThermal, layout::kRGB}) fs::create_directories(dst / sub);
      if (depth) fs::create_directories(dst / layout::kDepth);
      parallel_for_items(static_cast<Index>(kept.size()), 2, [&](Index k) {
        const std::string id = frame_id(kept[static_cast<std::size_t>(k)]);
        const std::string tp = (th_dir / (id + ".png")).string();
        const io::ThermalImage t = io::read_thermal_png(tp);
        const io::Image16 t16{t.width, t.height, 1, t.data};
        io::write_png((dst / layout::kThermal / (id + ".png")).string(),
                      resize_linear(t16, opt.width, opt.height), {0, 0});
        const std::string cp = (rgb_dir / (id + ".png")).string();
        const io::Image8 c = io::read_rgb_png(cp);
        io::write_png((dst / layout::kRGB / (id + ".png")).string(),
                      resize_linear(c, opt.width, opt.height), {0, 0});
        const fs::path dp = depth_dir / (id + ".npy");
        std::error_code e2;
        if (depth && fs::exists(dp, e2)) {
          const std::vector<std::uint8_t> bytes =
              io::detail::read_file(dp.string(), io::kMaxNpyFile, "NPY file");
          const io::NpyHeader h = io::parse_npy_header(bytes, dp.string());
          check(h.shape.size() == 2, dp.string(), ": depth must be a 2-D array, found rank ",
                h.shape.size());
          io::detail::write_file_atomic((dst / layout::kDepth / (id + ".npy")).string(),
                                        bytes.data(), bytes.size());
          has_depth[static_cast<std::size_t>(k)] = 1;
        }
      });
      for (int d : has_depth) s.depth_frames += d;
      const double zx = static_cast<double>(opt.width) / t2.width;
      const double zy = static_cast<double>(opt.height) / t2.height;
      write_matrix((dst / layout::kCamT).string(), zoom_intrinsics(calib.K_T, zx, zy));
      write_matrix((dst / layout::kCamRGB).string(),
                   zoom_intrinsics(calib.K_RGB, static_cast<double>(opt.width) / c2.width,
                                   static_cast<double>(opt.height) / c2.height));
      write_matrix((dst / layout::kT2RGB).string(), calib.T_T2RGB);
      if (opt.with_pose) {
        std::vector<Mat34> kt, kr;
        for (int i : kept) {
          kt.push_back(poses_T[static_cast<std::size_t>(i)]);
          kr.push_back(poses_RGB[static_cast<std::size_t>(i)]);
        }
        write_poses((dst / layout::kPoses).string(), kt);
        write_poses((dst / "poses_RGB.txt").string(), kr);
      }
      s.written = true;
    } else {
      fs::remove_all(dst, ec);
    }
    result.scenes.push_back(s);
    if (progress) progress(s);
  }
  check(!result.scenes.empty(), raw, ": none of ViViD's 14 scene folders is here (",
        scenes().front(), ", ..., ", scenes().back(), ")");
  for (const SplitList& l : splits()) {
    std::string text;
    for (const std::string& sc : l.scenes)
      for (const PreparedScene& p : result.scenes)
        if (p.name == sc && p.written) text += sc + "\n";
    if (!text.empty()) io::detail::write_file_atomic(out + "/" + l.file, text);
  }
  return result;
}

}  // namespace tsfm::data::vivid
