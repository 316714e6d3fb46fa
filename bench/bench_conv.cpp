// Convolution speed at the ResNet-18 / DispResNet shapes of a 256×320 input, batch 4: forward,
// backward (dX and dW) and both, for the fast kernel (Winograd for 3×3 stride 1, else im2col +
// GEMM), the GEMM kernel where Winograd applies, and the naive reference at the headline shape.
// Counter GFLOP/s counts the direct convolution's 2·N·Cout·Cin·kh·kw·Ho·Wo per pass (3 passes
// for forward+backward; 2 at the stem, whose input, the image, needs no gradient), whatever the
// kernel does. conv_fwd_bwd_f2 and _f4 force Winograd's 2×2 or 4×4 tiles. Before timing, each shape checks fast against
// naive on one image.
#include <benchmark/benchmark.h>

#include <cstdio>
#include <cstdlib>
#include <optional>
#include <tsfm/tsfm.hpp>

#include "conv_shapes.hpp"

using namespace tsfm;

namespace {
using bench::ConvShape;
using bench::kBatch;
const auto& kShapes = bench::kConvShapes;

double flops(const ConvShape& s) {
  const Index pad = s.k / 2, ho = (s.h + 2 * pad - s.k) / s.stride + 1,
              wo = (s.w + 2 * pad - s.k) / s.stride + 1;
  return 2.0 * kBatch * s.cout * s.cin * s.k * s.k * ho * wo;
}

// Fast against naive on one image before any timing.
void validate(const ConvShape& s) {
  Rng rng(5);
  Var<float> x(Tensor<float>::normal({1, s.cin, s.h, s.w}, rng));
  Var<float> w(Tensor<float>::normal({s.cout, s.cin, s.k, s.k}, rng, 0, 0.05));
  const Conv2dArgs a{s.stride, s.k / 2};
  NoGradGuard ng;
  const Tensor<float> f = conv2d(x, w, a, ConvImpl::Fast).value();
  const Tensor<float> n = conv2d(x, w, a, ConvImpl::Naive).value();
  const double err = (f.vec() - n.vec()).abs().maxCoeff(), scale = n.vec().abs().maxCoeff();
  if (!(err <= 1e-4 * (1 + scale))) {
    std::fprintf(stderr, "bench_conv: fast and naive disagree at %s (max error %g)\n", s.name, err);
    std::exit(1);
  }
}

enum class Pass { Forward, Backward, Both };

// tile: -1 as the shape chooses, else the Winograd tile forced (detail::WinoTile).
void bench(benchmark::State& state, ConvShape s, Pass pass, ConvImpl impl, int tile) {
  std::optional<detail::WinoTileGuard> forced;
  if (tile >= 0) forced.emplace(static_cast<detail::WinoTile>(tile));
  validate(s);
  Rng rng(7);
  const Index N = impl == ConvImpl::Naive ? 1 : kBatch;
  auto x = parameter(Tensor<float>::normal({N, s.cin, s.h, s.w}, rng));
  auto w = parameter(Tensor<float>::normal({s.cout, s.cin, s.k, s.k}, rng, 0, 0.05));
  const Conv2dArgs a{s.stride, s.k / 2};
  Tensor<float> out, gout;
  {
    NoGradGuard ng;
    out = conv2d(x, w, a).value();
    gout = Tensor<float>::normal(out.shape(), rng);
  }
  // The networks' stem reads the image, which needs no gradient: no dX there (as oneDNN's anchor).
  Tensor<float> dx(x.shape()), dw(w.shape());
  Tensor<float>* dxp = s.cin > 1 ? &dx : nullptr;
  for (auto _ : state) {
    if (pass != Pass::Backward) {
      if (impl == ConvImpl::Fast)
        conv2d_forward_fast<float>(out, x.value(), w.value(), nullptr, a.stride, a.pad);
      else if (impl == ConvImpl::Gemm)
        conv2d_forward_gemm<float>(out, x.value(), w.value(), nullptr, a.stride, a.pad);
      else
        conv2d_forward_naive<float>(out, x.value(), w.value(), nullptr, a.stride, a.pad);
    }
    if (pass != Pass::Forward) {
      if (impl == ConvImpl::Fast)
        conv2d_backward_fast<float>(dxp, &dw, nullptr, gout, x.value(), w.value(), a.stride, a.pad);
      else if (impl == ConvImpl::Gemm)
        conv2d_backward_gemm<float>(dxp, &dw, nullptr, gout, x.value(), w.value(), a.stride, a.pad);
      else
        conv2d_backward_naive<float>(dxp, &dw, nullptr, gout, x.value(), w.value(), a.stride,
                                     a.pad);
    }
    benchmark::DoNotOptimize(out.data());
    benchmark::DoNotOptimize(dx.data());
    benchmark::ClobberMemory();
  }
  const double bwd = s.cin > 1 ? 2 : 1;
  const double passes = pass == Pass::Forward ? 1 : pass == Pass::Backward ? bwd : 1 + bwd;
  state.counters["GFLOP/s"] = benchmark::Counter(passes * flops(s) * double(N) / kBatch * 1e-9,
                                                 benchmark::Counter::kIsIterationInvariantRate);
}

int register_all() {
  for (const ConvShape& s : kShapes) {
    const std::string n = s.name;
    benchmark::RegisterBenchmark(("conv_fwd/" + n).c_str(), bench, s, Pass::Forward, ConvImpl::Fast,
                                 -1)
        ->Unit(benchmark::kMillisecond)
        ->UseRealTime();
    benchmark::RegisterBenchmark(("conv_bwd/" + n).c_str(), bench, s, Pass::Backward,
                                 ConvImpl::Fast, -1)
        ->Unit(benchmark::kMillisecond)
        ->UseRealTime();
    benchmark::RegisterBenchmark(("conv_fwd_bwd/" + n).c_str(), bench, s, Pass::Both,
                                 ConvImpl::Fast, -1)
        ->Unit(benchmark::kMillisecond)
        ->UseRealTime();
    const detail::ConvGeom g =
        detail::conv_geom({kBatch, s.cin, s.h, s.w}, {s.cout, s.cin, s.k, s.k}, s.stride, s.k / 2);
    if (!detail::winograd_applies(g)) continue;  // Fast is Gemm there
    for (detail::WinoTile t : {detail::WinoTile::F2, detail::WinoTile::F4})
      benchmark::RegisterBenchmark(
          ("conv_fwd_bwd_f" + std::to_string(detail::wino_m(t)) + "/" + n).c_str(), bench, s,
          Pass::Both, ConvImpl::Fast, static_cast<int>(t))
          ->Unit(benchmark::kMillisecond)
          ->UseRealTime();
    benchmark::RegisterBenchmark(("conv_fwd_gemm/" + n).c_str(), bench, s, Pass::Forward,
                                 ConvImpl::Gemm, -1)
        ->Unit(benchmark::kMillisecond)
        ->UseRealTime();
    benchmark::RegisterBenchmark(("conv_bwd_gemm/" + n).c_str(), bench, s, Pass::Backward,
                                 ConvImpl::Gemm, -1)
        ->Unit(benchmark::kMillisecond)
        ->UseRealTime();
    benchmark::RegisterBenchmark(("conv_fwd_bwd_gemm/" + n).c_str(), bench, s, Pass::Both,
                                 ConvImpl::Gemm, -1)
        ->Unit(benchmark::kMillisecond)
        ->UseRealTime();
  }
  const ConvShape& head = kShapes[1];
  benchmark::RegisterBenchmark("conv_fwd_naive_b1/enc.layer1 3x3 64->64 64x80", bench, head,
                               Pass::Forward, ConvImpl::Naive, -1)
      ->Unit(benchmark::kMillisecond)
      ->UseRealTime();
  return 0;
}
const int registered = register_all();
}  // namespace

BENCHMARK_MAIN();
