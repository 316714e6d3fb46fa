// tsfm-synth: renders the synthetic RGB-thermal world in the prepared ViViD layout (with GT depth
// and poses), or in ViViD's or MS2's layout as distributed (for tsfm-prepare), and/or a contact
// sheet of what it looks like.
//   tsfm-synth --out data/synth                 the demo dataset (4 train + 2 test x 200 frames)
//   tsfm-synth --out raw --layout ms2           the same world as MS2 distributes its files
//   tsfm-synth --preview sheet.png              one frame of each sequence: RGB | thermal | depth
#include <CLI/CLI.hpp>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <map>
#include <string>
#include <tsfm/core/parallel.hpp>
#include <tsfm/synth/ms2_layout.hpp>
#include <tsfm/synth/vivid_layout.hpp>
#include <tsfm/synth/world.hpp>

int main(int argc, char** argv) {
  CLI::App app{"Render the synthetic RGB-thermal world in the prepared ViViD layout"};
  tsfm::synth::SynthOptions o;
  std::string out, preview;
  int threads = 0;
  bool quiet = false;
  app.add_option("--out", out, "Dataset root to write (created)");
  app.add_option("--preview", preview, "Write a contact-sheet PNG here");
  app.add_option("--seed", o.seed, "World seed")->capture_default_str();
  app.add_option("--frames", o.frames, "Frames per sequence")
      ->capture_default_str()
      ->check(CLI::Range(3, 100000));
  app.add_option("--width", o.width, "Image width")
      ->capture_default_str()
      ->check(CLI::Range(16, 4096));
  app.add_option("--height", o.height, "Image height")
      ->capture_default_str()
      ->check(CLI::Range(16, 4096));
  app.add_option("--indoor-train", o.indoor_train, "Indoor training sequences (well-lit, varying)")
      ->capture_default_str()
      ->check(CLI::Range(0, 100));
  app.add_option("--indoor-test", o.indoor_test, "Indoor val/test sequences (dark)")
      ->capture_default_str()
      ->check(CLI::Range(0, 100));
  app.add_option("--outdoor-train", o.outdoor_train, "Outdoor training sequences (day)")
      ->capture_default_str()
      ->check(CLI::Range(0, 100));
  app.add_option("--outdoor-test", o.outdoor_test, "Outdoor val/test sequences (night)")
      ->capture_default_str()
      ->check(CLI::Range(0, 100));
  app.add_option("--indoor-lit-test", o.indoor_lit_test,
                 "Held-out well-lit indoor test sequences (test_indoor_welllit.txt)")
      ->capture_default_str()
      ->check(CLI::Range(0, 100));
  app.add_option("--outdoor-lit-test", o.outdoor_lit_test,
                 "Held-out day outdoor test sequences (test_outdoor_day.txt)")
      ->capture_default_str()
      ->check(CLI::Range(0, 100));
  std::string camera = "a65";
  app.add_option("--camera", camera,
                 "Thermal camera to render for: a65, planck:R,B,F,O, tlinear:0.01, tlinear:0.1 or "
                 "agc8 (8-bit PNGs; docs/cameras.md)")
      ->capture_default_str();
  app.add_option("--netd", o.sensor.netd, "Thermal noise (NETD), °C")->capture_default_str();
  app.add_option("--blur", o.sensor.blur_sigma, "Thermal optics blur sigma, px")
      ->capture_default_str();
  app.add_option("--thermal-detail", o.thermal_detail,
                 "Fine thermal surface heterogeneity, °C (0: smooth fields only)")
      ->check(CLI::Range(0.0, 20.0))
      ->capture_default_str();
  app.add_option("--speed-scale", o.speed_scale,
                 "Multiply the camera's speed along its path (more parallax per frame)")
      ->check(CLI::Range(0.1, 10.0))
      ->capture_default_str();
  using SM = tsfm::synth::SynthOptions::SceneMix;
  using MM = tsfm::synth::SynthOptions::MotionMix;
  std::map<std::string, SM> scenes;
  for (SM m : {SM::Mixed, SM::Rooms, SM::Corridors}) scenes[tsfm::synth::scene_mix_name(m)] = m;
  std::map<std::string, MM> motions;
  for (MM m : {MM::Mixed, MM::Slow, MM::Aggressive}) motions[tsfm::synth::motion_mix_name(m)] = m;
  app.add_option("--indoor-scenes", o.indoor_scenes,
                 "Indoor scenes: mixed (rooms and corridors in turn), rooms or corridors")
      ->transform(CLI::CheckedTransformer(scenes, CLI::ignore_case))
      ->default_str("mixed");
  app.add_option("--motion", o.motion,
                 "Camera motion: mixed (slow and aggressive in turn), slow or aggressive")
      ->transform(CLI::CheckedTransformer(motions, CLI::ignore_case))
      ->default_str("mixed");
  app.add_option("--threads", threads, "OpenMP threads (0: all)");
  std::string layout = "prepared";
  app.add_option("--layout", layout,
                 "prepared (what tsfm-train reads), vivid or ms2 (those datasets as distributed, "
                 "for tsfm-prepare; vivid renders at twice the size)")
      ->capture_default_str()
      ->check(CLI::IsMember({"prepared", "vivid", "ms2"}));
  app.add_flag("--compact", o.compact, "Compress the PNGs at full effort (smaller, slower)");
  app.add_flag("--quiet", quiet, "Print nothing but errors");
  CLI11_PARSE(app, argc, argv);
  if (out.empty() && preview.empty()) {
    std::fprintf(stderr, "tsfm-synth: nothing to do; give --out DIR and/or --preview FILE\n");
    return 2;
  }
  tsfm::set_threads(threads);
  try {
    try {
      o.sensor.camera = tsfm::thermal::parse_camera(camera);
    } catch (const tsfm::Error& e) { throw tsfm::Error(std::string("--camera: ") + e.what()); }
    const auto t0 = std::chrono::steady_clock::now();
    if (!out.empty()) {
      const auto report = [&](const tsfm::synth::SequenceSpec& s, double sec) {
        if (!quiet) std::printf("  %-32s %5d frames  %6.2f s\n", s.name.c_str(), s.frames, sec);
        std::fflush(stdout);
      };
      const auto specs = layout == "ms2"     ? tsfm::synth::write_dataset_ms2(out, o, report)
                         : layout == "vivid" ? tsfm::synth::write_dataset_vivid(out, o, report)
                                             : tsfm::synth::write_dataset(out, o, report);
      const double sec =
          std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
      std::uintmax_t bytes = 0;
      for (const auto& e : std::filesystem::recursive_directory_iterator(out))
        if (e.is_regular_file()) bytes += e.file_size();
      if (!quiet)
        std::printf(
            "tsfm-synth: %zu sequences x %d frames at %d x %d in %.2f s (%d thread%s), %.1f MB "
            "in %s\n",
            specs.size(), o.frames, o.height * (layout == "vivid" ? 2 : 1),
            o.width * (layout == "vivid" ? 2 : 1), sec, tsfm::max_threads(),
            tsfm::max_threads() == 1 ? "" : "s", bytes / 1e6, out.c_str());
    }
    if (!preview.empty()) {
      const auto specs = tsfm::synth::demo_sequences(o);
      const auto rig = tsfm::synth::make_rig(o.width, o.height, o.seed);
      tsfm::io::write_png(preview, tsfm::synth::contact_sheet(specs, rig, o.sensor));
      if (!quiet) {
        std::printf("tsfm-synth: contact sheet %s, rows:", preview.c_str());
        for (const auto& s : specs) std::printf(" %s", s.name.c_str());
        std::printf("; columns: RGB | thermal N_CC | disparity\n");
      }
    }
  } catch (const std::exception& e) {
    std::fprintf(stderr, "tsfm-synth: %s\n", e.what());
    return 1;
  }
  return 0;
}
