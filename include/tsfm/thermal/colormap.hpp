// Colour maps as matplotlib applies them: a 256-entry table, x in [0, 1] picks entry
// floor(256·x) (x = 1 picks the last), x < 0 the first entry and x > 1 the last (matplotlib's
// default under/over colours), NaN black. jet is built from matplotlib's segment data the way
// matplotlib builds its lookup table, so it matches to the last bit; magma is matplotlib's listed
// table (magma_table.hpp). jet colourises thermal (N_CC); magma draws disparity pictures.
#pragma once
#include <algorithm>
#include <array>
#include <cmath>

#include "../core/parallel.hpp"
#include "../core/tensor.hpp"
#include "magma_table.hpp"

namespace tsfm::thermal {

enum class Colormap { Jet, Magma };

using ColorTable = std::array<std::array<double, 3>, 256>;

namespace detail {
struct Segment {
  double x, y0, y1;
};

// matplotlib's _create_lookup_table(256, segments): piecewise-linear between the anchors, sampled
// at x_i = 255 · (i · (1/255)) in table units (numpy's linspace), clipped to [0, 1].
template <std::size_t K>
void segment_lut(const std::array<Segment, K>& s, ColorTable& lut, int channel) {
  constexpr int N = 256;
  lut[0][channel] = s[0].y1;
  lut[N - 1][channel] = s[K - 1].y0;
  const double step = 1.0 / (N - 1);
  for (int i = 1; i < N - 1; ++i) {
    const double xi = (N - 1) * (i * step);
    std::size_t k = 0;  // searchsorted, side left: the first anchor with x >= xi
    while (k < K && s[k].x * (N - 1) < xi) ++k;
    const double x0 = s[k - 1].x * (N - 1), x1 = s[k].x * (N - 1);
    const double d = (xi - x0) / (x1 - x0);
    lut[i][channel] = std::clamp(d * (s[k].y0 - s[k - 1].y1) + s[k - 1].y1, 0.0, 1.0);
  }
}

inline ColorTable make_jet() {
  ColorTable t{};
  segment_lut<5>({{{0, 0, 0}, {0.35, 0, 0}, {0.66, 1, 1}, {0.89, 1, 1}, {1, 0.5, 0.5}}}, t, 0);
  segment_lut<6>({{{0, 0, 0}, {0.125, 0, 0}, {0.375, 1, 1}, {0.64, 1, 1}, {0.91, 0, 0}, {1, 0, 0}}},
                 t, 1);
  segment_lut<5>({{{0, 0.5, 0.5}, {0.11, 1, 1}, {0.34, 1, 1}, {0.65, 0, 0}, {1, 0, 0}}}, t, 2);
  return t;
}

inline ColorTable make_magma() {
  ColorTable t{};
  for (int i = 0; i < 256; ++i)
    for (int c = 0; c < 3; ++c) t[i][c] = tsfm::detail::kMagma[i][c];
  return t;
}
}  // namespace detail

inline const ColorTable& color_table(Colormap m) {
  static const ColorTable jet = detail::make_jet(), magma = detail::make_magma();
  return m == Colormap::Jet ? jet : magma;
}

// The table entry matplotlib picks for x, or -1 for NaN. The product 256·x is formed in T, as
// matplotlib forms it in the array's dtype.
template <class T>
int colormap_index(T x) {
  if (std::isnan(x)) return -1;
  const T v = x * T(256);
  if (v < T(0)) return 0;
  if (v >= T(255)) return 255;
  return static_cast<int>(v);
}

// Colourises n values into three planes: out[c·n + i] is channel c of x[i].
template <class T>
void apply_colormap(Colormap m, const T* x, Index n, T* out) {
  const ColorTable& t = color_table(m);
  for (Index i = 0; i < n; ++i) {
    const int k = colormap_index(x[i]);
    for (int c = 0; c < 3; ++c) out[c * n + i] = k < 0 ? T(0) : static_cast<T>(t[k][c]);
  }
}

// x (N, 1, H, W) -> (N, 3, H, W).
template <class T>
Tensor<T> colorize(const Tensor<T>& x, Colormap m) {
  check_rank4(x, "colorize", "x");
  check(x.c() == 1, "colorize: x must have 1 channel, got ", x.shape().str());
  Tensor<T> out({x.n(), 3, x.h(), x.w()});
  const Index hw = x.h() * x.w();
  parallel_for(
      x.n(), [&](Index n) { apply_colormap(m, x.data() + n * hw, hw, out.data() + n * 3 * hw); },
      x.numel() * 4);
  return out;
}

}  // namespace tsfm::thermal
