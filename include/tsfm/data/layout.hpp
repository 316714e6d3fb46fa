// The prepared ViViD layout, read unchanged. A root holds split files (train_indoor.txt,
// val_indoor.txt, train_outdoor.txt, val_outdoor.txt, ...: one sequence folder a line, relative to
// the root) and the sequence folders, each with
//   Thermal/NNNNNN.png   uint16 raw counts, one channel
//   RGB/NNNNNN.png       uint8 x 3
//   Depth_T/NNNNNN.npy   float depth in metres in the thermal camera, 0 = no measurement (optional)
//   cam_T.txt, cam_RGB.txt   3 x 3 intrinsics at the stored image sizes
//   Tr_T2RGB.txt         4 x 4, thermal camera -> RGB camera
//   poses_T.txt          camera-to-world thermal poses, one 3 x 4 row-major line a frame (optional)
// Frames are sorted by file name; Thermal and RGB must hold the same names. Opening a sequence
// reads the headers of all its PNGs (not their pixels), so a missing file, a count mismatch or a
// frame of another size fails at once with the file named.
#pragma once
#include <Eigen/Core>
#include <algorithm>
#include <filesystem>
#include <fstream>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "../core/error.hpp"
#include "../core/tensor.hpp"
#include "../io/image.hpp"
#include "calib.hpp"

namespace tsfm::data {

namespace layout {
inline constexpr const char* kThermal = "Thermal";
inline constexpr const char* kRGB = "RGB";
inline constexpr const char* kDepth = "Depth_T";
inline constexpr const char* kCamT = "cam_T.txt";
inline constexpr const char* kCamRGB = "cam_RGB.txt";
inline constexpr const char* kT2RGB = "Tr_T2RGB.txt";
inline constexpr const char* kPoses = "poses_T.txt";
}  // namespace layout

struct Sequence {
  std::string name;                 // as in the split file
  std::string dir;                  // its folder
  std::vector<std::string> frames;  // file stems, sorted ("000000", ...)
  int thermal_width = 0, thermal_height = 0, thermal_bits = 16;
  int rgb_width = 0, rgb_height = 0;
  Eigen::Matrix3d K_T, K_RGB;   // at the stored sizes
  Eigen::Matrix4d T_T2RGB;      // thermal camera -> RGB camera
  std::vector<bool> has_depth;  // per frame; all false without Depth_T/
  std::vector<Mat34> poses;     // per frame, camera-to-world; empty without poses_T.txt

  Index size() const { return static_cast<Index>(frames.size()); }
  bool has_poses() const { return !poses.empty(); }
  bool any_depth() const {
    return std::find(has_depth.begin(), has_depth.end(), true) != has_depth.end();
  }
  std::string thermal_path(Index i) const { return file(layout::kThermal, i, ".png"); }
  std::string rgb_path(Index i) const { return file(layout::kRGB, i, ".png"); }
  std::string depth_path(Index i) const { return file(layout::kDepth, i, ".npy"); }

 private:
  std::string file(const char* sub, Index i, const char* ext) const {
    return dir + "/" + sub + "/" + frames[static_cast<std::size_t>(i)] + ext;
  }
};

namespace detail {
namespace fs = std::filesystem;

// Sorted stems of the files with extension `ext` in `dir`.
inline std::vector<std::string> list_stems(const fs::path& dir, const std::string& ext) {
  std::error_code ec;
  check(fs::is_directory(dir, ec), dir.string(), ": missing folder");
  std::vector<std::string> stems;
  for (const auto& e : fs::directory_iterator(dir, ec))
    if (e.is_regular_file() && e.path().extension() == ext)
      stems.push_back(e.path().stem().string());
  check(!ec, dir.string(), ": cannot list (", ec.message(), ")");
  std::sort(stems.begin(), stems.end());
  return stems;
}

inline void check_file(const fs::path& p) {
  std::error_code ec;
  check(fs::is_regular_file(p, ec), p.string(), ": missing file");
}
}  // namespace detail

// The largest split file read (docs/reliability.md).
inline constexpr std::uint64_t kMaxSplitFile = std::uint64_t(1) << 20;

// The sequence folders a split file's text lists, relative to the root (blank lines skipped;
// `name`, the file, for the messages). A name must stay under the root: no absolute path, no "..".
inline std::vector<std::string> parse_split(const std::string& text, const std::string& name) {
  std::vector<std::string> names;
  detail::for_each_line(text, [&](int lineno, std::string_view line) {
    const auto b = line.find_first_not_of(" \t\r"), e = line.find_last_not_of(" \t\r");
    if (b == std::string_view::npos) return;
    const std::string seq(line.substr(b, e - b + 1));
    const bool printable = std::all_of(seq.begin(), seq.end(), [](char c) {
      return static_cast<unsigned char>(c) >= 0x20 && c != 0x7f;
    });
    check(printable, name, ": line ", lineno, ": a sequence name with a control character");
    const std::string padded = "/" + seq + "/";
    check(seq[0] != '/' && padded.find("/../") == std::string::npos, name, ": line ", lineno, ": '",
          seq, "' is not a folder under the root (no absolute paths, no '..')");
    names.push_back(seq);
  });
  check(!names.empty(), name, ": the split file lists no sequences");
  return names;
}

inline std::vector<std::string> read_split(const std::string& root, const std::string& split_file) {
  const std::string path = root + "/" + split_file;
  std::error_code ec;
  check(std::filesystem::is_regular_file(path, ec), path,
        ": missing split file (cannot open it for reading)");
  return parse_split(io::detail::read_text(path, kMaxSplitFile, "split file"), path);
}

// Opens one sequence folder: lists and checks its frames, reads its calibration and poses.
inline Sequence open_sequence(const std::string& dir, const std::string& name,
                              bool allow_8bit_thermal = false) {
  namespace fs = std::filesystem;
  Sequence s;
  s.name = name;
  s.dir = dir;
  std::error_code ec;
  check(fs::is_directory(dir, ec), dir, ": missing sequence folder");
  s.frames = detail::list_stems(fs::path(dir) / layout::kThermal, ".png");
  const std::vector<std::string> rgb = detail::list_stems(fs::path(dir) / layout::kRGB, ".png");
  check(!s.frames.empty(), dir, "/", layout::kThermal, ": no .png frames");
  check(rgb.size() == s.frames.size(), dir, ": ", layout::kThermal, "/ holds ", s.frames.size(),
        " frames but ", layout::kRGB, "/ holds ", rgb.size());
  for (std::size_t i = 0; i < rgb.size(); ++i)
    check(rgb[i] == s.frames[i], dir, ": frame ", i, " is ", layout::kThermal, "/", s.frames[i],
          ".png but ", layout::kRGB, "/", rgb[i], ".png (the names must match)");

  for (const char* f : {layout::kCamT, layout::kCamRGB, layout::kT2RGB})
    detail::check_file(fs::path(dir) / f);
  s.K_T = read_intrinsics(dir + "/" + layout::kCamT);
  s.K_RGB = read_intrinsics(dir + "/" + layout::kCamRGB);
  s.T_T2RGB = read_rigid(dir + "/" + layout::kT2RGB);

  for (Index i = 0; i < s.size(); ++i) {
    const io::PngInfo t = io::png_info(s.thermal_path(i)), c = io::png_info(s.rgb_path(i));
    if (i == 0) {
      s.thermal_width = t.width, s.thermal_height = t.height, s.thermal_bits = t.bit_depth;
      s.rgb_width = c.width, s.rgb_height = c.height;
      check(t.bit_depth == 16 || allow_8bit_thermal, s.thermal_path(i), ": thermal PNG is ",
            t.bit_depth,
            "-bit, expected 16-bit raw counts (allow 8-bit thermal explicitly to read "
            "it anyway)");
    }
    check(t.width == s.thermal_width && t.height == s.thermal_height, s.thermal_path(i),
          ": frame is ", t.width, " x ", t.height, ", expected ", s.thermal_width, " x ",
          s.thermal_height, " like ", s.thermal_path(0));
    check(t.bit_depth == s.thermal_bits, s.thermal_path(i), ": frame is ", t.bit_depth,
          "-bit, expected ", s.thermal_bits, "-bit like ", s.thermal_path(0));
    check(c.width == s.rgb_width && c.height == s.rgb_height, s.rgb_path(i), ": frame is ", c.width,
          " x ", c.height, ", expected ", s.rgb_width, " x ", s.rgb_height, " like ",
          s.rgb_path(0));
  }

  s.has_depth.assign(s.frames.size(), false);
  if (fs::is_directory(fs::path(dir) / layout::kDepth, ec)) {
    const std::vector<std::string> d = detail::list_stems(fs::path(dir) / layout::kDepth, ".npy");
    for (std::size_t i = 0; i < s.frames.size(); ++i)
      s.has_depth[i] = std::binary_search(d.begin(), d.end(), s.frames[i]);
  }
  const std::string poses = dir + "/" + layout::kPoses;
  if (fs::exists(poses, ec)) {
    s.poses = read_poses(poses);
    check(s.poses.size() == s.frames.size(), poses, ": holds ", s.poses.size(), " poses, expected ",
          s.frames.size(), " (one a frame)");
  }
  return s;
}

}  // namespace tsfm::data
