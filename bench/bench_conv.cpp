// Convolution speed at the ResNet-18 / DispResNet shapes of a 256×320 input, batch 4: forward,
// backward (dX and dW) and both, for the fast kernel (Winograd for 3×3 stride 1, else im2col +
// GEMM), the GEMM kernel where Winograd applies, and the naive reference at the headline shape.
// Counter GFLOP/s counts the direct convolution's 2·N·Cout·Cin·kh·kw·Ho·Wo per pass (3 passes
// for forward+backward), whatever the kernel does. Before timing, each shape checks fast against
// naive on one image.
#include <benchmark/benchmark.h>

#include <cstdio>
#include <cstdlib>
#include <tsfm/tsfm.hpp>

using namespace tsfm;

namespace {
struct ConvShape {
  const char* name;
  Index cin, cout, h, w, k, stride;
};
// Input spatial size of each conv at a 256×320 input.
const ConvShape kShapes[] = {
    {"enc.conv1 7x7/2 1->64 256x320", 1, 64, 256, 320, 7, 2},
    {"enc.layer1 3x3 64->64 64x80", 64, 64, 64, 80, 3, 1},
    {"enc.layer2 3x3/2 64->128 64x80", 64, 128, 64, 80, 3, 2},
    {"enc.layer2 3x3 128->128 32x40", 128, 128, 32, 40, 3, 1},
    {"enc.layer3 3x3 256->256 16x20", 256, 256, 16, 20, 3, 1},
    {"enc.layer4 3x3 512->512 8x10", 512, 512, 8, 10, 3, 1},
    {"dec.upconv4 3x3 512->256 8x10", 512, 256, 8, 10, 3, 1},
    {"dec.iconv4 3x3 512->256 16x20", 512, 256, 16, 20, 3, 1},
    {"dec.iconv3 3x3 256->128 32x40", 256, 128, 32, 40, 3, 1},
    {"dec.iconv2 3x3 128->64 64x80", 128, 64, 64, 80, 3, 1},
    {"dec.iconv1 3x3 96->32 128x160", 96, 32, 128, 160, 3, 1},
    {"dec.iconv0 3x3 32->16 256x320", 32, 16, 256, 320, 3, 1},
    {"dec.disp0 3x3 16->1 256x320", 16, 1, 256, 320, 3, 1},
};
constexpr Index kBatch = 4;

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

void bench(benchmark::State& state, ConvShape s, Pass pass, ConvImpl impl) {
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
  Tensor<float> dx(x.shape()), dw(w.shape());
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
        conv2d_backward_fast<float>(&dx, &dw, nullptr, gout, x.value(), w.value(), a.stride, a.pad);
      else if (impl == ConvImpl::Gemm)
        conv2d_backward_gemm<float>(&dx, &dw, nullptr, gout, x.value(), w.value(), a.stride, a.pad);
      else
        conv2d_backward_naive<float>(&dx, &dw, nullptr, gout, x.value(), w.value(), a.stride,
                                     a.pad);
    }
    benchmark::DoNotOptimize(out.data());
    benchmark::DoNotOptimize(dx.data());
    benchmark::ClobberMemory();
  }
  const double passes = pass == Pass::Forward ? 1 : pass == Pass::Backward ? 2 : 3;
  state.counters["GFLOP/s"] = benchmark::Counter(passes * flops(s) * double(N) / kBatch * 1e-9,
                                                 benchmark::Counter::kIsIterationInvariantRate);
}

int register_all() {
  for (const ConvShape& s : kShapes) {
    const std::string n = s.name;
    benchmark::RegisterBenchmark(("conv_fwd/" + n).c_str(), bench, s, Pass::Forward, ConvImpl::Fast)
        ->Unit(benchmark::kMillisecond)
        ->UseRealTime();
    benchmark::RegisterBenchmark(("conv_bwd/" + n).c_str(), bench, s, Pass::Backward,
                                 ConvImpl::Fast)
        ->Unit(benchmark::kMillisecond)
        ->UseRealTime();
    benchmark::RegisterBenchmark(("conv_fwd_bwd/" + n).c_str(), bench, s, Pass::Both,
                                 ConvImpl::Fast)
        ->Unit(benchmark::kMillisecond)
        ->UseRealTime();
    const detail::ConvGeom g =
        detail::conv_geom({kBatch, s.cin, s.h, s.w}, {s.cout, s.cin, s.k, s.k}, s.stride, s.k / 2);
    if (!detail::winograd_applies(g)) continue;  // Fast is Gemm there
    benchmark::RegisterBenchmark(("conv_fwd_gemm/" + n).c_str(), bench, s, Pass::Forward,
                                 ConvImpl::Gemm)
        ->Unit(benchmark::kMillisecond)
        ->UseRealTime();
    benchmark::RegisterBenchmark(("conv_bwd_gemm/" + n).c_str(), bench, s, Pass::Backward,
                                 ConvImpl::Gemm)
        ->Unit(benchmark::kMillisecond)
        ->UseRealTime();
    benchmark::RegisterBenchmark(("conv_fwd_bwd_gemm/" + n).c_str(), bench, s, Pass::Both,
                                 ConvImpl::Gemm)
        ->Unit(benchmark::kMillisecond)
        ->UseRealTime();
  }
  const ConvShape& head = kShapes[1];
  benchmark::RegisterBenchmark("conv_fwd_naive_b1/enc.layer1 3x3 64->64 64x80", bench, head,
                               Pass::Forward, ConvImpl::Naive)
      ->Unit(benchmark::kMillisecond)
      ->UseRealTime();
  return 0;
}
const int registered = register_all();
}  // namespace

BENCHMARK_MAIN();
