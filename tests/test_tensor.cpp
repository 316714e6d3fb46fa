#include <tsfm/core/tensor.hpp>

#include "test_util.hpp"

// Its own namespace: the tests of a layer compile as one translation unit.
namespace test_tensor {

using namespace tsfm;

TEST_CASE("tensor: shape, fill, copy, random") {
  Tensor<float> t({2, 3, 4, 5}, 1.5f);
  CHECK(t.numel() == 120);
  CHECK(t.shape().str() == "(2, 3, 4, 5)");
  CHECK(t.n() == 2);
  CHECK(t.c() == 3);
  CHECK(t.h() == 4);
  CHECK(t.w() == 5);
  CHECK(t.vec().sum() == doctest::Approx(180.0));
  CHECK(reinterpret_cast<std::uintptr_t>(t.data()) % 64 == 0);

  Tensor<float> u = t;  // deep copy
  u.at(1, 2, 3, 4) = 7;
  CHECK(t.at(1, 2, 3, 4) == 1.5f);
  CHECK(u[119] == 7);
  CHECK(u.plane(1, 2)(3, 4) == 7);

  Rng a(42), b(42), c(43);
  Tensor<double> x = Tensor<double>::normal({1000}, a), y = Tensor<double>::normal({1000}, b);
  CHECK(x.vec().isApprox(y.vec()));
  CHECK(!x.vec().isApprox(Tensor<double>::normal({1000}, c).vec()));
  CHECK(x.vec().mean() == doctest::Approx(0).epsilon(0.1).scale(1));
  CHECK(std::sqrt((x.vec() * x.vec()).mean()) == doctest::Approx(1).epsilon(0.1));
  Tensor<float> r = Tensor<float>::uniform({500}, a, -2, 3);
  CHECK(r.vec().minCoeff() >= -2);
  CHECK(r.vec().maxCoeff() < 3);
}

TEST_CASE("tensor: reshape and cast") {
  Tensor<double> t({2, 6}, std::vector<double>{0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11});
  Tensor<double> r = t.reshaped({3, 4});
  CHECK(r.shape() == Shape{3, 4});
  CHECK(r[7] == 7);
  Tensor<float> f = t.cast<float>();
  CHECK(f[11] == 11.0f);
  CHECK_THROWS_WITH_AS(t.reshape({5, 2}), "reshape: cannot view (2, 6) as (5, 2)", Error);
  CHECK_THROWS_WITH_AS(Tensor<float>({2}, std::vector<float>{1, 2, 3}),
                       "Tensor: 3 values given for shape (2)", Error);
  CHECK_THROWS_AS(Shape({1, 2, 3, 4, 5}), Error);
  CHECK_THROWS_AS(Shape({2, -1}), Error);
}

TEST_CASE("tensor: live bytes are counted") {
  const auto before = live_tensor_bytes();
  {
    Tensor<float> t({1024});
    CHECK(live_tensor_bytes() - before == 4096);
  }
  CHECK(live_tensor_bytes() == before);
}

TEST_CASE("tensor: freed large blocks are reused, and can be released") {
  release_cached_tensor_memory();
  const float* first;
  {
    Tensor<float> t({1 << 18});
    first = t.data();
  }
  CHECK(cached_tensor_bytes() == (1 << 20));
  Tensor<float> u({1 << 18});
  CHECK(u.data() == first);  // the same block, zero-filled again
  CHECK(u.vec().abs().maxCoeff() == 0);
  CHECK(cached_tensor_bytes() == 0);
  release_cached_tensor_memory();
}

}  // namespace test_tensor
