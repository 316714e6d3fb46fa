// What every harness shares. A harness hands the input to one loader; the loader may refuse it
// only with a tsfm::Error (the project's one exception type, its message naming the input). Any
// other exception, a crash, a sanitizer report, a hang or a large allocation is a finding.
#pragma once
#include <cstddef>
#include <cstdint>
#include <stdexcept>
#include <string>
#include <utility>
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

// Runs f; a tsfm::Error is a refusal, which must name the input; then on_refusal() runs (a check
// that the refusal changed nothing).
template <class F, class R>
void expect_error_or_ok(F&& f, R&& on_refusal) {
  try {
    f();
  } catch (const tsfm::Error& e) {
    if (std::string(e.what()).find(kName) == std::string::npos)
      finding("a refusal that does not name the input");
    on_refusal();
  }
}
template <class F>
void expect_error_or_ok(F&& f) {
  expect_error_or_ok(std::forward<F>(f), [] {});
}

// A hash of the first and the last tensor a model's visit walks (its first conv and its last
// layer): a load refused part way must leave both as they were.
template <class Model>
std::uint64_t fingerprint(Model& m) {
  const float* first = nullptr;
  const float* last = nullptr;
  std::size_t first_n = 0, last_n = 0;
  m.visit("", [&](const std::string&, auto r) {
    if (!first) first = r.tensor->data(), first_n = std::size_t(r.tensor->numel());
    last = r.tensor->data(), last_n = std::size_t(r.tensor->numel());
  });
  std::uint64_t h = 1469598103934665603ull;
  for (const auto& [p, n] : {std::pair{first, first_n}, std::pair{last, last_n}})
    for (std::size_t i = 0; i < n * sizeof(float); ++i)
      h = (h ^ reinterpret_cast<const unsigned char*>(p)[i]) * 1099511628211ull;
  return h;
}

inline std::vector<std::uint8_t> bytes(const std::uint8_t* data, std::size_t size) {
  return std::vector<std::uint8_t>(data, data + size);
}
inline std::string text(const std::uint8_t* data, std::size_t size) {
  return std::string(reinterpret_cast<const char*>(data), size);
}

}  // namespace fuzz
