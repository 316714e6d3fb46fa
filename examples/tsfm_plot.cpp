// tsfm-plot: pictures that compare trained models.
//   tsfm-plot curves OUT.png LABEL=RUN_DIR ...       the runs' validation curves side by side
//                                                    (a label given again: another seed of it)
//   tsfm-plot frame OUT.png DATA --sequence SEQ --frame K --model LABEL=DISP.safetensors ...
//                                                    one frame: RGB, thermal input, ground-truth
//                                                    depth and each model's depth
#include <CLI/CLI.hpp>
#include <algorithm>
#include <cstdio>
#include <string>
#include <tsfm/core/parallel.hpp>
#include <tsfm/core/scene.hpp>
#include <tsfm/eval/figures.hpp>
#include <tsfm/nn/net_files.hpp>
#include <tsfm/train/curves.hpp>
#include <utility>
#include <vector>

namespace {
// "LABEL=PATH" split at its first '='; `flag` names the argument in the error.
std::pair<std::string, std::string> label_and_path(const std::string& s, const char* flag) {
  const auto eq = s.find('=');
  tsfm::check(eq != std::string::npos && eq > 0 && eq + 1 < s.size(), flag, ": '", s,
              "' is not LABEL=PATH");
  return {s.substr(0, eq), s.substr(eq + 1)};
}
}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"Pictures that compare trained models: validation curves, one frame's depth"};
  app.require_subcommand(1);
  app.fallthrough();
  int threads = 0;
  app.add_option("--threads", threads, "OpenMP threads (0: all)")->check(CLI::NonNegativeNumber);

  std::string curves_out;
  std::vector<std::string> runs;
  CLI::App* curves = app.add_subcommand(
      "curves",
      "The validation curves of several runs side by side (AbsRel beside the constant "
      "depth's and the 5-frame ATE, or the validation loss), per epoch");
  curves->add_option("out", curves_out, "PNG to write")->required();
  curves
      ->add_option("runs", runs,
                   "LABEL=RUN_DIR, a training run's folder; a label given again is another "
                   "seed of that model (drawn faint, their mean bold)")
      ->required();

  std::string frame_out, root, sequence, scene;
  tsfm::Index frame = 0;
  std::vector<std::string> model_args;
  tsfm::eval::FrameFigureOptions fig;
  fig.data.height = 128, fig.data.width = 160;
  std::string camera = "a65";
  bool no_rgb = false;
  double cap = 0;
  CLI::App* frame_cmd = app.add_subcommand(
      "frame",
      "One frame side by side: RGB, the thermal input, the ground-truth depth and each "
      "model's depth (median-scaled to the ground truth; disparity through magma)");
  frame_cmd->add_option("out", frame_out, "PNG to write")->required();
  frame_cmd->add_option("data", root, "Dataset root (prepared ViViD layout)")->required();
  frame_cmd->add_option("--sequence", sequence, "A sequence folder under the root")->required();
  frame_cmd->add_option("--frame", frame, "Frame index in the sequence")
      ->capture_default_str()
      ->check(CLI::NonNegativeNumber);
  frame_cmd->add_option("--model", model_args, "LABEL=DISP.safetensors, a DispResNet's weights")
      ->required()
      ->expected(1)
      ->take_all();
  frame_cmd->add_option("--scene-type", scene, "indoor or outdoor: τ and the depth cap")
      ->check(CLI::IsMember({"indoor", "outdoor"}));
  frame_cmd->add_option("--camera", camera, "Thermal camera (docs/cameras.md)")
      ->capture_default_str();
  frame_cmd->add_option("--height", fig.data.height, "Network input height")
      ->capture_default_str()
      ->check(CLI::Range(32, 4096));
  frame_cmd->add_option("--width", fig.data.width, "Network input width")
      ->capture_default_str()
      ->check(CLI::Range(32, 4096));
  frame_cmd->add_option("--depth-cap", cap, "GT depth cap in metres (default by scene type)")
      ->check(CLI::PositiveNumber);
  frame_cmd->add_option("--zoom", fig.zoom, "Each panel at this many times the network size")
      ->capture_default_str()
      ->check(CLI::Range(1, 8));
  frame_cmd->add_flag("--no-rgb", no_rgb, "Leave out the RGB image");
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    if (e.get_exit_code() == 0) return app.exit(e);  // --help
    std::fprintf(stderr, "tsfm-plot: %s\nRun with --help for more information.\n", e.what());
    return 1;
  }
  tsfm::set_threads(threads);
  try {
    if (*curves) {
      std::vector<tsfm::train::RunGroup> groups;
      for (const std::string& r : runs) {
        const auto [label, dir] = label_and_path(r, "curves");
        auto it = std::find_if(groups.begin(), groups.end(),
                               [&](const tsfm::train::RunGroup& g) { return g.label == label; });
        if (it == groups.end()) groups.push_back({label, {}}), it = groups.end() - 1;
        it->dirs.push_back(dir);
      }
      tsfm::eval::ChartOptions co;
      co.columns = 2;
      tsfm::io::write_png(curves_out,
                          tsfm::eval::plot_charts(tsfm::train::comparison_charts(groups), co));
    } else {
      const tsfm::Scene sc =
          scene.empty() ? tsfm::scene_of_split(sequence) : tsfm::parse_scene(scene);
      fig.data.range = tsfm::thermal::ThermalRange::of(sc);
      fig.depth_cap = cap > 0 ? cap : tsfm::scene_defaults(sc).depth_cap;
      fig.with_rgb = !no_rgb;
      try {
        fig.data.camera = tsfm::thermal::parse_camera(camera);
      } catch (const tsfm::Error& e) { throw tsfm::Error(std::string("--camera: ") + e.what()); }
      std::vector<tsfm::nn::DispResNet<float>> nets;
      std::vector<std::string> labels;
      std::vector<tsfm::thermal::InputNorm> norms(model_args.size());
      nets.reserve(model_args.size());
      for (const std::string& m : model_args) {
        const auto [label, path] = label_and_path(m, "--model");
        labels.push_back(label);
        nets.push_back(tsfm::nn::open_disp_net<float>(path, &norms[nets.size()]));
      }
      std::vector<tsfm::eval::FigureModel> models;
      for (std::size_t k = 0; k < nets.size(); ++k)
        models.push_back({labels[k], &nets[k], norms[k]});
      tsfm::io::write_png(frame_out, tsfm::eval::frame_figure(root, sequence, frame, models, fig));
    }
  } catch (const std::exception& e) {
    std::fprintf(stderr, "tsfm-plot: %s\n", e.what());
    return 1;
  }
  return 0;
}
