// poses_T.txt: a row-major 3 x 4 camera-to-world pose a line.
#include "fuzz.hpp"
#include "tsfm/data/calib.hpp"

TSFM_FUZZ_TARGET(poses) {
  fuzz::expect_error_or_ok(
      [&] { (void)tsfm::data::parse_poses(fuzz::text(data, size), fuzz::kName); });
  return 0;
}
