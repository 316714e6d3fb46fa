// The cores' fused multiply-add peak at the build's vector width: a loop of independent FMAs on
// registers only (no memory traffic), one copy a thread. The GEMM and conv figures of the other
// benchmarks are read as a share of this one, measured on the same machine in the same run.
#include <benchmark/benchmark.h>

#include <tsfm/core/parallel.hpp>
#include <tsfm/ops/detail/gemm.hpp>
#if defined(__AVX512F__) || defined(__AVX2__)
#include <immintrin.h>
#endif

namespace {
#if defined(__AVX512F__)
using Vec = __m512;
constexpr int kLanes = 16;
inline Vec splat(float v) { return _mm512_set1_ps(v); }
inline Vec fma(Vec a, Vec b, Vec c) { return _mm512_fmadd_ps(a, b, c); }
inline float lane0(Vec v) { return _mm512_cvtss_f32(v); }
#elif defined(__AVX2__) && defined(__FMA__)
using Vec = __m256;
constexpr int kLanes = 8;
inline Vec splat(float v) { return _mm256_set1_ps(v); }
inline Vec fma(Vec a, Vec b, Vec c) { return _mm256_fmadd_ps(a, b, c); }
inline float lane0(Vec v) { return _mm256_cvtss_f32(v); }
#else
using Vec = float;
constexpr int kLanes = 1;
inline Vec splat(float v) { return v; }
inline Vec fma(Vec a, Vec b, Vec c) { return a * b + c; }
inline float lane0(Vec v) { return v; }
#endif
constexpr int kChains = 16;  // independent accumulators: more than latency × FMA ports
constexpr long kIters = 1 << 22;

// kIters × kChains FMAs of kLanes lanes; returns a value so the loop is not removed.
float fma_loop(float seed) {
  Vec acc[kChains];
  for (int c = 0; c < kChains; ++c) acc[c] = splat(seed + float(c));
  const Vec m = splat(0.999999f), a = splat(1e-7f);
  for (long i = 0; i < kIters; ++i) {
#pragma GCC unroll 16
    for (int c = 0; c < kChains; ++c) acc[c] = fma(acc[c], m, a);
  }
  float s = 0;
  for (int c = 0; c < kChains; ++c) s += lane0(acc[c]);
  return s;
}

void BM_FmaPeak(benchmark::State& state) {
  const int threads = static_cast<int>(state.range(0));
  float sink = 0;
  for (auto _ : state) {
#pragma omp parallel for num_threads(threads) reduction(+ : sink) schedule(static)
    for (int t = 0; t < threads; ++t) sink += fma_loop(float(t));
    benchmark::DoNotOptimize(sink);
  }
  state.counters["GFLOP/s"] = benchmark::Counter(2.0 * kIters * kChains * kLanes * threads * 1e-9,
                                                 benchmark::Counter::kIsIterationInvariantRate);
  state.SetLabel(tsfm::detail::gemm_kernel_name());
}
}  // namespace

BENCHMARK(BM_FmaPeak)->Arg(1)->Arg(2)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK_MAIN();
