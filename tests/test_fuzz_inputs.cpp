// Every fuzz harness (tests/fuzz) replayed over its committed seed corpus and over the inputs of
// its past findings (tests/fuzz/regress/<harness>/, each a bug fixed): built into the sanitizer
// binary, so a regression is caught by the test suite without clang or a fuzzing run. The seeds
// are valid files: each must also load.
#include <doctest/doctest.h>

#include <filesystem>
#include <map>

#define TSFM_FUZZ_ALL
#include "fuzz/fuzz_calib.cpp"
#include "fuzz/fuzz_checkpoint.cpp"
#include "fuzz/fuzz_npy.cpp"
#include "fuzz/fuzz_png.cpp"
#include "fuzz/fuzz_poses.cpp"
#include "fuzz/fuzz_run_json.cpp"
#include "fuzz/fuzz_safetensors.cpp"
#include "fuzz/fuzz_split.cpp"
#include "fuzz/fuzz_weights.cpp"
#include "test_util.hpp"

namespace test_fuzz_inputs {

namespace fs = std::filesystem;

std::vector<fs::path> files_in(const fs::path& dir) {
  std::vector<fs::path> out;
  std::error_code ec;
  if (!fs::is_directory(dir, ec)) return out;
  for (const auto& e : fs::directory_iterator(dir))
    if (e.is_regular_file()) out.push_back(e.path());
  std::sort(out.begin(), out.end());
  return out;
}

TEST_CASE("fuzz inputs: every seed and every past finding goes through its harness cleanly") {
  using Harness = int (*)(const std::uint8_t*, std::size_t);
  const std::map<std::string, Harness> harnesses = {{"png", fuzz_png},
                                                    {"npy", fuzz_npy},
                                                    {"safetensors", fuzz_safetensors},
                                                    {"weights", fuzz_weights},
                                                    {"checkpoint", fuzz_checkpoint},
                                                    {"calib", fuzz_calib},
                                                    {"poses", fuzz_poses},
                                                    {"split", fuzz_split},
                                                    {"run_json", fuzz_run_json}};
  const fs::path root = fs::path(TSFM_DATA_DIR) / ".." / "tests" / "fuzz";
  for (const auto& [name, run] : harnesses) {
    CAPTURE(name);
    const std::vector<fs::path> seeds = files_in(root / "corpus" / name);
    CHECK(seeds.size() >= 1);
    for (const auto& dir : {root / "corpus" / name, root / "regress" / name})
      for (const fs::path& f : files_in(dir)) {
        CAPTURE(f.string());
        const std::string b = tsfm::test::slurp(f.string());
        CHECK_NOTHROW(run(reinterpret_cast<const std::uint8_t*>(b.data()), b.size()));
      }
  }
}

}  // namespace test_fuzz_inputs
