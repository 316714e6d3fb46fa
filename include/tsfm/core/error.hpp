// tsfm::Error: the one exception type. Messages name the op (or file, or flag), what was expected
// and what was found, e.g. "conv2d: input (2, 3, 8, 8) has 3 channels, weight (4, 5, 3, 3) expects 5".
#pragma once
#include <sstream>
#include <stdexcept>
#include <string>

namespace tsfm {

class Error : public std::runtime_error {
 public:
  explicit Error(const std::string& what) : std::runtime_error(what) {}
};

namespace detail {
template <class... Args>
std::string cat(const Args&... args) {
  std::ostringstream os;
  (os << ... << args);
  return os.str();
}
}  // namespace detail

// Throws tsfm::Error with the streamed arguments when `cond` is false.
template <class... Args>
inline void check(bool cond, const Args&... args) {
  if (!cond) throw Error(detail::cat(args...));
}

}  // namespace tsfm
