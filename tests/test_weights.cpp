// Weights in and out with PyTorch's names: a PyTorch-exported checkpoint, strict loading with
// its report, round trips, and ImageNet initialisation of the encoder.
#include <cstdio>
#include <filesystem>
#include <tsfm/nn/disp_resnet.hpp>
#include <tsfm/nn/pose_resnet.hpp>
#include <tsfm/nn/weights.hpp>

#include "test_util.hpp"

// Its own namespace: the tests of a layer compile as one translation unit.
namespace test_weights {

using namespace tsfm;
namespace fs = std::filesystem;

namespace {
std::string tmp_path(const std::string& name) {
  return (fs::temp_directory_path() / ("tsfm_test_" + std::to_string(::getpid()) + "_" + name))
      .string();
}

// A block whose visit is the torchvision BasicBlock's state_dict.
struct Block {
  nn::BasicBlock<float> b;
  template <class F>
  void visit(const std::string& p, F&& f) {
    b.visit(p, f);
  }
};
}  // namespace

TEST_CASE("a checkpoint exported from PyTorch loads and gives PyTorch's outputs") {
  Rng rng(1);
  Block block{nn::BasicBlock<float>(4, 8, 2, rng)};
  nn::load_state<float>(block, test::data_path("fixtures/torch_export_basic_block.safetensors"));
  const io::SafeTensors ref = test::fixture("torch_export_basic_block_io");
  Var<float> x(ref.tensor<float>("x"));
  NoGradGuard ng;
  TSFM_CHECK_CLOSE(block.b(x, Mode::Eval).value(), ref.tensor<double>("out_eval"), 1e-5);
  TSFM_CHECK_CLOSE(block.b(x, Mode::Train).value(), ref.tensor<double>("out_train"), 1e-5);
  // The running stats came from the file, not the defaults.
  CHECK(block.b.bn1.running_var[0] != 1.0f);
}

TEST_CASE("strict loading lists missing, unexpected and mis-shaped keys and changes nothing") {
  Rng rng(2);
  Block block{nn::BasicBlock<float>(4, 8, 2, rng)};
  std::vector<io::WriteEntry> es = nn::state_entries<float>(block);
  const Tensor<float> before = block.b.conv1.weight.value();
  SUBCASE("missing and unexpected") {
    es.erase(es.begin() + 1);  // bn1.weight
    es.push_back(io::WriteEntry::of("head.weight", Tensor<float>({3})));
    es.push_back(io::WriteEntry::int64s("bn1.num_batches_tracked", {7}));   // ignored
    es.push_back(io::WriteEntry::of("fc.weight", Tensor<float>({10, 8})));  // ignored
    const std::string path = tmp_path("strict1.safetensors");
    io::write_safetensors(path, es);
    CHECK_THROWS_WITH_AS(nn::load_state<float>(block, path),
                         (path + ": does not match the network\n  missing (1): bn1.weight\n"
                                 "  unexpected (1): head.weight")
                             .c_str(),
                         Error);
    fs::remove(path);
  }
  SUBCASE("mis-shaped") {
    es[0] = io::WriteEntry::of("conv1.weight", Tensor<float>({8, 4, 1, 1}));
    const std::string path = tmp_path("strict2.safetensors");
    io::write_safetensors(path, es);
    CHECK_THROWS_WITH_AS(
        nn::load_state<float>(block, path),
        doctest::Contains("mis-shaped (1): conv1.weight (8, 4, 1, 1) (expected (8, 4, 3, 3))"),
        Error);
    fs::remove(path);
  }
  CHECK((block.b.conv1.weight.value().vec() == before.vec()).all());
}

TEST_CASE("save and load round-trip every parameter and running stat, bit for bit") {
  nn::DispResNet<float> a(1, 3), b(1, 4);
  a.encoder.layers[2][1].bn2.running_mean.fill(0.25f);
  const std::string path = tmp_path("disp.safetensors");
  nn::save_state<float>(a, path);
  nn::load_state<float>(b, path);
  fs::remove(path);
  std::vector<Tensor<float>*> ta, tb;
  a.visit("", [&](const std::string&, nn::StateRef<float> r) { ta.push_back(r.tensor); });
  b.visit("", [&](const std::string&, nn::StateRef<float> r) { tb.push_back(r.tensor); });
  REQUIRE(ta.size() == tb.size());
  for (std::size_t i = 0; i < ta.size(); ++i) CHECK((ta[i]->vec() == tb[i]->vec()).all());
  CHECK(b.encoder.layers[2][1].bn2.running_mean[3] == 0.25f);
}

TEST_CASE("ImageNet initialisation: conv1 is the RGB mean, repeated per image, over their number") {
  // A stand-in for torchvision's resnet18 weights: an RGB encoder with plain names, plus fc.
  Rng rng(5);
  nn::ResNet18Encoder<float> rgb(3, rng);
  std::vector<io::WriteEntry> es = nn::state_entries<float>(rgb);
  es.push_back(io::WriteEntry::of("fc.weight", Tensor<float>({1000, 512})));
  es.push_back(io::WriteEntry::of("fc.bias", Tensor<float>({1000})));
  const std::string path = tmp_path("imagenet.safetensors");
  io::write_safetensors(path, es);
  const Tensor<float>& w = rgb.conv1.weight.value();  // (64, 3, 7, 7)
  struct Case {
    Index in_ch, image_ch;
  };
  for (Case c : {Case{1, 1}, Case{2, 1}, Case{3, 3}, Case{6, 3}}) {
    CAPTURE(c.in_ch);
    nn::ResNet18Encoder<float> enc(c.in_ch, rng);
    nn::init_encoder_from_imagenet(enc, path, c.image_ch);
    const Tensor<float>& v = enc.conv1.weight.value();
    const float images = float(c.in_ch / c.image_ch);
    for (Index o : {0, 17, 63})
      for (Index ch = 0; ch < c.in_ch; ++ch)
        for (Index k : {0, 24, 48}) {
          const Index ky = k / 7, kx = k % 7;
          const float want =
              c.image_ch == 1
                  ? (w.at(o, 0, ky, kx) + w.at(o, 1, ky, kx) + w.at(o, 2, ky, kx)) / 3 / images
                  : w.at(o, ch % 3, ky, kx) / images;
          CHECK(v.at(o, ch, ky, kx) == doctest::Approx(want).epsilon(1e-6));
        }
    CHECK(
        (enc.layers[3][1].conv2.weight.value().vec() == rgb.layers[3][1].conv2.weight.value().vec())
            .all());
    CHECK((enc.layers[0][0].bn1.running_var.vec() == rgb.layers[0][0].bn1.running_var.vec()).all());
  }
  nn::ResNet18Encoder<float> odd(4, rng);
  CHECK_THROWS_WITH_AS(
      nn::init_encoder_from_imagenet(odd, path, 3),
      (path + ": encoder input of 4 channels is not a whole number of 3-channel images").c_str(),
      Error);
  fs::remove(path);
}

TEST_CASE("a pose net trained at another output scale computes the same and saves as at 0.01") {
  nn::PoseResNet<float> ref(1, 5), scaled(1, 5);
  ref.mode = scaled.mode = Mode::Eval;
  scaled.set_output_scale(0.1);  // the last conv's weights divided by 10
  CHECK(scaled.output_scale == 0.1);
  CHECK(scaled.net[3].weight.value()[7] ==
        doctest::Approx(ref.net[3].weight.value()[7] / 10).epsilon(1e-6));
  Rng rng(3);
  const Var<float> a(Tensor<float>::normal({2, 1, 64, 64}, rng)),
      b(Tensor<float>::normal({2, 1, 64, 64}, rng));
  const Tensor<float> want = ref(a, b).value(), got = scaled(a, b).value();
  for (Index i = 0; i < want.numel(); ++i) CHECK(got[i] == doctest::Approx(want[i]).epsilon(1e-5));
  // Written at the reference's scale: a plain PoseResNet loads it and gives the same outputs.
  scaled.net[3].bias.mutable_value()[2] += 0.5f;  // as if trained: tz moves by 0.1 · 0.5
  const Tensor<float> trained = scaled(a, b).value();
  const std::string path = tmp_path("pose_scaled.safetensors");
  nn::save_state<float>(scaled, path);
  nn::PoseResNet<float> back(1, 9);
  back.mode = Mode::Eval;
  nn::load_state<float>(back, path);
  fs::remove(path);
  CHECK(back.output_scale == nn::PoseResNet<float>::kReferenceScale);
  const Tensor<float> again = back(a, b).value();
  for (Index i = 0; i < trained.numel(); ++i)
    CHECK(again[i] == doctest::Approx(trained[i]).epsilon(1e-5));
  CHECK(trained[2] - want[2] == doctest::Approx(0.05).epsilon(1e-3));
  CHECK_THROWS_WITH_AS(scaled.set_output_scale(0),
                       doctest::Contains("output scale must be positive"), Error);
}

}  // namespace test_weights
