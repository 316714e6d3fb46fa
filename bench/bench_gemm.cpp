// GEMM speed on the convolutions' own GEMM shapes, at a 256×320 input, batch 4: for every conv
// layer of DispResNet, the Winograd GEMMs (forward M = V·U, backward-data M = V·Uᵀ, weights
// dU = Vᵀ·Ŷ, at the chunk size the kernel uses) or the im2col ones (forward, dW += colᵀ·G,
// dcol = G·wᵀ), each on 1 and 2 threads, through:
//   own    detail::gemm (ops/detail/gemm.hpp), what the convolutions call;
//   eigen  Eigen's GEMM on the same maps, what they called before;
//   blas   sgemm_ of the BLAS this program is linked to (bench_gemm_openblas, bench_gemm_blis:
//          built only where CMake finds those libraries; never linked into the project).
// Counter GFLOP/s = 2·m·n·k per call. Compare it with bench_peak's FMA peak, run beside it.
#include <benchmark/benchmark.h>

#include <string>
#include <tsfm/core/rng.hpp>
#include <tsfm/ops/conv.hpp>
#include <vector>

#include "conv_shapes.hpp"

#ifdef TSFM_BENCH_BLAS
extern "C" {
void sgemm_(const char* ta, const char* tb, const int* m, const int* n, const int* k,
            const float* alpha, const float* a, const int* lda, const float* b, const int* ldb,
            const float* beta, float* c, const int* ldc);
void openblas_set_num_threads(int) __attribute__((weak));
void bli_thread_set_num_threads(long) __attribute__((weak));
}
#endif

using namespace tsfm;

namespace {
struct GemmShape {
  std::string name;
  Index m, n, k;
  bool ta, tb, accumulate;
};

std::vector<GemmShape> shapes() {
  std::vector<GemmShape> out;
  for (const bench::ConvShape& s : bench::kConvShapes) {
    const detail::ConvGeom g = detail::conv_geom({bench::kBatch, s.cin, s.h, s.w},
                                                 {s.cout, s.cin, s.k, s.k}, s.stride, s.k / 2);
    if (g.Cout < 8) continue;  // the 1-channel heads: not GEMM-bound
    const std::string n = s.name;
    if (detail::winograd_applies(g)) {
      // The chunk size of a 2-thread run (the wide layers' GEMMs are the whole tile count).
      const detail::WinoTiling tl = detail::wino_tiling(g, bench::kBatch, 2, detail::wino_tile(g));
      const Index T = tl.chunk_rows * tl.tw;
      out.push_back({"wino_fwd/" + n, T, g.Cout, g.Cin, false, false, false});
      out.push_back({"wino_bwd_data/" + n, T, g.Cin, g.Cout, false, true, false});
      out.push_back({"wino_bwd_weights/" + n, g.Cin, g.Cout, T, true, false, true});
    } else {
      const Index P = detail::band_rows(g) * g.Wo, K = g.K();
      out.push_back({"im2col_fwd/" + n, P, g.Cout, K, false, false, false});
      out.push_back({"im2col_bwd_weights/" + n, K, g.Cout, P, true, false, true});
      if (g.Cin > 1) out.push_back({"im2col_bwd_data/" + n, P, K, g.Cout, false, true, false});
    }
  }
  return out;
}

enum class Backend { Own, Eigen, Blas };

void run_eigen(const GemmShape& s, const float* A, const float* B, float* C) {
  using Mat = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic>;
  const Eigen::Map<const Mat> Am(A, s.ta ? s.k : s.m, s.ta ? s.m : s.k);
  const Eigen::Map<const Mat> Bm(B, s.tb ? s.n : s.k, s.tb ? s.k : s.n);
  Eigen::Map<Mat> Cm(C, s.m, s.n);
  if (s.ta)
    Cm.noalias() += Am.transpose() * Bm;
  else if (s.tb)
    Cm.noalias() = Am * Bm.transpose();
  else
    Cm.noalias() = Am * Bm;
}

void bench(benchmark::State& state, GemmShape s, Backend backend) {
  const int threads = static_cast<int>(state.range(0));
  set_threads(threads);
#ifdef TSFM_BENCH_BLAS
  if (openblas_set_num_threads) openblas_set_num_threads(threads);
  if (bli_thread_set_num_threads) bli_thread_set_num_threads(threads);
#endif
  Rng rng(3);
  const Index lda = s.ta ? s.k : s.m, ldb = s.tb ? s.n : s.k;
  std::vector<float> A(static_cast<std::size_t>(s.m * s.k)), B(static_cast<std::size_t>(s.k * s.n)),
      C(static_cast<std::size_t>(s.m * s.n));
  for (float& v : A) v = static_cast<float>(rng.uniform(-1, 1));
  for (float& v : B) v = static_cast<float>(rng.uniform(-1, 1));
  for (auto _ : state) {
    if (backend == Backend::Own) {
      detail::gemm(s.m, s.n, s.k, A.data(), lda, s.ta, B.data(), ldb, s.tb, C.data(), s.m,
                   s.accumulate);
    } else if (backend == Backend::Eigen) {
      run_eigen(s, A.data(), B.data(), C.data());
    } else {
#ifdef TSFM_BENCH_BLAS
      const int m = int(s.m), n = int(s.n), k = int(s.k), la = int(lda), lb = int(ldb);
      const float one = 1, beta = s.accumulate ? 1.f : 0.f;
      sgemm_(s.ta ? "T" : "N", s.tb ? "T" : "N", &m, &n, &k, &one, A.data(), &la, B.data(), &lb,
             &beta, C.data(), &m);
#endif
    }
    benchmark::DoNotOptimize(C.data());
    benchmark::ClobberMemory();
  }
  state.counters["GFLOP/s"] = benchmark::Counter(2.0 * double(s.m * s.n * s.k) * 1e-9,
                                                 benchmark::Counter::kIsIterationInvariantRate);
  state.SetLabel("m=" + std::to_string(s.m) + " n=" + std::to_string(s.n) +
                 " k=" + std::to_string(s.k) + (s.ta ? " Aᵀ" : "") + (s.tb ? " Bᵀ" : ""));
}

int register_all() {
#ifdef TSFM_BENCH_BLAS
  const std::pair<const char*, Backend> backends[] = {{TSFM_BENCH_BLAS, Backend::Blas}};
#else
  const std::pair<const char*, Backend> backends[] = {{"own", Backend::Own},
                                                      {"eigen", Backend::Eigen}};
#endif
  for (const GemmShape& s : shapes())
    for (const auto& [name, backend] : backends)
      benchmark::RegisterBenchmark((std::string(name) + "/" + s.name).c_str(), bench, s, backend)
          ->Arg(1)
          ->Arg(2)
          ->Unit(benchmark::kMicrosecond)
          ->UseRealTime();
  return 0;
}
const int registered = register_all();
}  // namespace

BENCHMARK_MAIN();
