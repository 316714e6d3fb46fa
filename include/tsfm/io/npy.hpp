// NumPy .npy files of float32 or float64, little-endian, C order (what Depth_T holds). The file is
// the magic "\x93NUMPY", a version (1.0, 2.0 or 3.0), a header length (2 bytes in 1.0, 4 after),
// and a Python dict literal {'descr': '<f4', 'fortran_order': False, 'shape': (H, W), } padded
// with spaces and a newline; then the data. The reader parses that dict strictly (exactly these
// three keys, no other syntax), checks that the data is exactly numel · itemsize bytes, and never
// reads out of bounds; anything else is a tsfm::Error naming the file. The writer writes version
// 1.0 with the header padded to 64 bytes, atomically.
#pragma once
#include <cctype>
#include <cstdint>
#include <cstring>
#include <limits>
#include <string>
#include <type_traits>
#include <vector>

#include "../core/error.hpp"
#include "../core/tensor.hpp"
#include "detail/file.hpp"

#if defined(__BYTE_ORDER__)
static_assert(__BYTE_ORDER__ == __ORDER_LITTLE_ENDIAN__, "npy: host must be little-endian");
#endif

namespace tsfm::io {

// What a caller of parse_npy_header reads: float32/float64 arrays, or a pickled Python object
// (dtype '|O', shape (): np.save of a dict; npy_dict.hpp).
enum class NpyDtypes { kFloat, kPickledObject };

struct NpyHeader {
  int itemsize = 0;                 // 4 (float32) or 8 (float64); 0 for a pickled object
  std::vector<std::int64_t> shape;  // as in the file; may be empty (a scalar)
  std::size_t data_offset = 0;      // where the data starts
  std::int64_t numel() const {
    std::int64_t n = 1;
    for (auto d : shape) n *= d;
    return n;
  }
};

namespace detail {
// A cursor over the header dict's text; every read is bounds-checked.
class NpyDictParser {
 public:
  NpyDictParser(const std::string& text, const std::string& path, NpyDtypes want)
      : s_(text), path_(path), want_(want) {}

  NpyHeader parse() {
    NpyHeader h;
    bool have_descr = false, have_order = false, have_shape = false;
    skip_ws();
    expect('{');
    while (true) {
      skip_ws();
      if (peek() == '}') break;
      const std::string key = string_literal();
      skip_ws();
      expect(':');
      skip_ws();
      if (key == "descr") {
        check(!have_descr, path_, ": npy header: 'descr' given twice");
        have_descr = true;
        const std::string d = string_literal();
        if (want_ == NpyDtypes::kPickledObject) {
          if (d != "|O") fail("dtype '" + d + "' is not a pickled object ('|O')");
        } else if (d == "<f4") {
          h.itemsize = 4;
        } else if (d == "<f8") {
          h.itemsize = 8;
        } else if (d == "|O") {
          fail(
              "dtype '|O' (pickled Python objects) is not read here; expected '<f4' float32 or "
              "'<f8' float64");
        } else {
          fail("dtype '" + d +
               "' is not supported (expected '<f4' float32 or '<f8' float64, "
               "little-endian)");
        }
      } else if (key == "fortran_order") {
        check(!have_order, path_, ": npy header: 'fortran_order' given twice");
        have_order = true;
        if (match("False")) {
        } else if (match("True")) {
          fail("fortran_order is True; only C-order arrays are supported");
        } else {
          fail("fortran_order must be True or False");
        }
      } else if (key == "shape") {
        check(!have_shape, path_, ": npy header: 'shape' given twice");
        have_shape = true;
        h.shape = shape_tuple();
      } else {
        fail("unexpected key '" + key + "' (expected 'descr', 'fortran_order', 'shape')");
      }
      skip_ws();
      if (peek() == ',') {
        ++i_;
        continue;
      }
      skip_ws();
      if (peek() != '}') fail("expected ',' or '}' after the value of '" + key + "'");
    }
    expect('}');
    skip_ws();
    if (i_ != s_.size()) fail("unexpected text after the dict");
    if (!have_descr || !have_order || !have_shape)
      fail(std::string("missing key '") +
           (!have_descr   ? "descr"
            : !have_order ? "fortran_order"
                          : "shape") +
           "'");
    return h;
  }

 private:
  [[noreturn]] void fail(const std::string& what) const {
    std::string shown = s_;  // without the padding
    while (!shown.empty() && (shown.back() == ' ' || shown.back() == '\n')) shown.pop_back();
    throw Error(tsfm::detail::cat(path_, ": npy header: ", what, " (at character ", i_, " of ",
                                  shown, ")"));
  }
  char peek() const { return i_ < s_.size() ? s_[i_] : '\0'; }
  void skip_ws() {
    while (i_ < s_.size() && (s_[i_] == ' ' || s_[i_] == '\t' || s_[i_] == '\n')) ++i_;
  }
  void expect(char c) {
    if (peek() != c) fail(std::string("expected '") + c + "'");
    ++i_;
  }
  bool match(const char* word) {
    const std::size_t n = std::strlen(word);
    if (s_.compare(i_, n, word) != 0) return false;
    i_ += n;
    return true;
  }
  std::string string_literal() {
    const char q = peek();
    if (q != '\'' && q != '"') fail("expected a quoted string");
    ++i_;
    const std::size_t start = i_;
    while (i_ < s_.size() && s_[i_] != q) {
      if (s_[i_] == '\\') fail("escapes are not supported in strings");
      ++i_;
    }
    if (i_ >= s_.size()) fail("unterminated string");
    return s_.substr(start, i_++ - start);
  }
  std::vector<std::int64_t> shape_tuple() {
    std::vector<std::int64_t> shape;
    expect('(');
    skip_ws();
    bool comma_after_last = false;
    while (peek() != ')') {
      if (!std::isdigit(static_cast<unsigned char>(peek())))
        fail("shape entries must be non-negative integers");
      std::int64_t v = 0;
      while (std::isdigit(static_cast<unsigned char>(peek()))) {
        const int d = peek() - '0';
        if (v > (std::numeric_limits<std::int64_t>::max() - d) / 10) fail("shape entry overflows");
        v = v * 10 + d;
        ++i_;
      }
      shape.push_back(v);
      skip_ws();
      comma_after_last = false;
      if (peek() == ',') {
        ++i_;
        comma_after_last = true;
        skip_ws();
      } else if (peek() != ')') {
        fail("expected ',' or ')' in shape");
      }
    }
    if (shape.size() == 1 && !comma_after_last) fail("a one-element shape needs a trailing comma");
    expect(')');
    return shape;
  }

  const std::string& s_;
  const std::string& path_;
  NpyDtypes want_;
  std::size_t i_ = 0;
};
}  // namespace detail

// Parses and checks the header of an .npy file held in `bytes` (the whole file). For a pickled
// object the data (the pickle) is left to its reader.
inline NpyHeader parse_npy_header(const std::vector<std::uint8_t>& bytes, const std::string& path,
                                  NpyDtypes dtypes = NpyDtypes::kFloat) {
  static const char magic[6] = {'\x93', 'N', 'U', 'M', 'P', 'Y'};
  check(bytes.size() >= 10 && std::memcmp(bytes.data(), magic, 6) == 0, path,
        ": not an .npy file (",
        bytes.size() < 10 ? "shorter than the 10-byte preamble" : "bad magic", ")");
  const int major = bytes[6], minor = bytes[7];
  check((major == 1 || major == 2 || major == 3) && minor == 0, path, ": npy version ", major, ".",
        minor, " is not supported (expected 1.0, 2.0 or 3.0)");
  const std::size_t pre = major == 1 ? 10 : 12;
  check(bytes.size() >= pre, path, ": truncated npy: ", bytes.size(), " bytes, the preamble needs ",
        pre);
  std::size_t hlen = bytes[8] | (std::size_t(bytes[9]) << 8);
  if (major > 1) hlen |= (std::size_t(bytes[10]) << 16) | (std::size_t(bytes[11]) << 24);
  check(hlen <= bytes.size() - pre, path, ": truncated npy: the header claims ", hlen,
        " bytes, the file has ", bytes.size() - pre, " after the preamble");
  const std::string text(reinterpret_cast<const char*>(bytes.data() + pre), hlen);
  check(!text.empty() && text.back() == '\n', path, ": npy header must end with a newline");
  for (unsigned char ch : text)
    check(ch == '\n' || (ch >= 0x20 && ch < 0x7f), path,
          ": npy header holds a non-printable character (code ", int(ch), ")");
  NpyHeader h = detail::NpyDictParser(text, path, dtypes).parse();
  if (dtypes == NpyDtypes::kPickledObject) {
    check(h.shape.empty(), path, ": npy header: a pickled dict's shape must be (), found rank ",
          h.shape.size());
    h.data_offset = pre + hlen;
    return h;
  }
  check(h.shape.size() <= static_cast<std::size_t>(Shape::kMaxRank), path, ": npy array has rank ",
        h.shape.size(), ", expected 0 to ", Shape::kMaxRank);
  const std::uint64_t avail = bytes.size() - pre - hlen;
  std::uint64_t numel = 1;
  for (auto d : h.shape) {
    check(d == 0 || numel <= avail / static_cast<std::uint64_t>(d), path, ": truncated npy: shape ",
          "product exceeds the ", avail, " bytes of data");
    numel *= static_cast<std::uint64_t>(d);
  }
  const std::uint64_t want = numel * static_cast<std::uint64_t>(h.itemsize);
  check(avail >= want, path, ": truncated npy: shape needs ", numel, " x ", h.itemsize, " = ", want,
        " bytes of data, found ", avail);
  check(avail == want, path, ": npy file has ", avail - want, " bytes after the ", want,
        " bytes of data its shape needs");
  h.data_offset = pre + hlen;
  return h;
}

// The largest .npy file read (docs/reliability.md): a 4096 x 4096 float64 depth map is 128 MiB.
inline constexpr std::uint64_t kMaxNpyFile = std::uint64_t(1) << 31;

// An .npy file held in memory (`name` for the messages) as Tensor<T> (float or double); a scalar
// becomes shape (1).
template <class T>
Tensor<T> decode_npy(const std::vector<std::uint8_t>& bytes, const std::string& name) {
  static_assert(std::is_floating_point_v<T>, "decode_npy: T must be float or double");
  const NpyHeader h = parse_npy_header(bytes, name);
  const Shape s = h.shape.empty() ? Shape{1} : Shape::of(h.shape.begin(), h.shape.end());
  Tensor<T> t(s);
  const std::uint8_t* p = bytes.data() + h.data_offset;
  for (Index i = 0; i < t.numel(); ++i, p += h.itemsize) {
    if (h.itemsize == 4) {
      float v;
      std::memcpy(&v, p, 4);
      t[i] = static_cast<T>(v);
    } else {
      double v;
      std::memcpy(&v, p, 8);
      t[i] = static_cast<T>(v);
    }
  }
  return t;
}

template <class T>
Tensor<T> read_npy(const std::string& path) {
  return decode_npy<T>(detail::read_file(path, kMaxNpyFile, "NPY file"), path);
}

// Writes `data` (numel(shape) values, C order) as '<f4' or '<f8'.
template <class T>
void write_npy(const std::string& path, const T* data, const std::vector<std::int64_t>& shape) {
  static_assert(std::is_same_v<T, float> || std::is_same_v<T, double>,
                "write_npy: float or double");
  check(shape.size() <= static_cast<std::size_t>(Shape::kMaxRank), path,
        ": write_npy: rank must be 0 to 4, got ", shape.size());
  std::string dims;  // "H, W"; a one-element tuple keeps its comma: "N,"
  std::int64_t numel = 1;
  for (std::size_t i = 0; i < shape.size(); ++i) {
    check(shape[i] >= 0, path, ": write_npy: negative dimension ", shape[i]);
    dims += (i ? ", " : "") + std::to_string(shape[i]);
    numel *= shape[i];
  }
  if (shape.size() == 1) dims += ",";
  std::string header = std::string("{'descr': '") + (sizeof(T) == 4 ? "<f4" : "<f8") +
                       "', 'fortran_order': False, 'shape': (" + dims + "), }";
  const std::size_t total = (10 + header.size() + 1 + 63) / 64 * 64;
  header.resize(total - 10 - 1, ' ');
  header += '\n';
  std::vector<std::uint8_t> out(10 + header.size() + static_cast<std::size_t>(numel) * sizeof(T));
  std::memcpy(out.data(), "\x93NUMPY\x01\x00", 8);
  out[8] = static_cast<std::uint8_t>(header.size() & 0xff);
  out[9] = static_cast<std::uint8_t>(header.size() >> 8);
  std::memcpy(out.data() + 10, header.data(), header.size());
  if (numel)
    std::memcpy(out.data() + 10 + header.size(), data, static_cast<std::size_t>(numel) * sizeof(T));
  detail::write_file_atomic(path, out.data(), out.size());
}

// A tensor with its own shape.
template <class T>
void write_npy(const std::string& path, const Tensor<T>& t) {
  std::vector<std::int64_t> shape;
  for (int i = 0; i < t.rank(); ++i) shape.push_back(t.dim(i));
  write_npy(path, t.data(), shape);
}

}  // namespace tsfm::io
