// The calibration texts: cam_T.txt and cam_RGB.txt (3 x 3 intrinsics), Tr_T2RGB.txt (a 4 x 4
// rigid transform).
#include "fuzz.hpp"
#include "tsfm/data/calib.hpp"

TSFM_FUZZ_TARGET(calib) {
  const std::string t = fuzz::text(data, size);
  fuzz::expect_error_or_ok([&] { (void)tsfm::data::parse_intrinsics(t, fuzz::kName); });
  fuzz::expect_error_or_ok([&] { (void)tsfm::data::parse_rigid(t, fuzz::kName); });
  return 0;
}
