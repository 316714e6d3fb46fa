// What every harness shares. A harness hands the input to one loader; the loader may refuse it
// only with a tsfm::Error (the project's one exception type, its message naming the input). Any
// other exception, a crash, a sanitizer report, a hang or a large allocation is a finding.
#pragma once
#include <cstddef>
#include <cstdint>
#include <stdexcept>
#include <string>
#include <vector>

#include "tsfm/core/error.hpp"

// A harness: the fuzzer's entry point, or (TSFM_FUZZ_ALL: the regression test, which includes
// every harness into one program) a function fuzz_<name>.
#ifdef TSFM_FUZZ_ALL
#define TSFM_FUZZ_TARGET(name) int fuzz_##name(const std::uint8_t* data, std::size_t size)
#else
#define TSFM_FUZZ_TARGET(name) \
  extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size)
#endif

namespace fuzz {

inline const std::string kName = "fuzz-input";

// A finding the sanitizers cannot see (a refusal that does not name the input, a result of the
// wrong size): a crash under the fuzzer, a test failure in the regression test.
[[noreturn]] inline void finding(const char* what) {
#ifdef TSFM_FUZZ_ALL
  throw std::logic_error(what);
#else
  (void)what;
  __builtin_trap();
#endif
}

template <class F>
void expect_error_or_ok(F&& f) {
  try {
    f();
  } catch (const tsfm::Error& e) {
    if (std::string(e.what()).find(kName) == std::string::npos)
      finding("a refusal that does not name the input");
  }
}

inline std::vector<std::uint8_t> bytes(const std::uint8_t* data, std::size_t size) {
  return std::vector<std::uint8_t>(data, data + size);
}
inline std::string text(const std::uint8_t* data, std::size_t size) {
  return std::string(reinterpret_cast<const char*>(data), size);
}

}  // namespace fuzz
