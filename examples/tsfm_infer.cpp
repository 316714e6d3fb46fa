// tsfm-infer: depth (and, with a pose network, the camera trajectory) for a folder of 16-bit
// thermal PNG frames, no ground truth needed. What it writes: include/tsfm/eval/infer.hpp.
//   tsfm-infer frames/ --out pred --pretrained-disp disp.safetensors
//   tsfm-infer frames/ --out pred --pretrained-disp d.safetensors --pretrained-pose p.safetensors
//              --scene-type outdoor --intrinsics cam_T.txt
//   camera | tsfm-infer --stream 640x512 --pretrained-disp d.safetensors > depth.f32
// --stream reads raw frames (16-bit little-endian counts, or 8-bit with --camera agc8) from stdin
// back to back and writes each frame's depth, float32 at the input size, to stdout (or to --out
// DIR as NNNNNN.npy), with frames per second on stderr.
#include <unistd.h>

#include <CLI/CLI.hpp>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <iostream>
#include <optional>
#include <string>
#include <tsfm/core/parallel.hpp>
#include <tsfm/core/scene.hpp>
#include <tsfm/eval/infer.hpp>
#include <tsfm/nn/net_files.hpp>

namespace {

// A scene type's thermal range as help text: "10-40 °C".
std::string range_of(tsfm::Scene s) {
  const tsfm::thermal::ThermalRange r = tsfm::thermal::ThermalRange::of(s);
  char b[64];
  std::snprintf(b, sizeof b, "%g-%g °C", r.min_c, r.max_c);
  return b;
}

// Runs f, prefixing any tsfm::Error with the flag whose file it was reading.
template <class F>
auto with_flag(const char* flag, F&& f) {
  try {
    return f();
  } catch (const tsfm::Error& e) { throw tsfm::Error(std::string(flag) + ": " + e.what()); }
}

// --stream WxH: frames from stdin, depth to stdout or a folder, frames per second on stderr.
int run_stream(const std::string& size, const std::string& input, const std::string& out,
               const std::string& disp_path, tsfm::eval::InferOptions o, bool quiet) {
  tsfm::eval::StreamOptions so;
  const auto x = size.find_first_of("xX");
  char* end = nullptr;
  so.width = x == std::string::npos ? 0 : static_cast<int>(std::strtol(size.c_str(), &end, 10));
  const bool w_ok = x != std::string::npos && end == size.c_str() + x;
  so.height = w_ok ? static_cast<int>(std::strtol(size.c_str() + x + 1, &end, 10)) : 0;
  tsfm::check(w_ok && *end == '\0' && so.width > 0 && so.height > 0, "--stream: '", size,
              "' is not a frame size (expected WxH, e.g. 640x512)");
  tsfm::check(input.empty(), "input: with --stream the frames come from stdin, not '", input, "'");
  so.bits = o.eight_bit_ok() ? 8 : 16;
  if (!out.empty() && out != "-") so.out_dir = out;
  tsfm::check(!so.out_dir.empty() || !::isatty(STDOUT_FILENO),
              "--stream: stdout is a terminal; redirect it, or give --out DIR");
  auto disp = with_flag("--pretrained-disp",
                        [&] { return tsfm::nn::open_disp_net<float>(disp_path, &o.input_norm); });
  const auto res = tsfm::eval::infer_stream(
      std::cin, "stdin", so.out_dir.empty() ? &std::cout : nullptr, disp, o, so,
      [&](tsfm::Index n, double fps) {
        if (!quiet)
          std::fprintf(stderr, "tsfm-infer: %lld frames, %.1f frames/s\n", (long long)n, fps);
      });
  if (!quiet)
    std::fprintf(stderr, "tsfm-infer: %lld frame%s of %d x %d %d-bit in %.2f s: %.2f frames/s\n",
                 (long long)res.frames, res.frames == 1 ? "" : "s", so.width, so.height, so.bits,
                 res.seconds, res.frames_per_second());
  return 0;
}

int run(int argc, char** argv) {
  CLI::App app{"Depth and ego-motion for a folder of thermal frames (16-bit PNG raw counts)"};
  std::string input, out, disp_path, pose_path, intrinsics;
  std::string scene = tsfm::scene_name(tsfm::Scene::Indoor);
  std::optional<double> t_min, t_max;
  tsfm::eval::InferOptions o;
  int threads = 0;
  bool quiet = false;
  std::string stream;
  app.add_option("input", input, "Folder of thermal PNG frames (taken in name order)");
  app.add_option("--out", out,
                 "Output folder (created); with --stream, '-' (the default) is stdout");
  app.add_option("--stream", stream,
                 "WxH: read raw WxH frames from stdin (16-bit little-endian counts, or 8-bit with "
                 "--camera agc8), write float32 depth frames at WxH to stdout or --out");
  app.add_option("--pretrained-disp", disp_path, "DispResNet weights (safetensors)")->required();
  app.add_option("--pretrained-pose", pose_path,
                 "PoseResNet weights: also estimate the trajectory");
  app.add_option("--scene-type", scene,
                 "Thermal range: indoor " + range_of(tsfm::Scene::Indoor) + ", outdoor " +
                     range_of(tsfm::Scene::Outdoor))
      ->capture_default_str()
      ->check(CLI::IsMember({"indoor", "outdoor"}));
  app.add_option("--t-min", t_min, "Override the range's low end, °C");
  app.add_option("--t-max", t_max, "Override the range's high end, °C");
  app.add_option("--height", o.height, "Network input height (multiple of 32)")
      ->capture_default_str();
  app.add_option("--width", o.width, "Network input width (multiple of 32)")->capture_default_str();
  app.add_option("--intrinsics", intrinsics,
                 "3 x 3 K of the input frames, a cam.txt (9 numbers) or an OpenCV or ROS YAML "
                 "(camera_matrix): write cam.txt (scaled) and point_cloud.ply");
  std::string camera = "a65";
  app.add_option("--camera", camera,
                 "Thermal camera: a65, planck:R,B,F,O, tlinear:0.01, tlinear:0.1 or agc8 "
                 "(8-bit AGC frames; docs/cameras.md)")
      ->capture_default_str();
  app.add_flag("--allow-8bit", o.allow_8bit,
               "Accept 8-bit thermal frames with another camera (values / 255)");
  app.add_option("--threads", threads, "OpenMP threads (0: all)");
  app.add_option("--every", o.every, "Use every N-th frame")->capture_default_str();
  app.add_option("--batch", o.batch, "Frames per network call")->capture_default_str();
  app.add_flag("--quiet", quiet, "Print nothing but errors");
  try {
    app.parse(argc, argv);
  } catch (const CLI::CallForHelp& e) { return app.exit(e); } catch (const CLI::CallForAllHelp& e) {
    return app.exit(e);
  } catch (const CLI::ParseError& e) {
    std::fprintf(stderr, "tsfm-infer: %s (see --help)\n", e.what());
    return 1;
  }

  tsfm::set_threads(threads);
  o.camera = with_flag("--camera", [&] { return tsfm::thermal::parse_camera(camera); });
  if (const char* w = tsfm::thermal::camera_warning(o.camera))
    std::fprintf(stderr, "tsfm-infer: warning: %s\n", w);
  o.range = tsfm::thermal::ThermalRange::of(tsfm::parse_scene(scene));
  if (t_min) o.range.min_c = *t_min;
  if (t_max) o.range.max_c = *t_max;
  tsfm::check(o.range.max_c > o.range.min_c,
              "--t-min/--t-max: the range must have min < max, got [", o.range.min_c, ", ",
              o.range.max_c, "] °C");
  tsfm::eval::check_network_size(o.height, o.width);
  if (!stream.empty()) return run_stream(stream, input, out, disp_path, o, quiet);
  tsfm::check(!input.empty(), "input: a folder of thermal PNG frames is required (or --stream)");
  tsfm::check(!out.empty(), "--out: an output folder is required");
  // The frames and K are checked here too (infer_folder checks them again), so that bad input
  // fails before the weights load.
  const tsfm::eval::ThermalFolder folder = tsfm::eval::open_thermal_folder(input, o.eight_bit_ok());
  if (!intrinsics.empty())
    with_flag("--intrinsics", [&] {
      return tsfm::eval::read_input_intrinsics(intrinsics, folder.width, folder.height);
    });
  o.intrinsics = intrinsics;

  auto disp = with_flag("--pretrained-disp",
                        [&] { return tsfm::nn::open_disp_net<float>(disp_path, &o.input_norm); });
  tsfm::check(disp.encoder.in_channels == 1, "--pretrained-disp: ", disp_path,
              ": the network takes ", disp.encoder.in_channels,
              "-channel (RGB) input; tsfm-infer takes thermal input (a thermal DispResNet's conv1 "
              "has 1 input channel)");
  std::optional<tsfm::nn::PoseResNet<float>> pose;
  if (!pose_path.empty()) {
    tsfm::thermal::InputNorm pose_norm{};
    pose = with_flag("--pretrained-pose", [&] {
      return tsfm::nn::open_pose_net<float>(pose_path, &o.derotate, &pose_norm);
    });
    with_flag("--pretrained-pose", [&] {
      tsfm::nn::check_input_norm(pose_norm, pose_path, o.input_norm, disp_path + " was trained on");
    });
    tsfm::check(!o.derotate || !intrinsics.empty(), "--pretrained-pose: ", pose_path,
                ": the pose network takes derotated pairs (trained with --derotate), which needs "
                "the camera's intrinsics: give --intrinsics");
    tsfm::check(pose->image_channels == 1, "--pretrained-pose: ", pose_path, ": the network takes ",
                pose->image_channels,
                "-channel (RGB) images; tsfm-infer takes thermal input (1 channel per image)");
  }

  const bool show = !quiet && ::isatty(STDERR_FILENO);
  const auto res = tsfm::eval::infer_folder(
      input, out, disp, pose ? &*pose : nullptr, o, [&](tsfm::Index done, tsfm::Index total) {
        if (show) std::fprintf(stderr, "\r  %lld / %lld frames", (long long)done, (long long)total);
      });
  if (show) std::fprintf(stderr, "\n");
  if (!quiet) {
    std::printf(
        "tsfm-infer: %lld frame%s, %d x %d %d-bit -> network %d x %d (batch norm folded), %d "
        "thread%s, %g-%g °C; %zu files in %s%s\n",
        (long long)res.frames, res.frames == 1 ? "" : "s", res.input_height, res.input_width,
        res.input_bits, o.height, o.width, tsfm::max_threads(), tsfm::max_threads() == 1 ? "" : "s",
        o.range.min_c, o.range.max_c, res.files.size(), out.c_str(),
        pose ? " (with trajectory)" : "");
    std::printf("tsfm-infer: %lld frame%s in %.2f s: %.2f frames/s (decode+net%s+write)\n",
                (long long)res.frames, res.frames == 1 ? "" : "s", res.frame_seconds,
                res.frames_per_second(), pose ? "+pose" : "");
  }
  return 0;
}

}  // namespace

// The library's messages name InferOptions fields; the user gave flags.
std::string with_flags(std::string s) {
  static const std::pair<const char*, const char*> fields[] = {
      {"InferOptions.height", "--height"},
      {"InferOptions.width", "--width"},
      {"InferOptions.range", "--scene-type, --t-min, --t-max"},
      {"InferOptions.every", "--every"}};
  for (const auto& [field, flag] : fields)
    for (std::size_t at = s.find(field); at != std::string::npos; at = s.find(field, at))
      s.replace(at, std::strlen(field), flag);
  return s;
}

int main(int argc, char** argv) {
  try {
    return run(argc, argv);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "tsfm-infer: %s\n", with_flags(e.what()).c_str());
    return 1;
  } catch (...) {
    std::fprintf(stderr, "tsfm-infer: unexpected error\n");
    return 1;
  }
}
