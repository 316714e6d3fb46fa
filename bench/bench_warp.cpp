// Warping-kernel speed at the training shape, batch 4 of 256×320 (3-channel images, 1-channel
// depth), in float: the sampler, the inverse warp, the SSIM map, flow reversal and the forward
// depth warp, forward and forward+backward, each beside its naive reference. Inputs follow the
// PyTorch anchor (shared/anchors/bench_torch.py): a grid covering slightly beyond the image,
// depth in [1, 6), the anchor's pose, intrinsics and extrinsics as torch_ref.random_batch, a flow
// of 3·N(0, 1) splatted along itself. Forward+backward back-propagates the sum of every output;
// as in the anchor, inputs are made once and their gradients accumulate across iterations.
// Before timing, each kernel's fast and naive versions are compared on a small input; the
// program exits with status 1 if they disagree. Each case runs 5 repetitions of wall time and
// reports their mean, median, spread and minimum (the least disturbed by a busy machine); the
// CPU column is the whole process's CPU time (all threads), a measure of the work done that a
// busy machine disturbs less (run with OMP_WAIT_POLICY=passive so that waiting threads sleep).
#include <benchmark/benchmark.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <functional>
#include <string>
#include <tsfm/geometry/flow_reversal.hpp>
#include <tsfm/geometry/forward_warp.hpp>
#include <tsfm/geometry/inverse_warp.hpp>
#include <tsfm/ops/sampler.hpp>
#include <tsfm/ops/ssim.hpp>
#include <tsfm/tsfm.hpp>

using namespace tsfm;

namespace {
constexpr Index kB = 4, kH = 256, kW = 320;
using F = float;
using Vf = Var<F>;
using Vfs = std::vector<Vf>;

// ---- inputs, as bench_torch.py -----------------------------------------------------------------

struct Inputs {
  Tensor<F> img, y, depth, ref_depth, grid, pose, flow, K_t, K_v, T_t2v;
};

Tensor<F> batch_of(Index B, const std::vector<double>& m, Index rows, Index cols) {
  Tensor<F> t(Shape{B, rows, cols});
  for (Index b = 0; b < B; ++b)
    for (Index e = 0; e < rows * cols; ++e)
      t[b * rows * cols + e] = F(m[static_cast<std::size_t>(e)]);
  return t;
}

Inputs make_inputs(Index B, Index H, Index W) {
  Rng rng(7);
  Inputs in;
  in.img = Tensor<F>::uniform({B, 3, H, W}, rng);
  in.y = Tensor<F>({B, 3, H, W});  // img flipped along W
  for (Index p = 0; p < B * 3 * H; ++p)
    for (Index j = 0; j < W; ++j) in.y[p * W + j] = in.img[p * W + W - 1 - j];
  in.depth = Tensor<F>::uniform({B, 1, H, W}, rng, 1, 6);
  in.ref_depth = Tensor<F>::uniform({B, 1, H, W}, rng, 1, 6);
  // [-1.1, 1.1] in normalised coordinates, in pixels.
  in.grid = Tensor<F>({B, H, W, 2});
  for (Index e = 0; e < in.grid.numel(); ++e) {
    const double u = rng.uniform(-1.1, 1.1);
    in.grid[e] = F((u + 1) / 2 * double((e % 2 ? H : W) - 1));
  }
  in.pose = batch_of(B, {0.02, -0.01, 0.05, 0.01, -0.02, 0.005}, 1, 6).reshaped({B, 6});
  in.flow = Tensor<F>::normal({B, 2, H, W}, rng, 0, 3);
  const double f = 0.8 * W;
  in.K_t = batch_of(B, {f, 0, W / 2.0, 0, f, H / 2.0, 0, 0, 1}, 3, 3);
  in.K_v = batch_of(B, {1.1 * f, 0, W / 2.0 + 2, 0, 1.1 * f, H / 2.0 - 1, 0, 0, 1}, 3, 3);
  in.T_t2v = batch_of(B, {1, 0, 0, 0.05, 0, 1, 0, -0.02, 0, 0, 1, 0, 0, 0, 0, 1}, 4, 4);
  return in;
}

// ---- the kernels: fn(inputs as leaves, fast?) -> outputs ---------------------------------------

struct Kernel {
  const char* name;
  std::vector<Tensor<F> Inputs::*> args;  // the leaves, in order
  std::function<Vfs(const Inputs&, const Vfs&, bool fast)> run;
};

const std::vector<Kernel>& kernels() {
  static const std::vector<Kernel> ks = {
      {"grid_sample",
       {&Inputs::img, &Inputs::grid},
       [](const Inputs&, const Vfs& v, bool fast) {
         return Vfs{grid_sample(v[0], v[1], Padding::Zeros,
                                fast ? SamplerImpl::Fast : SamplerImpl::Naive)};
       }},
      {"inverse_warp",
       {&Inputs::img, &Inputs::depth, &Inputs::ref_depth, &Inputs::pose},
       [](const Inputs& in, const Vfs& v, bool fast) {
         const WarpResult<F> r = inverse_warp(v[0], v[1], v[2], v[3], in.K_t,
                                              fast ? WarpImpl::Fused : WarpImpl::Composite);
         return Vfs{r.warped, r.projected_depth, r.computed_depth};
       }},
      {"ssim",
       {&Inputs::img, &Inputs::y},
       [](const Inputs&, const Vfs& v, bool fast) {
         return Vfs{ssim_loss(v[0], v[1], fast ? SsimImpl::Fused : SsimImpl::Composite)};
       }},
      {"flow_reversal",
       {&Inputs::flow},
       [](const Inputs&, const Vfs& v, bool fast) {
         const SplatResult<F> r =
             flow_reversal(v[0], v[0], fast ? SplatImpl::Fast : SplatImpl::Naive);
         return Vfs{r.splat, r.weight};
       }},
      {"forward_depth_warp",
       {&Inputs::depth},
       [](const Inputs& in, const Vfs& v, bool fast) {
         return Vfs{forward_depth_warp(v[0], in.T_t2v, in.K_v, in.K_t, {},
                                       fast ? ForwardWarpImpl::Fast : ForwardWarpImpl::Naive)
                        .depth_v};
       }},
  };
  return ks;
}

Vfs leaves(const Inputs& in, const Kernel& k, bool grad) {
  Vfs v;
  for (auto m : k.args) v.emplace_back(in.*m, grad);
  return v;
}

// Forward + backward of Σ_o sum(o); returns outputs and input gradients.
std::vector<Tensor<F>> fwd_bwd(const Inputs& in, const Kernel& k, bool fast) {
  Vfs v = leaves(in, k, true);
  const Vfs out = k.run(in, v, fast);
  std::vector<Tensor<F>> seeds, res;
  for (const Vf& o : out) seeds.emplace_back(o.shape(), F(1));
  backward(out, seeds);
  for (const Vf& o : out) res.push_back(o.value());
  for (const Vf& x : v) res.push_back(x.grad());
  return res;
}

// Fast against naive at B = 2, 40×48, before any timing.
void validate() {
  const Inputs in = make_inputs(2, 40, 48);
  for (const Kernel& k : kernels()) {
    const auto a = fwd_bwd(in, k, true), b = fwd_bwd(in, k, false);
    for (std::size_t t = 0; t < a.size(); ++t) {
      const double err = (a[t].vec() - b[t].vec()).abs().template cast<double>().maxCoeff();
      const double scale = b[t].vec().abs().template cast<double>().maxCoeff();
      if (!(err <= 1e-4 * (1 + scale))) {
        std::fprintf(stderr,
                     "bench_warp: %s fast and naive disagree in result %zu (max error %g, "
                     "scale %g)\n",
                     k.name, t, err, scale);
        std::exit(1);
      }
    }
  }
}

const Inputs& full_inputs() {
  static const Inputs in = make_inputs(kB, kH, kW);
  return in;
}

// As the anchor: inputs made once, gradients accumulating in the leaves across iterations.
void bench(benchmark::State& state, std::size_t kernel, bool fast, bool backward_too) {
  const Inputs& in = full_inputs();
  const Kernel& k = kernels()[kernel];
  const Vfs v = leaves(in, k, backward_too);
  std::vector<Tensor<F>> seeds;
  for (auto _ : state) {
    if (!backward_too) {
      NoGradGuard ng;
      const Vfs out = k.run(in, v, fast);
      benchmark::DoNotOptimize(out[0].value().data());
      continue;
    }
    const Vfs out = k.run(in, v, fast);
    if (seeds.empty())
      for (const Vf& o : out) seeds.emplace_back(o.shape(), F(1));
    backward(out, seeds);
    benchmark::DoNotOptimize(v[0].grad().data());
  }
}
}  // namespace

int main(int argc, char** argv) {
  validate();
  for (std::size_t k = 0; k < kernels().size(); ++k)
    for (bool backward_too : {false, true})
      for (bool fast : {true, false}) {
        const std::string name = std::string(kernels()[k].name) +
                                 (backward_too ? "/fwd_bwd" : "/fwd") + (fast ? "/fast" : "/naive");
        benchmark::RegisterBenchmark(name.c_str(), bench, k, fast, backward_too)
            ->Unit(benchmark::kMillisecond)
            ->MinTime(0.3)
            ->Repetitions(5)
            ->ComputeStatistics(
                "min",
                [](const std::vector<double>& v) { return *std::min_element(v.begin(), v.end()); })
            ->MeasureProcessCPUTime()
            ->UseRealTime();
      }
  benchmark::Initialize(&argc, argv);
  benchmark::RunSpecifiedBenchmarks();
  benchmark::Shutdown();
  return 0;
}
