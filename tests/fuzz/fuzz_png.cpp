// PNG, 8- and 16-bit, through the image reader: the chunk walk and CRC checks, then stb_image's
// decoder. The input is tried as it is, then with every chunk's CRC recomputed, so that mutations
// reach the decoder behind the CRC check.
#include "fuzz.hpp"
#include "tsfm/io/image.hpp"

namespace png_harness {
// The input with the CRC of each chunk that lies inside it made correct.
std::vector<std::uint8_t> with_crcs_fixed(std::vector<std::uint8_t> b) {
  std::size_t pos = 8;
  while (pos + 12 <= b.size()) {
    const std::uint32_t len = tsfm::io::detail::be32(&b[pos]);
    if (len > b.size() - pos - 12) break;
    const std::uint32_t crc = tsfm::io::detail::crc32(&b[pos + 4], 4 + std::size_t(len));
    for (int k = 0; k < 4; ++k) b[pos + 8 + len + k] = std::uint8_t(crc >> (24 - 8 * k));
    pos += 12 + std::size_t(len);
  }
  return b;
}

void decode(const std::vector<std::uint8_t>& b) {
  // Frames above 4 million pixels are refused by the limits' tests, not here: decoding them a
  // million times would make the fuzzer slow without reaching new code.
  if (b.size() >= 24 &&
      std::uint64_t(tsfm::io::detail::be32(&b[16])) * tsfm::io::detail::be32(&b[20]) > (1u << 22))
    return;
  fuzz::expect_error_or_ok([&] {
    const tsfm::io::ThermalImage t = tsfm::io::decode_thermal_png(b, fuzz::kName, true);
    if (t.data.size() != std::size_t(t.width) * t.height)
      fuzz::finding("a decoded image of the wrong size");
  });
  fuzz::expect_error_or_ok([&] {
    const tsfm::io::Image8 c = tsfm::io::decode_rgb_png(b, fuzz::kName);
    if (c.data.size() != std::size_t(c.width) * c.height * 3)
      fuzz::finding("a decoded image of the wrong size");
  });
}
}  // namespace png_harness

TSFM_FUZZ_TARGET(png) {
  const std::vector<std::uint8_t> b = fuzz::bytes(data, size);
  png_harness::decode(b);
  png_harness::decode(png_harness::with_crcs_fixed(b));
  return 0;
}
