// The text files of the prepared ViViD layout: cam_T.txt and cam_RGB.txt (3 x 3 intrinsics),
// Tr_T2RGB.txt (4 x 4 rigid transform, thermal camera -> RGB camera) and poses_T.txt (one
// row-major 3 x 4 camera-to-world pose a line, 12 numbers). Numbers are separated by white space;
// blank lines are skipped. Reading is strict: every token must be a finite number, counts must
// match, intrinsics must end in 0 0 1 with positive focal lengths, and a rigid transform must end
// in 0 0 0 1 with an orthonormal rotation. Every failure names the file, and the line if it has
// one.
#pragma once
#include <Eigen/Core>
#include <Eigen/Geometry>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include "../core/error.hpp"
#include "../io/detail/file.hpp"

namespace tsfm::data {

using Mat34 = Eigen::Matrix<double, 3, 4>;

// The numbers of one non-blank line, with its 1-based line number.
struct NumberLine {
  int line = 0;
  std::vector<double> values;
};

// The numbers on each non-blank line of a text file.
inline std::vector<NumberLine> read_number_lines(const std::string& path) {
  std::ifstream in(path);
  check(in.is_open(), path, ": cannot open for reading");
  std::vector<NumberLine> lines;
  std::string line;
  for (int lineno = 1; std::getline(in, line); ++lineno) {
    std::istringstream ls(line);
    std::vector<double> nums;
    std::string tok;
    while (ls >> tok) {
      errno = 0;
      char* end = nullptr;
      const double v = std::strtod(tok.c_str(), &end);
      check(end == tok.c_str() + tok.size() && errno != ERANGE && std::isfinite(v), path, ": line ",
            lineno, ": '", tok, "' is not a finite number");
      nums.push_back(v);
    }
    if (!nums.empty()) lines.push_back({lineno, std::move(nums)});
  }
  check(!in.bad(), path, ": read failed");
  return lines;
}

namespace detail {
inline std::vector<double> all_numbers(const std::string& path, std::size_t want,
                                       const char* what) {
  std::vector<double> v;
  for (const auto& l : read_number_lines(path)) v.insert(v.end(), l.values.begin(), l.values.end());
  check(v.size() == want, path, ": expected ", want, " numbers (", what, "), found ", v.size());
  return v;
}
}  // namespace detail

// A 3 x 3 pinhole matrix [fx 0 cx; 0 fy cy; 0 0 1] (pixel units, integer pixel centres).
inline Eigen::Matrix3d read_intrinsics(const std::string& path) {
  const std::vector<double> v = detail::all_numbers(path, 9, "a 3 x 3 intrinsics matrix");
  const Eigen::Matrix3d K =
      Eigen::Map<const Eigen::Matrix<double, 3, 3, Eigen::RowMajor>>(v.data());
  check(K(2, 0) == 0 && K(2, 1) == 0 && K(2, 2) == 1, path,
        ": intrinsics must end with the row 0 0 1, found ", K(2, 0), " ", K(2, 1), " ", K(2, 2));
  check(K(0, 0) > 0 && K(1, 1) > 0, path, ": focal lengths must be positive, found fx = ", K(0, 0),
        ", fy = ", K(1, 1));
  check(K(1, 0) == 0, path, ": intrinsics must have 0 below fx, found ", K(1, 0));
  return K;
}

// A rigid 4 x 4 transform (the last row 0 0 0 1; a rotation orthonormal to 1e-4).
inline Eigen::Matrix4d read_rigid(const std::string& path) {
  const std::vector<double> v = detail::all_numbers(path, 16, "a 4 x 4 rigid transform");
  const Eigen::Matrix4d T =
      Eigen::Map<const Eigen::Matrix<double, 4, 4, Eigen::RowMajor>>(v.data());
  check(T(3, 0) == 0 && T(3, 1) == 0 && T(3, 2) == 0 && T(3, 3) == 1, path,
        ": a rigid transform must end with the row 0 0 0 1, found ", T(3, 0), " ", T(3, 1), " ",
        T(3, 2), " ", T(3, 3));
  const Eigen::Matrix3d R = T.topLeftCorner<3, 3>();
  const double err = (R.transpose() * R - Eigen::Matrix3d::Identity()).cwiseAbs().maxCoeff();
  check(err < 1e-4 && R.determinant() > 0, path,
        ": the rotation part is not a rotation (|R'R - I| = ", err, ", det = ", R.determinant(),
        ")");
  return T;
}

// Camera-to-world poses, one row-major 3 x 4 matrix a line.
inline std::vector<Mat34> read_poses(const std::string& path) {
  std::vector<Mat34> poses;
  for (const NumberLine& l : read_number_lines(path)) {
    check(l.values.size() == 12, path, ": line ", l.line, " has ", l.values.size(),
          " numbers, expected 12 (a row-major 3 x 4 camera-to-world pose)");
    const Mat34 P = Eigen::Map<const Eigen::Matrix<double, 3, 4, Eigen::RowMajor>>(l.values.data());
    const Eigen::Matrix3d R = P.leftCols<3>();
    const double err = (R.transpose() * R - Eigen::Matrix3d::Identity()).cwiseAbs().maxCoeff();
    check(err < 1e-4 && R.determinant() > 0, path, ": line ", l.line,
          ": the rotation part is not a rotation (|R'R - I| = ", err, ")");
    poses.push_back(P);
  }
  return poses;
}

namespace detail {
template <class M>
void put_rows(std::ostringstream& os, const M& m) {
  for (int r = 0; r < m.rows(); ++r) {
    for (int c = 0; c < m.cols(); ++c) os << (c ? " " : "") << m(r, c);
    os << "\n";
  }
}
inline std::ostringstream number_stream() {
  std::ostringstream os;
  os.precision(15);
  return os;
}
}  // namespace detail

// Writes a matrix as text, one row a line (atomically).
template <class Derived>
void write_matrix(const std::string& path, const Eigen::MatrixBase<Derived>& m) {
  std::ostringstream os = detail::number_stream();
  detail::put_rows(os, m.derived());
  io::detail::write_file_atomic(path, os.str());
}

// Writes poses in the poses_T.txt format (atomically).
inline void write_poses(const std::string& path, const std::vector<Mat34>& poses) {
  std::ostringstream os = detail::number_stream();
  for (const Mat34& P : poses) {
    for (int i = 0; i < 12; ++i) os << (i ? " " : "") << P(i / 4, i % 4);
    os << "\n";
  }
  io::detail::write_file_atomic(path, os.str());
}

}  // namespace tsfm::data
