// Data parallel over MPI, on the ranks mpirun starts (`mpirun -np 2 bench/bench_allreduce`):
// - AllreduceGradients: the sum of both networks' gradients (26.8 M floats, 107 MB) as train_step
//   takes it, one flat buffer through MpiGroup::sum (which sends it in pieces of 8 MB); and
//   Bucketed/MB: the same in calls of MB megabytes one after another (what an overlap with
//   backward would send; each call again in pieces of at most 8 MB). Counters: the
//   algorithm bandwidth (bytes / time) and the bus bandwidth of a ring, 2·(P-1)/P·bytes / time;
// - StepMS: one training step of mode MS on the benchmark batch of bench_step (B = 4, 256×320),
//   each rank taking its shard (B / P), the gradient sum included. Beside bench_step's BM_StepMS
//   at P× the threads, that is the scaling of ranks against threads on one machine.
// Rank 0 reports. Every benchmark runs a fixed number of iterations: every rank must call the
// same number of sums.
#include <benchmark/benchmark.h>

#include <tsfm/train/checkpoint.hpp>
#include <tsfm/train/mpi.hpp>
#include <tsfm/train/step.hpp>
#include <vector>

#include "step_batch.hpp"

using namespace tsfm;

namespace {
train::MpiGroup& world() {
  static train::MpiGroup g;
  return g;
}

Index gradient_floats() {
  train::TrainModel m(1, 0);
  Index n = 0;
  for (auto& [name, p] : named_parameters<float>(m)) n += p->value().numel();
  return n;
}

void counters(benchmark::State& state, double bytes) {
  const double P = world().size();
  state.counters["MB"] = bytes / 1e6;
  state.counters["ranks"] = P;
  state.counters["algbw_GBps"] =
      benchmark::Counter(bytes / 1e9, benchmark::Counter::kIsIterationInvariantRate);
  state.counters["busbw_GBps"] = benchmark::Counter(2 * (P - 1) / P * bytes / 1e9,
                                                    benchmark::Counter::kIsIterationInvariantRate);
}

void AllreduceGradients(benchmark::State& state) {
  std::vector<float> g(static_cast<std::size_t>(gradient_floats()), 1e-3f);
  for (auto _ : state) {
    world().sum(g.data(), Index(g.size()));
    benchmark::ClobberMemory();
  }
  counters(state, double(g.size()) * sizeof(float));
}

void Bucketed(benchmark::State& state) {
  std::vector<float> g(static_cast<std::size_t>(gradient_floats()), 1e-3f);
  const Index bucket = state.range(0) * 1000000 / Index(sizeof(float));
  for (auto _ : state) {
    for (Index i = 0; i < Index(g.size()); i += bucket)
      world().sum(g.data() + i, std::min<Index>(bucket, Index(g.size()) - i));
    benchmark::ClobberMemory();
  }
  counters(state, double(g.size()) * sizeof(float));
}

void StepMS(benchmark::State& state) {
  const int P = world().size(), r = world().rank();
  const Index part = bench::kStepBatch / P;
  const data::Batch b = bench::step_batch(r * part, part);  // this rank's samples
  train::TrainModel m(1, 0);
  Adam<float> opt(named_parameters<float>(m), AdamOptions{});
  const loss::LossConfig cfg = loss::LossConfig::preset(Scene::Indoor, loss::LossMode::MS);
  train::StepResult res = train::train_step(m, opt, b, cfg, &world());  // warm-up
  for (auto _ : state) {
    res = train::train_step(m, opt, b, cfg, &world());
    if (!res.applied) state.SkipWithError(res.problem.c_str());
  }
  state.counters["ranks"] = P;
  state.counters["threads"] = max_threads();
  state.counters["loss"] = res.loss;
}

class Quiet : public benchmark::BenchmarkReporter {
 public:
  bool ReportContext(const Context&) override { return true; }
  void ReportRuns(const std::vector<Run>&) override {}
};
}  // namespace

BENCHMARK(AllreduceGradients)->Unit(benchmark::kMillisecond)->Iterations(20)->UseRealTime();
BENCHMARK(Bucketed)
    ->Arg(64)
    ->Arg(25)
    ->Arg(16)
    ->Arg(8)
    ->Arg(4)
    ->Arg(1)
    ->Unit(benchmark::kMillisecond)
    ->Iterations(20)
    ->UseRealTime();
BENCHMARK(StepMS)->Unit(benchmark::kMillisecond)->Iterations(4)->UseRealTime();

int main(int argc, char** argv) {
  train::MpiSession mpi(argc, argv);
  benchmark::Initialize(&argc, argv);
  if (world().rank() == 0) {
    benchmark::RunSpecifiedBenchmarks();
  } else {
    Quiet quiet;
    benchmark::RunSpecifiedBenchmarks(&quiet);
  }
  benchmark::Shutdown();
  return 0;
}
