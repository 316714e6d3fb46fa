// The weights loaders by PyTorch name: a DispResNet's and a PoseResNet's state_dict, and
// torchvision's ImageNet resnet18 into an encoder of one-channel and three-channel images.
#include "fuzz.hpp"
#include "tsfm/nn/weights.hpp"
#include "tsfm/train/step.hpp"

TSFM_FUZZ_TARGET(weights) {
  static tsfm::train::TrainModel thermal(1, 0), rgb(3, 0);
  const std::uint64_t before = fuzz::fingerprint(thermal) ^ fuzz::fingerprint(rgb);
  const auto unchanged = [&] {
    if ((fuzz::fingerprint(thermal) ^ fuzz::fingerprint(rgb)) != before)
      fuzz::finding("a refused load changed a network");
  };
  fuzz::expect_error_or_ok([&] {
    const tsfm::io::SafeTensors st =
        tsfm::io::SafeTensors::parse(fuzz::bytes(data, size), fuzz::kName);
    fuzz::expect_error_or_ok([&] { tsfm::nn::load_state<float>(thermal.disp, st, fuzz::kName); },
                             unchanged);
    fuzz::expect_error_or_ok([&] { tsfm::nn::load_state<float>(thermal.pose, st, fuzz::kName); },
                             unchanged);
    fuzz::expect_error_or_ok(
        [&] { tsfm::nn::init_encoder_from_imagenet(thermal.pose.encoder, st, fuzz::kName, 1); },
        unchanged);
    fuzz::expect_error_or_ok(
        [&] { tsfm::nn::init_encoder_from_imagenet(rgb.disp.encoder, st, fuzz::kName, 3); },
        unchanged);
  });
  return 0;
}
