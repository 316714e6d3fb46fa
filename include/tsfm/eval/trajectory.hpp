// Camera trajectories (camera-to-world poses, e.g. chain_poses of pose_metrics.hpp): writing them
// in the KITTI and TUM formats, and a top-down picture.
//   KITTI  one row-major 3 x 4 camera-to-world matrix [R | t] a line, 12 numbers (the poses_T.txt
//          format of the prepared ViViD layout).
//   TUM    `timestamp tx ty tz qx qy qz qw` a line: the camera centre and the unit quaternion of
//          the camera-to-world rotation (Hamilton, w last). q and -q are the same rotation; the
//          one with w >= 0 is written.
// The plot looks down onto the x-z plane of the first camera (x right, z forward up the image,
// which is the view from above for a camera whose y axis points down), with one scale for both
// axes, a grid at a round spacing, the lines x = 0 and z = 0 darker, the path, and filled discs at
// the start (green) and the end (red). Files are written atomically.
#pragma once
#include <Eigen/Core>
#include <Eigen/Geometry>
#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <string>
#include <vector>

#include "../core/error.hpp"
#include "../data/calib.hpp"
#include "../io/detail/file.hpp"
#include "../io/image.hpp"
#include "plot.hpp"

namespace tsfm::eval {

// The unit quaternion of a rotation, with w >= 0.
inline Eigen::Quaterniond rotation_quaternion(const Eigen::Matrix3d& R) {
  Eigen::Quaterniond q(R);
  q.normalize();
  if (q.w() < 0) q.coeffs() *= -1;
  return q;
}

namespace detail {
inline void check_poses(const std::vector<Eigen::Matrix4d>& c2w, const std::string& path) {
  for (std::size_t i = 0; i < c2w.size(); ++i)
    check(c2w[i].allFinite(), path, ": pose ", i, " has a non-finite entry");
}
}  // namespace detail

// KITTI format (atomically).
inline void write_trajectory_kitti(const std::string& path,
                                   const std::vector<Eigen::Matrix4d>& c2w) {
  detail::check_poses(c2w, path);
  std::vector<data::Mat34> rows;
  rows.reserve(c2w.size());
  for (const Eigen::Matrix4d& G : c2w) rows.push_back(G.topRows<3>());
  data::write_poses(path, rows);
}

// TUM format (atomically); one timestamp a pose.
inline void write_trajectory_tum(const std::string& path, const std::vector<Eigen::Matrix4d>& c2w,
                                 const std::vector<double>& timestamps) {
  check(timestamps.size() == c2w.size(), path, ": ", c2w.size(), " poses but ", timestamps.size(),
        " timestamps");
  detail::check_poses(c2w, path);
  std::string text;
  char line[256];
  for (std::size_t i = 0; i < c2w.size(); ++i) {
    const Eigen::Vector3d t = c2w[i].topRightCorner<3, 1>();
    const Eigen::Quaterniond q = rotation_quaternion(c2w[i].topLeftCorner<3, 3>());
    std::snprintf(line, sizeof line, "%.6f %.15g %.15g %.15g %.15g %.15g %.15g %.15g\n",
                  timestamps[i], t.x(), t.y(), t.z(), q.x(), q.y(), q.z(), q.w());
    text += line;
  }
  io::detail::write_file_atomic(path, text);
}

// ---- the top-down plot -------------------------------------------------------------------------

struct PlotOptions {
  int width = 640, height = 640;
  int margin = 32;  // pixels kept clear around the path's bounding box
  int marker_radius = 6;
};

namespace plot_colour {
inline constexpr Rgb8 kBackground{255, 255, 255};
inline constexpr Rgb8 kGrid{225, 225, 225};
inline constexpr Rgb8 kAxis{140, 140, 140};
inline constexpr Rgb8 kPath{31, 119, 180};
inline constexpr Rgb8 kStart{44, 160, 44};
inline constexpr Rgb8 kEnd{214, 39, 40};
}  // namespace plot_colour

// A round grid spacing (1, 2 or 5 times a power of ten) nearest, in ratio, to extent / 8.
inline double grid_step(double extent) {
  if (!(extent > 0) || !std::isfinite(extent)) return 1;
  const double raw = extent / 8, p = std::pow(10.0, std::floor(std::log10(raw)));
  double best = p;
  for (double m : {2.0, 5.0, 10.0})
    if (std::abs(std::log(m * p / raw)) < std::abs(std::log(best / raw))) best = m * p;
  return best;
}

// Where world (x, z) lands in the picture: px = cx + s·(x - x0), py = cy - s·(z - z0).
struct PlotFrame {
  double s = 1, x0 = 0, z0 = 0, cx = 0, cy = 0;
  double step = 1;  // grid spacing, world units
  double px(double x) const { return cx + s * (x - x0); }
  double py(double z) const { return cy - s * (z - z0); }
};

// The frame that fits the poses' camera centres inside the margins, aspect preserved.
inline PlotFrame plot_frame(const std::vector<Eigen::Matrix4d>& c2w, const PlotOptions& opt) {
  double xmin = 0, xmax = 0, zmin = 0, zmax = 0;
  for (std::size_t i = 0; i < c2w.size(); ++i) {
    const double x = c2w[i](0, 3), z = c2w[i](2, 3);
    xmin = i ? std::min(xmin, x) : x, xmax = i ? std::max(xmax, x) : x;
    zmin = i ? std::min(zmin, z) : z, zmax = i ? std::max(zmax, z) : z;
  }
  double ex = xmax - xmin, ez = zmax - zmin;
  const double e = std::max(ex, ez);
  if (!(e > 1e-12)) ex = ez = 1;  // a single point or no motion
  ex = std::max(ex, 1e-6 * e), ez = std::max(ez, 1e-6 * e);
  PlotFrame f;
  f.s = std::min((opt.width - 1 - 2.0 * opt.margin) / ex, (opt.height - 1 - 2.0 * opt.margin) / ez);
  f.x0 = 0.5 * (xmin + xmax), f.z0 = 0.5 * (zmin + zmax);
  f.cx = 0.5 * (opt.width - 1), f.cy = 0.5 * (opt.height - 1);
  f.step = grid_step(std::max((opt.width - 1) / f.s, (opt.height - 1) / f.s));
  return f;
}

// The top-down picture of camera-to-world poses (at least one).
inline io::Image8 plot_trajectory(const std::vector<Eigen::Matrix4d>& c2w,
                                  const PlotOptions& opt = {}) {
  check(!c2w.empty(), "plot_trajectory: no poses");
  check(opt.margin >= 0 && opt.width >= 2 * opt.margin + 16 && opt.height >= 2 * opt.margin + 16,
        "plot_trajectory: a ", opt.width, " x ", opt.height, " picture with margin ", opt.margin,
        " leaves no room (need at least 2·margin + 16 per side)");
  detail::check_poses(c2w, "plot_trajectory");
  namespace pc = plot_colour;
  detail::Canvas cv{{opt.width, opt.height, 3, {}}};
  cv.img.data.resize(static_cast<std::size_t>(opt.width) * opt.height * 3);
  for (std::size_t i = 0; i < cv.img.data.size(); ++i) cv.img.data[i] = pc::kBackground[i % 3];

  const PlotFrame f = plot_frame(c2w, opt);
  const auto vertical_line = [&](double x, const Rgb8& c) {
    const int p = static_cast<int>(std::lround(f.px(x)));
    for (int y = 0; y < opt.height; ++y) cv.set(p, y, c);
  };
  const auto horizontal_line = [&](double z, const Rgb8& c) {
    const int p = static_cast<int>(std::lround(f.py(z)));
    for (int x = 0; x < opt.width; ++x) cv.set(x, p, c);
  };
  // The world rectangle the picture shows: px in [0, W - 1], py in [0, H - 1].
  const double xa = f.x0 - f.cx / f.s, xb = f.x0 + (opt.width - 1 - f.cx) / f.s;
  const double za = f.z0 - (opt.height - 1 - f.cy) / f.s, zb = f.z0 + f.cy / f.s;
  for (double k = std::ceil(xa / f.step); k <= std::floor(xb / f.step); ++k)
    vertical_line(k * f.step, pc::kGrid);
  for (double k = std::ceil(za / f.step); k <= std::floor(zb / f.step); ++k)
    horizontal_line(k * f.step, pc::kGrid);
  if (xa <= 0 && 0 <= xb) vertical_line(0, pc::kAxis);
  if (za <= 0 && 0 <= zb) horizontal_line(0, pc::kAxis);

  for (std::size_t i = 1; i < c2w.size(); ++i)
    cv.line(f.px(c2w[i - 1](0, 3)), f.py(c2w[i - 1](2, 3)), f.px(c2w[i](0, 3)), f.py(c2w[i](2, 3)),
            1.0, pc::kPath);
  const double r = opt.marker_radius;
  cv.disc(f.px(c2w.front()(0, 3)), f.py(c2w.front()(2, 3)), r, pc::kStart);
  cv.disc(f.px(c2w.back()(0, 3)), f.py(c2w.back()(2, 3)), r, pc::kEnd);
  return std::move(cv.img);
}

}  // namespace tsfm::eval
