// Pictures drawn without a plotting library: an RGB canvas with lines, discs and 5 x 7 bitmap
// text, and line charts on it (the trainer's curves.png, scripts/demo's comparison of models).
// A chart is a panel with a title, axes at round ticks with their labels, a legend, and its
// series as polylines through their finite points (a non-finite value leaves a gap). Panels are
// laid out in a grid.
#pragma once
#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <string>
#include <vector>

#include "../core/error.hpp"
#include "../io/image.hpp"
#include "detail/font5x7.hpp"

namespace tsfm::eval {

using Rgb8 = std::array<std::uint8_t, 3>;

namespace detail {
struct Canvas {
  io::Image8 img;

  static Canvas blank(int width, int height, const Rgb8& c) {
    Canvas cv{{width, height, 3, {}}};
    cv.img.data.resize(static_cast<std::size_t>(width) * height * 3);
    for (std::size_t i = 0; i < cv.img.data.size(); ++i) cv.img.data[i] = c[i % 3];
    return cv;
  }
  void set(int x, int y, const Rgb8& c) {
    if (x < 0 || y < 0 || x >= img.width || y >= img.height) return;
    std::uint8_t* p = &img.data[(static_cast<std::size_t>(y) * img.width + x) * 3];
    p[0] = c[0], p[1] = c[1], p[2] = c[2];
  }
  void disc(double x, double y, double r, const Rgb8& c) {
    for (int v = static_cast<int>(std::floor(y - r)); v <= static_cast<int>(std::ceil(y + r)); ++v)
      for (int u = static_cast<int>(std::floor(x - r)); u <= static_cast<int>(std::ceil(x + r));
           ++u)
        if ((u - x) * (u - x) + (v - y) * (v - y) <= r * r) set(u, v, c);
  }
  // A segment r pixels thick, stamped every quarter pixel.
  void line(double x0, double y0, double x1, double y1, double r, const Rgb8& c) {
    const int n = std::max(1, static_cast<int>(std::ceil(4 * std::hypot(x1 - x0, y1 - y0))));
    for (int k = 0; k <= n; ++k) {
      const double a = static_cast<double>(k) / n;
      disc(x0 + a * (x1 - x0), y0 + a * (y1 - y0), r, c);
    }
  }
  void hline(int x0, int x1, int y, const Rgb8& c) {
    for (int x = x0; x <= x1; ++x) set(x, y, c);
  }
  void vline(int x, int y0, int y1, const Rgb8& c) {
    for (int y = y0; y <= y1; ++y) set(x, y, c);
  }
  // Text with its top-left corner at (x, y), each font pixel `scale` x `scale`.
  void text(int x, int y, const std::string& s, const Rgb8& c, int scale) {
    for (std::size_t k = 0; k < s.size(); ++k) {
      const auto& g = glyph(s[k]);
      const int gx = x + static_cast<int>(k) * (kGlyphWidth + 1) * scale;
      for (int row = 0; row < kGlyphHeight; ++row)
        for (int col = 0; col < kGlyphWidth; ++col)
          if (g[static_cast<std::size_t>(row)] & (0x10 >> col))
            for (int dy = 0; dy < scale; ++dy)
              for (int dx = 0; dx < scale; ++dx)
                set(gx + col * scale + dx, y + row * scale + dy, c);
    }
  }
};

// The width of text in pixels: glyphs 5 wide with 1 between.
inline int text_width(const std::string& s, int scale) {
  return s.empty() ? 0 : (static_cast<int>(s.size()) * (kGlyphWidth + 1) - 1) * scale;
}
}  // namespace detail

// A round tick spacing (1, 2 or 5 times a power of ten) giving about `ticks` ticks over extent.
inline double tick_step(double extent, int ticks = 5) {
  if (!(extent > 0) || !std::isfinite(extent)) return 1;
  const double raw = extent / std::max(ticks, 1), p = std::pow(10.0, std::floor(std::log10(raw)));
  double best = p;
  for (double m : {2.0, 5.0, 10.0})
    if (std::abs(std::log(m * p / raw)) < std::abs(std::log(best / raw))) best = m * p;
  return best;
}

// A tick's label: at most 4 significant digits, no "-0".
inline std::string tick_label(double v, double step) {
  if (std::abs(v) < 1e-9 * step) v = 0;
  char b[32];
  std::snprintf(b, sizeof b, "%.4g", v);
  return b;
}

// The mean of the last `window` finite values up to each point (non-finite points stay gaps).
inline std::vector<double> moving_average(const std::vector<double>& y, int window) {
  check(window >= 1, "moving_average: the window must be at least 1, got ", window);
  std::vector<double> out(y.size(), NAN);
  std::vector<double> recent;
  std::size_t head = 0;
  double sum = 0;
  for (std::size_t i = 0; i < y.size(); ++i) {
    if (!std::isfinite(y[i])) continue;
    recent.push_back(y[i]);
    sum += y[i];
    if (recent.size() - head > static_cast<std::size_t>(window)) sum -= recent[head++];
    // Summed afresh now and then, so that rounding does not drift over long runs.
    if ((recent.size() & 1023) == 0) {
      sum = 0;
      for (std::size_t k = head; k < recent.size(); ++k) sum += recent[k];
    }
    out[i] = sum / static_cast<double>(recent.size() - head);
  }
  return out;
}

// Matplotlib's tab10 colours, by index (cycled).
inline Rgb8 series_colour(int i) {
  static const Rgb8 c[10] = {{31, 119, 180},  {255, 127, 14}, {44, 160, 44},   {214, 39, 40},
                             {148, 103, 189}, {140, 86, 75},  {227, 119, 194}, {127, 127, 127},
                             {188, 189, 34},  {23, 190, 207}};
  return c[((i % 10) + 10) % 10];
}

// The colour c washed towards white (a raw series behind its smoothed one).
inline Rgb8 faint(const Rgb8& c, double amount = 0.7) {
  Rgb8 f;
  for (int k = 0; k < 3; ++k)
    f[static_cast<std::size_t>(k)] = static_cast<std::uint8_t>(std::lround(
        c[static_cast<std::size_t>(k)] + amount * (255 - c[static_cast<std::size_t>(k)])));
  return f;
}

struct Series {
  std::string label;  // empty: not in the legend
  std::vector<double> x, y;
  Rgb8 colour = series_colour(0);
  double thickness = 1.0;  // the line's radius in pixels
  bool markers = false;    // a disc at each point (for few points, e.g. per epoch)
};

struct Chart {
  std::string title, x_label;
  std::vector<Series> series;
};

struct ChartOptions {
  int columns = 2;
  int panel_width = 560, panel_height = 340;
  int text_scale = 2;
};

namespace chart_colour {
inline constexpr Rgb8 kBackground{255, 255, 255};
inline constexpr Rgb8 kGrid{230, 230, 230};
inline constexpr Rgb8 kAxis{120, 120, 120};
inline constexpr Rgb8 kText{40, 40, 40};
}  // namespace chart_colour

namespace detail {
// Draws one chart into the panel whose top-left corner is (ox, oy).
inline void draw_chart(Canvas& cv, const Chart& ch, int ox, int oy, const ChartOptions& o) {
  namespace pc = chart_colour;
  const int s = o.text_scale, line_h = kGlyphHeight * s;
  const int left = 8 * (kGlyphWidth + 1) * s, right = 3 * (kGlyphWidth + 1) * s, top = line_h + 14,
            bottom = 2 * line_h + 16;
  const int x0 = ox + left, x1 = ox + o.panel_width - right;
  const int y0 = oy + top, y1 = oy + o.panel_height - bottom;
  cv.text(x0, oy + 6, ch.title, pc::kText, s);
  if (!ch.x_label.empty())
    cv.text((x0 + x1 - text_width(ch.x_label, s)) / 2, y1 + line_h + 10, ch.x_label, pc::kText, s);
  // The data's extent.
  double xa = INFINITY, xb = -INFINITY, ya = INFINITY, yb = -INFINITY;
  for (const Series& sr : ch.series) {
    check(sr.x.size() == sr.y.size(), "plot: series '", sr.label, "' of chart '", ch.title,
          "' has ", sr.x.size(), " x and ", sr.y.size(), " y values");
    for (std::size_t i = 0; i < sr.x.size(); ++i)
      if (std::isfinite(sr.x[i]) && std::isfinite(sr.y[i])) {
        xa = std::min(xa, sr.x[i]), xb = std::max(xb, sr.x[i]);
        ya = std::min(ya, sr.y[i]), yb = std::max(yb, sr.y[i]);
      }
  }
  cv.hline(x0, x1, y1, pc::kAxis);
  cv.vline(x0, y0, y1, pc::kAxis);
  if (!(xa <= xb)) {
    const std::string none = "no data yet";
    cv.text((x0 + x1 - text_width(none, s)) / 2, (y0 + y1) / 2, none, pc::kAxis, s);
    return;
  }
  if (xb - xa < 1e-12 * std::max(1.0, std::abs(xa))) xa -= 0.5, xb += 0.5;
  const double pad = 0.06 * (yb - ya);
  if (yb - ya < 1e-12 * std::max(1.0, std::abs(ya))) {
    const double d = std::max(0.5 * std::abs(ya), 1e-3);
    ya -= d, yb += d;
  } else {
    ya -= pad, yb += pad;
  }
  const auto px = [&](double x) { return x0 + (x - xa) / (xb - xa) * (x1 - x0); };
  const auto py = [&](double y) { return y1 - (y - ya) / (yb - ya) * (y1 - y0); };
  // Grid and ticks.
  const double sx = tick_step(xb - xa, 5), sy = tick_step(yb - ya, 5);
  for (double k = std::ceil(xa / sx); k * sx <= xb + 1e-9 * sx; ++k) {
    const int p = static_cast<int>(std::lround(px(k * sx)));
    cv.vline(p, y0, y1 - 1, pc::kGrid);
    cv.vline(p, y1, y1 + 4, pc::kAxis);
    const std::string l = tick_label(k * sx, sx);
    cv.text(p - text_width(l, s) / 2, y1 + 7, l, pc::kText, s);
  }
  for (double k = std::ceil(ya / sy); k * sy <= yb + 1e-9 * sy; ++k) {
    const int p = static_cast<int>(std::lround(py(k * sy)));
    cv.hline(x0 + 1, x1, p, pc::kGrid);
    cv.hline(x0 - 4, x0, p, pc::kAxis);
    const std::string l = tick_label(k * sy, sy);
    cv.text(x0 - 7 - text_width(l, s), p - line_h / 2, l, pc::kText, s);
  }
  // Series, in order (later ones on top).
  for (const Series& sr : ch.series) {
    bool have = false;
    double qx = 0, qy = 0;
    for (std::size_t i = 0; i < sr.x.size(); ++i) {
      if (!(std::isfinite(sr.x[i]) && std::isfinite(sr.y[i]))) {
        have = false;
        continue;
      }
      const double X = px(sr.x[i]), Y = py(sr.y[i]);
      if (have) cv.line(qx, qy, X, Y, sr.thickness, sr.colour);
      if (sr.markers) cv.disc(X, Y, 2.5 * sr.thickness + 1, sr.colour);
      qx = X, qy = Y, have = true;
    }
  }
  // Legend, top right inside the axes, on a white box.
  int widest = 0, entries = 0;
  for (const Series& sr : ch.series)
    if (!sr.label.empty()) widest = std::max(widest, text_width(sr.label, s)), ++entries;
  if (entries > 0)
    for (int y = y0 + 2; y < y0 + 10 + entries * (line_h + 6); ++y)
      cv.hline(x1 - 44 - widest, x1 - 2, y, pc::kBackground);
  int ly = y0 + 6;
  for (const Series& sr : ch.series) {
    if (sr.label.empty()) continue;
    const int lx = x1 - 8 - widest;
    cv.line(lx - 26, ly + line_h / 2, lx - 6, ly + line_h / 2, 1.5, sr.colour);
    cv.text(lx, ly, sr.label, pc::kText, s);
    ly += line_h + 6;
  }
}
}  // namespace detail

// The charts in a grid of o.columns, one panel each, row by row.
inline io::Image8 plot_charts(const std::vector<Chart>& charts, const ChartOptions& o = {}) {
  check(!charts.empty(), "plot_charts: no charts");
  check(o.columns >= 1 && o.text_scale >= 1 && o.text_scale <= 8, "plot_charts: ", o.columns,
        " columns and text scale ", o.text_scale, " (need at least 1 column, scale 1 to 8)");
  const int s = o.text_scale;
  check(o.panel_width >= 16 * (detail::kGlyphWidth + 1) * s &&
            o.panel_height >= 8 * detail::kGlyphHeight * s && o.panel_width <= 8192 &&
            o.panel_height <= 8192,
        "plot_charts: a ", o.panel_width, " x ", o.panel_height,
        " panel is too small or too large ", "for text scale ", s);
  const int cols = std::min<int>(o.columns, static_cast<int>(charts.size()));
  const int rows = (static_cast<int>(charts.size()) + cols - 1) / cols;
  detail::Canvas cv =
      detail::Canvas::blank(cols * o.panel_width, rows * o.panel_height, chart_colour::kBackground);
  for (std::size_t i = 0; i < charts.size(); ++i)
    detail::draw_chart(cv, charts[i], static_cast<int>(i % cols) * o.panel_width,
                       static_cast<int>(i / cols) * o.panel_height, o);
  return std::move(cv.img);
}

}  // namespace tsfm::eval
