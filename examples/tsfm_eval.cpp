// tsfm-eval: depth (and pose) errors of trained networks on a test split of the prepared ViViD
// layout, as the paper's Table I (reference-notes §6, §7).
//   tsfm-eval DATA --pretrained-disp disp.safetensors [--pretrained-pose pose.safetensors]
//             [--scene-type indoor|outdoor] [--split test_indoor.txt ...] [--json]
// --split may be given several times (MS2's test_day, test_night and test_rainy splits): each is
// evaluated and reported in turn.
// The scene type picks the split (test_<type>.txt), the depth cap and the thermal range τ
// (core/scene.hpp: 10 m and 10-40 °C indoor, 80 m and 0-30 °C outdoor); without it they follow
// the split's name (scene_of_split). The disp file's conv1 decides the input: 3 channels is the
// RGB baseline, 1 is thermal.
// --pretrained-disp (with --pretrained-pose, once each a model or never) may be given several
// times: one model trained with several seeds. Each is evaluated; --row then prints each figure's
// mean ± standard deviation over them, --json each result and their spread.
#include <CLI/CLI.hpp>
#include <cstdio>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <string>
#include <tsfm/core/parallel.hpp>
#include <tsfm/core/scene.hpp>
#include <tsfm/eval/evaluate.hpp>
#include <tsfm/nn/net_files.hpp>
#include <vector>

namespace {
// A scene type's depth cap in metres, as help text.
std::string cap_of(tsfm::Scene s) {
  char b[32];
  std::snprintf(b, sizeof b, "%g", tsfm::scene_defaults(s).depth_cap);
  return b;
}
}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"Depth and pose errors of trained networks on a test split (ViViD layout)"};
  std::string root, scene, name;
  std::vector<std::string> disp_files, pose_files;
  std::vector<std::string> splits;
  tsfm::eval::EvalOptions opt;
  double cap = 0;
  int threads = 0;
  bool json = false;
  app.add_option("data", root, "Dataset root (prepared ViViD layout)")->required();
  const std::string cap_in = cap_of(tsfm::Scene::Indoor), cap_out = cap_of(tsfm::Scene::Outdoor);
  app.add_option("--scene-type", scene,
                 "indoor or outdoor: split test_<type>.txt, cap " + cap_in + " / " + cap_out + " m")
      ->check(CLI::IsMember({"indoor", "outdoor"}));
  app.add_option("--split", splits,
                 "Split file under the root (default " +
                     tsfm::split_name(tsfm::Scene::Indoor, tsfm::Split::Test) +
                     "); give it again for more splits, each reported in turn")
      ->expected(1)
      ->take_all();
  std::string camera = "a65";
  app.add_option("--camera", camera,
                 "Thermal camera: a65, planck:R,B,F,O, tlinear:0.01, tlinear:0.1 or agc8 "
                 "(docs/cameras.md)")
      ->capture_default_str();
  app.add_option("--pretrained-disp", disp_files,
                 "DispResNet weights (safetensors); again for more models of one kind (seeds)")
      ->required()
      ->expected(1)
      ->take_all();
  app.add_option("--pretrained-pose", pose_files,
                 "PoseResNet weights (safetensors), once a --pretrained-disp or never")
      ->expected(1)
      ->take_all();
  app.add_option("--height", opt.data.height, "Network input height")
      ->capture_default_str()
      ->check(CLI::Range(32, 4096));
  app.add_option("--width", opt.data.width, "Network input width")
      ->capture_default_str()
      ->check(CLI::Range(32, 4096));
  app.add_option("--depth-cap", cap,
                 "GT depth cap in metres (default " + cap_in + " indoor, " + cap_out + " outdoor)")
      ->check(CLI::PositiveNumber);
  app.add_option("--frame-step", opt.frame_step,
                 "Depth on every k-th frame; pose snippets start every k-th frame")
      ->capture_default_str()
      ->check(CLI::Range(1, 1000000));
  app.add_option("--max-frames", opt.max_frames, "Only the first N frames of a sequence (0: all)")
      ->capture_default_str()
      ->check(CLI::NonNegativeNumber);
  app.add_option("--batch", opt.batch, "Frames per network call")
      ->capture_default_str()
      ->check(CLI::Range(1, 1024));
  app.add_option("--threads", threads, "OpenMP threads (0: all)")->check(CLI::NonNegativeNumber);
  app.add_flag("--json", json, "Print the results as JSON only");
  bool row = false, row_constant = false;
  app.add_flag("--row", row, "Print one Markdown row: name, the 7 depth means, ATE, RE");
  app.add_flag("--row-constant", row_constant,
               "With --row, also the constant (median-scaled) depth's row");
  app.add_option("--name", name, "Method name in the table (default: the disp file's name)");
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    if (e.get_exit_code() == 0) return app.exit(e);  // --help
    std::fprintf(stderr, "tsfm-eval: %s\nRun with --help for more information.\n", e.what());
    return 1;
  }
  tsfm::set_threads(threads);
  try {
    if (splits.empty())
      splits.push_back(tsfm::split_name(
          scene.empty() ? tsfm::Scene::Indoor : tsfm::parse_scene(scene), tsfm::Split::Test));
    if (name.empty()) name = std::filesystem::path(disp_files[0]).stem().string();
    tsfm::check(pose_files.empty() || pose_files.size() == disp_files.size(),
                "--pretrained-pose: ", pose_files.size(), " given for ", disp_files.size(),
                " --pretrained-disp; give one a model, or none");
    try {
      opt.data.camera = tsfm::thermal::parse_camera(camera);
    } catch (const tsfm::Error& e) { throw tsfm::Error(std::string("--camera: ") + e.what()); }
    if (const char* w = tsfm::thermal::camera_warning(opt.data.camera))
      std::fprintf(stderr, "tsfm-eval: warning: %s\n", w);

    struct Model {
      tsfm::nn::DispResNet<float> disp;
      tsfm::nn::PoseResNet<float> pose;
      bool has_pose = false;
    };
    std::vector<Model> models(disp_files.size());
    for (std::size_t k = 0; k < models.size(); ++k) {
      Model& m = models[k];
      tsfm::thermal::InputNorm norm{};
      m.disp = tsfm::nn::open_disp_net<float>(disp_files[k], &norm);
      if (k == 0) opt.data.input_norm = norm;
      tsfm::nn::check_input_norm(norm, disp_files[k], opt.data.input_norm,
                                 disp_files[0] + " (one kind of model a call) was trained on");
      tsfm::check(m.disp.encoder.in_channels == models[0].disp.encoder.in_channels, disp_files[k],
                  ": takes ", m.disp.encoder.in_channels, "-channel images, but ", disp_files[0],
                  " takes ", models[0].disp.encoder.in_channels, " (one kind of model a call)");
      if (!pose_files.empty()) {
        bool derotated = false;
        tsfm::thermal::InputNorm pose_norm{};
        m.pose = tsfm::nn::open_pose_net<float>(pose_files[k], &derotated, &pose_norm);
        m.has_pose = true;
        tsfm::nn::check_input_norm(pose_norm, pose_files[k], norm,
                                   disp_files[k] + " was trained on");
        if (k == 0) opt.derotate = derotated;
        tsfm::check(derotated == opt.derotate, pose_files[k], ": a pose net trained ",
                    derotated ? "on derotated pairs" : "on whole pairs", ", but ", pose_files[0],
                    " was trained ", opt.derotate ? "on derotated pairs" : "on whole pairs",
                    " (one kind of model a call)");
        tsfm::check(m.pose.image_channels == m.disp.encoder.in_channels, pose_files[k],
                    ": the PoseResNet takes ", m.pose.image_channels, "-channel images, but ",
                    disp_files[k], " takes ", m.disp.encoder.in_channels);
      }
    }
    opt.rgb_input = models[0].disp.encoder.in_channels == 3;
    const bool several = models.size() > 1;
    nlohmann::json all = nlohmann::json::array();
    for (const std::string& split : splits) {
      opt.data.split = split;
      const tsfm::Scene sc = scene.empty() ? tsfm::scene_of_split(split) : tsfm::parse_scene(scene);
      opt.data.range = tsfm::thermal::ThermalRange::of(sc);
      opt.depth_cap = cap > 0 ? cap : tsfm::scene_defaults(sc).depth_cap;
      std::vector<tsfm::eval::EvalResult> results;
      for (Model& m : models)
        results.push_back(tsfm::eval::evaluate(m.disp, m.has_pose ? &m.pose : nullptr, root, opt));
      const tsfm::eval::EvalResult& r = results[0];
      std::string label = splits.size() > 1 ? name + " (" + split + ")" : name;
      if (several) label += " (" + std::to_string(models.size()) + " models)";
      if (json) {
        nlohmann::json j;
        if (several) {
          j["models"] = nlohmann::json::array();
          for (const auto& x : results) j["models"].push_back(tsfm::eval::to_json(x));
          j["spread"] = tsfm::eval::to_json(tsfm::eval::spread(results));
        } else {
          j = tsfm::eval::to_json(r);
        }
        if (splits.size() > 1) j["split"] = split;
        all.push_back(j);
      } else if (row && several) {
        const tsfm::eval::Spread s = tsfm::eval::spread(results);
        std::printf("%s\n", tsfm::eval::spread_row(label, s).c_str());
        if (row_constant)
          std::printf("%s\n",
                      tsfm::eval::spread_row("constant depth (median-scaled)", s, true).c_str());
      } else if (row) {
        const auto line = [&](const std::string& what, const tsfm::eval::DepthMetrics& m,
                              bool with_pose) {
          std::string t = "| " + what;
          for (double v : {m.abs_rel, m.sq_rel, m.rms, m.rms_log, m.a1, m.a2, m.a3})
            t += " | " + tsfm::eval::detail::fixed(v, 3);
          if (with_pose && r.has_pose)
            t += " | " + tsfm::eval::detail::fixed(r.pose.ate, 4) + " | " +
                 tsfm::eval::detail::fixed(r.pose.re, 4) + " |";
          else
            t += " | – | – |";
          std::printf("%s\n", t.c_str());
        };
        line(label, r.depth, true);
        if (row_constant) line("constant depth (median-scaled)", r.constant, false);
      } else {
        std::printf("%stsfm-eval: %s on %s/%s, %s input at %d x %d, %d thread%s\n\n",
                    &split == &splits.front() ? "" : "\n", label.c_str(), root.c_str(),
                    split.c_str(), opt.rgb_input ? "RGB" : "thermal", opt.data.height,
                    opt.data.width, tsfm::max_threads(), tsfm::max_threads() == 1 ? "" : "s");
        for (std::size_t k = 0; k < results.size(); ++k)
          std::printf(
              "%s%s", k ? "\n" : "",
              tsfm::eval::format_table(results[k], several ? disp_files[k] : label).c_str());
        if (several) {
          const tsfm::eval::Spread s = tsfm::eval::spread(results);
          std::printf(
              "\n**%s**: mean ± standard deviation over the models\n\n"
              "| method | AbsRel | SqRel | RMS | RMSlog | δ<1.25 | δ<1.25² | δ<1.25³ | ATE | "
              "RE |\n| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |\n%s\n%s\n",
              label.c_str(), tsfm::eval::spread_row(name, s).c_str(),
              tsfm::eval::spread_row("constant depth (median-scaled)", s, true).c_str());
        }
      }
    }
    if (json)
      std::printf("%s\n",
                  (splits.size() > 1 ? nlohmann::json{{"splits", all}} : all[0]).dump(2).c_str());
  } catch (const std::exception& e) {
    std::fprintf(stderr, "tsfm-eval: %s\n", e.what());
    return 1;
  }
  return 0;
}
