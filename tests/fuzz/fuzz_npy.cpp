// NPY (the depth maps of Depth_T): the header dict, the shape against the data, the values.
#include "fuzz.hpp"
#include "tsfm/io/npy.hpp"

TSFM_FUZZ_TARGET(npy) {
  const std::vector<std::uint8_t> b = fuzz::bytes(data, size);
  fuzz::expect_error_or_ok([&] { (void)tsfm::io::decode_npy<float>(b, fuzz::kName); });
  fuzz::expect_error_or_ok([&] { (void)tsfm::io::decode_npy<double>(b, fuzz::kName); });
  return 0;
}
