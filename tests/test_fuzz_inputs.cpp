// Every fuzz harness (tests/fuzz) replayed over its committed seed corpus and over the inputs of
// its past findings (tests/fuzz/regress/<harness>/, each a bug fixed): built into the sanitizer
// binary, so a regression is caught by the test suite without clang or a fuzzing run. A harness
// fails the test by throwing what is not a tsfm::Error (fuzz::finding among them); a sanitizer
// report ends the process.
#include <doctest/doctest.h>

#include <filesystem>
#include <map>

#define TSFM_FUZZ_ALL
#include "fuzz/fuzz_calib.cpp"
#include "fuzz/fuzz_checkpoint.cpp"
#include "fuzz/fuzz_npy.cpp"
#include "fuzz/fuzz_npy_dict.cpp"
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
  const std::map<std::string, Harness> harnesses = {
      {"png", fuzz_png},           {"npy", fuzz_npy},
      {"npy_dict", fuzz_npy_dict}, {"safetensors", fuzz_safetensors},
      {"weights", fuzz_weights},   {"checkpoint", fuzz_checkpoint},
      {"calib", fuzz_calib},       {"poses", fuzz_poses},
      {"split", fuzz_split},       {"run_json", fuzz_run_json}};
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

TEST_CASE("fuzz inputs: the seeds are valid files, each read as the loaders read it") {
  using namespace tsfm;
  const fs::path c = fs::path(TSFM_DATA_DIR) / ".." / "tests" / "fuzz" / "corpus";
  const auto bytes = [](const fs::path& p) {
    const std::string b = test::slurp(p.string());
    return std::vector<std::uint8_t>(b.begin(), b.end());
  };
  const io::ThermalImage t = io::decode_thermal_png(bytes(c / "png" / "grey16.png"), "grey16");
  CHECK(t.width == 7);
  CHECK(t.height == 5);
  CHECK(t.data[3] == 3 * 997);
  for (const fs::path& f : files_in(c / "png")) {
    CAPTURE(f.string());
    CHECK(io::decode_rgb_png(bytes(f), f.string()).data.size() > 0);
  }
  CHECK(io::decode_npy<float>(bytes(c / "npy" / "f4_3x4.npy"), "npy").shape() == Shape{3, 4});
  CHECK(io::decode_npy<double>(bytes(c / "npy" / "f8_scalar.npy"), "npy")[0] == -2.25);
  const io::SafeTensors st =
      io::SafeTensors::parse(bytes(c / "safetensors" / "dtypes.safetensors"), "st");
  CHECK(st.hash_checked());
  CHECK(st.tensor<float>("half")[1] == -2.0f);
  CHECK(st.int64s("steps") == std::vector<std::int64_t>{1, -2, 3});
  CHECK(data::parse_intrinsics(test::slurp((c / "calib" / "cam_T.txt").string()), "K")(0, 0) > 0);
  CHECK(data::parse_rigid(test::slurp((c / "calib" / "Tr_T2RGB.txt").string()), "T")(3, 3) == 1);
  CHECK(data::parse_poses(test::slurp((c / "poses" / "poses_T.txt").string()), "P").size() == 3);
  CHECK(!data::parse_split(test::slurp((c / "split" / "train_indoor.txt").string()), "s").empty());
  const train::RunFile r =
      train::parse_run_file(test::slurp((c / "run_json" / "run.json").string()), "run.json");
  CHECK(r.threads == 2);
  CHECK(r.settings == train::TrainConfig{}.settings());
  CHECK(train::parse_history(test::slurp((c / "run_json" / "validation.json").string()), "v", 1)
            .size() == 1);
  // The weights and the checkpoint seeds hold real names and shapes, the small tensors only: they
  // reach the name matching and its refusal (whole networks are tens of MB; test_weights.cpp and
  // test_adam_checkpoint.cpp load whole ones).
  const io::SafeTensors w =
      io::SafeTensors::parse(bytes(c / "weights" / "dispnet_small.safetensors"), "w");
  CHECK(w.keys().size() > 20);
}

}  // namespace test_fuzz_inputs
