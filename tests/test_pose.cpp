#include <cmath>
#include <limits>
#include <tsfm/geometry/pose.hpp>

#include "test_util.hpp"

// Its own namespace: the tests of a layer compile as one translation unit.
namespace test_pose {

using namespace tsfm;
using test::check_fixture;
using V = Var<double>;
using Vs = std::vector<V>;

namespace {

// (N, 4, 4) rigid transforms from random small angles and translations.
Tensor<double> random_rigid(Index N, Rng& rng, double angle = 0.3) {
  Tensor<double> T({N, 4, 4});
  for (Index n = 0; n < N; ++n) {
    Mat4<double> m = Mat4<double>::Identity();
    m.topLeftCorner<3, 3>() =
        euler_to_rotation(rng.normal() * angle, rng.normal() * angle, rng.normal() * angle);
    for (int r = 0; r < 3; ++r) m(r, 3) = rng.normal() * 0.2;
    for (int r = 0; r < 4; ++r)
      for (int c = 0; c < 4; ++c) T[n * 16 + r * 4 + c] = m(r, c);
  }
  return T;
}

Mat4<double> random_se3(Rng& rng) { return se3_at(random_rigid(1, rng, 1.0), 0); }

}  // namespace

TEST_CASE("pose_vec2mat and conjugate_pose match the PyTorch fixtures, double and float") {
  auto mat = [](const auto& v) {
    using VT = std::decay_t<decltype(v[0])>;
    return std::vector<VT>{pose_vec2mat(v[0])};
  };
  auto warp = [](const auto& v) {
    using VT = std::decay_t<decltype(v[0])>;
    return std::vector<VT>{conjugate_pose(pose_vec2mat(v[0]), v[1].value())};
  };
  check_fixture<double>("pose_vec2mat", {"pose"}, {"pose"}, {"mat"}, mat, 1e-12);
  check_fixture<float>("pose_vec2mat", {"pose"}, {"pose"}, {"mat"}, mat, 1e-6);
  check_fixture<double>("warp_pose", {"pose", "T_t2v"}, {"pose"}, {"pose_v"}, warp, 1e-12);
  check_fixture<float>("warp_pose", {"pose", "T_t2v"}, {"pose"}, {"pose_v"}, warp, 1e-6);
}

TEST_CASE("pose_vec2mat: R = Rx·Ry·Rz, a rotation, and t copied") {
  const double a = 0.7, b = -0.4, c = 1.1;
  const Mat3<double> R = euler_to_rotation(a, b, c);
  const Mat3<double> parts = euler_to_rotation(a, 0.0, 0.0) * euler_to_rotation(0.0, b, 0.0) *
                             euler_to_rotation(0.0, 0.0, c);
  CHECK((R - parts).norm() < 1e-15);
  CHECK((R * R.transpose() - Mat3<double>::Identity()).norm() < 1e-14);
  CHECK(R.determinant() == doctest::Approx(1.0));
  // Rx(π/2) turns y into z.
  const Eigen::Vector3d z = euler_to_rotation(M_PI / 2, 0.0, 0.0) * Eigen::Vector3d(0, 1, 0);
  CHECK((z - Eigen::Vector3d(0, 0, 1)).norm() < 1e-15);

  V pose(Tensor<double>({2, 6}, std::vector<double>{0.1, -0.2, 0.3, a, b, c, 0, 0, 0, 0, 0, 0}));
  const Tensor<double> m = pose_vec2mat(pose).value();
  REQUIRE(m.shape() == Shape{2, 3, 4});
  for (int r = 0; r < 3; ++r) {
    CAPTURE(r);
    for (int k = 0; k < 3; ++k) {
      CHECK(m[r * 4 + k] == doctest::Approx(R(r, k)));
      CHECK(m[12 + r * 4 + k] == (r == k ? 1.0 : 0.0));
    }
    CHECK(m[r * 4 + 3] == pose.value()[r]);
    CHECK(m[12 + r * 4 + 3] == 0);
  }
}

TEST_CASE("pose: gradient checks") {
  Rng rng(51);
  const Tensor<double> small = Tensor<double>::normal({3, 6}, rng, 0, 0.1);
  const Tensor<double> large = Tensor<double>::normal({3, 6}, rng, 0, 1.5);
  const Tensor<double> P = Tensor<double>::normal({3, 3, 4}, rng);  // any 3 × 4, not only [R | t]
  const Tensor<double> T = random_rigid(3, rng);
  Tensor<double> T_affine = T;  // a non-orthogonal (still invertible) block: the general formula
  T_affine[0] += 0.3, T_affine[1] -= 0.2, T_affine[16 + 5] *= 1.5;
  struct Case {
    const char* name;
    Tensor<double> x;
    std::function<Vs(const Vs&)> f;
  };
  const Case cases[] = {
      {"pose_vec2mat small", small, [](const Vs& v) { return Vs{pose_vec2mat(v[0])}; }},
      {"pose_vec2mat large", large, [](const Vs& v) { return Vs{pose_vec2mat(v[0])}; }},
      {"conjugate_pose", P, [&](const Vs& v) { return Vs{conjugate_pose(v[0], T)}; }},
      {"conjugate_pose affine", P, [&](const Vs& v) { return Vs{conjugate_pose(v[0], T_affine)}; }},
      {"pose_vec2mat then conjugate", large,
       [&](const Vs& v) { return Vs{conjugate_pose(pose_vec2mat(v[0]), T)}; }},
  };
  for (const Case& c : cases) {
    CAPTURE(c.name);
    TSFM_CHECK_GRADCHECK(gradcheck(c.f, {c.x}, {true}));
  }
}

TEST_CASE("SE(3) helpers: compose, inverse, and conjugation agree") {
  Rng rng(52);
  const Mat4<double> A = random_se3(rng), B = random_se3(rng);
  const Mat4<double> I = Mat4<double>::Identity();
  CHECK((se3_compose(se3_inverse(A), A) - I).norm() < 1e-14);
  CHECK((se3_compose(A, se3_inverse(A)) - I).norm() < 1e-14);
  CHECK((se3_inverse(se3_compose(A, B)) - se3_compose(se3_inverse(B), se3_inverse(A))).norm() <
        1e-14);
  // The inverse of a rotation block is its transpose.
  CHECK((se3_inverse(A).topLeftCorner<3, 3>() - A.topLeftCorner<3, 3>().transpose()).norm() <
        1e-14);

  const Tensor<double> T = random_rigid(2, rng);
  Tensor<double> P({2, 3, 4});
  const Mat4<double> Pm = random_se3(rng);
  for (Index n = 0; n < 2; ++n)
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 4; ++c) P[n * 12 + r * 4 + c] = n == 0 ? Pm(r, c) : I(r, c);
  const Tensor<double> out = conjugate_pose(V(P), T).value();
  for (Index n = 0; n < 2; ++n) {
    CAPTURE(n);
    const Mat4<double> expect =
        se3_compose(se3_at(T, n), se3_compose(se3_at(P, n), se3_inverse(se3_at(T, n))));
    CHECK((se3_at(out, n) - expect).norm() < 1e-14);
  }
  CHECK((se3_at(out, 1) - I).norm() < 1e-14);  // the identity motion stays the identity
  Tensor<double> Id({1, 4, 4});
  for (int k = 0; k < 4; ++k) Id[k * 5] = 1;
  Tensor<double> P0({1, 3, 4});
  std::copy(P.data(), P.data() + 12, P0.data());
  CHECK(conjugate_pose(V(P0), Id).value().vec().cwiseEqual(P0.vec()).all());
}

TEST_CASE("pose errors name the op, the expected and the actual") {
  Rng rng(53);
  V P(Tensor<double>::normal({2, 3, 4}, rng));
  const Tensor<double> T = random_rigid(2, rng);
  CHECK_THROWS_WITH_AS(pose_vec2mat(V(Tensor<double>({2, 5}))),
                       "pose_vec2mat: pose must be (N, 6), got (2, 5)", Error);
  CHECK_THROWS_WITH_AS(pose_vec2mat(V(Tensor<double>({12}))),
                       "pose_vec2mat: pose must be (N, 6), got (12)", Error);
  CHECK_THROWS_WITH_AS(conjugate_pose(V(Tensor<double>({2, 3, 3})), T),
                       "conjugate_pose: P must be (N, 3, 4), got (2, 3, 3)", Error);
  CHECK_THROWS_WITH_AS(conjugate_pose(P, random_rigid(3, rng)),
                       "conjugate_pose: T_t2v must be (2, 4, 4) for P (2, 3, 4), got (3, 4, 4)",
                       Error);
  Tensor<double> bad = T;
  bad[16 + 6] = std::numeric_limits<double>::quiet_NaN();
  CHECK_THROWS_WITH_AS(conjugate_pose(P, bad), "conjugate_pose: T_t2v[1] has a non-finite entry",
                       Error);
  bad = T;
  bad[3] = std::numeric_limits<double>::infinity();
  CHECK_THROWS_WITH_AS(conjugate_pose(P, bad), "conjugate_pose: T_t2v[0] has a non-finite entry",
                       Error);
  bad = T;
  for (int c = 0; c < 3; ++c) bad[16 + 8 + c] = 2 * bad[16 + 4 + c];  // row 2 = 2 · row 1
  CHECK_THROWS_WITH_AS(conjugate_pose(P, bad),
                       doctest::Contains("conjugate_pose: T_t2v[1] has a singular rotation block"),
                       Error);
  bad = T;
  bad[14] = 0.5;
  CHECK_THROWS_WITH_AS(
      conjugate_pose(P, bad),
      "conjugate_pose: T_t2v[0] must have bottom row [0, 0, 0, 1], got [0, 0, 0.5, 1]", Error);
  Mat4<double> singular = Mat4<double>::Identity();
  singular(2, 2) = 0;
  CHECK_THROWS_WITH_AS(se3_inverse(singular),
                       doctest::Contains("se3_inverse: the rotation block is singular"), Error);
  CHECK_THROWS_WITH_AS(se3_at(Tensor<double>({2, 3, 3}), 0),
                       "se3_at: expected (N, 3, 4) or (N, 4, 4), got (2, 3, 3)", Error);
}

}  // namespace test_pose
