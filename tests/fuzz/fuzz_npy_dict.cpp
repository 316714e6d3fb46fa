// Pickled .npy dicts (MS2's calib.npy): the NPY header, then the restricted unpickler's opcodes,
// globals, memo and arena; a refusal must name the input, and what is read must be consistent.
#include "fuzz.hpp"
#include "tsfm/io/npy_dict.hpp"

TSFM_FUZZ_TARGET(npy_dict) {
  const std::vector<std::uint8_t> b = fuzz::bytes(data, size);
  fuzz::expect_error_or_ok([&] {
    const tsfm::io::PickledDict d = tsfm::io::decode_npy_dict(b, fuzz::kName);
    for (const auto& [key, a] : d) {
      std::size_t n = 1;
      for (auto s : a.shape) n *= static_cast<std::size_t>(s);
      if (n != a.values.size()) fuzz::finding("an array whose values do not fill its shape");
    }
  });
  return 0;
}
