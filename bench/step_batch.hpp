// The training batch the step benchmarks take: B = 4 samples of 3 views at 256×320 from a small
// synthetic dataset rendered into a temporary folder (removed again), made once a process.
#pragma once
#include <unistd.h>

#include <filesystem>
#include <string>
#include <tsfm/data/dataset.hpp>
#include <tsfm/synth/world.hpp>

namespace tsfm::bench {
constexpr Index kStepBatch = 4;
constexpr int kStepHeight = 256, kStepWidth = 320;

// The B samples, each a batch of one.
inline const std::vector<data::Batch>& step_items() {
  static const std::vector<data::Batch> items = [] {
    const std::string root =
        (std::filesystem::temp_directory_path() / ("tsfm_bench_step_" + std::to_string(getpid())))
            .string();
    synth::SynthOptions o;
    o.width = kStepWidth, o.height = kStepHeight, o.frames = 7;
    o.indoor_train = 1, o.indoor_test = 0, o.outdoor_train = 0, o.outdoor_test = 0;
    synth::write_dataset(root, o);
    data::DatasetOptions d;
    d.height = kStepHeight, d.width = kStepWidth;
    d.load_depth = d.load_poses = false;
    const data::Dataset ds = data::Dataset::open(root, d);
    std::vector<data::Batch> items;
    for (Index i = 0; i < kStepBatch; ++i) items.push_back(ds.get(i % ds.size()));
    std::filesystem::remove_all(root);
    return items;
  }();
  return items;
}

// Samples [first, first + count) as one batch; all B of them by default.
inline data::Batch step_batch(Index first = 0, Index count = kStepBatch) {
  const std::vector<data::Batch>& all = step_items();
  return data::collate(std::vector<data::Batch>(all.begin() + first, all.begin() + first + count));
}
}  // namespace tsfm::bench
