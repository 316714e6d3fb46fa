#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <tsfm/ops/conv.hpp>
#include <tsfm/ops/elementwise.hpp>
#include <tsfm/ops/reduce.hpp>

#include "test_util.hpp"

// Its own namespace: the tests of a layer compile as one translation unit.
namespace test_conv {

using namespace tsfm;
using test::check_fixture;
using V = Var<double>;
using Vs = std::vector<V>;

TEST_CASE("conv2d matches the PyTorch fixtures, fast and naive, double and float") {
  struct Fx {
    const char* name;
    Index stride, pad;
    bool bias;
  };
  const Fx fixtures[] = {{"conv_k7s2p3", 2, 3, false},
                         {"conv_k3s1p1", 1, 1, true},
                         {"conv_k3s2p1", 2, 1, false},
                         {"conv_k1s2p0", 2, 0, false},
                         {"conv_k1s1p0", 1, 0, true}};
  for (const Fx& fx : fixtures)
    for (ConvImpl impl : {ConvImpl::Fast, ConvImpl::Gemm, ConvImpl::Naive}) {
      CAPTURE(fx.name);
      CAPTURE(static_cast<int>(impl));
      std::vector<std::string> in{"x", "weight"};
      if (fx.bias) in.push_back("bias");
      auto f = [&](const auto& v) {
        using VT = std::decay_t<decltype(v[0])>;
        return std::vector<VT>{fx.bias ? conv2d(v[0], v[1], v[2], {fx.stride, fx.pad}, impl)
                                       : conv2d(v[0], v[1], {fx.stride, fx.pad}, impl)};
      };
      check_fixture<double>(fx.name, in, in, {"out"}, f, 1e-12);
      check_fixture<float>(fx.name, in, in, {"out"}, f, 2e-6);
    }
}

TEST_CASE("conv2d: fast equals naive over a table of shapes") {
  struct Case {
    Index N, Cin, H, W, Cout, kh, kw, stride, pad;
  };
  const Case cases[] = {
      {1, 1, 9, 11, 3, 7, 7, 2, 3},  {2, 3, 10, 12, 4, 3, 3, 1, 1},  {3, 4, 9, 7, 5, 3, 3, 2, 1},
      {2, 5, 8, 8, 6, 1, 1, 1, 0},   {2, 5, 9, 9, 6, 1, 1, 2, 0},    {1, 2, 6, 13, 3, 3, 5, 1, 2},
      {4, 3, 33, 40, 8, 3, 3, 1, 1}, {2, 16, 40, 50, 8, 3, 3, 2, 1}, {5, 2, 7, 7, 2, 2, 2, 3, 0},
  };
  Rng rng(31);
  for (const Case& c : cases) {
    CAPTURE(c.N);
    CAPTURE(c.Cin);
    CAPTURE(c.H);
    CAPTURE(c.W);
    CAPTURE(c.Cout);
    CAPTURE(c.kh);
    CAPTURE(c.kw);
    CAPTURE(c.stride);
    CAPTURE(c.pad);
    const Tensor<float> x = Tensor<float>::normal({c.N, c.Cin, c.H, c.W}, rng);
    const Tensor<float> w = Tensor<float>::normal({c.Cout, c.Cin, c.kh, c.kw}, rng);
    const Tensor<float> b = Tensor<float>::normal({c.Cout}, rng);
    Tensor<float> seed;
    Tensor<float> grads[2][3], outs[2];
    for (int k = 0; k < 2; ++k) {
      auto xv = parameter(x), wv = parameter(w), bv = parameter(b);
      Var<float> y =
          conv2d(xv, wv, bv, {c.stride, c.pad}, k == 0 ? ConvImpl::Fast : ConvImpl::Naive);
      if (k == 0) seed = Tensor<float>::normal(y.shape(), rng);
      outs[k] = y.value();
      backward<float>({y}, {seed});
      grads[k][0] = xv.grad(), grads[k][1] = wv.grad(), grads[k][2] = bv.grad();
    }
    TSFM_CHECK_CLOSE(outs[0], outs[1], 1e-5);
    for (int g = 0; g < 3; ++g) {
      CAPTURE(g);
      TSFM_CHECK_CLOSE(grads[0][g], grads[1][g], 1e-5);
    }
  }
}

// The output, dX, dW and dB of conv2d(x, w, b), stride 1, in T (zero's type), given the seed.
template <class T>
std::vector<Tensor<T>> conv_values_and_grads(T, ConvImpl impl, Index pad, const Tensor<double>& x,
                                             const Tensor<double>& w, const Tensor<double>& b,
                                             const Tensor<double>& seed) {
  auto xv = parameter(x.cast<T>()), wv = parameter(w.cast<T>()), bv = parameter(b.cast<T>());
  Var<T> y = conv2d(xv, wv, bv, {1, pad}, impl);
  backward<T>({y}, {seed.cast<T>()});
  return {y.value(), xv.grad(), wv.grad(), bv.grad()};
}

// Winograd's shapes: 3×3, stride 1, padding 0–2, at least 8 channels; odd sizes leave partial
// tiles, one image or many, and tile rows that span images.
TEST_CASE("conv2d: Winograd equals naive and GEMM, double and float") {
  struct Case {
    Index N, Cin, H, W, Cout, pad;
  };
  const Case cases[] = {{1, 8, 6, 6, 8, 1},     {2, 8, 7, 9, 12, 1},   {3, 16, 5, 11, 8, 0},
                        {2, 9, 8, 7, 10, 2},    {5, 32, 4, 5, 24, 1},  {1, 8, 3, 3, 8, 0},
                        {4, 12, 33, 41, 16, 1}, {1, 64, 20, 24, 8, 1}, {7, 8, 2, 2, 8, 2}};
  Rng rng(34);
  for (const Case& c : cases) {
    CAPTURE(c.N);
    CAPTURE(c.Cin);
    CAPTURE(c.H);
    CAPTURE(c.W);
    CAPTURE(c.Cout);
    CAPTURE(c.pad);
    const detail::ConvGeom g =
        detail::conv_geom({c.N, c.Cin, c.H, c.W}, {c.Cout, c.Cin, 3, 3}, 1, c.pad);
    REQUIRE(detail::winograd_applies(g));
    auto run = [&](auto zero, ConvImpl impl, const auto&... t) {
      return conv_values_and_grads(zero, impl, c.pad, t...);
    };
    const Tensor<double> x = Tensor<double>::normal({c.N, c.Cin, c.H, c.W}, rng);
    const Tensor<double> w = Tensor<double>::normal({c.Cout, c.Cin, 3, 3}, rng);
    const Tensor<double> b = Tensor<double>::normal({c.Cout}, rng);
    const Tensor<double> seed = Tensor<double>::normal({c.N, c.Cout, g.Ho, g.Wo}, rng);
    const auto naive = run(0.0, ConvImpl::Naive, x, w, b, seed);
    const auto gemm = run(0.0, ConvImpl::Gemm, x, w, b, seed);
    for (int k = 0; k < 4; ++k) {
      CAPTURE(k);  // output, dX, dW, dB
      TSFM_CHECK_CLOSE(gemm[k], naive[k], 1e-12);
    }
    // Both tiles; F(4×4, 3×3)'s float rounding is about ten times F(2×2, 3×3)'s.
    for (detail::WinoTile tile : {detail::WinoTile::F2, detail::WinoTile::F4}) {
      CAPTURE(detail::wino_m(tile));
      const detail::WinoTileGuard forced(tile);
      const auto wino = run(0.0, ConvImpl::Fast, x, w, b, seed);
      const auto winof = run(0.0f, ConvImpl::Fast, x, w, b, seed);
      for (int k = 0; k < 4; ++k) {
        CAPTURE(k);
        TSFM_CHECK_CLOSE(wino[k], naive[k], 1e-12);
        TSFM_CHECK_CLOSE(winof[k].template cast<double>(), naive[k],
                         tile == detail::WinoTile::F2 ? 1e-5 : 1e-4);
      }
    }
  }
}

// One output channel at stride 1 takes the direct kernel (detail/conv_single.hpp): the disparity
// heads. Kernels 1×1 to 5×5, zero padding 0 to 2, images narrower and shorter than the kernel's
// reach, one image or many.
TEST_CASE(
    "conv2d: one output channel, the direct kernel, equals naive and GEMM, double and float") {
  struct Case {
    Index N, Cin, H, W, kh, kw, pad;
  };
  const Case cases[] = {{1, 1, 5, 6, 3, 3, 1},    {2, 16, 9, 37, 3, 3, 1}, {3, 4, 7, 5, 5, 5, 2},
                        {2, 3, 6, 8, 1, 1, 0},    {1, 5, 8, 9, 3, 3, 0},   {4, 2, 3, 2, 3, 3, 2},
                        {2, 32, 12, 20, 3, 3, 1}, {1, 3, 4, 11, 2, 3, 1}};
  Rng rng(36);
  for (const Case& c : cases) {
    CAPTURE(c.N);
    CAPTURE(c.Cin);
    CAPTURE(c.H);
    CAPTURE(c.W);
    CAPTURE(c.kh);
    CAPTURE(c.kw);
    CAPTURE(c.pad);
    const detail::ConvGeom g =
        detail::conv_geom({c.N, c.Cin, c.H, c.W}, {1, c.Cin, c.kh, c.kw}, 1, c.pad);
    REQUIRE(detail::conv_single_applies(g));
    auto run = [&](auto zero, ConvImpl impl, const auto&... t) {
      return conv_values_and_grads(zero, impl, c.pad, t...);
    };
    const Tensor<double> x = Tensor<double>::normal({c.N, c.Cin, c.H, c.W}, rng);
    const Tensor<double> w = Tensor<double>::normal({1, c.Cin, c.kh, c.kw}, rng);
    const Tensor<double> b = Tensor<double>::normal({1}, rng);
    const Tensor<double> seed = Tensor<double>::normal({c.N, 1, g.Ho, g.Wo}, rng);
    const auto naive = run(0.0, ConvImpl::Naive, x, w, b, seed);
    const auto gemm = run(0.0, ConvImpl::Gemm, x, w, b, seed);
    const auto fast = run(0.0, ConvImpl::Fast, x, w, b, seed);
    const auto fastf = run(0.0f, ConvImpl::Fast, x, w, b, seed);
    for (int k = 0; k < 4; ++k) {
      CAPTURE(k);  // output, dX, dW, dB
      TSFM_CHECK_CLOSE(fast[k], naive[k], 1e-12);
      TSFM_CHECK_CLOSE(gemm[k], naive[k], 1e-12);
      TSFM_CHECK_CLOSE(fastf[k].template cast<double>(), naive[k], 1e-5);
    }
  }
}

TEST_CASE("conv2d: one output channel, gradient checks and the same bits at 1 and 2 threads") {
  Rng rng(37);
  for (Index pad : {0, 1, 2}) {
    CAPTURE(pad);
    const Tensor<double> x = Tensor<double>::normal({2, 3, 7, 6}, rng);
    const Tensor<double> w = Tensor<double>::normal({1, 3, 3, 3}, rng);
    const Tensor<double> b = Tensor<double>::normal({1}, rng);
    auto f = [&](const Vs& v) { return Vs{conv2d(v[0], v[1], v[2], {1, pad}, ConvImpl::Fast)}; };
    TSFM_CHECK_GRADCHECK(gradcheck(f, {x, w, b}, {true, true, true}));
  }
  // The heads' shape, smaller: the values and all three gradients, bit for bit, whatever the
  // thread count.
  const Tensor<float> x = Tensor<float>::normal({3, 16, 20, 36}, rng);
  const Tensor<float> w = Tensor<float>::normal({1, 16, 3, 3}, rng, 0, 0.1);
  const Tensor<float> b = Tensor<float>::normal({1}, rng);
  const Tensor<float> seed = Tensor<float>::normal({3, 1, 20, 36}, rng);
  std::vector<Tensor<float>> at[2];
  const int threads = max_threads();
  for (int k = 0; k < 2; ++k) {
    set_threads(k == 0 ? 1 : 2);
    auto xv = parameter(x), wv = parameter(w), bv = parameter(b);
    Var<float> y = conv2d(xv, wv, bv, {1, 1});
    backward<float>({y}, {seed});
    at[k] = {y.value(), xv.grad(), wv.grad(), bv.grad()};
  }
  set_threads(threads);
  for (int k = 0; k < 4; ++k) {
    CAPTURE(k);
    CHECK((at[0][static_cast<std::size_t>(k)].vec() == at[1][static_cast<std::size_t>(k)].vec())
              .all());
  }
}

TEST_CASE("conv2d: gradient checks") {
  struct Case {
    Index kh, kw, stride, pad;
    bool bias;
  };
  const Case cases[] = {{3, 3, 1, 1, true}, {3, 3, 2, 1, false}, {7, 7, 2, 3, false},
                        {1, 1, 1, 0, true}, {1, 1, 2, 0, false}, {2, 3, 2, 2, true}};
  Rng rng(32);
  for (const Case& c : cases)
    for (ConvImpl impl : {ConvImpl::Fast, ConvImpl::Gemm, ConvImpl::Naive}) {
      CAPTURE(c.kh);
      CAPTURE(c.kw);
      CAPTURE(c.stride);
      CAPTURE(c.pad);
      const Tensor<double> x = Tensor<double>::normal({2, 3, 9, 8}, rng);
      const Tensor<double> w = Tensor<double>::normal({4, 3, c.kh, c.kw}, rng);
      const Tensor<double> b = Tensor<double>::normal({4}, rng);
      auto f = [&](const Vs& v) {
        return Vs{c.bias ? conv2d(v[0], v[1], v[2], {c.stride, c.pad}, impl)
                         : conv2d(v[0], v[1], {c.stride, c.pad}, impl)};
      };
      TSFM_CHECK_GRADCHECK(gradcheck(f, {x, w, b}, {true, true, c.bias}));
    }
}

TEST_CASE("conv2d: gradient checks through Winograd") {
  Rng rng(35);
  for (Index pad : {0, 1, 2}) {
    CAPTURE(pad);
    const Tensor<double> x = Tensor<double>::normal({2, 8, 5, 6}, rng);
    const Tensor<double> w = Tensor<double>::normal({8, 8, 3, 3}, rng);
    const Tensor<double> b = Tensor<double>::normal({8}, rng);
    REQUIRE(detail::winograd_applies(detail::conv_geom(x.shape(), w.shape(), 1, pad)));
    auto f = [&](const Vs& v) { return Vs{conv2d(v[0], v[1], v[2], {1, pad}, ConvImpl::Fast)}; };
    for (detail::WinoTile tile : {detail::WinoTile::F2, detail::WinoTile::F4}) {
      CAPTURE(detail::wino_m(tile));
      const detail::WinoTileGuard forced(tile);
      TSFM_CHECK_GRADCHECK(gradcheck(f, {x, w, b}, {true, true, true}));
    }
  }
}

// FixedConvWeights keeps the weights' Winograd transforms: inside it, conv2d gives the numbers it
// gives outside, on every call; weights not given to it, and all weights once it is gone, are
// transformed at each call, so a change to their values is seen. A transform handed back
// (release) frees its bytes and is made again on the next call.
TEST_CASE("conv2d: FixedConvWeights gives the same numbers and keeps only the weights given") {
  Rng rng(36);
  const Tensor<float> x = Tensor<float>::normal({2, 16, 9, 11}, rng);
  Tensor<float> w = Tensor<float>::normal({24, 16, 3, 3}, rng);
  const Tensor<float> seed = Tensor<float>::normal({2, 24, 9, 11}, rng);
  REQUIRE(detail::winograd_applies(detail::conv_geom(x.shape(), w.shape(), 1, 1)));
  auto run = [&](Var<float>& wv) {
    auto xv = parameter(x);
    Var<float> y = conv2d(xv, wv, {1, 1});
    backward<float>({y}, {seed});
    return std::vector<Tensor<float>>{y.value(), xv.grad()};
  };
  auto same = [](const std::vector<Tensor<float>>& a, const std::vector<Tensor<float>>& b) {
    return (a[0].vec() == b[0].vec()).all() && (a[1].vec() == b[1].vec()).all();
  };
  auto wv = parameter(w), other = parameter(w);
  const auto plain = run(wv);
  const Tensor<float> dW = wv.grad();
  wv.zero_grad();
  Tensor<float> w2 = w;
  w2.vec() *= 0.5f;
  const auto halved = [&] {
    auto v = parameter(w2);
    return run(v);
  }();
  REQUIRE_FALSE(same(plain, halved));
  {
    FixedConvWeights<float> fixed({wv.value().data()});
    for (int call = 0; call < 3; ++call) {
      CAPTURE(call);
      CHECK(same(run(wv), plain));
    }
    CHECK((wv.grad().vec() == 3.0f * dW.vec()).all());
    // not given to the cache: a change of value is seen
    CHECK(same(run(other), plain));
    other.mutable_value().vec() = w2.vec();  // in place
    CHECK(same(run(other), halved));
    {
      const FixedConvWeights<float> inner(std::vector<const float*>{});  // keeps nothing
      wv.mutable_value().vec() = w2.vec();  // in place: the same buffer
      CHECK(same(run(wv), halved));
    }
    // the outer one again: it kept the transform of the values it saw first
    CHECK(same(run(wv), plain));
    // handed back: its bytes are freed, and the next call makes it again from the values now
    const std::int64_t live = live_tensor_bytes();
    const std::size_t freed = fixed.release({wv.value().data(), other.value().data()});
    CHECK(freed == 16 * 24 * 16 * sizeof(float));  // one F(2×2, 3×3) transform; `other` not kept
    CHECK(live - live_tensor_bytes() == std::int64_t(freed));
    CHECK(fixed.release({wv.value().data()}) == 0);
    CHECK(same(run(wv), halved));
    wv.mutable_value().vec() = w.vec();
    CHECK(same(run(wv), halved));  // kept again
  }
  CHECK(same(run(wv), plain));  // no cache: the current value
}

TEST_CASE("Winograd F(2x2, 3x3) input passes: the vector ones equal the plain loops, bit for bit") {
  Rng rng(41);
  for (const Index n : {1, 5, 10, 15, 16, 17, 20, 31, 32, 40, 41, 82}) {
    CAPTURE(n);
    // Rows: four image rows of n values into the four rows of Bᵀ d.
    const Tensor<float> d = Tensor<float>::normal({4, n}, rng);
    Tensor<float> fast({4, n + 1}), plain({4, n + 1});
    detail::wino2_rows(fast.data(), fast.data() + (n + 1), fast.data() + 2 * (n + 1),
                       fast.data() + 3 * (n + 1), d.data(), d.data() + n, d.data() + 2 * n,
                       d.data() + 3 * n, n);
    detail::wino2_rows_plain(plain.data(), plain.data() + (n + 1), plain.data() + 2 * (n + 1),
                             plain.data() + 3 * (n + 1), d.data(), d.data() + n, d.data() + 2 * n,
                             d.data() + 3 * n, n);
    CHECK(std::memcmp(fast.data(), plain.data(), sizeof(float) * fast.numel()) == 0);
    // Columns: n tiles from a row of 2n + 2 values; the vector pass reads no further.
    const Tensor<float> e = Tensor<float>::normal({2 * n + 2}, rng);
    std::vector<float> row(e.data(), e.data() + e.numel());
    row.shrink_to_fit();
    Tensor<float> vf({4, n}), vp({4, n});
    detail::wino2_cols(vf.data(), vf.data() + n, vf.data() + 2 * n, vf.data() + 3 * n, row.data(),
                       n);
    detail::wino2_cols_plain(vp.data(), vp.data() + n, vp.data() + 2 * n, vp.data() + 3 * n,
                             row.data(), n);
    CHECK(std::memcmp(vf.data(), vp.data(), sizeof(float) * vf.numel()) == 0);
    CHECK(vp[0] == row[0] - row[2]);
    CHECK(vp[3 * n + n - 1] == row[2 * n - 1] - row[2 * n + 1]);
  }
}

TEST_CASE("Winograd F(4x4, 3x3) input passes: the vector ones equal the plain loops, bit for bit") {
  Rng rng(47);
  for (const Index n : {1, 3, 5, 10, 15, 16, 17, 20, 31, 32, 33, 40, 47, 82}) {
    CAPTURE(n);
    // Rows: six image rows of n values into the six rows of Bᵀ d, ld n + 1.
    const Tensor<float> d = Tensor<float>::normal({6, n}, rng);
    const float* rows[6];
    for (int a = 0; a < 6; ++a) rows[a] = d.data() + a * n;
    Tensor<float> fast({6, n + 1}), plain({6, n + 1});
    detail::wino4_rows(fast.data(), n + 1, rows, n);
    detail::wino4_rows_plain(plain.data(), n + 1, rows, n);
    CHECK(std::memcmp(fast.data(), plain.data(), sizeof(float) * fast.numel()) == 0);
    // r_0 = 4 d_0 - 5 d_2 + d_4 exactly where the values are small integers.
    const float ints[6] = {1, 2, 3, 4, 5, 6};
    const float* irows[6];
    for (int a = 0; a < 6; ++a) irows[a] = &ints[a];
    float ie[6 * 2];
    detail::wino4_rows(ie, 2, irows, 1);
    CHECK(ie[0] == 4 * 1 - 5 * 3 + 5);
    CHECK(ie[10] == 4 * 2 - 5 * 4 + 6);
    // Columns: n tiles from a row of 4n + 4 values, the output rows 6 apart by s = n + 3.
    const Tensor<float> e = Tensor<float>::normal({4 * n + 4}, rng);
    std::vector<float> row(e.data(), e.data() + e.numel());
    row.shrink_to_fit();
    const Index s = n + 3;
    std::vector<float> vf(6 * s, 7.0f), vp(6 * s, 7.0f), ph(4 * (n + 1));
    detail::wino4_cols(vf.data(), s, row.data(), n, ph.data());
    detail::wino4_cols_plain(vp.data(), s, row.data(), n, ph.data());
    CHECK(std::memcmp(vf.data(), vp.data(), sizeof(float) * vf.size()) == 0);
    CHECK(vp[n] == 7.0f);                       // past the tiles: untouched
    const float* q = row.data() + 4 * (n - 1);  // the last tile's columns
    CHECK(vp[5 * s + n - 1] == 4 * q[1] - 5 * q[3] + q[5]);
  }
}

TEST_CASE("Winograd F(4x4, 3x3) output and gradient tiles: the vector ones equal the plain loops") {
  Rng rng(53);
  for (const Index tw : {1, 3, 5, 10, 15, 16, 17, 20, 33, 40, 80}) {
    CAPTURE(tw);
    const Index s = tw + 5;  // ξ stride, wider than the tiles
    const Tensor<float> m = Tensor<float>::normal({36 * s}, rng);
    std::vector<float> of(16 * tw), op(16 * tw);
    detail::wino4_output_tiles(of.data(), m.data(), s, tw);
    detail::wino4_output_tiles_plain(op.data(), m.data(), s, tw);
    CHECK(std::memcmp(of.data(), op.data(), sizeof(float) * of.size()) == 0);
    // Output (0, 0) of a tile is the sum of m over ξ = 6a + b, a, b < 5.
    double sum = 0;
    for (int a = 0; a < 5; ++a)
      for (int b = 0; b < 5; ++b) sum += m[(6 * a + b) * s + tw - 1];
    CHECK(op[tw - 1] == doctest::Approx(sum).epsilon(1e-5));
    const Tensor<float> d = Tensor<float>::normal({16 * tw}, rng);
    std::vector<float> yf(36 * s, 7.0f), yp(36 * s, 7.0f);
    detail::wino4_grad_tiles(yf.data(), s, d.data(), tw);
    detail::wino4_grad_tiles_plain(yp.data(), s, d.data(), tw);
    CHECK(std::memcmp(yf.data(), yp.data(), sizeof(float) * yf.size()) == 0);
    CHECK(yp[tw] == 7.0f);                              // past the tiles: untouched
    CHECK(yp[35 * s + tw - 1] == d[15 * tw + tw - 1]);  // ξ = 35 is d(3, 3)
  }
}

TEST_CASE("Winograd F(4x4, 3x3) output rows: the vector interleave equals the plain loops") {
  Rng rng(59);
  for (const Index Wo : {1, 2, 3, 4, 5, 7, 8, 10, 20, 31, 40, 63, 64, 65, 66, 80, 130, 320}) {
    CAPTURE(Wo);
    const Index ld = (Wo + 3) / 4 + 2;  // phases a little longer than the row needs
    const Tensor<float> o = Tensor<float>::normal({4 * ld}, rng);
    const Tensor<float> y0 = Tensor<float>::normal({Wo + 8}, rng);
    for (const bool accumulate : {false, true}) {
      CAPTURE(accumulate);
      std::vector<float> yf(y0.data(), y0.data() + y0.numel()), yp = yf;
      detail::wino_store_row<4>(yf.data(), o.data(), ld, Wo, accumulate, 0.375f);
      detail::wino_store_row_plain<4>(yp.data(), o.data(), ld, Wo, accumulate, 0.375f);
      CHECK(std::memcmp(yf.data(), yp.data(), sizeof(float) * yf.size()) == 0);
      CHECK(yp[Wo] == y0[Wo]);  // past the row: untouched
      const Index last = Wo - 1;
      const float want = o[(last % 4) * ld + last / 4];
      CHECK(yp[last] == (accumulate ? y0[last] + want : want + 0.375f));
    }
  }
}

TEST_CASE(
    "Winograd F(2x2, 3x3) gradient passes: the vector ones equal the plain loops, bit for bit") {
  Rng rng(61);
  for (const Index tw : {1, 3, 5, 10, 15, 16, 17, 20, 33, 40, 80}) {
    for (const Index Wo : {2 * tw - 1, 2 * tw}) {
      CAPTURE(tw);
      CAPTURE(Wo);
      // Split: a row of Wo values (and a missing one) into even and odd columns.
      const Tensor<float> row = Tensor<float>::normal({Wo}, rng);
      std::vector<float> exact(row.data(), row.data() + Wo);  // no slack past the row
      std::vector<float> pf(2 * tw, 7.0f), pp(2 * tw, 7.0f);
      detail::wino2_split_dy(pf.data(), tw, exact.data(), Wo);
      detail::wino2_split_dy_plain(pp.data(), tw, exact.data(), Wo);
      CHECK(std::memcmp(pf.data(), pp.data(), sizeof(float) * pf.size()) == 0);
      CHECK(pp[((Wo - 1) % 2) * tw + (Wo - 1) / 2] == exact[Wo - 1]);  // the last column
      if (Wo % 2) CHECK(pp[2 * tw - 1] == 0.0f);                       // past the row: zero
      detail::wino2_split_dy(pf.data(), tw, static_cast<const float*>(nullptr), Wo);
      CHECK(
          std::all_of(pf.begin(), pf.end(), [](float v) { return v == 0.0f && !std::signbit(v); }));
      // Tiles: from two split rows, one of them zero (the bottom edge) and the other negative,
      // where the signs of zeros tell the forms apart.
      for (const bool edge : {false, true}) {
        Tensor<float> in = Tensor<float>::normal({4 * tw}, rng);
        if (edge)
          for (Index j = 0; j < 4 * tw; ++j) in[j] = j < 2 * tw ? -std::abs(in[j]) : 0.0f;
        const Index s = tw + 3;
        std::vector<float> yf(16 * s, 7.0f), yp(16 * s, 7.0f);
        detail::wino2_grad_tiles(yf.data(), s, in.data(), tw);
        detail::wino2_grad_tiles_plain(yp.data(), s, in.data(), tw);
        CHECK(std::memcmp(yf.data(), yp.data(), sizeof(float) * yf.size()) == 0);
        CHECK(yp[tw] == 7.0f);  // past the tiles: untouched
        CHECK(yp[15 * s + tw - 1] ==
              in[3 * tw + tw - 1]);  // ξ = 15: q1's odd column, negated twice
      }
    }
  }
}

TEST_CASE("Winograd F(2x2, 3x3) output rows: the vector pass equals the plain loops, bit for bit") {
  Rng rng(43);
  for (const Index Wo : {1, 2, 9, 10, 20, 31, 32, 33, 40, 65}) {
    const Index tw = (Wo + 1) / 2, s = tw + 3;  // the 16 positions s apart
    const Tensor<float> m = Tensor<float>::normal({16, s}, rng);
    const Tensor<float> base = Tensor<float>::normal({2, Wo + 1}, rng);
    for (const Index nrows : {1, 2})
      for (const bool accumulate : {false, true}) {
        CAPTURE(Wo);
        CAPTURE(nrows);
        CAPTURE(accumulate);
        Tensor<float> fast = base, plain = base;  // row a at a·(Wo + 1); the last value a guard
        std::vector<float> o(static_cast<std::size_t>(4 * tw));
        detail::wino2_output_row(fast.data(), fast.data() + Wo + 1, nrows, m.data(), s, tw, Wo,
                                 accumulate, 0.25f, o.data());
        detail::wino2_output_row_plain(plain.data(), plain.data() + Wo + 1, nrows, m.data(), s, tw,
                                       Wo, accumulate, 0.25f, o.data());
        CHECK(std::memcmp(fast.data(), plain.data(), sizeof(float) * fast.numel()) == 0);
        CHECK(plain[Wo] == base[Wo]);  // nothing past the row
        if (nrows == 1) CHECK(plain[Wo + 1] == base[Wo + 1]);
        // Tile 0, output (0, 0): m_0 + m_1 + m_2 over rows, then over columns, (+ 0.25).
        float e[3];
        for (int b = 0; b < 3; ++b) e[b] = m[b * s] + m[(4 + b) * s] + m[(8 + b) * s];
        const float y00 = e[0] + e[1] + e[2];
        CHECK(plain[0] == (accumulate ? base[0] + y00 : y00 + 0.25f));
      }
  }
}

TEST_CASE("conv2d: results do not depend on the run") {
  Rng rng(33);
  const Tensor<float> x = Tensor<float>::normal({4, 16, 24, 20}, rng);
  const Tensor<float> w = Tensor<float>::normal({8, 16, 3, 3}, rng);
  Tensor<float> first[2];
  for (int run = 0; run < 3; ++run) {
    auto xv = parameter(x), wv = parameter(w);
    Var<float> y = conv2d(xv, wv, {1, 1});
    mean(square(y)).backward();
    if (run == 0) {
      first[0] = xv.grad(), first[1] = wv.grad();
    } else {
      CHECK((xv.grad().vec() == first[0].vec()).all());
      CHECK((wv.grad().vec() == first[1].vec()).all());
    }
  }
}

// One GEMM test case: random operands in [-1, 1] for a shape (m, n, k) and mode bits (1: A stored
// transposed, 2: B stored transposed, 4: accumulate), with leading dimensions past the rows.
struct GemmCase {
  Index m, n, k;
  bool ta, tb, acc;
  Index lda, ldb, ldc;
  std::vector<float> A, B, C;
  GemmCase(const Index (&sh)[3], int mode, Rng& rng)
      : m(sh[0]), n(sh[1]), k(sh[2]), ta(mode & 1), tb(mode & 2), acc(mode & 4) {
    lda = (ta ? k : m) + 3, ldb = (tb ? n : k) + 1, ldc = m + 2;
    A.resize(static_cast<std::size_t>(lda * (ta ? m : k)));
    B.resize(static_cast<std::size_t>(ldb * (tb ? k : n)));
    C.resize(static_cast<std::size_t>(ldc * n));
    for (auto* v : {&A, &B, &C})
      for (float& e : *v) e = static_cast<float>(rng.uniform(-1, 1));
  }
  // A copy of C, = or += op(a) · op(b) by f (detail::gemm's signature).
  template <class F>
  std::vector<float> run(F&& f, const std::vector<float>& a, const std::vector<float>& b) const {
    std::vector<float> c = C;
    f(m, n, k, a.data(), lda, ta, b.data(), ldb, tb, c.data(), ldc, acc);
    return c;
  }
  // The largest difference between two results over C's rows; rows past m must be untouched.
  double worst(const std::vector<float>& c, const std::vector<float>& ref) const {
    double w = 0;
    for (Index j = 0; j < n; ++j)
      for (Index i = 0; i < ldc; ++i) {
        const std::size_t e = static_cast<std::size_t>(i + j * ldc);
        if (i >= m)
          CHECK(c[e] == ref[e]);
        else
          w = std::max(w, std::abs(double(c[e]) - double(ref[e])));
      }
    return w;
  }
  // Float rounding of a k-term sum of products of magnitude <= 1.
  double bound() const { return 4e-7 * std::sqrt(double(k)) * 8 + 1e-6; }
};

const auto kGemm = [](auto... a) { detail::gemm(a...); };
const auto kGemmNaive = [](auto... a) { detail::gemm_naive(a...); };

// The packed GEMM under the convolutions, against the triple loop: every transpose, accumulate or
// not, leading dimensions past the rows, and shapes that cut the register tiles, the kc blocks and
// the thread split at odd places.
TEST_CASE("gemm: equals the triple loop for every transpose and edge") {
  Rng rng(7);
  const Index shapes[][3] = {{1, 1, 1},     {47, 9, 5},    {48, 8, 320},  {49, 7, 321},
                             {97, 17, 641}, {300, 64, 33}, {5, 200, 700}, {260, 3100, 3}};
  for (const auto& sh : shapes)
    for (int mode = 0; mode < 8; ++mode) {
      const GemmCase g(sh, mode, rng);
      CAPTURE(g.m);
      CAPTURE(g.n);
      CAPTURE(g.k);
      CAPTURE(mode);
      CHECK(g.worst(g.run(kGemm, g.A, g.B), g.run(kGemmNaive, g.A, g.B)) <= g.bound());
    }
}

TEST_CASE("conv2d: the bias gradient is the sum of dOut, the same bits whatever the thread count") {
  Rng rng(45);
  // 37 × 29 pixels: a channel's sum has a tail past its 8 lanes; 9 channels split unevenly.
  const Tensor<float> x = Tensor<float>::normal({3, 4, 37, 29}, rng);
  const Tensor<float> w = Tensor<float>::normal({9, 4, 3, 3}, rng);
  const Tensor<float> b = Tensor<float>::normal({9}, rng);
  const int threads = max_threads();
  Tensor<float> dB[2];
  for (int t = 1; t <= 2; ++t) {
    set_threads(t);
    auto xv = parameter(x), wv = parameter(w), bv = parameter(b);
    Var<float> y = conv2d(xv, wv, bv, {1, 1});
    mean(square(y)).backward();  // dOut = 2y / numel, dB(co) = Σ over images and pixels of it
    dB[t - 1] = bv.grad();
    if (t == 1) {
      const Index HW = 37 * 29;
      for (Index co = 0; co < 9; ++co) {
        double sum = 0;
        for (Index n = 0; n < 3; ++n)
          for (Index i = 0; i < HW; ++i) sum += 2.0 * y.value()[(n * 9 + co) * HW + i];
        CHECK(dB[0][co] == doctest::Approx(sum / double(y.value().numel())).epsilon(1e-5));
      }
    }
  }
  set_threads(threads);
  CHECK((dB[0].vec() == dB[1].vec()).all());
}

TEST_CASE("gemm: the same bits whatever the thread count") {
  Rng rng(8);
  const Index m = 333, n = 130, k = 700;
  std::vector<float> A(static_cast<std::size_t>(m * k)), B(static_cast<std::size_t>(k * n));
  for (auto* v : {&A, &B})
    for (float& e : *v) e = static_cast<float>(rng.uniform(-1, 1));
  std::vector<float> C1(static_cast<std::size_t>(m * n)), C2 = C1, C3 = C1;
  const int threads = max_threads();
  set_threads(1);
  detail::gemm(m, n, k, A.data(), m, false, B.data(), k, false, C1.data(), m, false);
  set_threads(2);
  detail::gemm(m, n, k, A.data(), m, false, B.data(), k, false, C2.data(), m, false);
  detail::gemm(m, n, k, A.data(), m, false, B.data(), k, false, C3.data(), m, false);
  set_threads(threads);
  CHECK(C1 == C2);
  CHECK(C2 == C3);
}

TEST_CASE("bfloat16: round to nearest even, NaN and infinity kept") {
  using detail::from_bf16;
  using detail::to_bf16;
  CHECK(to_bf16(1.f) == 0x3f80);
  CHECK(to_bf16(-2.f) == 0xc000);
  CHECK(to_bf16(1.f + 0x1p-8f) == 0x3f80);             // halfway, to the even neighbour below
  CHECK(to_bf16(1.f + 3 * 0x1p-8f) == 0x3f82);         // halfway, to the even neighbour above
  CHECK(to_bf16(1.f + 0x1p-8f + 0x1p-20f) == 0x3f81);  // past halfway: up
  CHECK(from_bf16(to_bf16(3.140625f)) == 3.140625f);   // exact in bfloat16
  CHECK(std::isinf(from_bf16(to_bf16(std::numeric_limits<float>::infinity()))));
  CHECK(std::isnan(from_bf16(to_bf16(std::numeric_limits<float>::quiet_NaN()))));
  const std::uint32_t snan_bits = 0x7f800001u;  // a NaN that naive rounding would make infinite
  float snan;
  std::memcpy(&snan, &snan_bits, sizeof snan);
  CHECK(std::isnan(from_bf16(to_bf16(snan))));
}

// The bfloat16 GEMM is the float sum of products of the operands rounded to bfloat16: against
// the triple loop on rounded operands it differs by float rounding only.
TEST_CASE("gemm_bf16: equals the triple loop on operands rounded to bfloat16") {
  if (!detail::bf16_supported()) {
    MESSAGE("no AVX512_BF16 on this CPU or in this build: the bfloat16 GEMM is not tested here");
    CHECK_THROWS_WITH_AS(set_matmul_precision(MatmulPrecision::BFloat16),
                         doctest::Contains("precision bf16: needs a CPU with AVX512_BF16"),
                         tsfm::Error);
    return;
  }
  Rng rng(9);
  const Index shapes[][3] = {{1, 1, 1},     {47, 9, 5},    {48, 8, 384},  {49, 7, 385},
                             {97, 17, 769}, {300, 64, 33}, {5, 200, 700}, {260, 3100, 3}};
  const auto bf16 = [](auto... a) { detail::gemm_bf16(a...); };
  const auto rounded = [](std::vector<float> v) {
    for (float& e : v) e = detail::from_bf16(detail::to_bf16(e));
    return v;
  };
  for (const auto& sh : shapes)
    for (int mode = 0; mode < 8; ++mode) {
      const GemmCase g(sh, mode, rng);
      CAPTURE(g.m);
      CAPTURE(g.n);
      CAPTURE(g.k);
      CAPTURE(mode);
      const std::vector<float> c = g.run(bf16, g.A, g.B);
      CHECK(g.worst(c, g.run(kGemmNaive, rounded(g.A), rounded(g.B))) <= g.bound());
      std::vector<float> via;
      {
        MatmulPrecisionGuard guard(MatmulPrecision::BFloat16);  // gemm() dispatches to it
        via = g.run(kGemm, g.A, g.B);
      }
      CHECK(matmul_precision() == MatmulPrecision::Float32);
      CHECK(via == c);
    }
}

TEST_CASE("conv2d: errors name the op and the shapes") {
  V x(Tensor<double>({2, 3, 8, 8})), w(Tensor<double>({4, 5, 3, 3}));
  CHECK_THROWS_WITH_AS(
      conv2d(x, w, {1, 1}),
      "conv2d: input (2, 3, 8, 8) has 3 channels but weight (4, 5, 3, 3) expects 5", Error);
  V w3(Tensor<double>({4, 3, 3, 3}));
  CHECK_THROWS_WITH_AS(conv2d(x, w3, V(Tensor<double>({5})), {1, 1}),
                       "conv2d: bias (5) must be (4) for weight (4, 3, 3, 3)", Error);
  CHECK_THROWS_WITH_AS(conv2d(x, w3, {0, 1}), "conv2d: stride 0 must be >= 1 and padding 1 >= 0",
                       Error);
  CHECK_THROWS_WITH_AS(
      conv2d(V(Tensor<double>({1, 3, 2, 2})), w3, {1, 0}),
      "conv2d: input (1, 3, 2, 2) with padding 0 is smaller than the kernel of weight (4, 3, 3, 3)",
      Error);
  CHECK_THROWS_WITH_AS(conv2d(V(Tensor<double>({3, 8, 8})), w3, {1, 1}),
                       "conv2d: input must be (N, C, H, W), got (3, 8, 8)", Error);
}

}  // namespace test_conv
