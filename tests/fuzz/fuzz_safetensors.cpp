// safetensors, header and body: the length prefix, the JSON header, the offsets, the content
// hash, then every tensor read in its dtype.
#include "fuzz.hpp"
#include "tsfm/io/safetensors.hpp"

TSFM_FUZZ_TARGET(safetensors) {
  fuzz::expect_error_or_ok([&] {
    const tsfm::io::SafeTensors st =
        tsfm::io::SafeTensors::parse(fuzz::bytes(data, size), fuzz::kName);
    for (const std::string& k : st.keys()) {
      fuzz::expect_error_or_ok([&] {
        if (st.info(k).dtype == tsfm::io::DType::I64)
          (void)st.int64s(k);
        else
          (void)st.tensor<float>(k);
      });
    }
  });
  return 0;
}
