// The nesting depth of a JSON text, found by one scan (strings and their escapes skipped), so that
// a hostile file nested a million levels deep is refused before nlohmann::json, whose dump() and
// destructor recurse once a level, ever sees it.
#pragma once
#include <cstddef>

namespace tsfm::io::detail {

// The files this project reads nest 3 levels; no real one nests more than this.
inline constexpr int kMaxJsonDepth = 64;

// Whether no array or object in text[0, n) nests deeper than max_depth.
inline bool json_depth_ok(const char* text, std::size_t n, int max_depth = kMaxJsonDepth) {
  int depth = 0;
  bool in_string = false;
  for (std::size_t i = 0; i < n; ++i) {
    const char c = text[i];
    if (in_string) {
      if (c == '\\')
        ++i;
      else if (c == '"')
        in_string = false;
    } else if (c == '"') {
      in_string = true;
    } else if (c == '[' || c == '{') {
      if (++depth > max_depth) return false;
    } else if (c == ']' || c == '}') {
      --depth;
    }
  }
  return true;
}

}  // namespace tsfm::io::detail
