// MS2 (KAIST Multi-Spectral Stereo, CVPR 2023) into the prepared layout of layout.hpp. MS2 as
// distributed (docs/datasets.md gives each fact with its source):
//   <root>/{train,val,test_day,test_night,test_rainy}_list.txt   one sequence a line ("_2021-...")
//   <root>/sync_data/<seq>/thr/img_left/<name>.png      16-bit raw counts (FLIR A65C, 640 x 256)
//   <root>/sync_data/<seq>/rgb/img_left/<name>.png      8-bit colour
//   <root>/sync_data/<seq>/calib.npy                    a pickled dict of arrays (npy_dict.hpp)
//   <root>/proj_depth/<seq>/thr/depth_filtered/<name>.png  uint16 depth, metres x 256, 0: none
//   <root>/odom/<seq>/thr/<name>.txt                    4 x 4 camera-to-world pose (first = I)
// The left thermal and RGB cameras become the pair. Their extrinsic is not in calib.npy: MS2's
// loader builds it through the NIR camera, thermal -> RGB = [R|T]_nir2rgb · inv([R|T]_nir2thr),
// with T in millimetres; so does this. Images are copied as they are (no resizing: cam_T.txt and
// cam_RGB.txt are K_thrL and K_rgbL at the stored sizes), depth becomes float32 metres in
// Depth_T/<name>.npy, the odometry becomes poses_T.txt, and the lists become split files:
// train_outdoor.txt, val_outdoor.txt, test_{day,night,rainy}_outdoor.txt and test_outdoor.txt
// (the three test lists together).
#pragma once
#include <Eigen/Core>
#include <Eigen/LU>
#include <algorithm>
#include <cmath>
#include <filesystem>
#include <functional>
#include <string>
#include <vector>

#include "../core/error.hpp"
#include "../core/parallel.hpp"
#include "../io/detail/file.hpp"
#include "../io/image.hpp"
#include "../io/npy.hpp"
#include "../io/npy_dict.hpp"
#include "calib.hpp"
#include "layout.hpp"
#include "pose.hpp"

namespace tsfm::data::ms2 {

// The list files of MS2 and the split files they become.
struct ListFile {
  const char* ms2;       // under the MS2 root
  const char* prepared;  // under the prepared root
};
inline constexpr ListFile kLists[] = {{"train_list.txt", "train_outdoor.txt"},
                                      {"val_list.txt", "val_outdoor.txt"},
                                      {"test_day_list.txt", "test_day_outdoor.txt"},
                                      {"test_night_list.txt", "test_night_outdoor.txt"},
                                      {"test_rainy_list.txt", "test_rainy_outdoor.txt"}};
inline constexpr const char* kAllTests = "test_outdoor.txt";

// Depth PNGs hold metres x 256.
inline constexpr double kDepthScale = 256.0;

struct Calib {
  Eigen::Matrix3d K_thr, K_rgb;  // K_thrL, K_rgbL
  Eigen::Matrix4d T_T2RGB;       // thermal -> RGB, metres
};

namespace detail {
// An array of calib.npy as a rows x cols matrix (a 3-vector may be (3,) or (3, 1)).
inline Eigen::MatrixXd matrix(const io::PickledDict& d, const char* key, int rows, int cols,
                              const std::string& name) {
  const auto it = d.find(key);
  check(it != d.end(), name, ": no key '", key,
        "' (MS2's calibration has K_rgbL, K_thrL, R_nir2thr, T_nir2thr, R_nir2rgb, T_nir2rgb)");
  const io::PickledArray& a = it->second;
  const bool vector_ok = cols == 1 && a.shape == std::vector<std::int64_t>{rows};
  check(vector_ok || a.shape == std::vector<std::int64_t>{rows, cols}, name, ": '", key,
        "' has shape (", io::detail::dims_text(a.shape), "), expected (", rows, ", ", cols, ")");
  Eigen::MatrixXd m(rows, cols);
  for (int r = 0; r < rows; ++r)
    for (int c = 0; c < cols; ++c) {
      const double v = a.values[static_cast<std::size_t>(r * cols + c)];
      check(std::isfinite(v), name, ": '", key, "' holds a non-finite value");
      m(r, c) = v;
    }
  return m;
}

inline Eigen::Matrix4d rigid(const io::PickledDict& d, const char* R, const char* T,
                             const std::string& name) {
  Eigen::Matrix4d M = Eigen::Matrix4d::Identity();
  M.topLeftCorner<3, 3>() = matrix(d, R, 3, 3, name);
  M.topRightCorner<3, 1>() = matrix(d, T, 3, 1, name) * 1e-3;  // millimetres -> metres
  check_rigid(M, name + " ('" + R + "')");
  return M;
}
}  // namespace detail

// The pair's calibration from the dict of calib.npy (`name` for the messages).
inline Calib calib_from_dict(const io::PickledDict& d, const std::string& name) {
  Calib c;
  c.K_thr = detail::matrix(d, "K_thrL", 3, 3, name);
  c.K_rgb = detail::matrix(d, "K_rgbL", 3, 3, name);
  check_intrinsics(c.K_thr, name + " ('K_thrL')");
  check_intrinsics(c.K_rgb, name + " ('K_rgbL')");
  const Eigen::Matrix4d nir2thr = detail::rigid(d, "R_nir2thr", "T_nir2thr", name);
  const Eigen::Matrix4d nir2rgb = detail::rigid(d, "R_nir2rgb", "T_nir2rgb", name);
  c.T_T2RGB = nir2rgb * rigid_inverse(nir2thr);
  return c;
}

inline Calib read_calib(const std::string& path) {
  return calib_from_dict(io::read_npy_dict(path), path);
}

// A pose of odom/<seq>/thr/<name>.txt: 16 numbers, a 4 x 4 grid or one line.
inline Mat34 parse_odom(const std::string& text, const std::string& name) {
  return parse_rigid(text, name).topRows<3>();
}

// A depth PNG as metres (0: no measurement).
inline std::vector<float> decode_depth_png(const std::vector<std::uint8_t>& file,
                                           const std::string& name, int width, int height) {
  const io::PngInfo info = io::detail::check_png(file, name);
  check(info.color_type == 0 && info.bit_depth == 16, name,
        ": depth PNG must be 16-bit one-channel "
        "(metres x 256), found ",
        info.bit_depth, "-bit ", io::detail::png_color_name(info.color_type));
  check(info.width == width && info.height == height, name, ": depth is ", info.width, " x ",
        info.height, ", its thermal frame ", width, " x ", height);
  const io::ThermalImage img = io::decode_thermal_png(file, name);
  std::vector<float> m(img.data.size());
  for (std::size_t i = 0; i < m.size(); ++i) m[i] = static_cast<float>(img.data[i] / kDepthScale);
  return m;
}

struct PrepareOptions {
  int every = 1;           // keep every n-th frame of a sequence
  bool with_depth = true;  // proj_depth/<seq>/thr/depth_filtered, where present
  bool with_poses = true;  // odom/<seq>/thr, where present
};

struct PreparedSequence {
  std::string name;
  int frames = 0, depth_frames = 0;
  bool poses = false;
  int width = 0, height = 0;
};

// Converts the MS2 folder `raw` into the prepared layout under `out`. Every sequence a list
// names is prepared once. `progress`, if set, is called after each sequence.
inline std::vector<PreparedSequence> prepare(
    const std::string& raw, const std::string& out, const PrepareOptions& opt = {},
    const std::function<void(const PreparedSequence&)>& progress = {}) {
  namespace fs = std::filesystem;
  std::error_code ec;
  check(fs::is_directory(raw, ec), raw, ": missing folder (expected MS2's root)");
  check(fs::is_directory(fs::path(raw) / "sync_data", ec), raw,
        "/sync_data: missing folder (is this MS2's root?)");
  check(opt.every >= 1, "prepare ms2: every must be at least 1, got ", opt.every);

  // The lists, and the sequences in the order they first appear.
  std::vector<std::pair<const ListFile*, std::vector<std::string>>> lists;
  std::vector<std::string> seqs, tests;
  for (const ListFile& l : kLists) {
    const std::string path = raw + "/" + l.ms2;
    if (!fs::exists(path, ec)) continue;
    std::vector<std::string> names =
        parse_split(io::detail::read_text(path, kMaxSplitFile, "list file"), path);
    for (const std::string& s : names) {
      if (std::find(seqs.begin(), seqs.end(), s) == seqs.end()) seqs.push_back(s);
      if (std::string(l.ms2).rfind("test_", 0) == 0 &&
          std::find(tests.begin(), tests.end(), s) == tests.end())
        tests.push_back(s);
    }
    lists.emplace_back(&l, std::move(names));
  }
  check(!lists.empty(), raw,
        ": no list file (train_list.txt, val_list.txt, test_day_list.txt, "
        "test_night_list.txt or test_rainy_list.txt)");

  fs::create_directories(out, ec);
  check(!ec, out, ": cannot create the folder (", ec.message(), ")");
  std::vector<PreparedSequence> done;
  for (const std::string& seq : seqs) {
    const std::string src = raw + "/sync_data/" + seq;
    const std::string dst = out + "/" + seq;
    check(fs::is_directory(src, ec), src, ": missing sequence folder (listed in a list file)");
    const Calib calib = read_calib(src + "/calib.npy");
    const fs::path thr_dir = fs::path(src) / "thr" / "img_left",
                   rgb_dir = fs::path(src) / "rgb" / "img_left";
    const std::vector<std::string> all = data::detail::list_stems(thr_dir, ".png");
    const std::vector<std::string> rgb = data::detail::list_stems(rgb_dir, ".png");
    check(!all.empty(), thr_dir.string(), ": no .png frames");
    for (const std::string& f : all)
      check(std::binary_search(rgb.begin(), rgb.end(), f), (rgb_dir / (f + ".png")).string(),
            ": missing (the thermal frame ", (thr_dir / (f + ".png")).string(),
            " has no RGB twin)");
    std::vector<std::string> frames;
    for (std::size_t i = 0; i < all.size(); i += static_cast<std::size_t>(opt.every))
      frames.push_back(all[i]);

    const fs::path depth_dir = fs::path(raw) / "proj_depth" / seq / "thr" / "depth_filtered";
    const fs::path odom_dir = fs::path(raw) / "odom" / seq / "thr";
    const bool depth = opt.with_depth && fs::is_directory(depth_dir, ec);
    const bool poses = opt.with_poses && fs::is_directory(odom_dir, ec);
    for (const char* sub : {layout::kThermal, layout::kRGB})
      fs::create_directories(fs::path(dst) / sub);
    if (depth) fs::create_directories(fs::path(dst) / layout::kDepth);

    PreparedSequence p;
    p.name = seq;
    p.frames = static_cast<int>(frames.size());
    p.poses = poses;
    const io::PngInfo first = io::png_info((thr_dir / (frames[0] + ".png")).string());
    p.width = first.width;
    p.height = first.height;
    std::vector<Mat34> rows(frames.size());
    std::vector<int> has_depth(frames.size(), 0);
    parallel_for_items(static_cast<Index>(frames.size()), 4, [&](Index i) {
      const std::string& f = frames[static_cast<std::size_t>(i)];
      const std::string th = (thr_dir / (f + ".png")).string();
      const std::vector<std::uint8_t> th_bytes =
          io::detail::read_file(th, io::kMaxPngFile, "PNG file");
      const io::PngInfo ti = io::detail::check_png(th_bytes, th);
      check(ti.color_type == 0 && ti.bit_depth == 16, th,
            ": thermal frame must be 16-bit "
            "one-channel raw counts, found ",
            ti.bit_depth, "-bit ", io::detail::png_color_name(ti.color_type));
      check(ti.width == p.width && ti.height == p.height, th, ": frame is ", ti.width, " x ",
            ti.height, ", expected ", p.width, " x ", p.height, " like the sequence's first");
      const std::string rg = (rgb_dir / (f + ".png")).string();
      const std::vector<std::uint8_t> rgb_bytes =
          io::detail::read_file(rg, io::kMaxPngFile, "PNG file");
      const io::PngInfo ri = io::detail::check_png(rgb_bytes, rg);
      check(ri.color_type == 2 && ri.bit_depth == 8, rg, ": RGB frame must be 8-bit colour, found ",
            ri.bit_depth, "-bit ", io::detail::png_color_name(ri.color_type));
      io::detail::write_file_atomic(dst + "/" + layout::kThermal + "/" + f + ".png",
                                    th_bytes.data(), th_bytes.size());
      io::detail::write_file_atomic(dst + "/" + layout::kRGB + "/" + f + ".png", rgb_bytes.data(),
                                    rgb_bytes.size());
      const fs::path dp = depth_dir / (f + ".png");
      std::error_code e2;
      if (depth && fs::exists(dp, e2)) {
        const std::vector<float> m =
            decode_depth_png(io::detail::read_file(dp.string(), io::kMaxPngFile, "PNG file"),
                             dp.string(), p.width, p.height);
        io::write_npy(dst + "/" + layout::kDepth + "/" + f + ".npy", m.data(),
                      {static_cast<std::int64_t>(p.height), static_cast<std::int64_t>(p.width)});
        has_depth[static_cast<std::size_t>(i)] = 1;
      }
      if (poses) {
        const std::string op = (odom_dir / (f + ".txt")).string();
        check(fs::exists(op, e2), op, ": missing (", odom_dir.string(),
              " holds poses, so every frame needs one)");
        rows[static_cast<std::size_t>(i)] =
            parse_odom(io::detail::read_text(op, kMaxCalibFile, "pose file"), op);
      }
    });
    for (int d : has_depth) p.depth_frames += d;
    write_matrix(dst + "/" + layout::kCamT, calib.K_thr);
    write_matrix(dst + "/" + layout::kCamRGB, calib.K_rgb);
    write_matrix(dst + "/" + layout::kT2RGB, calib.T_T2RGB);
    if (poses) write_poses(dst + "/" + layout::kPoses, rows);
    done.push_back(p);
    if (progress) progress(p);
  }

  const auto write_split = [&](const std::string& file, const std::vector<std::string>& names) {
    std::string text;
    for (const std::string& s : names) text += s + "\n";
    io::detail::write_file_atomic(out + "/" + file, text);
  };
  for (const auto& [l, names] : lists) write_split(l->prepared, names);
  if (!tests.empty()) write_split(kAllTests, tests);
  return done;
}

}  // namespace tsfm::data::ms2
