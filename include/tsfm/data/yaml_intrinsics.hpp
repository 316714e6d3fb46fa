// A camera's 3 x 3 intrinsics from the YAML files calibration tools write: OpenCV's FileStorage
// (`camera_matrix: !!opencv-matrix` with rows, cols, dt and data) and ROS's camera_info
// (`camera_matrix:` with rows, cols and data), e.g.
//   %YAML:1.0
//   camera_matrix: !!opencv-matrix
//      rows: 3
//      cols: 3
//      dt: d
//      data: [ 4.1e+02, 0., 3.2e+02, 0., 4.1e+02, 2.56e+02, 0., 0., 1. ]
// Only this much YAML is read: a matrix is a key line followed by its indented rows, cols and data
// (a flow list, which may span lines). The matrix named camera_matrix, cameraMatrix, K or
// intrinsics is taken; without one of those names, the file's only 3 x 3 matrix. Every failure
// names the file and the line.
#pragma once
#include <Eigen/Core>
#include <cctype>
#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "../core/error.hpp"
#include "../io/detail/file.hpp"
#include "calib.hpp"

namespace tsfm::data {

namespace detail {
struct YamlMatrix {
  std::string key;
  int line = 0;  // of the key
  int rows = -1, cols = -1;
  std::vector<double> data;
};

inline std::string trim(const std::string& s) {
  const auto b = s.find_first_not_of(" \t\r"), e = s.find_last_not_of(" \t\r");
  return b == std::string::npos ? "" : s.substr(b, e - b + 1);
}

inline std::vector<YamlMatrix> yaml_matrices(const std::string& text, const std::string& name) {
  std::vector<std::string> lines;
  for_each_line(text, [&](int, std::string_view l) { lines.emplace_back(l); });
  const auto indent = [](const std::string& l) { return l.find_first_not_of(" \t"); };
  std::vector<YamlMatrix> out;
  for (std::size_t i = 0; i < lines.size(); ++i) {
    const std::string t = trim(lines[i]);
    if (t.empty() || t[0] == '#' || t[0] == '%' || t == "---") continue;
    const auto colon = t.find(':');
    const std::string after = colon == std::string::npos ? "" : trim(t.substr(colon + 1));
    if (colon == std::string::npos || (!after.empty() && after != "!!opencv-matrix")) continue;
    YamlMatrix m;
    m.key = trim(t.substr(0, colon));
    m.line = static_cast<int>(i) + 1;
    const std::size_t base = indent(lines[i]);
    std::size_t j = i + 1;
    for (; j < lines.size(); ++j) {
      const std::string u = trim(lines[j]);
      if (u.empty()) continue;
      if (indent(lines[j]) <= base) break;
      const auto c = u.find(':');
      const std::string k = c == std::string::npos ? "" : trim(u.substr(0, c));
      std::string v = c == std::string::npos ? "" : trim(u.substr(c + 1));
      if (k == "rows" || k == "cols") {
        char* stop = nullptr;
        const long n = std::strtol(v.c_str(), &stop, 10);
        check(!v.empty() && *stop == '\0' && n > 0 && n <= 64, name, ": line ", j + 1, ": '", k,
              "' of '", m.key, "' is '", v, "', expected a count from 1 to 64");
        (k == "rows" ? m.rows : m.cols) = static_cast<int>(n);
      } else if (k == "data") {
        check(!v.empty() && v[0] == '[', name, ": line ", j + 1, ": the data of '", m.key,
              "' must be a list in brackets, [ ... ]");
        std::string list = v.substr(1);
        while (list.find(']') == std::string::npos) {
          check(++j < lines.size() && list.size() < 65536, name, ": line ", m.line,
                ": the data of '", m.key, "' has no closing ']'");
          list += " " + trim(lines[j]);
        }
        check(trim(list.substr(list.find(']') + 1)).empty(), name, ": line ", j + 1,
              ": text after the data of '", m.key, "'");
        list = list.substr(0, list.find(']'));
        for (char& ch : list)
          if (ch == ',') ch = ' ';
        for_each_token(list, [&](std::string_view tok) {
          const std::optional<double> x = finite_number(tok);
          check(x.has_value(), name, ": line ", j + 1, ": '", tok.substr(0, kMaxNumberToken),
                "' in the data of '", m.key, "' is not a finite number");
          check(m.data.size() < 4096, name, ": the data of '", m.key, "' has over 4096 values");
          m.data.push_back(*x);
          return true;
        });
      }
    }
    if (m.rows > 0 || m.cols > 0 || !m.data.empty()) {
      check(m.rows > 0 && m.cols > 0, name, ": line ", m.line, ": '", m.key,
            "' has data but not both rows and cols");
      check(m.data.size() == static_cast<std::size_t>(m.rows) * m.cols, name, ": line ", m.line,
            ": '", m.key, "' is ", m.rows, " x ", m.cols, " but its data has ", m.data.size(),
            " values");
      out.push_back(std::move(m));
    }
    i = j - 1;
  }
  return out;
}
}  // namespace detail

// The intrinsics in the text of an OpenCV or ROS YAML file (`name` for the messages).
inline Eigen::Matrix3d parse_yaml_intrinsics(const std::string& text, const std::string& name) {
  const std::vector<detail::YamlMatrix> ms = detail::yaml_matrices(text, name);
  const detail::YamlMatrix* pick = nullptr;
  for (const char* want : {"camera_matrix", "cameraMatrix", "K", "intrinsics"})
    for (const auto& m : ms)
      if (!pick && m.key == want) pick = &m;
  std::string threes;
  int n3 = 0;
  for (const auto& m : ms)
    if (m.rows == 3 && m.cols == 3) {
      threes += (n3++ ? ", '" : "'") + m.key + "'";
      if (!pick && n3 == 1) pick = &m;
    }
  check(
      pick != nullptr && (n3 <= 1 || pick->key == "camera_matrix" || pick->key == "cameraMatrix" ||
                          pick->key == "K" || pick->key == "intrinsics"),
      name,
      ": no camera matrix (expected a 3 x 3 matrix named camera_matrix, cameraMatrix, K or "
      "intrinsics, or a single 3 x 3 matrix; found ",
      ms.empty() ? std::string("no matrix")
      : n3       ? threes
                 : std::string("no 3 x 3 matrix"),
      ")");
  check(pick->rows == 3 && pick->cols == 3, name, ": line ", pick->line, ": '", pick->key, "' is ",
        pick->rows, " x ", pick->cols, ", expected 3 x 3");
  const Eigen::Matrix3d K =
      Eigen::Map<const Eigen::Matrix<double, 3, 3, Eigen::RowMajor>>(pick->data.data());
  check_intrinsics(K, name + " ('" + pick->key + "')");
  return K;
}

// A 3 x 3 intrinsics file: a YAML file (OpenCV's or ROS's) when it says so (it starts with
// "%YAML" or holds a "key:" line), else cam.txt's 9 numbers.
inline Eigen::Matrix3d read_any_intrinsics(const std::string& path) {
  const std::string text = io::detail::read_text(path, kMaxCalibFile, "calibration file");
  const bool yaml = text.rfind("%YAML", 0) == 0 || text.find(':') != std::string::npos;
  return yaml ? parse_yaml_intrinsics(text, path) : parse_intrinsics(text, path);
}

}  // namespace tsfm::data
