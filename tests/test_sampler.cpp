#include <cmath>
#include <limits>
#include <tsfm/ops/sampler.hpp>

#include "test_util.hpp"

// Its own namespace: the tests of a layer compile as one translation unit.
namespace test_sampler {

using namespace tsfm;
using test::check_fixture;
using V = Var<double>;
using Vs = std::vector<V>;

namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr double kInf = std::numeric_limits<double>::infinity();

// At least 1e-3 away from an integer: the sampler's kinks (cell edges, Border's clamp bounds).
double off_kink(double x) {
  const double f = x - std::round(x);
  return std::abs(f) < 1e-3 ? x + (f >= 0 ? 1e-2 : -1e-2) : x;
}

// (N, Ho, Wo, 2): x in [-margin, W-1+margin], y in [-margin, H-1+margin], off the kinks; a
// fraction `bad` of the points gets NaN or ±inf in one or both coordinates.
Tensor<double> random_grid(Index N, Index Ho, Index Wo, Index H, Index W, double margin, double bad,
                           Rng& rng) {
  Tensor<double> g(Shape{N, Ho, Wo, 2});
  const double special[] = {kNaN, kInf, -kInf};
  for (Index p = 0; p < N * Ho * Wo; ++p) {
    g[2 * p] = off_kink(rng.uniform(-margin, double(W - 1) + margin));
    g[2 * p + 1] = off_kink(rng.uniform(-margin, double(H - 1) + margin));
    if (rng.uniform() < bad) {
      const double s = special[rng.below(3)];
      const std::uint64_t which = rng.below(3);  // x, y or both
      if (which != 1) g[2 * p] = s;
      if (which != 0) g[2 * p + 1] = s;
    }
  }
  return g;
}

template <class T>
struct SamplerRun {
  Tensor<T> out, dimg, dgrid;
};

template <class T>
SamplerRun<T> run_sampler(const Tensor<T>& img, const Tensor<T>& grid, const Tensor<T>& seed,
                          Padding padding, SamplerImpl impl) {
  Var<T> x = parameter(img), g = parameter(grid);
  Var<T> y = grid_sample(x, g, padding, impl);
  backward<T>({y}, {seed});
  return {y.value(), x.grad(), g.grad()};
}

std::string name(Padding p) { return p == Padding::Zeros ? "zeros" : "border"; }

// Shapes × coordinate ranges shared by the equality and gradient tables.
struct Case {
  const char* what;
  Index N, C, H, W, Ho, Wo;
  double margin, bad;
};
const Case kCases[] = {
    {"inside", 2, 3, 5, 6, 4, 7, 0.0, 0.0},
    {"straddling the border", 2, 2, 5, 7, 5, 7, 1.5, 0.0},
    {"far outside", 1, 2, 4, 5, 6, 6, 12.0, 0.0},
    {"with NaN and inf", 2, 3, 6, 5, 5, 6, 1.5, 0.3},
    {"one row", 1, 2, 1, 6, 3, 4, 1.5, 0.1},
    {"one column", 2, 1, 5, 1, 4, 3, 1.5, 0.1},
    {"upsampling", 1, 1, 3, 4, 8, 9, 0.8, 0.0},
    {"more channels than one pass takes", 2, 11, 4, 5, 3, 4, 1.0, 0.1},
};

}  // namespace

TEST_CASE("grid_sample matches the PyTorch fixture (zeros padding), fast and naive") {
  for (SamplerImpl impl : {SamplerImpl::Fast, SamplerImpl::Naive}) {
    CAPTURE(impl == SamplerImpl::Fast);
    auto f = [impl](const auto& v) {
      using VT = std::decay_t<decltype(v[0])>;
      return std::vector<VT>{grid_sample(v[0], v[1], Padding::Zeros, impl)};
    };
    check_fixture<double>("grid_sample", {"img", "grid_px"}, {"img", "grid_px"}, {"out"}, f, 1e-10);
    check_fixture<float>("grid_sample", {"img", "grid_px"}, {"img", "grid_px"}, {"out"}, f, 1e-5);
  }
}

TEST_CASE("grid_sample: known values") {
  // img (1, 1, 2, 3) = [1 2 3; 4 5 6]
  V img(Tensor<double>({1, 1, 2, 3}, std::vector<double>{1, 2, 3, 4, 5, 6}));
  struct Point {
    double x, y, zeros, border;
  };
  const Point pts[] = {
      {0, 0, 1, 1},       {2, 1, 6, 6},    {0.5, 0.5, 3, 3},   {1.25, 0, 2.25, 2.25},
      {-0.5, 0, 0.5, 1},  {2.5, 1, 3, 6},  {1, -0.25, 1.5, 2}, {-1, 0, 0, 1},
      {3.5, 0.5, 0, 4.5}, {kNaN, 0, 0, 0}, {0, kInf, 0, 0},    {-kInf, 1, 0, 0},
  };
  for (const Point& p : pts)
    for (SamplerImpl impl : {SamplerImpl::Fast, SamplerImpl::Naive}) {
      CAPTURE(p.x);
      CAPTURE(p.y);
      CAPTURE(impl == SamplerImpl::Fast);
      V g(Tensor<double>({1, 1, 1, 2}, std::vector<double>{p.x, p.y}));
      CHECK(grid_sample(img, g, Padding::Zeros, impl).value()[0] == doctest::Approx(p.zeros));
      CHECK(grid_sample(img, g, Padding::Border, impl).value()[0] == doctest::Approx(p.border));
    }
}

TEST_CASE("grid_sample: fast equals naive over shapes × padding × ranges, float and double") {
  Rng rng(41);
  const Case big[] = {{"large", 3, 4, 33, 40, 29, 37, 2.0, 0.05}};
  for (const Case* set : {std::begin(kCases), std::begin(big)}) {
    const Case* end = set == std::begin(big) ? std::end(big) : std::end(kCases);
    for (const Case* c = set; c != end; ++c)
      for (Padding pad : {Padding::Zeros, Padding::Border}) {
        CAPTURE(c->what);
        CAPTURE(name(pad));
        const Tensor<double> img = Tensor<double>::normal({c->N, c->C, c->H, c->W}, rng);
        const Tensor<double> grid =
            random_grid(c->N, c->Ho, c->Wo, c->H, c->W, c->margin, c->bad, rng);
        const Tensor<double> seed = Tensor<double>::normal({c->N, c->C, c->Ho, c->Wo}, rng);
        const auto fd = run_sampler(img, grid, seed, pad, SamplerImpl::Fast);
        const auto nd = run_sampler(img, grid, seed, pad, SamplerImpl::Naive);
        TSFM_CHECK_CLOSE(fd.out, nd.out, 1e-13);
        TSFM_CHECK_CLOSE(fd.dimg, nd.dimg, 1e-13);
        TSFM_CHECK_CLOSE(fd.dgrid, nd.dgrid, 1e-13);
        const auto ff = run_sampler(img.cast<float>(), grid.cast<float>(), seed.cast<float>(), pad,
                                    SamplerImpl::Fast);
        const auto nf = run_sampler(img.cast<float>(), grid.cast<float>(), seed.cast<float>(), pad,
                                    SamplerImpl::Naive);
        TSFM_CHECK_CLOSE(ff.out, nf.out, 1e-6);
        TSFM_CHECK_CLOSE(ff.dimg, nf.dimg, 1e-6);
        TSFM_CHECK_CLOSE(ff.dgrid, nf.dgrid, 1e-6);
        TSFM_CHECK_CLOSE(ff.out, fd.out, 1e-5);  // float against double
      }
  }
}

TEST_CASE("grid_sample: gradient checks over shapes × padding × ranges") {
  Rng rng(42);
  for (const Case& c : kCases)
    for (Padding pad : {Padding::Zeros, Padding::Border})
      for (SamplerImpl impl : {SamplerImpl::Fast, SamplerImpl::Naive}) {
        CAPTURE(c.what);
        CAPTURE(name(pad));
        CAPTURE(impl == SamplerImpl::Fast);
        const Tensor<double> img = Tensor<double>::normal({c.N, c.C, c.H, c.W}, rng);
        const Tensor<double> grid = random_grid(c.N, c.Ho, c.Wo, c.H, c.W, c.margin, c.bad, rng);
        auto f = [pad, impl](const Vs& v) { return Vs{grid_sample(v[0], v[1], pad, impl)}; };
        TSFM_CHECK_GRADCHECK(gradcheck(f, {img, grid}, {true, true}));
      }
}

TEST_CASE("grid_sample: NaN and infinite coordinates sample 0 and pass no gradient") {
  Rng rng(43);
  const Tensor<double> img = Tensor<double>::normal({2, 3, 5, 6}, rng);
  const Tensor<double> grid = random_grid(2, 4, 5, 5, 6, 1.0, 0.4, rng);
  const Tensor<double> seed = Tensor<double>::normal({2, 3, 4, 5}, rng);
  // The same upstream with the bad points' entries zeroed: dImg must not change.
  Tensor<double> seed_good = seed;
  std::vector<bool> bad(40);
  for (Index p = 0; p < 40; ++p) {
    bad[std::size_t(p)] = !std::isfinite(grid[2 * p]) || !std::isfinite(grid[2 * p + 1]);
    if (bad[std::size_t(p)])
      for (Index c = 0; c < 3; ++c) seed_good[(p / 20 * 3 + c) * 20 + p % 20] = 0;
  }
  REQUIRE(std::count(bad.begin(), bad.end(), true) > 5);
  for (Padding pad : {Padding::Zeros, Padding::Border})
    for (SamplerImpl impl : {SamplerImpl::Fast, SamplerImpl::Naive}) {
      CAPTURE(name(pad));
      CAPTURE(impl == SamplerImpl::Fast);
      const auto r = run_sampler(img, grid, seed, pad, impl);
      const auto rg = run_sampler(img, grid, seed_good, pad, impl);
      CHECK(r.dimg.vec().allFinite());
      CHECK(r.dgrid.vec().allFinite());
      CHECK(r.out.vec().allFinite());
      for (Index p = 0; p < 40; ++p) {
        if (!bad[std::size_t(p)]) continue;
        CAPTURE(p);
        for (Index c = 0; c < 3; ++c) CHECK(r.out[(p / 20 * 3 + c) * 20 + p % 20] == 0);
        CHECK(r.dgrid[2 * p] == 0);
        CHECK(r.dgrid[2 * p + 1] == 0);
      }
      TSFM_CHECK_CLOSE(r.dimg, rg.dimg, 0.0);
    }
}

TEST_CASE("grid_sample: a NaN in the image reaches only the samples whose window covers it") {
  Tensor<double> img({1, 1, 5, 6}, 1.0);
  img[0] = kNaN;  // pixel (0, 0)
  // Covering it: (-0.5, -0.5), (0.3, 0.7). Not covering it, some with corners outside that read
  // clamped indices: (-0.5, 3.5), (4.5, -0.5), (-5, -5), (2.5, 2.5), (0, 1).
  const std::vector<double> xy{-0.5, -0.5, 0.3, 0.7, -0.5, 3.5, 4.5, -0.5, -5, -5, 2.5, 2.5, 0, 1};
  const Tensor<double> grid({1, 1, 7, 2}, xy);
  for (SamplerImpl impl : {SamplerImpl::Fast, SamplerImpl::Naive})
    for (Padding pad : {Padding::Zeros, Padding::Border}) {
      CAPTURE(impl == SamplerImpl::Fast);
      CAPTURE(name(pad));
      const auto r = run_sampler(img, grid, Tensor<double>({1, 1, 1, 7}, 1.0), pad, impl);
      for (Index k = 0; k < 7; ++k) {
        CAPTURE(k);
        // Border clamps (-5, -5) onto pixel (0, 0) itself.
        const bool covers = k < 2 || (pad == Padding::Border && k == 4);
        CHECK(std::isnan(r.out[k]) == covers);
        if (!covers) CHECK(std::isfinite(r.dgrid[2 * k]));
      }
    }
}

TEST_CASE("grid_sample: border padding clamps and zeroes the clamped coordinate's gradient") {
  Rng rng(44);
  const Tensor<double> img = Tensor<double>::normal({1, 2, 4, 5}, rng);
  // Left of the image, right of it, above, below, and one inside.
  Tensor<double> grid({1, 1, 5, 2},
                      std::vector<double>{-0.7, 1.3, 6.2, 2.4, 2.6, -3.1, 1.7, 9.0, 2.2, 1.6});
  const Tensor<double> seed = Tensor<double>::normal({1, 2, 1, 5}, rng);
  for (SamplerImpl impl : {SamplerImpl::Fast, SamplerImpl::Naive}) {
    CAPTURE(impl == SamplerImpl::Fast);
    const auto r = run_sampler(img, grid, seed, Padding::Border, impl);
    Tensor<double> clamped({1, 1, 5, 2},
                           std::vector<double>{0, 1.3, 4, 2.4, 2.6, 0, 1.7, 3, 2.2, 1.6});
    const auto rc = run_sampler(img, clamped, seed, Padding::Zeros, impl);
    TSFM_CHECK_CLOSE(r.out, rc.out, 1e-14);
    TSFM_CHECK_CLOSE(r.dimg, rc.dimg, 1e-14);
    CHECK(r.dgrid[0] == 0);  // x clamped
    CHECK(r.dgrid[2] == 0);
    CHECK(r.dgrid[5] == 0);  // y clamped
    CHECK(r.dgrid[7] == 0);
    for (int k : {1, 3, 4, 6, 8, 9}) {
      CAPTURE(k);
      CHECK(r.dgrid[k] == doctest::Approx(rc.dgrid[k]));
      CHECK(r.dgrid[k] != 0);
    }
  }
}

TEST_CASE("grid_sample: results do not depend on the thread count") {
  Rng rng(45);
  const Tensor<float> img = Tensor<float>::normal({3, 3, 40, 50}, rng);
  const Tensor<float> grid = random_grid(3, 40, 50, 40, 50, 3.0, 0.02, rng).cast<float>();
  const Tensor<float> seed = Tensor<float>::normal({3, 3, 40, 50}, rng);
  const int threads = max_threads();
  set_threads(1);
  const auto one = run_sampler(img, grid, seed, Padding::Zeros, SamplerImpl::Fast);
  set_threads(std::max(2, threads));
  const auto two = run_sampler(img, grid, seed, Padding::Zeros, SamplerImpl::Fast);
  const auto again = run_sampler(img, grid, seed, Padding::Zeros, SamplerImpl::Fast);
  set_threads(threads);
  for (const auto* r : {&two, &again}) {
    CHECK(r->out.vec().cwiseEqual(one.out.vec()).all());
    CHECK(r->dimg.vec().cwiseEqual(one.dimg.vec()).all());
    CHECK(r->dgrid.vec().cwiseEqual(one.dgrid.vec()).all());
  }
}

TEST_CASE("grid_sample errors name the op and the shapes") {
  V img(Tensor<double>({2, 3, 4, 5})), grid(Tensor<double>({2, 3, 3, 2}));
  CHECK_THROWS_WITH_AS(grid_sample(V(Tensor<double>({3, 4, 5})), grid),
                       "grid_sample: img must be (N, C, H, W), got (3, 4, 5)", Error);
  CHECK_THROWS_WITH_AS(grid_sample(img, V(Tensor<double>({2, 3, 3, 3}))),
                       "grid_sample: grid must be (N, Ho, Wo, 2), got (2, 3, 3, 3)", Error);
  CHECK_THROWS_WITH_AS(grid_sample(img, V(Tensor<double>({2, 6, 2}))),
                       "grid_sample: grid must be (N, Ho, Wo, 2), got (2, 6, 2)", Error);
  CHECK_THROWS_WITH_AS(grid_sample(V(Tensor<double>({2, 3, 0, 5})), grid),
                       "grid_sample: img (2, 3, 0, 5) must have 1 to 2^31 - 1 pixels per plane",
                       Error);
  CHECK_THROWS_WITH_AS(grid_sample(img, V(Tensor<double>({1, 3, 3, 2}))),
                       "grid_sample: grid (1, 3, 3, 2) has 1 images but img (2, 3, 4, 5) has 2",
                       Error);
}

}  // namespace test_sampler
