// The --camera presets: parsing and their radiometry, and each preset end to end: the synthetic
// world rendered for that camera (tsfm-synth --camera) and read back through the Dataset gives
// the network the image it gets from the A65's counts (the agc8 one only approximately).
#include <doctest/doctest.h>

#include <cmath>
#include <string>
#include <tsfm/data/dataset.hpp>
#include <tsfm/synth/world.hpp>
#include <tsfm/thermal/radiometry.hpp>
#include <vector>

#include "test_util.hpp"

// Its own namespace: the tests of a layer compile as one translation unit.
namespace test_camera {

using namespace tsfm;
using thermal::Camera;

namespace {
std::string error_of(const std::string& spec) {
  try {
    (void)thermal::parse_camera(spec);
  } catch (const Error& e) { return e.what(); }
  return "";
}

// The network input (N_NC, not normalised) of the middle frame of a one-sequence world rendered
// for `camera`, and the bit depth of its files.
struct Rendered {
  Tensor<float> input;       // (1, 1, H, W) N_NC in [0, 1]
  std::vector<double> temp;  // what the input says in °C, NaN where it clips
  int bits = 0;
  std::uint16_t first_count = 0;
};
Rendered render_for(const std::string& spec) {
  synth::SynthOptions o;
  o.width = 64, o.height = 64, o.frames = 3;
  o.indoor_train = 1, o.indoor_test = o.outdoor_train = o.outdoor_test = 0;
  o.sensor.netd = 0, o.sensor.blur_sigma = 0;  // no noise, no blur: the radiometry alone
  o.sensor.camera = thermal::parse_camera(spec);
  const std::string root =
      test::fresh_dir("camera_" + std::to_string(std::hash<std::string>{}(spec)));
  const auto specs = synth::write_dataset(root, o);
  data::DatasetOptions d;
  d.split = "train_indoor.txt";
  d.height = 64, d.width = 64;
  d.camera = o.sensor.camera;
  d.normalise_input = false;
  d.load_depth = d.load_poses = false;
  const data::Dataset ds = data::Dataset::open(root, d);
  Rendered r;
  r.input = ds.get(0).thermal[0];  // the sample's target, frame 1
  const thermal::ThermalRange tau = thermal::ThermalRange::indoor();
  const double lo = d.camera.raw(tau.min_c), hi = d.camera.raw(tau.max_c);
  for (Index i = 0; i < r.input.numel(); ++i) {
    const double x = r.input[i];
    r.temp.push_back(x > 0 && x < 1 ? d.camera.celsius(lo + x * (hi - lo)) : std::nan(""));
  }
  const io::PngInfo info = io::png_info(ds.sequences()[0].thermal_path(1));
  r.bits = info.bit_depth;
  r.first_count = io::read_thermal_png(ds.sequences()[0].thermal_path(1), true).data[0];
  return r;
}
}  // namespace

TEST_CASE("camera: the presets parse, print back, and their radiometry inverts") {
  CHECK(thermal::parse_camera("a65").kind == Camera::Kind::Planck);
  CHECK(thermal::camera_spec(thermal::parse_camera("a65")) == "a65");
  const Camera c = thermal::parse_camera("planck:420000,1500,1.2,-50");
  CHECK(c.planck.R == 420000);
  CHECK(c.planck.O == -50);
  CHECK(thermal::camera_spec(c) == "planck:420000,1500,1.2,-50");
  const Camera boson = thermal::parse_camera("tlinear:0.01"),
               lepton = thermal::parse_camera("tlinear:0.1");
  CHECK(boson.kind == Camera::Kind::TLinear);
  CHECK(boson.raw(26.85) == doctest::Approx(30000));  // 300 K in hundredths of a kelvin
  CHECK(lepton.raw(26.85) == doctest::Approx(3000));
  CHECK(boson.counts_per_kelvin(0) == doctest::Approx(100));
  CHECK(thermal::camera_spec(lepton) == "tlinear:0.10000000000000001");
  CHECK(thermal::parse_camera(thermal::camera_spec(lepton)).kelvin_per_count == 0.1);
  for (const Camera& k : {Camera::a65(), c, boson, lepton})
    for (double t : {-20.0, 0.0, 25.0, 60.0}) {
      CAPTURE(t);
      CHECK(k.celsius(k.raw(t)) == doctest::Approx(t).epsilon(1e-9));
    }
  const Camera agc = thermal::parse_camera("agc8");
  CHECK(!agc.radiometric());
  CHECK(agc.bits() == 8);
  CHECK(boson.max_count() == 65535);
  CHECK(Camera::a65().max_count() == thermal::kRawMax);

  CHECK(error_of("flir") ==
        "camera 'flir': not a camera (expected a65, planck:R,B,F,O, tlinear:0.01, tlinear:0.1 or "
        "agc8)");
  CHECK(error_of("planck:1,2,3").find("4 numbers expected, found 3") != std::string::npos);
  CHECK(error_of("planck:1,x,3,4").find("'x' is not a number") != std::string::npos);
  CHECK(error_of("planck:-1,2,3,4").find("R and B must be positive") != std::string::npos);
  CHECK(error_of("tlinear:0").find("the scale must be in (0, 1]") != std::string::npos);
  CHECK(error_of("tlinear:").find("'' is not a number") != std::string::npos);
}

TEST_CASE("camera: each preset, rendered by the synthetic world and read back, gives the input") {
  const Rendered a65 = render_for("a65");
  CHECK(a65.bits == 16);
  CHECK(a65.first_count < 16384);  // 14-bit counts
  for (const char* spec : {"planck:420000,1500,1.2,-50", "tlinear:0.01", "tlinear:0.1"}) {
    CAPTURE(spec);
    const Rendered r = render_for(spec);
    CHECK(r.bits == 16);
    // The same temperatures through another encoding: the input clips the same range, and
    // decodes to the same °C up to the rounding of a count (at worst 0.1 K for tlinear:0.1).
    // (The images themselves differ: N_NC is linear in counts, and Planck counts are not
    // linear in temperature.)
    double worst = 0;
    int compared = 0;
    for (std::size_t i = 0; i < r.temp.size(); ++i)
      if (!std::isnan(r.temp[i]) && !std::isnan(a65.temp[i])) {
        worst = std::max(worst, std::abs(r.temp[i] - a65.temp[i]));
        ++compared;
      }
    CHECK(compared > int(r.temp.size()) / 2);
    CHECK(worst < 0.12);
  }
  const Rendered t01 = render_for("tlinear:0.01");
  CHECK(t01.first_count > 25000);  // kelvin x 100 of an indoor scene
  CHECK(t01.first_count < 32000);

  // agc8: 8-bit files of the frame's own gain. The input is a monotone stretch of the
  // temperatures, not the clipped range: close to the A65's image in correlation only.
  const Rendered agc = render_for("agc8");
  CHECK(agc.bits == 8);
  double sa = 0, sb = 0, saa = 0, sbb = 0, sab = 0;
  const double n = double(agc.input.numel());
  int lo = 0, hi = 0;
  for (Index i = 0; i < agc.input.numel(); ++i) {
    const double a = a65.input[i], b = agc.input[i];
    sa += a, sb += b, saa += a * a, sbb += b * b, sab += a * b;
    lo += b == 0, hi += b == 1;
  }
  const double corr = (sab - sa * sb / n) / std::sqrt((saa - sa * sa / n) * (sbb - sb * sb / n));
  CHECK(corr > 0.9);
  CHECK(lo > 0);  // the 1st and 99th percentiles clip a little at each end
  CHECK(hi > 0);
}

}  // namespace test_camera
