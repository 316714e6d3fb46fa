// Placeholder; the warping-kernel benchmarks land here.
#include <benchmark/benchmark.h>
BENCHMARK_MAIN();
