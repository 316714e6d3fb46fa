// Where a training step's memory goes (a development aid, not built by CMake): the tensor bytes
// live after each phase of setting up bench_step's step (its batch, the two networks, Adam), and
// after each of five steps the live, peak and cached tensor bytes, the process's resident and peak
// resident set, and its minor page faults so far. docs/benchmarks.md gives its runs.
//   g++ -std=c++17 -O2 -march=native -fopenmp -DNDEBUG -DTSFM_COMPILED -I include -I bench \
//     -isystem /usr/include/eigen3 -isystem /usr/include/stb scripts/dev/step_memory.cpp \
//     build/libtsfm_compiled.a -o /tmp/step_memory
//   OMP_NUM_THREADS=2 /tmp/step_memory [none|pose|all] [plan|noplan] [steps]
#include <sys/resource.h>

#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <tsfm/train/checkpoint.hpp>
#include <tsfm/train/step.hpp>

#include "step_batch.hpp"

using namespace tsfm;

namespace {
double rss_mb() {
  std::ifstream f("/proc/self/statm");
  long pages = 0, resident = 0;
  f >> pages >> resident;
  return double(resident) * 4096 / 1e6;
}
void show(const char* what) {
  rusage u{};
  getrusage(RUSAGE_SELF, &u);
  std::printf(
      "%-8s live %7.1f MB  peak %7.1f MB  cached %7.1f MB  RSS %7.1f MB  peak RSS %7.1f MB  faults "
      "%ld\n",
      what, double(live_tensor_bytes()) / 1e6, double(peak_tensor_bytes()) / 1e6,
      double(cached_tensor_bytes()) / 1e6, rss_mb(), double(u.ru_maxrss) / 1024, u.ru_minflt);
}
}  // namespace

int main(int argc, char** argv) {
  const char* rc = argc > 1 ? argv[1] : "pose";
  if (argc > 2 && std::strcmp(argv[2], "noplan") == 0) set_allocation_planning(false);
  const data::Batch b = bench::step_batch();
  show("batch");
  train::TrainModel m(1, 0);
  m.recompute = train::parse_recompute(rc);
  show("nets");
  Adam<float> opt(named_parameters<float>(m), AdamOptions{});
  show("adam");
  const loss::LossConfig cfg = loss::LossConfig::preset(Scene::Indoor, loss::LossMode::MS);
  const int steps = argc > 3 ? std::atoi(argv[3]) : 5;
  for (int i = 0; i < steps; ++i) {
    reset_peak_tensor_bytes();
    const auto t0 = std::chrono::steady_clock::now();
    const train::StepResult r = train::train_step(m, opt, b, cfg);
    const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    char name[16];
    std::snprintf(name, sizeof name, "step %d", i);
    show(name);
    std::printf("  %.3f s\n", s);
    if (!r.applied) std::printf("  not applied: %s\n", r.problem.c_str());
    const AllocationPlanStats a = allocation_plan_stats();
    std::printf(
        "  plan: recordings %lld replays %lld failed %lld blocks %lld arena %.1f MB live peak %.1f "
        "MB hits %lld misses %lld\n",
        (long long)a.recordings, (long long)a.replays, (long long)a.failed_replays,
        (long long)a.planned_blocks, double(a.arena_bytes) / 1e6, double(a.live_peak_bytes) / 1e6,
        (long long)a.hits, (long long)a.misses);
  }
}
