// The split files (train_indoor.txt, ...): a sequence folder a line.
#include "fuzz.hpp"
#include "tsfm/data/layout.hpp"

TSFM_FUZZ_TARGET(split) {
  fuzz::expect_error_or_ok(
      [&] { (void)tsfm::data::parse_split(fuzz::text(data, size), fuzz::kName); });
  return 0;
}
