// DispResNet forward and forward+backward, PoseResNet forward+backward, at B = 4, 256×320, in
// training mode (batch statistics), float. Counters: peak tensor memory of one iteration (MB,
// from the engine's allocator) and the process's peak RSS so far (MB). For the process figure of
// one benchmark alone, run it by itself under /usr/bin/time -v with --benchmark_filter.
// disp_eval_b1: DispResNet forward at B = 1, 256×320 (one thermal frame), in eval mode as a robot
// runs it (and tsfm-infer): no tape, the conv weights fixed (FixedConvWeights), unfolded and with
// batch norm folded into the convs (nn/fold_bn.hpp), the folded output checked against the
// unfolded one before it is timed (counter rel_err). Counter frames_per_s: frames over real time.
#include <benchmark/benchmark.h>
#include <sys/resource.h>

#include <optional>
#include <tsfm/nn/disp_resnet.hpp>
#include <tsfm/nn/fold_bn.hpp>
#include <tsfm/nn/pose_resnet.hpp>

using namespace tsfm;

namespace {
constexpr Index kB = 4, kH = 256, kW = 320;

double rss_mb() {
  rusage u{};
  getrusage(RUSAGE_SELF, &u);
  return double(u.ru_maxrss) / 1024.0;
}

template <class F>
void run(benchmark::State& state, F&& step) {
  step();  // warm-up: first-touch allocations
  reset_peak_tensor_bytes();
  const std::int64_t base = live_tensor_bytes();
  for (auto _ : state) step();
  state.counters["peak_tensor_MB"] = double(peak_tensor_bytes() - base) / 1e6;
  state.counters["peak_rss_MB"] = rss_mb();
}

// Forward with the tape recording, as the anchor's forward does; and inference (no tape).
void disp_fwd(benchmark::State& state, bool record) {
  nn::DispResNet<float> net(1, 1);
  Rng rng(2);
  Var<float> x(Tensor<float>::uniform({kB, 1, kH, kW}, rng));
  run(state, [&] {
    std::optional<NoGradGuard> ng;
    if (!record) ng.emplace();
    const std::vector<Var<float>> d = net(x);
    benchmark::DoNotOptimize(d[0].value().data());
  });
}

// A DispResNet whose running statistics one training-mode forward on random frames has moved
// off their initial 0 and 1, so that folding changes every conv.
nn::DispResNet<float> disp_net_with_statistics() {
  nn::DispResNet<float> net(1, 1);
  Rng rng(4);
  NoGradGuard ng;
  net(Var<float>(Tensor<float>::uniform({2, 1, kH, kW}, rng)));
  net.mode = Mode::Eval;
  return net;
}

void disp_eval_b1(benchmark::State& state, bool folded) {
  nn::DispResNet<float> net = disp_net_with_statistics();
  nn::FoldedDispResNet<float> fnet = nn::fold_batch_norm(net);
  Rng rng(2);
  const Var<float> x(Tensor<float>::uniform({1, 1, kH, kW}, rng));
  NoGradGuard ng;
  const FixedConvWeights<float> fixed(folded ? nn::parameter_data<float>(fnet)
                                             : nn::parameter_data<float>(net));
  // The full-resolution disparity alone, as tsfm-infer asks for it.
  const auto forward = [&] { return folded ? fnet(x, 1) : net(x, 1); };
  if (folded) {  // max |folded - unfolded| / max |unfolded| over the full-resolution disparity
    const Tensor<float> a = fnet(x, 1)[0].value(), b = net(x, 1)[0].value();
    const double err = ((a.vec() - b.vec()).abs().maxCoeff()) / b.vec().abs().maxCoeff();
    state.counters["rel_err"] = err;
    if (!(err < 1e-4)) state.SkipWithError("folded forward differs from the unfolded one");
  }
  run(state, [&] {
    const std::vector<Var<float>> d = forward();
    benchmark::DoNotOptimize(d[0].value().data());
  });
  // One frame an iteration, over the real time (UseRealTime).
  state.counters["frames_per_s"] =
      benchmark::Counter(double(state.iterations()), benchmark::Counter::kIsRate);
}

void disp_fwd_bwd(benchmark::State& state) {
  nn::DispResNet<float> net(1, 1);
  Rng rng(2);
  Var<float> x(Tensor<float>::uniform({kB, 1, kH, kW}, rng));
  run(state, [&] {
    nn::zero_grad<float>(net);
    // As the anchor: the sum of every scale's disparity.
    const std::vector<Var<float>> d = net(x);
    (sum(d[0]) + sum(d[1]) + sum(d[2]) + sum(d[3])).backward();
  });
}

void pose_fwd_bwd(benchmark::State& state) {
  nn::PoseResNet<float> net(1, 1);
  Rng rng(3);
  const Tensor<float> a = Tensor<float>::uniform({kB, 1, kH, kW}, rng);
  Tensor<float> b(a.shape());  // a mirrored, as the anchor does
  for (Index n = 0; n < kB; ++n)
    for (Index i = 0; i < kH; ++i)
      for (Index j = 0; j < kW; ++j) b.at(n, 0, i, j) = a.at(n, 0, i, kW - 1 - j);
  run(state, [&] {
    nn::zero_grad<float>(net);
    sum(net(Var<float>(a), Var<float>(b))).backward();
  });
}
}  // namespace

BENCHMARK_CAPTURE(disp_fwd, tape, true)->Unit(benchmark::kMillisecond)->UseRealTime()->MinTime(3);
BENCHMARK_CAPTURE(disp_fwd, inference, false)
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime()
    ->MinTime(3);
BENCHMARK_CAPTURE(disp_eval_b1, unfolded, false)
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime()
    ->MinTime(3);
BENCHMARK_CAPTURE(disp_eval_b1, folded, true)
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime()
    ->MinTime(3);
BENCHMARK(disp_fwd_bwd)->Unit(benchmark::kMillisecond)->UseRealTime()->MinTime(3);
BENCHMARK(pose_fwd_bwd)->Unit(benchmark::kMillisecond)->UseRealTime()->MinTime(3);
BENCHMARK_MAIN();
