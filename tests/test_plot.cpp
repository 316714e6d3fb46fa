// Pictures of learning: the bitmap text, the charts (ticks, gaps, legends, bad input) and the
// trainer's curves.png built from its logs.
#include <doctest/doctest.h>

#include <bitset>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <string>
#include <tsfm/eval/figures.hpp>
#include <tsfm/eval/plot.hpp>
#include <tsfm/train/curves.hpp>
#include <vector>

#include "test_util.hpp"

// Its own namespace: the tests of a layer compile as one translation unit.
namespace test_plot {

using namespace tsfm;
using eval::Rgb8;

namespace {
Rgb8 at(const io::Image8& im, int x, int y) {
  const std::uint8_t* p = &im.data[(static_cast<std::size_t>(y) * im.width + x) * 3];
  return {p[0], p[1], p[2]};
}
std::size_t count(const io::Image8& im, const Rgb8& c) {
  std::size_t n = 0;
  for (int y = 0; y < im.height; ++y)
    for (int x = 0; x < im.width; ++x) n += at(im, x, y) == c;
  return n;
}
}  // namespace

TEST_CASE("text: each glyph's pixels, scaled, at its place") {
  const Rgb8 white{255, 255, 255}, ink{0, 0, 0};
  eval::detail::Canvas cv = eval::detail::Canvas::blank(40, 20, white);
  cv.text(2, 3, "1A", ink, 2);
  std::size_t bits = 0;
  for (char c : std::string("1A"))
    for (std::uint8_t row : eval::detail::glyph(c)) bits += std::bitset<8>(row).count();
  CHECK(count(cv.img, ink) == 4 * bits);
  // '1' has its top row's middle pixel set (0x04): font column 2, scaled 2 -> x 6..7, y 3..4.
  CHECK(at(cv.img, 6, 3) == ink);
  CHECK(at(cv.img, 7, 4) == ink);
  CHECK(at(cv.img, 2, 3) == white);
  // 'A' starts one glyph and one gap on: x = 2 + 6 * 2.
  CHECK(at(cv.img, 2 + 12 + 2, 3) == ink);  // its top row 0x0E: column 1
  CHECK(eval::detail::text_width("1A", 2) == 22);
  // Outside ASCII: '?'.
  CHECK(&eval::detail::glyph('\x80') == &eval::detail::glyph('?'));
}

TEST_CASE("ticks, labels and the moving average") {
  CHECK(eval::tick_step(10, 5) == 2);
  CHECK(eval::tick_step(0.37, 5) == doctest::Approx(0.1));  // 0.074 a tick: 0.1 is nearer than 0.05
  CHECK(eval::tick_step(0, 5) == 1);
  CHECK(eval::tick_label(-1e-17, 0.1) == "0");
  CHECK(eval::tick_label(0.25, 0.05) == "0.25");
  CHECK(eval::tick_label(12345.0, 1000) == "1.234e+04");
  const std::vector<double> y{1, 3, NAN, 5, 7};
  const std::vector<double> m = eval::moving_average(y, 2);
  CHECK(m[0] == 1);
  CHECK(m[1] == 2);
  CHECK(std::isnan(m[2]));
  CHECK(m[3] == 4);  // 3 and 5: the gap is skipped
  CHECK(m[4] == 6);
  CHECK_THROWS_WITH(eval::moving_average(y, 0),
                    "moving_average: the window must be at least 1, got 0");
}

TEST_CASE("plot_charts: the grid, series in their colours, gaps at non-finite points") {
  eval::ChartOptions o;
  o.panel_width = 400, o.panel_height = 300;
  const Rgb8 red{214, 39, 40}, blue{31, 119, 180};
  eval::Chart a;
  a.title = "a";
  // Two pieces: x 0..1 and x 3..4, a NaN between them.
  a.series.push_back({"", {0, 1, 2, 3, 4}, {0, 1, NAN, 1, 0}, red, 1.0, false});
  eval::Chart b;
  b.title = "b";
  b.series.push_back({"model", {1, 2, 3}, {0.3, 0.2, 0.1}, blue, 1.0, true});
  eval::Chart empty;
  empty.title = "nothing";
  const io::Image8 im = eval::plot_charts({a, b, empty}, o);
  CHECK(im.width == 800);
  CHECK(im.height == 600);
  CHECK(count(im, red) > 100);
  CHECK(count(im, blue) > 100);
  // The gap: along the plot's middle height, no red between the two pieces (x 1.2 .. 2.8).
  const int left = 8 * 6 * 2, right = 3 * 6 * 2, x0 = left, x1 = 400 - right;
  const auto px = [&](double x) { return int(std::lround(x0 + x / 4.0 * (x1 - x0))); };
  bool red_in_gap = false;
  for (int x = px(1.2); x <= px(2.8); ++x)
    for (int y = 0; y < 300; ++y) red_in_gap = red_in_gap || at(im, x, y) == red;
  CHECK_FALSE(red_in_gap);
  // The empty chart's panel (bottom left) has text but no series colour.
  bool colour = false;
  for (int y = 300; y < 600; ++y)
    for (int x = 0; x < 400; ++x) colour = colour || at(im, x, y) == red || at(im, x, y) == blue;
  CHECK_FALSE(colour);
  // Bad input is named.
  eval::Chart bad;
  bad.title = "bad";
  bad.series.push_back({"s", {1, 2}, {1}, red, 1.0, false});
  CHECK_THROWS_WITH(eval::plot_charts({bad}, o),
                    "plot: series 's' of chart 'bad' has 2 x and 1 y values");
  CHECK_THROWS_WITH(eval::plot_charts({}, o), "plot_charts: no charts");
  o.panel_width = 20;
  CHECK_THROWS_WITH(eval::plot_charts({a}, o), doctest::Contains("panel is too small"));
}

TEST_CASE("learning_charts: the logs' terms per step and validation per epoch") {
  const std::string full =
      "step,epoch,iter,loss,rec_T,gc_T,rec_V,gc_V,smooth,valid_T,valid_V,lambda_V,skipped\n"
      "1,0,1,0.5,0.4,0.1,0,0,0.01,1,1,0,0\n"
      "2,0,2,nan,nan,nan,0,0,nan,1,1,0,1\n"
      "3,1,1,0.4,0.3,0.1,0,0,0.01,1,1,0,0\n"
      "4,1,2,0.3";  // a row cut short by a kill
  const std::string summary =
      "epoch,step,train_loss,abs_rel,sq_rel,rms,rms_log,a1,a2,a3,ate,re,const_abs_rel,"
      "skipped_steps,is_best\n"
      "1,2,0.5,0.3,0.1,1,0.3,0.5,0.7,0.8,0.07,0.01,0.4,1,1\n"
      "2,4,0.35,0.25,0.1,1,0.3,0.5,0.7,0.8,0.05,0.01,0.4,0,1\n";
  const train::CsvColumns cols = train::parse_csv_columns(full);
  REQUIRE(cols.column("loss"));
  CHECK(cols.column("loss")->size() == 3);  // the torn row is left out
  CHECK(std::isnan((*cols.column("loss"))[1]));
  const std::vector<eval::Chart> ch = train::learning_charts(full, summary);
  REQUIRE(ch.size() == 6);
  CHECK(ch[0].title == "training loss");
  CHECK(ch[0].series.size() == 2);  // raw and its average
  CHECK(ch[1].series.size() == 2);  // rec_T only: rec_V is all zero (thermal mode)
  CHECK(ch[1].series[1].label == "rec_T");
  CHECK(ch[4].title == "validation AbsRel");
  REQUIRE(ch[4].series.size() == 2);
  CHECK(ch[4].series[1].label == "constant");
  CHECK(ch[4].series[0].y == std::vector<double>{0.3, 0.25});
  CHECK(ch[5].series[0].y == std::vector<double>{0.07, 0.05});
  // Without ground truth: the validation loss.
  const std::vector<eval::Chart> nogt = train::learning_charts(
      full,
      "epoch,step,train_loss,val_loss,val_rec_T,val_rec_V,skipped_steps,is_best\n"
      "1,2,0.5,0.6,0.5,0.1,1,1\n");
  CHECK(nogt[4].title == "validation loss");
  CHECK(nogt[5].series.size() == 2);
  // Empty logs (a run killed in its first epoch) draw empty panels, not an error.
  CHECK(train::learning_charts("", "").size() == 6);
  CHECK(eval::plot_charts(train::learning_charts("", "")).width == 1120);
}

TEST_CASE("frame_figure: RGB, thermal input, ground truth and each model's depth, labelled") {
  nn::DispResNet<float> thermal_net(1, 3), rgb_net(3, 4);
  eval::FrameFigureOptions o;
  o.data.height = 64, o.data.width = 96;
  o.zoom = 2;
  const std::string root = test::data_path("sample");
  const io::Image8 im = eval::frame_figure(root, "indoor_dark_slow_00", 1,
                                           {{"T", &thermal_net}, {"RGB net", &rgb_net}}, o);
  // Five panels of 192 x 128, 8 px apart and around, under labels 16 + 10 px high.
  CHECK(im.width == 5 * 192 + 6 * 8);
  CHECK(im.height == 128 + 26 + 16);
  // The ground-truth panel (the third) is drawn through magma: not all one grey.
  const int x0 = 8 + 2 * (192 + 8), y0 = 8 + 26;
  std::size_t grey = 0, total = 0;
  for (int y = y0; y < y0 + 128; ++y)
    for (int x = x0; x < x0 + 192; ++x) {
      const Rgb8 c = at(im, x, y);
      grey += c[0] == c[1] && c[1] == c[2];
      ++total;
    }
  CHECK(grey < total / 2);
  // The label's text is light on the dark background.
  bool label = false;
  for (int y = 8; y < 8 + 16; ++y)
    for (int x = x0; x < x0 + 100; ++x) label = label || at(im, x, y) == Rgb8{235, 235, 235};
  CHECK(label);
  CHECK_THROWS_WITH(eval::frame_figure(root, "indoor_dark_slow_00", 100000, {}, o),
                    doctest::Contains("there is no frame 100000"));
  o.data.height = 60;
  CHECK_THROWS_WITH(eval::frame_figure(root, "indoor_dark_slow_00", 1, {}, o),
                    doctest::Contains("multiple of 32, got 60"));
}

TEST_CASE("comparison_charts: each model's seeds faint, their mean bold, the constant grey") {
  namespace fs = std::filesystem;
  const std::string dir = test::fresh_dir("plot_runs");
  const std::string header =
      "epoch,step,train_loss,abs_rel,sq_rel,rms,rms_log,a1,a2,a3,ate,re,const_abs_rel,"
      "skipped_steps,is_best\n";
  const auto run = [&](const std::string& name, double a1, double a2) {
    fs::create_directories(dir + "/" + name);
    std::ofstream(dir + "/" + name + "/progress_log_summary.csv")
        << header << "1,2,0.5," << a1 << ",0,0,0,0,0,0,0.07,0.01,0.4,0,1\n"
        << "2,4,0.4," << a2 << ",0,0,0,0,0,0,0.05,0.01,0.4,0,1\n";
    return dir + "/" + name;
  };
  const std::vector<train::RunGroup> groups{{"T", {run("t0", 0.3, 0.2), run("t1", 0.4, 0.3)}},
                                            {"MS", {run("ms0", 0.35, 0.25)}}};
  const std::vector<eval::Chart> ch = train::comparison_charts(groups);
  REQUIRE(ch.size() == 2);
  // T: two faint seeds, then the bold mean; MS: its one run; then the constant.
  REQUIRE(ch[0].series.size() == 5);
  CHECK(ch[0].series[2].label == "T (2 seeds)");
  CHECK(ch[0].series[2].y[0] == doctest::Approx(0.35));
  CHECK(ch[0].series[2].y[1] == doctest::Approx(0.25));
  CHECK(ch[0].series[3].label == "MS");
  CHECK(ch[0].series[4].label == "constant");
  CHECK(ch[1].title == "validation 5-frame ATE (m)");
  CHECK_THROWS_WITH(train::comparison_charts({{"x", {dir + "/none"}}}),
                    doctest::Contains("none/progress_log_summary.csv"));
  fs::remove_all(dir);
}

}  // namespace test_plot
