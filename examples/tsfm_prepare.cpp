// tsfm-prepare: converts a dataset as its authors distribute it into the prepared layout that
// tsfm-train, tsfm-eval and tsfm-infer read (include/tsfm/data/layout.hpp; docs/datasets.md).
//   tsfm-prepare vivid VIVID_ROOT OUT      ViViD: its 14 scenes, resized to 320 x 256, the splits
//   tsfm-prepare ms2 MS2_ROOT OUT          MS2: sync_data, proj_depth, odom and the list files
#include <CLI/CLI.hpp>
#include <chrono>
#include <cstdio>
#include <string>
#include <tsfm/core/parallel.hpp>
#include <tsfm/data/ms2.hpp>
#include <tsfm/data/vivid.hpp>

namespace {

double seconds_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"Convert a dataset as distributed into the prepared layout tsfm reads"};
  app.require_subcommand(1);
  app.fallthrough();  // --threads and --quiet after the subcommand too
  int threads = 0;
  bool quiet = false;
  app.add_option("--threads", threads, "OpenMP threads (0: all)");
  app.add_flag("--quiet", quiet, "Print nothing but errors");

  std::string vivid_raw, vivid_out;
  tsfm::data::vivid::PrepareOptions vivid;
  bool vivid_no_depth = false, vivid_no_poses = false;
  CLI::App* vivid_cmd = app.add_subcommand(
      "vivid",
      "ViViD as distributed, as its published preparation script converts it: frame "
      "selection by speed, images resized, intrinsics scaled, depth and poses copied");
  vivid_cmd->add_option("raw", vivid_raw, "ViViD root (holds calibration/ and the scene folders)")
      ->required();
  vivid_cmd->add_option("out", vivid_out, "Prepared dataset root to write (created)")->required();
  vivid_cmd->add_option("--width", vivid.width, "Image width")
      ->capture_default_str()
      ->check(CLI::Range(16, 4096));
  vivid_cmd->add_option("--height", vivid.height, "Image height")
      ->capture_default_str()
      ->check(CLI::Range(16, 4096));
  vivid_cmd->add_flag("--no-depth", vivid_no_depth, "Do not copy Warped_Depth/data_THERMAL");
  vivid_cmd->add_flag("--no-poses", vivid_no_poses, "Do not write poses_T.txt and poses_RGB.txt");

  std::string ms2_raw, ms2_out;
  tsfm::data::ms2::PrepareOptions ms2;
  bool ms2_no_depth = false, ms2_no_poses = false;
  CLI::App* ms2_cmd = app.add_subcommand(
      "ms2",
      "MS2 (KAIST Multi-Spectral Stereo): the left thermal and RGB cameras, depth_filtered "
      "depth, thermal odometry and the train/val/test_day/test_night/test_rainy lists");
  ms2_cmd->add_option("raw", ms2_raw, "MS2 root (holds sync_data/ and the *_list.txt files)")
      ->required();
  ms2_cmd->add_option("out", ms2_out, "Prepared dataset root to write (created)")->required();
  ms2_cmd->add_option("--every", ms2.every, "Keep every n-th frame of a sequence")
      ->capture_default_str()
      ->check(CLI::Range(1, 1000));
  ms2_cmd->add_flag("--no-depth", ms2_no_depth, "Do not convert proj_depth/.../depth_filtered");
  ms2_cmd->add_flag("--no-poses", ms2_no_poses, "Do not convert odom/.../thr");
  CLI11_PARSE(app, argc, argv);
  tsfm::set_threads(threads);
  try {
    const auto t0 = std::chrono::steady_clock::now();
    if (*vivid_cmd) {
      vivid.with_depth = !vivid_no_depth;
      vivid.with_pose = !vivid_no_poses;
      int kept = 0;
      const auto r = tsfm::data::vivid::prepare(vivid_raw, vivid_out, vivid, [&](const auto& s) {
        kept += s.written ? s.kept : 0;
        if (!quiet)
          std::printf("  %-28s %6d frames, %6d kept, %6d with depth%s\n", s.name.c_str(), s.frames,
                      s.kept, s.depth_frames, s.written ? "" : " (under 3 kept: left out)");
        std::fflush(stdout);
      });
      if (!quiet) {
        if (!r.absent.empty()) {
          std::printf("  not here (left out of the split files):");
          for (const auto& a : r.absent) std::printf(" %s", a.c_str());
          std::printf("\n");
        }
        std::printf("tsfm-prepare vivid: %zu scenes, %d frames at %d x %d in %.1f s into %s\n",
                    r.scenes.size(), kept, vivid.width, vivid.height, seconds_since(t0),
                    vivid_out.c_str());
      }
    }
    if (*ms2_cmd) {
      ms2.with_depth = !ms2_no_depth;
      ms2.with_poses = !ms2_no_poses;
      int frames = 0;
      const auto done = tsfm::data::ms2::prepare(ms2_raw, ms2_out, ms2, [&](const auto& s) {
        frames += s.frames;
        if (!quiet)
          std::printf("  %-28s %6d frames at %d x %d, %6d with depth, %s\n", s.name.c_str(),
                      s.frames, s.width, s.height, s.depth_frames, s.poses ? "poses" : "no poses");
        std::fflush(stdout);
      });
      if (!quiet)
        std::printf("tsfm-prepare ms2: %zu sequences, %d frames in %.1f s into %s\n", done.size(),
                    frames, seconds_since(t0), ms2_out.c_str());
    }
  } catch (const std::exception& e) {
    std::fprintf(stderr, "tsfm-prepare: %s\n", e.what());
    return 1;
  }
  return 0;
}
