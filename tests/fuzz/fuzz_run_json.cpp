// run.json, as a resume reads it: parsed, then its settings compared with a configuration's and
// the refusal's message written; and validation.json's history.
#include "fuzz.hpp"
#include "tsfm/train/trainer.hpp"

TSFM_FUZZ_TARGET(run_json) {
  static const nlohmann::ordered_json now = tsfm::train::TrainConfig{}.settings();
  const std::string t = fuzz::text(data, size);
  fuzz::expect_error_or_ok([&] {
    const tsfm::train::RunFile r = tsfm::train::parse_run_file(t, fuzz::kName);
    std::vector<std::string> unknown;
    auto changes = tsfm::train::detail::setting_changes(r.settings, now, unknown);
    if (!changes.empty()) throw tsfm::train::ResumeRefused(fuzz::kName, std::move(changes));
  });
  fuzz::expect_error_or_ok([&] { (void)tsfm::train::parse_history(t, fuzz::kName, 1000); });
  return 0;
}
