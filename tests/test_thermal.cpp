// Radiometry against the `radiometry` fixture, jet against the `jet` fixture, magma's table, and
// the five thermal representations.
#include <cmath>
#include <limits>
#include <tsfm/thermal/colormap.hpp>
#include <tsfm/thermal/radiometry.hpp>
#include <tsfm/thermal/representation.hpp>

#include "test_util.hpp"

// Its own namespace: the tests of a layer compile as one translation unit.
namespace test_thermal {

using namespace tsfm;
using namespace tsfm::thermal;

TEST_CASE("radiometry: raw from °C matches the fixture (FLIR A65 constants)") {
  const auto st = test::fixture("radiometry");
  const Tensor<double> c = st.tensor<double>("celsius"), raw = st.tensor<double>("raw");
  TSFM_CHECK_CLOSE(raw_from_celsius(c), raw, 1e-12);
  TSFM_CHECK_CLOSE(celsius_from_raw(raw), c, 1e-10);
  TSFM_CHECK_CLOSE(raw_from_celsius(c.cast<float>()), raw, 1e-6);
}

TEST_CASE("radiometry: constants are settable and the inverse holds for any camera") {
  const Planck other{420000, 1500, 1.2, -50};
  for (double t : {-10.0, 0.0, 21.5, 37.0, 80.0}) {
    CAPTURE(t);
    CHECK(other.celsius(other.raw(t)) == doctest::Approx(t).epsilon(1e-12));
    CHECK(other.raw(t) != doctest::Approx(Planck{}.raw(t)));
    const double h = 1e-4, fd = (other.raw(t + h) - other.raw(t - h)) / (2 * h);
    CHECK(other.counts_per_kelvin(t) == doctest::Approx(fd).epsilon(1e-7));
  }
  CHECK(std::isfinite(Planck{}.celsius(-1000)));  // below O: very cold, not NaN
}

TEST_CASE("jet: matplotlib's 256-entry table, as the fixture applies it") {
  const auto st = test::fixture("jet");
  const Tensor<double> x = st.tensor<double>("x"), rgb = st.tensor<double>("rgb");
  TSFM_CHECK_CLOSE(colorize(x, Colormap::Jet), rgb, 1e-15);
  TSFM_CHECK_CLOSE(colorize(x.cast<float>(), Colormap::Jet), rgb, 1e-7);
  const ColorTable& t = color_table(Colormap::Jet);
  CHECK(t[0] == std::array<double, 3>{0, 0, 0.5});
  CHECK(t[255] == std::array<double, 3>{0.5, 0, 0});
}

TEST_CASE("colour maps: matplotlib's indexing, under, over and NaN") {
  CHECK(colormap_index(0.0) == 0);
  CHECK(colormap_index(-0.2) == 0);
  CHECK(colormap_index(0.5) == 128);
  CHECK(colormap_index(255.5 / 256) == 255);
  CHECK(colormap_index(1.0) == 255);
  CHECK(colormap_index(7.0) == 255);
  CHECK(colormap_index(std::numeric_limits<double>::quiet_NaN()) == -1);
  const ColorTable& m = color_table(Colormap::Magma);
  CHECK(m[0] == std::array<double, 3>{0.001462, 0.000466, 0.013866});
  CHECK(m[128] == std::array<double, 3>{0.716387, 0.214982, 0.47529});
  CHECK(m[255] == std::array<double, 3>{0.987053, 0.991438, 0.749504});
  const float nan = std::numeric_limits<float>::quiet_NaN();
  float out[3];
  apply_colormap(Colormap::Magma, &nan, 1, out);
  CHECK(out[0] == 0.0f);
  CHECK_THROWS_WITH(colorize(Tensor<float>({1, 2, 2, 2}), Colormap::Jet),
                    "colorize: x must have 1 channel, got (1, 2, 2, 2)");
}

TEST_CASE("input normalisation: fixed as the reference, image to mean 0 and deviation 1") {
  std::vector<float> x = {0.2f, 0.4f, 0.6f, 0.8f};
  std::vector<float> fixed = x;
  normalise_input(fixed.data(), 4, InputNorm::Fixed);
  for (std::size_t i = 0; i < x.size(); ++i) CHECK(fixed[i] == (x[i] - 0.45f) / 0.225f);
  std::vector<float> img = x;
  normalise_input(img.data(), 4, InputNorm::Image);
  // mean 0.5, deviation sqrt(0.05): (x - 0.5) / 0.2236...
  const double sd = std::sqrt(0.05);
  for (std::size_t i = 0; i < x.size(); ++i)
    CHECK(img[i] == doctest::Approx((x[i] - 0.5) / sd).epsilon(1e-6));
  // An offset and a gain of the whole image change nothing (to rounding).
  std::vector<float> moved = {0.1f + 0.5f * 0.2f, 0.1f + 0.5f * 0.4f, 0.1f + 0.5f * 0.6f,
                              0.1f + 0.5f * 0.8f};
  normalise_input(moved.data(), 4, InputNorm::Image);
  for (std::size_t i = 0; i < x.size(); ++i)
    CHECK(moved[i] == doctest::Approx(img[i]).epsilon(1e-5));
  // A flat image gives zeros, a nearly flat one at most its offsets / kMinImageStd.
  std::vector<float> flat(5, 0.7f);
  normalise_input(flat.data(), 5, InputNorm::Image);
  for (float v : flat) CHECK(v == 0.0f);
  std::vector<float> faint = {0.5f, 0.5f, 0.5f, 0.502f};
  normalise_input(faint.data(), 4, InputNorm::Image);
  CHECK(faint[3] == doctest::Approx(0.0015 / kMinImageStd).epsilon(1e-3));
  CHECK(parse_input_norm("image", "--input-norm") == InputNorm::Image);
  CHECK(std::string(input_norm_name(InputNorm::Fixed)) == "fixed");
  CHECK_THROWS_WITH(parse_input_norm("minmax", "--input-norm"),
                    "--input-norm: expected fixed or image, got 'minmax'");
}

TEST_CASE("representations: N_whole, N_MM, N_WC, N_NC and N_CC") {
  const Planck p;
  const std::vector<double> temps = {-5, 0, 10, 25, 40, 60, 70};
  Tensor<float> raw({1, 1, 1, static_cast<Index>(temps.size())});
  for (std::size_t i = 0; i < temps.size(); ++i)
    raw[static_cast<Index>(i)] = float(p.raw(temps[i]));
  const auto rep = [&](Representation r, ThermalRange range = ThermalRange::indoor()) {
    return thermal_representation(raw, r, range, p);
  };
  const Tensor<float> whole = rep(Representation::Whole);
  CHECK(whole[3] == doctest::Approx(p.raw(25) / 16384).epsilon(1e-6));

  const Tensor<float> mm = rep(Representation::MinMax);
  CHECK(mm[0] == 0.0f);
  CHECK(mm[6] == 1.0f);

  const Tensor<float> wc = rep(Representation::WideClip);
  CHECK(wc[0] == 0.0f);
  CHECK(wc[1] == doctest::Approx(0).epsilon(1e-6));
  CHECK(wc[5] == doctest::Approx(1).epsilon(1e-6));
  CHECK(wc[6] == 1.0f);

  const Tensor<float> nc = rep(Representation::NarrowClip);
  CHECK(nc[1] == 0.0f);
  CHECK(nc[2] == doctest::Approx(0).epsilon(1e-6));
  CHECK(nc[4] == doctest::Approx(1).epsilon(1e-6));
  const double mid = (p.raw(25) - p.raw(10)) / (p.raw(40) - p.raw(10));
  CHECK(nc[3] == doctest::Approx(mid).epsilon(1e-6));
  const Tensor<float> nc_out = rep(Representation::NarrowClip, ThermalRange::outdoor());
  CHECK(nc_out[1] == doctest::Approx(0).epsilon(1e-6));
  CHECK(nc_out[4] == 1.0f);

  const Tensor<float> cc = rep(Representation::ClipColour);
  REQUIRE(cc.shape() == Shape{1, 3, 1, 7});
  TSFM_CHECK_CLOSE(cc, colorize(nc, Colormap::Jet), 0);
  CHECK(representation_channels(Representation::ClipColour) == 3);
  CHECK(std::string(representation_name(Representation::MinMax)) == "N_MM");

  std::vector<float> v = {0.45f, 0.675f};
  normalise(v.data(), 2);
  CHECK(v[0] == 0.0f);
  CHECK(v[1] == doctest::Approx(1.0f));
  CHECK_THROWS_WITH(rep(Representation::NarrowClip, {30, 20}),
                    "thermal_representation: range must have min < max, got [30, 20] °C");
}

}  // namespace test_thermal
