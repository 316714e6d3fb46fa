// The training checkpoint loader: metadata, both networks by name, Adam's moments, all or
// nothing.
#include "fuzz.hpp"
#include "tsfm/train/checkpoint.hpp"
#include "tsfm/train/step.hpp"

TSFM_FUZZ_TARGET(checkpoint) {
  static tsfm::train::TrainModel model(1, 0);
  static tsfm::Adam<float> opt(tsfm::named_parameters<float>(model), tsfm::AdamOptions{});
  const std::uint64_t before = fuzz::fingerprint(model);
  const std::int64_t steps = opt.steps();
  fuzz::expect_error_or_ok(
      [&] {
        const tsfm::io::SafeTensors st =
            tsfm::io::SafeTensors::parse(fuzz::bytes(data, size), fuzz::kName);
        (void)tsfm::load_checkpoint(st, fuzz::kName, model, opt);
      },
      [&] {
        if (fuzz::fingerprint(model) != before || opt.steps() != steps)
          fuzz::finding("a refused checkpoint changed the model or Adam");
      });
  return 0;
}
