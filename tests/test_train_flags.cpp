// tsfm-train's command line as the tool parses it: its defaults where they differ from the
// library's, --paper, and flags given beside it.
#include <doctest/doctest.h>

#include "train_flags.hpp"

using namespace tsfm;

namespace {
tool::Command parse(const std::string& line) {
  CLI::App app;
  const std::vector<tool::Flag> flags = tool::train_flags();
  tool::Command cmd;
  const std::vector<CLI::Option*> opts = tool::declare(app, cmd, flags);
  app.parse(line, false);
  tool::apply_paper(cmd, flags, opts);
  tool::apply_preset(cmd, flags, opts);
  return cmd;
}
}  // namespace

TEST_CASE("tsfm-train: its defaults: no visible baseline, λV 0.1 in MS, derotated pairs, input") {
  const train::TrainConfig ms = parse("data --mode MS").train;
  CHECK(ms.derotate);
  // The input per image outdoors, for the thermal models; fixed indoors and for RGB input.
  using N = thermal::InputNorm;
  CHECK(ms.input_norm == N::Fixed);
  CHECK(parse("data --mode MS --scene-type outdoor").train.input_norm == N::Image);
  CHECK(parse("data --mode T --scene-type outdoor").train.input_norm == N::Image);
  CHECK(parse("data --mode RGB --scene-type outdoor").train.input_norm == N::Fixed);
  CHECK(parse("data --mode T --input-norm image").train.input_norm == N::Image);
  CHECK(parse("data --scene-type outdoor --input-norm fixed").train.input_norm == N::Fixed);
  CHECK(parse("data --mode RGB").train.derotate);
  CHECK_FALSE(parse("data --derotate 0").train.derotate);
  CHECK_FALSE(ms.loss.visible_baseline);
  CHECK(ms.loss.depth_unit == 1);
  CHECK(ms.loss.lambda_V == doctest::Approx(0.1));
  CHECK(ms.loss.lambda_T == doctest::Approx(0.25));  // the indoor preset's
  CHECK(ms.loss.gamma_V == doctest::Approx(0.85));
  const train::TrainConfig outdoor = parse("data --mode MS --scene-type outdoor").train;
  CHECK(outdoor.loss.lambda_V == doctest::Approx(0.1));
  CHECK(outdoor.loss.lambda_T == doctest::Approx(1.0));
  const train::TrainConfig t = parse("data --mode T").train;
  CHECK(t.loss.lambda_V == doctest::Approx(1.0));  // unused by T: the preset's, as it was
  CHECK(parse("data --mode MS -r 0.7").train.loss.lambda_V == doctest::Approx(0.7));
  CHECK(parse("data --derotate 1").train.derotate);
  CHECK(parse("data --paper --scene-type outdoor").train.input_norm == thermal::InputNorm::Fixed);
  CHECK_FALSE(parse("data --paper").train.derotate);
  CHECK(parse("data --paper --input-norm image").train.input_norm == thermal::InputNorm::Image);
}

TEST_CASE("tsfm-train --paper: the library's defaults, the paper's setting, every one") {
  for (const char* scene : {"indoor", "outdoor"})
    for (const char* mode : {"T", "MS", "RGB"}) {
      CAPTURE(scene);
      CAPTURE(mode);
      const tool::Command cmd =
          parse(std::string("data --paper --mode ") + mode + " --scene-type " + scene);
      train::TrainConfig lib;
      lib.data = "data";
      lib.scene = parse_scene(scene);
      lib.loss = loss::LossConfig::preset(lib.scene, loss::parse_mode(mode));
      const nlohmann::ordered_json want = lib.settings(), got = cmd.train.settings();
      for (const auto& [key, value] : want.items()) {
        CAPTURE(key);
        CHECK(got.at(key) == value);
      }
      CHECK(got.size() == want.size());
    }
  // Flags beside it still apply.
  const train::TrainConfig c = parse("data --mode MS --paper --derotate 1 -r 0.5").train;
  CHECK(c.derotate);
  CHECK(c.loss.depth_unit == 1);
  CHECK(c.loss.visible_baseline);
  CHECK(c.loss.lambda_V == doctest::Approx(0.5));
  CHECK_FALSE(parse("data --mode MS --paper --visible-baseline 0").train.loss.visible_baseline);
}
