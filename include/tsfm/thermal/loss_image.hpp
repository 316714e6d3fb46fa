// The images the thermal photometric loss sees (--thermal-loss-image). The network input is the
// same for all of them (N_NC); only the loss image changes.
//   raw         the representation of DatasetOptions::loss, this paper's N_CC by default
//   rearranged  the successor method's images (Shin et al., "Maximizing self-supervision from
//               thermal image for effective self-supervised learning of depth and ego-motion",
//               RA-L 2022; its code is ThermalMonoDepth), without the CLAHE:
//                 1. the frames of a sample (target and references) are clipped to a window they
//                    share, [mean of their minima, mean of their maxima], and scaled to [0, 1];
//                 2. one histogram of `bins` equal bins over all of them rearranges them: each
//                    bin's range is stretched to its share of the pixels, a piecewise-linear
//                    equalisation that is the same map for every frame of the sample
//   clahe       rearranged, then to 8 bits (truncated, as the published code casts) and through
//               OpenCV's CLAHE (8 x 8 tiles; clip 3 indoors and 2 outdoors, as published), / 255
// Each is then normalised (x - 0.45) / 0.225 like every loss image. One channel.
//
// Where this differs from the published transform (docs/loss-images.md):
//   - its loop over bins skips a bin that the frame at hand lacks without moving the running
//     offset on, so the frames of one sample can map the same value differently; here the map is
//     the joint one for every frame, as the method describes;
//   - values at the histogram's lower end, and past its last edge by float rounding, fall in no
//     bin there and become 0; here they belong to the end bins;
//   - a window of zero width (all frames flat at one value) gives 0 here, NaN there.
// The arithmetic is the published transform's, in float, operation for operation.
// clahe_u8 is OpenCV's CLAHE on 8-bit images, bit for bit (tests/test_loss_image.cpp holds
// OpenCV's own output).
#pragma once
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <string>
#include <vector>

#include "../core/error.hpp"
#include "../core/scene.hpp"
#include "../core/tensor.hpp"

namespace tsfm::thermal {

enum class LossImage { Raw, Rearranged, Clahe };

inline const char* loss_image_name(LossImage k) {
  switch (k) {
    case LossImage::Raw: return "raw";
    case LossImage::Rearranged: return "rearranged";
    case LossImage::Clahe: return "clahe";
  }
  return "?";
}

// "raw", "rearranged" or "clahe"; `what` names the flag or field in the error.
inline LossImage parse_loss_image(const std::string& s, const std::string& what) {
  for (LossImage k : {LossImage::Raw, LossImage::Rearranged, LossImage::Clahe})
    if (s == loss_image_name(k)) return k;
  throw Error(what + ": '" + s +
              "' is not a thermal loss image (expected raw, rearranged or clahe)");
}

struct LossImageOptions {
  LossImage kind = LossImage::Raw;
  int bins = 30;            // the rearrangement's histogram (published: 30)
  double clahe_clip = 3.0;  // OpenCV's clipLimit (published: 3 indoors, 2 outdoors)
  int clahe_tiles = 8;      // tiles a side (published: 8)

  // The published setting for a scene type.
  static LossImageOptions of(LossImage k, Scene s) {
    LossImageOptions o;
    o.kind = k;
    o.clahe_clip = s == Scene::Outdoor ? 2.0 : 3.0;
    return o;
  }
  void check_valid(const std::string& what) const {
    check(bins >= 2 && bins <= 4096, what, ": the rearrangement needs 2 to 4096 bins, got ", bins);
    check(std::isfinite(clahe_clip) && clahe_clip >= 0, what,
          ": the CLAHE clip limit must be finite and >= 0, got ", clahe_clip);
    check(clahe_tiles >= 1 && clahe_tiles <= 64, what, ": CLAHE needs 1 to 64 tiles a side, got ",
          clahe_tiles);
  }
};

namespace detail {
// A float product rounded to float and kept apart from what follows: the compiler may not fuse
// it into a multiply-add, which rounds once where OpenCV's build rounds twice.
inline float product(float a, float b) {
  volatile float p = a * b;
  return p;
}
}  // namespace detail

// Step 1: F frames of n values each clipped to their shared window and scaled to [0, 1]. In
// float, as the published transform computes it: the window's ends are float sums of the frames'
// minima and maxima over F.
inline std::vector<std::vector<float>> shared_window(const std::vector<const float*>& frames,
                                                     Index n) {
  check(!frames.empty() && n > 0, "shared_window: need at least one frame of at least one value");
  float lo = 0, hi = 0;
  for (const float* f : frames) {
    const auto [mn, mx] = std::minmax_element(f, f + n);
    lo += *mn, hi += *mx;
  }
  lo /= static_cast<float>(frames.size());
  hi /= static_cast<float>(frames.size());
  const float width = hi - lo;
  std::vector<std::vector<float>> out(frames.size(),
                                      std::vector<float>(static_cast<std::size_t>(n)));
  for (std::size_t k = 0; k < frames.size(); ++k)
    for (Index i = 0; i < n; ++i)
      out[k][static_cast<std::size_t>(i)] =
          width > 0 ? (std::clamp(frames[k][i], lo, hi) - lo) / width : 0.0f;
  return out;
}

namespace detail {
// The joint histogram of the frames and the map it gives, in float as the published transform
// computes them. Counts are binned as torch.histc bins, (v - lo) · bins / (hi - lo) truncated (the
// top value in the last bin); the map is bin by bin over (e_b, e_b+1], e_b = lo + w·b,
// w = (hi - lo) / bins:
//   v -> mul_b · v + add_b,  mul_b = share_b / w,  add_b = mul_b · -e_b + (lo + shares below b).
struct JointMap {
  float lo = 0, hi = 0, width = 0;
  std::vector<float> edge;      // [bins + 1]
  std::vector<float> mul, add;  // [bins]
  int bins() const { return static_cast<int>(mul.size()); }
  // The bin whose (e_b, e_b+1] holds v; values at lo go to bin 0 and past the last edge (float
  // rounding) to the last bin.
  int bin(float v) const {
    const int last = bins() - 1;
    int b = std::clamp(static_cast<int>((v - lo) / width), 0, last);
    while (b > 0 && v <= edge[static_cast<std::size_t>(b)]) --b;
    while (b < last && v > edge[static_cast<std::size_t>(b) + 1]) ++b;
    return b;
  }
};

inline JointMap joint_map(const std::vector<std::vector<float>>& frames, int bins) {
  JointMap m;
  m.lo = frames[0][0], m.hi = frames[0][0];
  std::size_t total = 0;
  for (const auto& f : frames) {
    const auto [mn, mx] = std::minmax_element(f.begin(), f.end());
    m.lo = std::min(m.lo, *mn), m.hi = std::max(m.hi, *mx);
    total += f.size();
  }
  m.width = (m.hi - m.lo) / static_cast<float>(bins);
  if (!(m.width > 0)) return m;
  std::vector<std::size_t> count(static_cast<std::size_t>(bins), 0);
  const float range = m.hi - m.lo;
  for (const auto& f : frames)
    for (float v : f) {
      const int b = static_cast<int>(product(v - m.lo, static_cast<float>(bins)) / range);
      ++count[static_cast<std::size_t>(std::clamp(b, 0, bins - 1))];
    }
  m.edge.resize(static_cast<std::size_t>(bins) + 1);
  for (int b = 0; b <= bins; ++b)
    m.edge[static_cast<std::size_t>(b)] = m.lo + product(m.width, static_cast<float>(b));
  m.mul.resize(static_cast<std::size_t>(bins));
  m.add.resize(static_cast<std::size_t>(bins));
  float offset = m.lo;
  const float all = static_cast<float>(total);
  for (int b = 0; b < bins; ++b) {
    const std::size_t u = static_cast<std::size_t>(b);
    const float share = static_cast<float>(count[u]) / all;
    m.mul[u] = share / m.width;
    m.add[u] = product(m.mul[u], -m.edge[u]) + offset;
    offset += share;
  }
  return m;
}
}  // namespace detail

// Step 2: the frames rearranged in place by their joint histogram: each bin's range becomes as
// wide as its share of all the frames' pixels, the shares stacked from lo, so the map is
// continuous, non-decreasing and the same for every frame. Frames that are all one value
// become 0.
inline void rearrange(std::vector<std::vector<float>>& frames, int bins) {
  check(!frames.empty() && !frames[0].empty(), "rearrange: need at least one non-empty frame");
  for (const auto& f : frames)
    check(f.size() == frames[0].size(), "rearrange: frames of ", f.size(), " and ",
          frames[0].size(), " values");
  check(bins >= 1, "rearrange: need at least one bin, got ", bins);
  const detail::JointMap m = detail::joint_map(frames, bins);
  if (!(m.width > 0)) {
    for (auto& f : frames) std::fill(f.begin(), f.end(), 0.0f);
    return;
  }
  for (auto& f : frames)
    for (float& v : f) {
      const std::size_t b = static_cast<std::size_t>(m.bin(v));
      v = detail::product(m.mul[b], v) + m.add[b];
    }
}

// The same map written as the published transform writes it: for each bin a mask of the values
// in (e_b, e_b+1], its scale and shift applied under the mask, the masks summed - with the
// running offset moved on for every bin, and the values at lo and past the last edge in the end
// bins. For the tests.
inline void rearrange_naive(std::vector<std::vector<float>>& frames, int bins) {
  const detail::JointMap m = detail::joint_map(frames, bins);
  for (auto& f : frames) {
    std::vector<float> mul(f.size(), 0.0f), add(f.size(), 0.0f);
    for (int b = 0; b < bins && m.width > 0; ++b) {
      const std::size_t u = static_cast<std::size_t>(b);
      const float e0 = b == 0 ? -INFINITY : m.edge[u];
      const float e1 = b == bins - 1 ? INFINITY : m.edge[u + 1];
      for (std::size_t i = 0; i < f.size(); ++i)
        if (f[i] > e0 && f[i] <= e1) mul[i] += m.mul[u], add[i] += m.add[u];
    }
    for (std::size_t i = 0; i < f.size(); ++i) f[i] = detail::product(mul[i], f[i]) + add[i];
  }
}

// OpenCV's CLAHE (cv::createCLAHE(clip, {tiles_x, tiles_y})->apply) on an 8-bit H x W image:
// the image, padded at its bottom and right by reflection (BORDER_REFLECT_101) to whole tiles when
// it does not divide, gives each tile a 256-bin histogram; counts above
// max(1, int(clip · tile area / 256)) are cut and spread evenly over all bins, the remainder one
// each from bin 0 at a stride of 256 / remainder; each tile's cumulative histogram · 255 / area,
// rounded, is its lookup table; and each pixel interpolates bilinearly between the tables of the
// four tiles whose centres surround it (in float, as OpenCV does). clip 0: no clipping.
inline std::vector<std::uint8_t> clahe_u8(const std::uint8_t* src, int H, int W, double clip,
                                          int tiles_x, int tiles_y) {
  check(tiles_x >= 1 && tiles_y >= 1 && W >= tiles_x && H >= tiles_y, "clahe: a ", W, " x ", H,
        " image cannot have ", tiles_x, " x ", tiles_y, " tiles");
  check(std::isfinite(clip) && clip >= 0, "clahe: the clip limit must be finite and >= 0, got ",
        clip);
  constexpr int kBins = 256;
  // The padded size. As OpenCV pads: nothing when both sides divide into the tiles, else each
  // side by tiles - side % tiles, a whole tile where that side divides. Rows and columns past the
  // image reflect about its last one, again and again where the padding is the longer.
  const bool divides = W % tiles_x == 0 && H % tiles_y == 0;
  const int PW = divides ? W : W + tiles_x - W % tiles_x;
  const int PH = divides ? H : H + tiles_y - H % tiles_y;
  const auto reflect = [](int i, int n) {
    if (n == 1) return 0;
    while (i >= n || i < 0) i = i >= n ? 2 * (n - 1) - i : -i;
    return i;
  };
  const int tw = PW / tiles_x, th = PH / tiles_y, area = tw * th;
  const float lut_scale = static_cast<float>(kBins - 1) / static_cast<float>(area);
  int limit = 0;
  if (clip > 0) limit = std::max(static_cast<int>(clip * area / kBins), 1);
  std::vector<std::uint8_t> lut(static_cast<std::size_t>(tiles_x) * tiles_y * kBins);
  for (int ty = 0; ty < tiles_y; ++ty)
    for (int tx = 0; tx < tiles_x; ++tx) {
      int hist[kBins] = {};
      for (int y = ty * th; y < (ty + 1) * th; ++y) {
        const std::uint8_t* row = src + static_cast<std::size_t>(reflect(y, H)) * W;
        for (int x = tx * tw; x < (tx + 1) * tw; ++x) ++hist[row[reflect(x, W)]];
      }
      if (limit > 0) {
        int cut = 0;
        for (int& c : hist)
          if (c > limit) cut += c - limit, c = limit;
        const int each = cut / kBins;
        int rest = cut - each * kBins;
        for (int& c : hist) c += each;
        if (rest > 0) {
          const int stride = std::max(kBins / rest, 1);
          for (int i = 0; i < kBins && rest > 0; i += stride, --rest) ++hist[i];
        }
      }
      std::uint8_t* t = lut.data() + (static_cast<std::size_t>(ty) * tiles_x + tx) * kBins;
      int sum = 0;
      for (int i = 0; i < kBins; ++i) {
        sum += hist[i];
        const long r = std::lrint(static_cast<float>(sum) * lut_scale);
        t[i] = static_cast<std::uint8_t>(std::clamp(r, 0L, 255L));
      }
    }
  // Where each column and row sits between tile centres, in float.
  struct Tap {
    int t0, t1;
    float a, a1;  // weights of t1 and t0
  };
  const auto taps = [](int n, int tile, int tiles) {
    std::vector<Tap> v(static_cast<std::size_t>(n));
    const float inv = 1.0f / static_cast<float>(tile);
    for (int i = 0; i < n; ++i) {
      const float f = detail::product(static_cast<float>(i), inv) - 0.5f;
      const int t0 = static_cast<int>(std::floor(f));
      Tap& p = v[static_cast<std::size_t>(i)];
      p.a = f - static_cast<float>(t0);
      p.a1 = 1.0f - p.a;
      p.t0 = std::max(t0, 0);
      p.t1 = std::min(t0 + 1, tiles - 1);
    }
    return v;
  };
  const std::vector<Tap> cx = taps(W, tw, tiles_x), cy = taps(H, th, tiles_y);
  std::vector<std::uint8_t> dst(static_cast<std::size_t>(H) * W);
  for (int y = 0; y < H; ++y) {
    const Tap& r = cy[static_cast<std::size_t>(y)];
    const std::uint8_t* l0 = lut.data() + static_cast<std::size_t>(r.t0) * tiles_x * kBins;
    const std::uint8_t* l1 = lut.data() + static_cast<std::size_t>(r.t1) * tiles_x * kBins;
    for (int x = 0; x < W; ++x) {
      const Tap& c = cx[static_cast<std::size_t>(x)];
      const int v = src[static_cast<std::size_t>(y) * W + x];
      const std::size_t i0 = static_cast<std::size_t>(c.t0) * kBins + v;
      const std::size_t i1 = static_cast<std::size_t>(c.t1) * kBins + v;
      using detail::product;
      const float top = product(l0[i0], c.a1) + product(l0[i1], c.a);
      const float bottom = product(l1[i0], c.a1) + product(l1[i1], c.a);
      const float res = product(top, r.a1) + product(bottom, r.a);
      dst[static_cast<std::size_t>(y) * W + x] =
          static_cast<std::uint8_t>(std::clamp(std::lrint(res), 0L, 255L));
    }
  }
  return dst;
}

// The loss images of a sample's frames (raw counts on the H x W grid, in view order), in [0, 1]
// before normalisation, by o.kind (Rearranged or Clahe; Raw is DatasetOptions::loss's).
inline std::vector<std::vector<float>> loss_images(const std::vector<const float*>& raws, int H,
                                                   int W, const LossImageOptions& o) {
  check(o.kind != LossImage::Raw, "loss_images: 'raw' is a representation's image, not made here");
  o.check_valid("loss_images");
  const Index n = static_cast<Index>(H) * W;
  std::vector<std::vector<float>> f = shared_window(raws, n);
  rearrange(f, o.bins);
  if (o.kind == LossImage::Clahe)
    for (auto& im : f) {
      std::vector<std::uint8_t> u8(im.size());
      for (std::size_t i = 0; i < im.size(); ++i)
        u8[i] = static_cast<std::uint8_t>(std::clamp(im[i] * 255.0f, 0.0f, 255.0f));
      const std::vector<std::uint8_t> eq =
          clahe_u8(u8.data(), H, W, o.clahe_clip, o.clahe_tiles, o.clahe_tiles);
      for (std::size_t i = 0; i < im.size(); ++i) im[i] = static_cast<float>(eq[i]) / 255.0f;
    }
  return f;
}

}  // namespace tsfm::thermal
