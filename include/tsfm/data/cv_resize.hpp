// Image resizing as OpenCV's cv::resize(src, dst, {W, H}) does it with its default INTER_LINEAR,
// which is what the published ViViD preparation script calls, so that a dataset prepared here
// holds the pixels the published one holds (tests/test_prepare.cpp compares with OpenCV's output):
//   - a destination pixel centre maps to the source as sx = (dx + 0.5) · src_w / dst_w - 0.5,
//     clamped to the first and last pixel (no antialiasing when shrinking);
//   - halving both sides exactly switches OpenCV to INTER_AREA: the mean of each 2 x 2 block,
//     (a + b + c + d + 2) >> 2;
//   - 16-bit images interpolate in float and round to nearest, ties to even (cvRound);
//   - 8-bit images use OpenCV's fixed point: weights × 2048, rows combined as its SSE2 path does,
//     ((b0 · (S0 >> 4)) >> 16) + ((b1 · (S1 >> 4)) >> 16) + 2) >> 2.
// resize_naive is the plain float version of the same mapping, for the tests.
#pragma once
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <vector>

#include "../core/error.hpp"
#include "../io/image.hpp"

namespace tsfm::data {

namespace detail {
// For each destination index: the left source index and its weight pair (1 - f, f).
struct LinearTaps {
  std::vector<int> i0, i1;
  std::vector<float> w0, w1;
};
inline LinearTaps linear_taps(int src, int dst) {
  LinearTaps t;
  const double scale = static_cast<double>(src) / dst;
  for (int d = 0; d < dst; ++d) {
    float f = static_cast<float>((d + 0.5) * scale - 0.5);
    int s = static_cast<int>(std::floor(f));
    f -= static_cast<float>(s);
    if (s < 0) s = 0, f = 0;
    if (s >= src - 1) s = src - 1, f = 0;
    t.i0.push_back(s);
    t.i1.push_back(std::min(s + 1, src - 1));
    t.w0.push_back(1.f - f);
    t.w1.push_back(f);
  }
  return t;
}

// cvRound of a float: nearest, ties to even, saturated to 16 bits.
inline std::uint16_t round_u16(float v) {
  const float r = std::nearbyint(v);
  return static_cast<std::uint16_t>(std::clamp(r, 0.f, 65535.f));
}
inline short fixed_weight(float w) { return static_cast<short>(std::lrint(w * 2048.f)); }

template <class T>
std::vector<T> area_half(const std::vector<T>& s, int w, int h, int c) {
  const int W = w / 2, H = h / 2;
  std::vector<T> d(static_cast<std::size_t>(W) * H * c);
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x)
      for (int k = 0; k < c; ++k) {
        const auto at = [&](int yy, int xx) {
          return static_cast<unsigned>(s[(static_cast<std::size_t>(yy) * w + xx) * c + k]);
        };
        const unsigned sum = at(2 * y, 2 * x) + at(2 * y, 2 * x + 1) + at(2 * y + 1, 2 * x) +
                             at(2 * y + 1, 2 * x + 1);
        d[(static_cast<std::size_t>(y) * W + x) * c + k] = static_cast<T>((sum + 2) >> 2);
      }
  return d;
}

inline void check_resize(int w, int h, int c, std::size_t n, int W, int H) {
  check(w > 0 && h > 0 && c > 0 && n == static_cast<std::size_t>(w) * h * c,
        "resize: the image is ", w, " x ", h, " x ", c, " but holds ", n, " values");
  check(W > 0 && H > 0, "resize: the target size must be positive, got ", W, " x ", H);
}
}  // namespace detail

// A 16-bit image (any channel count) resized to W x H.
inline io::Image16 resize_linear(const io::Image16& src, int W, int H) {
  detail::check_resize(src.width, src.height, src.channels, src.data.size(), W, H);
  const int w = src.width, h = src.height, c = src.channels;
  if (W == w && H == h) return src;
  if (w == 2 * W && h == 2 * H) return {W, H, c, detail::area_half(src.data, w, h, c)};
  const detail::LinearTaps tx = detail::linear_taps(w, W), ty = detail::linear_taps(h, H);
  io::Image16 dst{W, H, c, std::vector<std::uint16_t>(static_cast<std::size_t>(W) * H * c)};
  std::vector<float> r0(static_cast<std::size_t>(W) * c), r1(r0.size());
  const auto hrow = [&](int y, std::vector<float>& out) {
    const std::uint16_t* s = src.data.data() + static_cast<std::size_t>(y) * w * c;
    for (int x = 0; x < W; ++x)
      for (int k = 0; k < c; ++k)
        out[static_cast<std::size_t>(x) * c + k] =
            s[tx.i0[x] * c + k] * tx.w0[x] + s[tx.i1[x] * c + k] * tx.w1[x];
  };
  for (int y = 0; y < H; ++y) {
    hrow(ty.i0[y], r0);
    hrow(ty.i1[y], r1);
    std::uint16_t* d = dst.data.data() + static_cast<std::size_t>(y) * W * c;
    for (std::size_t i = 0; i < r0.size(); ++i)
      d[i] = detail::round_u16(r0[i] * ty.w0[y] + r1[i] * ty.w1[y]);
  }
  return dst;
}

// An 8-bit image (any channel count) resized to W x H.
inline io::Image8 resize_linear(const io::Image8& src, int W, int H) {
  detail::check_resize(src.width, src.height, src.channels, src.data.size(), W, H);
  const int w = src.width, h = src.height, c = src.channels;
  if (W == w && H == h) return src;
  if (w == 2 * W && h == 2 * H) return {W, H, c, detail::area_half(src.data, w, h, c)};
  const detail::LinearTaps tx = detail::linear_taps(w, W), ty = detail::linear_taps(h, H);
  io::Image8 dst{W, H, c, std::vector<std::uint8_t>(static_cast<std::size_t>(W) * H * c)};
  std::vector<int> r0(static_cast<std::size_t>(W) * c), r1(r0.size());
  const auto hrow = [&](int y, std::vector<int>& out) {  // weights x 2048
    const std::uint8_t* s = src.data.data() + static_cast<std::size_t>(y) * w * c;
    for (int x = 0; x < W; ++x) {
      const int a0 = detail::fixed_weight(tx.w0[x]), a1 = detail::fixed_weight(tx.w1[x]);
      for (int k = 0; k < c; ++k)
        out[static_cast<std::size_t>(x) * c + k] =
            s[tx.i0[x] * c + k] * a0 + s[tx.i1[x] * c + k] * a1;
    }
  };
  for (int y = 0; y < H; ++y) {
    hrow(ty.i0[y], r0);
    hrow(ty.i1[y], r1);
    const int b0 = detail::fixed_weight(ty.w0[y]), b1 = detail::fixed_weight(ty.w1[y]);
    std::uint8_t* d = dst.data.data() + static_cast<std::size_t>(y) * W * c;
    for (std::size_t i = 0; i < r0.size(); ++i) {
      const int v = (((b0 * (r0[i] >> 4)) >> 16) + ((b1 * (r1[i] >> 4)) >> 16) + 2) >> 2;
      d[i] = static_cast<std::uint8_t>(std::clamp(v, 0, 255));
    }
  }
  return dst;
}

// The same mapping in double, rounded once: within one count of resize_linear.
template <class Img>
Img resize_naive(const Img& src, int W, int H) {
  const int w = src.width, h = src.height, c = src.channels;
  Img dst{W, H, c, {}};
  dst.data.resize(static_cast<std::size_t>(W) * H * c);
  const double sx = static_cast<double>(w) / W, sy = static_cast<double>(h) / H;
  const double top = sizeof(src.data[0]) == 1 ? 255 : 65535;
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x) {
      const double fx = std::clamp((x + 0.5) * sx - 0.5, 0.0, w - 1.0);
      const double fy = std::clamp((y + 0.5) * sy - 0.5, 0.0, h - 1.0);
      const int x0 = static_cast<int>(fx), y0 = static_cast<int>(fy);
      const int x1 = std::min(x0 + 1, w - 1), y1 = std::min(y0 + 1, h - 1);
      const double ax = fx - x0, ay = fy - y0;
      for (int k = 0; k < c; ++k) {
        const auto at = [&](int yy, int xx) {
          return static_cast<double>(src.data[(static_cast<std::size_t>(yy) * w + xx) * c + k]);
        };
        const double v = (1 - ay) * ((1 - ax) * at(y0, x0) + ax * at(y0, x1)) +
                         ay * ((1 - ax) * at(y1, x0) + ax * at(y1, x1));
        dst.data[(static_cast<std::size_t>(y) * W + x) * c + k] =
            static_cast<decltype(dst.data[0] + 0)>(std::clamp(std::round(v), 0.0, top));
      }
    }
  return dst;
}

}  // namespace tsfm::data
