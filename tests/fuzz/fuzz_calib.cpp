// The calibration texts: cam_T.txt and cam_RGB.txt (3 x 3 intrinsics), Tr_T2RGB.txt (a 4 x 4
// rigid transform), ViViD's calib_ther_to_rgb.yaml ("key: numbers" lines) and the OpenCV and
// ROS YAML intrinsics tsfm-infer --intrinsics takes.
#include "fuzz.hpp"
#include "tsfm/data/calib.hpp"
#include "tsfm/data/vivid.hpp"
#include "tsfm/data/yaml_intrinsics.hpp"

TSFM_FUZZ_TARGET(calib) {
  const std::string t = fuzz::text(data, size);
  fuzz::expect_error_or_ok([&] { (void)tsfm::data::parse_intrinsics(t, fuzz::kName); });
  fuzz::expect_error_or_ok([&] { (void)tsfm::data::parse_rigid(t, fuzz::kName); });
  fuzz::expect_error_or_ok([&] { (void)tsfm::data::vivid::parse_calib(t, fuzz::kName); });
  fuzz::expect_error_or_ok([&] { (void)tsfm::data::parse_yaml_intrinsics(t, fuzz::kName); });
  return 0;
}
