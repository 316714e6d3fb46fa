// The successor method's thermal loss images (thermal/loss_image.hpp): OpenCV's CLAHE bit for bit
// against files OpenCV wrote, the shared window and the joint rearrangement against the published
// transform (written in torch float32, data/fixtures/loss_image, scripts/dev/
// make_loss_image_fixtures.py), the fast map against the bin-by-bin one, and their properties.
#include <doctest/doctest.h>

#include <algorithm>
#include <cmath>
#include <functional>
#include <string>
#include <tsfm/core/rng.hpp>
#include <tsfm/data/dataset.hpp>
#include <tsfm/io/image.hpp>
#include <tsfm/io/npy.hpp>
#include <tsfm/thermal/loss_image.hpp>
#include <tuple>
#include <vector>

#include "test_util.hpp"

// Its own namespace: the tests of a layer compile as one translation unit.
namespace test_loss_image {

using namespace tsfm;

namespace {
std::string error_of(const std::function<void()>& f) {
  try {
    f();
  } catch (const Error& e) { return e.what(); }
  return "";
}

const std::string kDir = std::string(TSFM_FIXTURE_DIR) + "/loss_image/";

std::vector<std::uint8_t> read_u8(const std::string& path, int& W, int& H) {
  const io::ThermalImage im = io::read_thermal_png(path, /*allow_8bit=*/true);
  REQUIRE(im.bit_depth == 8);
  W = im.width, H = im.height;
  return {im.data.begin(), im.data.end()};
}

std::vector<std::vector<float>> frames_of(const Tensor<float>& t) {
  const Index n = t.dim(1) * t.dim(2);
  std::vector<std::vector<float>> f;
  for (Index k = 0; k < t.dim(0); ++k) f.emplace_back(t.data() + k * n, t.data() + (k + 1) * n);
  return f;
}
}  // namespace

TEST_CASE("clahe_u8 equals OpenCV's CLAHE bit for bit") {
  int cases = 0;
  for (const char* name : {"smooth_64x48", "smooth_83x61", "noise_40x30", "narrow_64x48"}) {
    int W = 0, H = 0;
    const std::vector<std::uint8_t> src = read_u8(kDir + "clahe_" + name + ".png", W, H);
    for (const auto& [clip, tiles, tag] :
         {std::tuple{2.0, 8, "c2_t8"}, {3.0, 8, "c3_t8"}, {40.0, 4, "c40_t4"}, {0.0, 8, "c0_t8"}}) {
      int w = 0, h = 0;
      const std::string ref_path = kDir + "clahe_" + name + "_" + tag + ".png";
      const std::vector<std::uint8_t> ref = read_u8(ref_path, w, h);
      REQUIRE(w == W);
      REQUIRE(h == H);
      const std::vector<std::uint8_t> got = thermal::clahe_u8(src.data(), H, W, clip, tiles, tiles);
      std::size_t differ = 0;
      for (std::size_t i = 0; i < got.size(); ++i) differ += got[i] != ref[i];
      CAPTURE(ref_path);
      CHECK(differ == 0);
      ++cases;
    }
  }
  CHECK(cases == 16);
}

TEST_CASE("clahe_u8: a flat image stays flat, and bad sizes are named") {
  const std::vector<std::uint8_t> flat(32 * 24, 77);
  const std::vector<std::uint8_t> out = thermal::clahe_u8(flat.data(), 24, 32, 2.0, 8, 8);
  // One grey level: the clipped histogram spreads it over all bins; every pixel maps alike.
  CHECK(std::all_of(out.begin(), out.end(), [&](std::uint8_t v) { return v == out[0]; }));
  const std::string e = error_of([&] { thermal::clahe_u8(flat.data(), 4, 32, 2.0, 8, 8); });
  CHECK(e.find("32 x 4 image cannot have 8 x 8 tiles") != std::string::npos);
}

TEST_CASE("the shared window and the joint rearrangement match the published transform") {
  const Tensor<float> raw = io::read_npy<float>(kDir + "sample_raw.npy");
  const Tensor<float> ref = io::read_npy<float>(kDir + "sample_rearranged.npy");
  REQUIRE(raw.rank() == 3);
  const int H = int(raw.dim(1)), W = int(raw.dim(2));
  const Index n = Index(H) * W;
  std::vector<const float*> ptr;
  for (Index k = 0; k < raw.dim(0); ++k) ptr.push_back(raw.data() + k * n);
  thermal::LossImageOptions o;
  o.kind = thermal::LossImage::Rearranged;
  const std::vector<std::vector<float>> got = thermal::loss_images(ptr, H, W, o);
  const std::vector<std::vector<float>> want = frames_of(ref);
  REQUIRE(got.size() == 3);
  double worst = 0;
  for (std::size_t k = 0; k < 3; ++k)
    for (Index i = 0; i < n; ++i)
      worst = std::max(worst, std::abs(double(got[k][i]) - want[k][static_cast<std::size_t>(i)]));
  // The same float operations, one for one: the same floats.
  CHECK(worst == 0);
}

TEST_CASE("the clahe loss image matches the published chain") {
  const Tensor<float> raw = io::read_npy<float>(kDir + "sample_raw.npy");
  const Tensor<float> ref = io::read_npy<float>(kDir + "sample_clahe.npy");
  const int H = int(raw.dim(1)), W = int(raw.dim(2));
  const Index n = Index(H) * W;
  std::vector<const float*> ptr;
  for (Index k = 0; k < raw.dim(0); ++k) ptr.push_back(raw.data() + k * n);
  thermal::LossImageOptions o;
  o.kind = thermal::LossImage::Clahe;
  o.clahe_clip = 3.0;
  const std::vector<std::vector<float>> got = thermal::loss_images(ptr, H, W, o);
  // Bit for bit: the 8-bit cast truncates, and CLAHE's tables carry a one-count change of a
  // tile's histogram to many pixels, so only the same floats before the cast give this.
  std::size_t differ = 0;
  for (std::size_t k = 0; k < 3; ++k)
    for (Index i = 0; i < n; ++i)
      differ += std::lround(got[k][static_cast<std::size_t>(i)] * 255.0f) !=
                std::lround(ref.data()[Index(k) * n + i]);
  CHECK(differ == 0);
}

TEST_CASE(
    "rearrange: the fast map equals the bin-by-bin one; it is joint, monotone and equalising") {
  Rng rng(5);
  std::vector<std::vector<float>> f(3, std::vector<float>(2000));
  for (std::size_t k = 0; k < 3; ++k)
    for (float& v : f[k]) v = float(std::pow(rng.uniform(), 3.0) + 0.05 * k);  // skewed, shifted
  f[2][7] = f[0][11];  // one value in two frames
  std::vector<std::vector<float>> fast = f, naive = f;
  thermal::rearrange(fast, 30);
  thermal::rearrange_naive(naive, 30);
  double worst = 0;
  for (std::size_t k = 0; k < 3; ++k)
    for (std::size_t i = 0; i < f[k].size(); ++i)
      worst = std::max(worst, std::abs(double(fast[k][i]) - naive[k][i]));
  CHECK(worst == 0);
  // One map for all frames: the same value maps alike in two frames.
  CHECK(fast[2][7] == fast[0][11]);
  // Monotone: order is kept within and across frames.
  std::vector<std::pair<float, float>> pairs;
  for (std::size_t k = 0; k < 3; ++k)
    for (std::size_t i = 0; i < f[k].size(); ++i) pairs.emplace_back(f[k][i], fast[k][i]);
  std::sort(pairs.begin(), pairs.end());
  bool monotone = true;
  for (std::size_t i = 1; i < pairs.size(); ++i)
    monotone = monotone && pairs[i].second >= pairs[i - 1].second - 1e-6f;
  CHECK(monotone);
  // Equalising: the joint values spread over [lo, lo + 1], their median near the middle.
  CHECK(pairs.front().second == doctest::Approx(pairs.front().first).epsilon(1e-6));
  CHECK(pairs.back().second == doctest::Approx(pairs.front().first + 1).epsilon(1e-5));
  const float median = pairs[pairs.size() / 2].second - pairs.front().first;
  CHECK(median == doctest::Approx(0.5).epsilon(0.04));
  // Flat frames become 0.
  std::vector<std::vector<float>> flat(2, std::vector<float>(10, 3.0f));
  thermal::rearrange(flat, 30);
  CHECK(flat[1][4] == 0.0f);
}

TEST_CASE("shared_window: the mean of the minima and maxima onto [0, 1]") {
  const std::vector<float> a = {10, 20, 30}, b = {20, 30, 50};
  const auto w = thermal::shared_window({a.data(), b.data()}, 3);
  // window [15, 40]
  CHECK(w[0][0] == 0.0f);
  CHECK(w[0][1] == doctest::Approx(5.0 / 25));
  CHECK(w[1][2] == 1.0f);
  CHECK(w[1][1] == doctest::Approx(15.0 / 25));
}

TEST_CASE("parse_loss_image names the flag and the choices") {
  CHECK(thermal::parse_loss_image("clahe", "--thermal-loss-image") == thermal::LossImage::Clahe);
  const std::string e =
      error_of([] { thermal::parse_loss_image("equalised", "--thermal-loss-image"); });
  CHECK(e ==
        "--thermal-loss-image: 'equalised' is not a thermal loss image (expected raw, "
        "rearranged or clahe)");
  thermal::LossImageOptions o;
  o.bins = 1;
  CHECK(error_of([&] {
          o.check_valid("TrainConfig.loss_image");
        }).find("TrainConfig.loss_image: the rearrangement needs 2 to 4096 bins, got 1") == 0);
}

TEST_CASE("Dataset: the rearranged and clahe loss images of a sample, its views together") {
  for (const thermal::LossImage kind :
       {thermal::LossImage::Rearranged, thermal::LossImage::Clahe}) {
    CAPTURE(thermal::loss_image_name(kind));
    data::DatasetOptions o;
    o.height = 64, o.width = 80;
    o.augment = true;
    o.loss_image = thermal::LossImageOptions::of(kind, Scene::Indoor);
    const data::Dataset d = data::Dataset::open(std::string(TSFM_DATA_DIR) + "/sample", o);
    Rng rng(3);
    const data::Batch b = d.get(1, rng);  // under a flip or zoom-crop, as in training
    REQUIRE(b.views() == 3);
    // What the loss image must be: the views' resampled raw counts through loss_images.
    const data::Sequence& s = d.sequences()[static_cast<std::size_t>(b.info[0].sequence)];
    const data::FrameMap m = data::frame_map(s.thermal_width, s.thermal_height, o.width, o.height,
                                             b.info[0].augmentation);
    std::vector<std::vector<float>> raws;
    std::vector<const float*> ptr;
    for (Index f : b.info[0].frames)
      raws.push_back(data::resample_thermal(data::read_thermal_frame(s, f, false), m));
    for (const auto& r : raws) ptr.push_back(r.data());
    const auto want = thermal::loss_images(ptr, o.height, o.width, o.loss_image);
    for (int v = 0; v < 3; ++v) {
      const Tensor<float>& t = b.thermal_loss[static_cast<std::size_t>(v)];
      REQUIRE(t.shape() == Shape({1, 1, o.height, o.width}));
      std::size_t differ = 0;
      for (Index i = 0; i < t.numel(); ++i)
        differ += t[i] != (want[static_cast<std::size_t>(v)][static_cast<std::size_t>(i)] -
                           thermal::kNormMean) /
                              thermal::kNormStd;
      CHECK(differ == 0);
    }
    // The input is unchanged: the N_NC image, one channel.
    CHECK(b.thermal[0].shape() == Shape({1, 1, o.height, o.width}));
  }
  data::DatasetOptions bad;
  bad.height = 6, bad.width = 80;
  bad.loss_image = thermal::LossImageOptions::of(thermal::LossImage::Clahe, Scene::Indoor);
  CHECK(error_of([&] { data::Dataset::open(std::string(TSFM_DATA_DIR) + "/sample", bad); }) ==
        "Dataset: the clahe loss image needs at least 8 pixels a side for its tiles, got 80 x 6");
}

}  // namespace test_loss_image
