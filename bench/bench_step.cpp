// One training step as tsfm-train takes it: B = 4, 256×320, 3 views, mode MS (both networks on
// every view, the full multi-spectral loss with forward depth warping, backward, Adam), and mode
// T for comparison, MS with --precision bf16 (where the CPU has AVX512_BF16), and MS with
// Winograd's 2×2 tiles in every 3×3 conv (BM_StepMS_F2, the kernel before 4×4 tiles), and MS with
// the pairwise loss composed of elementwise ops (BM_StepMS_CompositeLoss, before its fused ops),
// and MS with its tensors on the ordinary allocator instead of the step's planned arena
// (BM_StepMS_Unplanned, core/alloc_plan.hpp). The default recomputes the pose net's activations during backward; MS is
// also run with no recomputation and with both nets' (the same numbers, other memory and time).
// The batch comes from a small synthetic dataset rendered into a temporary folder first.
// Counters: peak tensor memory of a step (MB, the engine's allocator) and the process's peak RSS
// (MB); for one benchmark's process figure run it alone under
// /usr/bin/time -v with --benchmark_filter. And where a step's time goes, as tsfm-train --profile
// prints it (core/profile.hpp): seconds a step of the top op·passes by self time, named
// "op/pass" ("conv2d_act/backward"), of the rest together ("more_ops"), outside ops ("other"),
// and the convolutions' GFLOP/s ("conv2d_act/backward_GFLOPs").
#include <benchmark/benchmark.h>
#include <sys/resource.h>

#include <optional>
#include <tsfm/core/profile.hpp>
#include <tsfm/train/checkpoint.hpp>
#include <tsfm/train/step.hpp>

#include "step_batch.hpp"

using namespace tsfm;

namespace {
constexpr std::size_t kTopCounters = 10;  // op·passes reported by name

double rss_mb() {
  rusage u{};
  getrusage(RUSAGE_SELF, &u);
  return double(u.ru_maxrss) / 1024.0;
}

// tile: -1 as each conv's shape chooses, else the Winograd tile forced (detail::WinoTile).
void step(benchmark::State& state, loss::LossMode mode, train::Recompute rc,
          MatmulPrecision precision = MatmulPrecision::Float32, int tile = -1,
          bool fused_pairwise = true, bool planned = true) {
  if (precision == MatmulPrecision::BFloat16 && !bf16_matmul_supported()) {
    state.SkipWithError("no AVX512_BF16 on this CPU or in this build");
    return;
  }
  // Arg: the thread count (0: OpenMP's default).
  const int threads = state.range(0) > 0 ? static_cast<int>(state.range(0)) : max_threads();
  const int threads_before = max_threads();
  set_threads(threads);
  const MatmulPrecisionGuard guard(precision);
  std::optional<detail::WinoTileGuard> forced;
  if (tile >= 0) forced.emplace(static_cast<detail::WinoTile>(tile));
  const data::Batch b = bench::step_batch();
  train::TrainModel m(1, 0);
  m.recompute = rc;
  Adam<float> opt(named_parameters<float>(m), AdamOptions{});
  loss::LossConfig cfg = loss::LossConfig::preset(Scene::Indoor, mode);
  cfg.fused_pairwise = fused_pairwise;
  // Warm-up: the first step is recorded, the second touches the planned arena's pages.
  reset_allocation_plan();
  set_allocation_planning(planned);
  train::StepResult r = train::train_step(m, opt, b, cfg);
  r = train::train_step(m, opt, b, cfg);
  reset_peak_tensor_bytes();
  const std::int64_t base = live_tensor_bytes();
  profile::Profiler prof;
  for (auto _ : state) {
    {
      const profile::Session timed(prof);
      r = train::train_step(m, opt, b, cfg);
    }
    if (!r.applied) state.SkipWithError(r.problem.c_str());
  }
  for (const profile::Row& row : prof.rows(kTopCounters)) {
    if (row.op == "total") continue;
    const std::string name =
        row.pass.empty() ? (row.op == "other" ? "other" : "more_ops") : row.op + "/" + row.pass;
    state.counters[name] = row.seconds;
    if (row.gflops > 0) state.counters[name + "_GFLOPs"] = row.gflops;
  }
  state.counters["loss"] = r.loss;
  state.counters["peak_tensor_MB"] = double(peak_tensor_bytes() - base) / 1e6;
  state.counters["peak_rss_MB"] = rss_mb();
  state.counters["threads"] = threads;
  state.counters["planned_MB"] = double(allocation_plan_stats().arena_bytes) / 1e6;
  set_allocation_planning(true);
  set_threads(threads_before);
}

void BM_StepMS(benchmark::State& s) { step(s, loss::LossMode::MS, train::kDefaultRecompute); }
void BM_StepMS_NoRecompute(benchmark::State& s) {
  step(s, loss::LossMode::MS, train::Recompute::None);
}
void BM_StepMS_RecomputeAll(benchmark::State& s) {
  step(s, loss::LossMode::MS, train::Recompute::All);
}
void BM_StepT(benchmark::State& s) { step(s, loss::LossMode::T, train::kDefaultRecompute); }
void BM_StepMS_BF16(benchmark::State& s) {
  step(s, loss::LossMode::MS, train::kDefaultRecompute, MatmulPrecision::BFloat16);
}
void BM_StepMS_F2(benchmark::State& s) {
  step(s, loss::LossMode::MS, train::kDefaultRecompute, MatmulPrecision::Float32,
       static_cast<int>(detail::WinoTile::F2));
}
void BM_StepMS_CompositeLoss(benchmark::State& s) {
  step(s, loss::LossMode::MS, train::kDefaultRecompute, MatmulPrecision::Float32, -1, false);
}
void BM_StepMS_Unplanned(benchmark::State& s) {
  step(s, loss::LossMode::MS, train::kDefaultRecompute, MatmulPrecision::Float32, -1, true, false);
}
}  // namespace

// Arg: threads; 0 is OpenMP's default (OMP_NUM_THREADS or every core). BM_StepMS also at 1 and
// 2 threads, for the scaling.
#define TSFM_STEP_BENCH(f) \
  BENCHMARK(f)->ArgName("threads")->Unit(benchmark::kMillisecond)->MinTime(10)->UseRealTime()
TSFM_STEP_BENCH(BM_StepMS)->Arg(0)->Arg(1)->Arg(2);
TSFM_STEP_BENCH(BM_StepMS_BF16)->Arg(0);
TSFM_STEP_BENCH(BM_StepMS_F2)->Arg(0);
TSFM_STEP_BENCH(BM_StepMS_CompositeLoss)->Arg(0);
TSFM_STEP_BENCH(BM_StepMS_Unplanned)->Arg(0);
TSFM_STEP_BENCH(BM_StepMS_NoRecompute)->Arg(0);
TSFM_STEP_BENCH(BM_StepMS_RecomputeAll)->Arg(0);
TSFM_STEP_BENCH(BM_StepT)->Arg(0);
BENCHMARK_MAIN();
