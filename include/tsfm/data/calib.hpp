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
#include <algorithm>
#include <cctype>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <optional>
#include <sstream>
#include <string>
#include <string_view>
#include <vector>

#include "../core/error.hpp"
#include "../io/detail/file.hpp"

namespace tsfm::data {

using Mat34 = Eigen::Matrix<double, 3, 4>;

// The largest text files read (docs/reliability.md): a calibration file holds 9 or 16 numbers,
// a pose file a line of 12 a frame (a million frames is about 200 MB).
inline constexpr std::uint64_t kMaxCalibFile = std::uint64_t(1) << 20;
inline constexpr std::uint64_t kMaxPosesFile = std::uint64_t(1) << 28;

// The numbers of one non-blank line, with its 1-based line number.
struct NumberLine {
  int line = 0;
  std::vector<double> values;
};

// The scanning shared by the text readers of the data layer.
namespace detail {
// Calls f(lineno, line) for each line of text, numbered from 1, without its '\n' (a final line
// without one included; nothing after a final '\n').
template <class F>
void for_each_line(const std::string& text, F&& f) {
  const std::string_view all(text);
  std::size_t pos = 0;
  for (int lineno = 1; pos < all.size(); ++lineno) {
    std::size_t end = all.find('\n', pos);
    if (end == std::string_view::npos) end = all.size();
    f(lineno, all.substr(pos, end - pos));
    pos = end + 1;
  }
}

// Calls f(token) for each run of non-space characters of s, in order, while f returns true.
template <class F>
void for_each_token(std::string_view s, F&& f) {
  const auto space = [](char c) { return std::isspace(static_cast<unsigned char>(c)) != 0; };
  std::size_t i = 0;
  while (true) {
    while (i < s.size() && space(s[i])) ++i;
    if (i == s.size()) return;
    std::size_t j = i;
    while (j < s.size() && !space(s[j])) ++j;
    if (!f(s.substr(i, j - i))) return;
    i = j;
  }
}

// The longest token read as a number: 17 significant digits, a sign, a point and an exponent
// take 25; longer is a corrupt file, not a number.
inline constexpr std::size_t kMaxNumberToken = 64;

// tok as a finite double: all of it one number (strtod's syntax), within double's range, at most
// kMaxNumberToken characters; nothing otherwise.
inline std::optional<double> finite_number(std::string_view tok) {
  if (tok.empty() || tok.size() > kMaxNumberToken) return std::nullopt;
  char buf[kMaxNumberToken + 1];
  std::memcpy(buf, tok.data(), tok.size());
  buf[tok.size()] = '\0';
  errno = 0;
  char* stop = nullptr;
  const double v = std::strtod(buf, &stop);
  if (stop != buf + tok.size() || errno == ERANGE || !std::isfinite(v)) return std::nullopt;
  return v;
}
}  // namespace detail

// The numbers on each non-blank line of a text (`name`, a file, for the messages).
inline std::vector<NumberLine> parse_number_lines(const std::string& text,
                                                  const std::string& name) {
  std::vector<NumberLine> lines;
  detail::for_each_line(text, [&](int lineno, std::string_view line) {
    std::vector<double> nums;
    detail::for_each_token(line, [&](std::string_view tok) {
      const bool printable = std::all_of(tok.begin(), tok.end(), [](char c) {
        return static_cast<unsigned char>(c) >= 0x20 && static_cast<unsigned char>(c) < 0x7f;
      });
      check(printable && tok.size() <= detail::kMaxNumberToken, name, ": line ", lineno, ": ",
            printable ? "a token of " + std::to_string(tok.size()) + " characters"
                      : std::string("a non-printable character"),
            " is not a finite number");
      const std::optional<double> v = detail::finite_number(tok);
      check(v.has_value(), name, ": line ", lineno, ": '", tok, "' is not a finite number");
      nums.push_back(*v);
      return true;
    });
    if (!nums.empty()) lines.push_back({lineno, std::move(nums)});
  });
  return lines;
}

// The numbers on each non-blank line of a text file (at most max_bytes).
inline std::vector<NumberLine> read_number_lines(const std::string& path,
                                                 std::uint64_t max_bytes = kMaxCalibFile) {
  return parse_number_lines(io::detail::read_text(path, max_bytes, "calibration or pose file"),
                            path);
}

namespace detail {
inline std::vector<double> all_numbers(const std::vector<NumberLine>& lines,
                                       const std::string& name, std::size_t want,
                                       const char* what) {
  std::vector<double> v;
  for (const auto& l : lines) {
    check(v.size() + l.values.size() <= want, name, ": expected ", want, " numbers (", what,
          "), found more by line ", l.line);
    v.insert(v.end(), l.values.begin(), l.values.end());
  }
  check(v.size() == want, name, ": expected ", want, " numbers (", what, "), found ", v.size());
  return v;
}
}  // namespace detail

// Checks that K is a pinhole matrix [fx s cx; 0 fy cy; 0 0 1] with positive focal lengths
// (`name`, where it came from, for the message).
inline void check_intrinsics(const Eigen::Matrix3d& K, const std::string& name) {
  check(K(2, 0) == 0 && K(2, 1) == 0 && K(2, 2) == 1, name,
        ": intrinsics must end with the row 0 0 1, found ", K(2, 0), " ", K(2, 1), " ", K(2, 2));
  check(K(0, 0) > 0 && K(1, 1) > 0, name, ": focal lengths must be positive, found fx = ", K(0, 0),
        ", fy = ", K(1, 1));
  check(K(1, 0) == 0, name, ": intrinsics must have 0 below fx, found ", K(1, 0));
}

// Checks that T is rigid: the last row 0 0 0 1 and a rotation orthonormal to 1e-4.
inline void check_rigid(const Eigen::Matrix4d& T, const std::string& name) {
  check(T(3, 0) == 0 && T(3, 1) == 0 && T(3, 2) == 0 && T(3, 3) == 1, name,
        ": a rigid transform must end with the row 0 0 0 1, found ", T(3, 0), " ", T(3, 1), " ",
        T(3, 2), " ", T(3, 3));
  const Eigen::Matrix3d R = T.topLeftCorner<3, 3>();
  const double err = (R.transpose() * R - Eigen::Matrix3d::Identity()).cwiseAbs().maxCoeff();
  check(err < 1e-4 && R.determinant() > 0, name,
        ": the rotation part is not a rotation (|R'R - I| = ", err, ", det = ", R.determinant(),
        ")");
}

// A 3 x 3 pinhole matrix [fx 0 cx; 0 fy cy; 0 0 1] (pixel units, integer pixel centres), from
// the text of cam_T.txt or cam_RGB.txt.
inline Eigen::Matrix3d parse_intrinsics(const std::string& text, const std::string& name) {
  const std::vector<double> v =
      detail::all_numbers(parse_number_lines(text, name), name, 9, "a 3 x 3 intrinsics matrix");
  const Eigen::Matrix3d K =
      Eigen::Map<const Eigen::Matrix<double, 3, 3, Eigen::RowMajor>>(v.data());
  check_intrinsics(K, name);
  return K;
}

inline Eigen::Matrix3d read_intrinsics(const std::string& path) {
  return parse_intrinsics(io::detail::read_text(path, kMaxCalibFile, "calibration file"), path);
}

// A rigid 4 x 4 transform (the last row 0 0 0 1; a rotation orthonormal to 1e-4), from the text
// of Tr_T2RGB.txt.
inline Eigen::Matrix4d parse_rigid(const std::string& text, const std::string& name) {
  const std::vector<double> v =
      detail::all_numbers(parse_number_lines(text, name), name, 16, "a 4 x 4 rigid transform");
  const Eigen::Matrix4d T =
      Eigen::Map<const Eigen::Matrix<double, 4, 4, Eigen::RowMajor>>(v.data());
  check_rigid(T, name);
  return T;
}

inline Eigen::Matrix4d read_rigid(const std::string& path) {
  return parse_rigid(io::detail::read_text(path, kMaxCalibFile, "calibration file"), path);
}

// Camera-to-world poses, one row-major 3 x 4 matrix a line, from the text of poses_T.txt.
inline std::vector<Mat34> parse_poses(const std::string& text, const std::string& name) {
  std::vector<Mat34> poses;
  for (const NumberLine& l : parse_number_lines(text, name)) {
    check(l.values.size() == 12, name, ": line ", l.line, " has ", l.values.size(),
          " numbers, expected 12 (a row-major 3 x 4 camera-to-world pose)");
    const Mat34 P = Eigen::Map<const Eigen::Matrix<double, 3, 4, Eigen::RowMajor>>(l.values.data());
    const Eigen::Matrix3d R = P.leftCols<3>();
    const double err = (R.transpose() * R - Eigen::Matrix3d::Identity()).cwiseAbs().maxCoeff();
    check(err < 1e-4 && R.determinant() > 0, name, ": line ", l.line,
          ": the rotation part is not a rotation (|R'R - I| = ", err, ")");
    poses.push_back(P);
  }
  return poses;
}

inline std::vector<Mat34> read_poses(const std::string& path) {
  return parse_poses(io::detail::read_text(path, kMaxPosesFile, "pose file"), path);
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
