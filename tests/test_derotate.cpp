#include <cmath>
#include <tsfm/geometry/derotate.hpp>
#include <tsfm/geometry/pose.hpp>

#include "test_util.hpp"

// Its own namespace: the tests of a layer compile as one translation unit.
namespace test_derotate {

using namespace tsfm;
using test::check_fixture;
using V = Var<double>;
using Vs = std::vector<V>;

namespace {

Eigen::Matrix3d intrinsics(Index H, Index W) {
  Eigen::Matrix3d K;
  K << 0.85 * W, 0, 0.5 * W - 0.3, 0, 0.85 * W, 0.5 * H + 0.2, 0, 0, 1;
  return K;
}

// A smooth texture on the sphere of directions: what a camera at the origin sees, whatever its
// rotation.
double texture(const Eigen::Vector3d& ray) {
  const Eigen::Vector3d d = ray.normalized();
  return std::sin(9 * d(0) + 2 * d(1)) + 0.7 * std::cos(7 * d(1) - 3 * d(2)) +
         0.5 * std::sin(13 * d(0) * d(1) + 4 * d(2)) + 0.3 * std::cos(17 * d(0) - 11 * d(1));
}

// The views of the texture from the target camera and from one rotated so that
// ref(K·R·K⁻¹·p) = tgt(p): ref(q) = texture(Rᵀ·K⁻¹·q).
void render_pair(Index H, Index W, const Eigen::Matrix3d& K, const Eigen::Matrix3d& R,
                 std::vector<float>& tgt, std::vector<float>& ref) {
  tgt.resize(std::size_t(H * W)), ref.resize(std::size_t(H * W));
  const Eigen::Matrix3d Ki = K.inverse();
  for (Index y = 0; y < H; ++y)
    for (Index x = 0; x < W; ++x) {
      const Eigen::Vector3d p(double(x), double(y), 1);
      tgt[std::size_t(y * W + x)] = float(texture(Ki * p));
      ref[std::size_t(y * W + x)] = float(texture(R.transpose() * Ki * p));
    }
}

double angle_between(const Eigen::Matrix3d& A, const Eigen::Matrix3d& B) {
  return detail::rotation_angle(A.transpose() * B);
}

// A corridor of planes (walls at x = -0.9 and 1.3, floor and ceiling at y = 0.8 and -1, the end at
// z = 8, closed behind at z = -2) with a texture on its surfaces, seen by the target camera at the
// origin and by the reference, X_ref = R·X + t: a scene whose parallax a rotation-only fit takes
// for rotation.
double corridor_texture(const Eigen::Vector3d& X) {
  return std::sin(9 * X(0) + 11 * X(2)) + 0.8 * std::cos(13 * X(1) - 7 * X(2)) +
         0.6 * std::sin(17 * X(2) + 5 * X(0) * X(1)) + 0.5 * std::cos(23 * X(0) - 19 * X(1)) +
         0.4 * std::sin(29 * X(1) + 31 * X(2));
}

double corridor_ray(const Eigen::Vector3d& o, const Eigen::Vector3d& d) {
  const double lo[3] = {-0.9, -1.0, -2.0}, hi[3] = {1.3, 0.8, 8.0};
  double best = 1e300;
  for (int a = 0; a < 3; ++a)
    if (std::abs(d(a)) > 1e-12)
      for (double c : {lo[a], hi[a]}) {
        const double l = (c - o(a)) / d(a);
        if (l > 0) best = std::min(best, l);
      }
  return corridor_texture(o + best * d);
}

void render_corridor(Index H, Index W, const Eigen::Matrix3d& K, const Eigen::Matrix3d& R,
                     const Eigen::Vector3d& t, std::vector<float>& tgt, std::vector<float>& ref) {
  tgt.resize(std::size_t(H * W)), ref.resize(std::size_t(H * W));
  const Eigen::Matrix3d Ki = K.inverse();
  const Eigen::Vector3d o = -R.transpose() * t;  // the reference camera's centre
  for (Index y = 0; y < H; ++y)
    for (Index x = 0; x < W; ++x) {
      const Eigen::Vector3d p(double(x), double(y), 1);
      tgt[std::size_t(y * W + x)] = float(corridor_ray(Eigen::Vector3d::Zero(), Ki * p));
      ref[std::size_t(y * W + x)] = float(corridor_ray(o, R.transpose() * (Ki * p)));
    }
}

}  // namespace

TEST_CASE("premultiply_rotation matches the PyTorch fixture, double and float") {
  auto f = [](const auto& v) {
    using VT = std::decay_t<decltype(v[0])>;
    return std::vector<VT>{premultiply_rotation(pose_vec2mat(v[0]), v[1].value())};
  };
  check_fixture<double>("premultiply_rotation", {"pose", "R"}, {"pose"}, {"mat"}, f, 1e-12);
  check_fixture<float>("premultiply_rotation", {"pose", "R"}, {"pose"}, {"mat"}, f, 1e-6);
}

TEST_CASE("premultiply_rotation: gradient check, composition and bad input") {
  Rng rng(61);
  const Tensor<double> P = Tensor<double>::normal({3, 3, 4}, rng);
  Tensor<double> R({3, 3, 3});
  for (Index n = 0; n < 3; ++n) {
    const Mat3<double> m = euler_to_rotation(rng.normal() * 0.3, rng.normal() * 0.3, rng.normal());
    for (int i = 0; i < 9; ++i) R[n * 9 + i] = m(i / 3, i % 3);
  }
  const auto f = [&](const Vs& v) { return Vs{premultiply_rotation(v[0], R)}; };
  TSFM_CHECK_GRADCHECK(gradcheck(f, {P}, {true}));
  // R·[Rp | tp] = [R·Rp | R·tp], and the transposed rotations undo it.
  const Tensor<double> out = premultiply_rotation(V(P), R).value();
  const Tensor<double> back = premultiply_rotation(V(out), transpose_rotations(R)).value();
  CHECK(test::mismatch(back, P, 1e-14) == "");
  for (Index n = 0; n < 3; ++n) {
    CAPTURE(n);
    Eigen::Matrix<double, 3, 4> Pn, On;
    Mat3<double> Rn;
    for (int i = 0; i < 12; ++i)
      Pn(i / 4, i % 4) = P[n * 12 + i], On(i / 4, i % 4) = out[n * 12 + i];
    for (int i = 0; i < 9; ++i) Rn(i / 3, i % 3) = R[n * 9 + i];
    CHECK((Rn * Pn - On).norm() < 1e-14);
  }
  CHECK_THROWS_WITH_AS(premultiply_rotation(V(Tensor<double>({3, 3, 3})), R),
                       "premultiply_rotation: P must be (N, 3, 4), got (3, 3, 3)", Error);
  CHECK_THROWS_WITH_AS(premultiply_rotation(V(P), Tensor<double>({2, 3, 3})),
                       "premultiply_rotation: R must be (3, 3, 3) for P (3, 3, 4), got (2, 3, 3)",
                       Error);
  Tensor<double> bad = R;
  bad[4] = std::nan("");
  CHECK_THROWS_WITH_AS(premultiply_rotation(V(P), bad),
                       "premultiply_rotation: R has a non-finite entry", Error);
}

TEST_CASE("align_rotation recovers the rotation between two views of a scene at infinity") {
  const Index H = 96, W = 128;
  const Eigen::Matrix3d K = intrinsics(H, W);
  struct Case {
    const char* name;
    double rx, ry, rz;
  };
  // Up to about 10 px of image motion, about each axis and all at once.
  const Case cases[] = {{"none", 0, 0, 0},          {"pitch", 0.04, 0, 0},
                        {"yaw", 0, -0.09, 0},       {"roll", 0, 0, 0.06},
                        {"all", 0.03, 0.05, -0.04}, {"small", 0.002, -0.001, 0.003}};
  for (const Case& c : cases) {
    CAPTURE(c.name);
    const Eigen::Matrix3d R = euler_to_rotation(c.rx, c.ry, c.rz);
    std::vector<float> tgt, ref;
    render_pair(H, W, K, R, tgt, ref);
    const Eigen::Matrix3d fast = align_rotation(tgt.data(), ref.data(), H, W, K);
    const Eigen::Matrix3d naive = align_rotation_naive(tgt.data(), ref.data(), H, W, K);
    CHECK(angle_between(fast, R) < 2e-4);
    CHECK(angle_between(naive, R) < 2e-4);
    CHECK(angle_between(fast, naive) < 1e-5);
    CHECK((fast * fast.transpose() - Eigen::Matrix3d::Identity()).norm() < 1e-12);
  }
}

TEST_CASE("align_rotation estimates a large pair at half size: the same as halving it by hand") {
  const Index H = 192, W = 256;  // smaller side over estimate_side (128): halved once
  const Eigen::Matrix3d K = intrinsics(H, W);
  const Eigen::Matrix3d R = euler_to_rotation(0.03, 0.05, -0.04);
  std::vector<float> tgt, ref;
  render_pair(H, W, K, R, tgt, ref);
  for (const AlignMethod m : {AlignMethod::Rotation, AlignMethod::Epipolar}) {
    AlignOptions o;
    o.method = m;
    const Eigen::Matrix3d est = align_rotation(tgt.data(), ref.data(), H, W, K, o);
    CHECK(angle_between(est, R) < 5e-4);
    // By hand: 2 x 2 means and K for the half-size grid, whose pixel x' lies at 2x' + 0.5.
    const Index h = H / 2, w = W / 2;
    std::vector<float> a(std::size_t(h * w)), b(std::size_t(h * w));
    for (Index y = 0; y < h; ++y)
      for (Index x = 0; x < w; ++x) {
        const auto at = [&](const std::vector<float>& v, Index yy, Index xx) {
          return v[std::size_t(yy * W + xx)];
        };
        a[std::size_t(y * w + x)] =
            0.25f * ((at(tgt, 2 * y, 2 * x) + at(tgt, 2 * y, 2 * x + 1)) +
                     (at(tgt, 2 * y + 1, 2 * x) + at(tgt, 2 * y + 1, 2 * x + 1)));
        b[std::size_t(y * w + x)] =
            0.25f * ((at(ref, 2 * y, 2 * x) + at(ref, 2 * y, 2 * x + 1)) +
                     (at(ref, 2 * y + 1, 2 * x) + at(ref, 2 * y + 1, 2 * x + 1)));
      }
    Eigen::Matrix3d Kh;
    Kh << K(0, 0) / 2, 0, (K(0, 2) - 0.5) / 2, 0, K(1, 1) / 2, (K(1, 2) - 0.5) / 2, 0, 0, 1;
    CHECK(align_rotation(a.data(), b.data(), h, w, Kh, o) == est);
    // At full size (estimate_side 0) the estimate is as good.
    o.estimate_side = 0;
    CHECK(angle_between(align_rotation(tgt.data(), ref.data(), H, W, K, o), R) < 5e-4);
  }
}

TEST_CASE("align_rotation gives the identity where it cannot align") {
  const Index H = 48, W = 64;
  const Eigen::Matrix3d K = intrinsics(H, W);
  const std::vector<float> flat(std::size_t(H * W), 0.5f);
  std::vector<float> tgt, ref;
  render_pair(H, W, K, euler_to_rotation(0.0, 0.05, 0.0), tgt, ref);
  // A flat image: no gradient, a singular system.
  CHECK(align_rotation(flat.data(), flat.data(), H, W, K) == Eigen::Matrix3d::Identity());
  CHECK(align_rotation(tgt.data(), flat.data(), H, W, K) == Eigen::Matrix3d::Identity());
  // An estimate beyond max_angle is refused.
  AlignOptions tight;
  tight.max_angle = 0.01;
  CHECK(align_rotation(tgt.data(), ref.data(), H, W, K, tight) == Eigen::Matrix3d::Identity());
  // A non-finite pixel spoils its sums: the identity, never NaN.
  std::vector<float> nan_img = tgt;
  nan_img[100] = std::nanf("");
  CHECK(align_rotation(nan_img.data(), ref.data(), H, W, K) == Eigen::Matrix3d::Identity());
  CHECK_THROWS_WITH_AS(align_rotation(tgt.data(), ref.data(), 1, W, K),
                       "align_rotation: images must be at least 2 x 2, got 1 x 64", Error);
}

TEST_CASE("the epipolar alignment does not take a forward translation's parallax for rotation") {
  const Index H = 96, W = 128;
  const Eigen::Matrix3d K = intrinsics(H, W);
  AlignOptions epi;
  epi.method = AlignMethod::Epipolar;
  struct Case {
    const char* name;
    double rx, ry, rz, tx, ty, tz;
    double direct_over,
        epipolar_under;  // radians: the errors the direct fit exceeds, ours stays under
  };
  // Forward down the corridor with a small turn of 0.0037 rad (the direct fit's error four times
  // the turn; ours a tenth of it) and with a larger one; the translation alone; the rotation alone
  // (the epipole undefined); backward, sideways, up and at 45 degrees with the small turn (the
  // last three from the other starts). Measured: direct 0.0151, 0.0032, 0.0123, 0.00022, 0.0087,
  // 0.031, 0.024, 0.025 rad; epipolar 0.00036, 0.00057, 0.0010, 0.00019, 0.00097, 0.0020,
  // 0.0014, 0.0038. Not here: sideways with a large turn (0.08 m and 0.046 rad), where a
  // sideways translation and a turn look alike, and both fits are off by 0.05 to 0.06 rad.
  const Case cases[] = {
      {"forward, small turn", 0.002, -0.003, 0.001, 0.01, -0.005, 0.12, 0.01, 0.001},
      {"forward, turning", 0.02, 0.04, -0.01, -0.01, 0.01, 0.08, 0.002, 0.001},
      {"forward alone", 0, 0, 0, 0, 0, 0.12, 0.01, 0.002},
      {"rotation alone", 0.01, -0.02, 0.005, 0, 0, 0, 0, 0.0004},
      {"backward, small turn", 0.002, -0.003, 0.001, 0.01, 0, -0.12, 0.005, 0.002},
      {"sideways, small turn", 0.002, -0.003, 0.001, 0.1, 0, 0.02, 0.02, 0.004},
      {"up, small turn", 0.002, -0.003, 0.001, 0, 0.08, 0.01, 0.02, 0.003},
      {"diagonal, small turn", 0.002, -0.003, 0.001, 0.07, 0, 0.07, 0.02, 0.006}};
  for (const Case& c : cases) {
    CAPTURE(std::string(c.name));
    const Eigen::Matrix3d R = euler_to_rotation(c.rx, c.ry, c.rz);
    std::vector<float> tgt, ref;
    render_corridor(H, W, K, R, Eigen::Vector3d(c.tx, c.ty, c.tz), tgt, ref);
    const double direct = angle_between(align_rotation(tgt.data(), ref.data(), H, W, K), R);
    const Eigen::Matrix3d Re = align_rotation(tgt.data(), ref.data(), H, W, K, epi);
    const double epipolar = angle_between(Re, R);
    CAPTURE(direct);
    CAPTURE(epipolar);
    CHECK(direct > c.direct_over);
    CHECK(epipolar < c.epipolar_under);
    if (c.direct_over > 0) CHECK(epipolar < 0.25 * direct);
    CHECK((Re * Re.transpose() - Eigen::Matrix3d::Identity()).norm() < 1e-12);
  }
}

TEST_CASE("the epipolar alignment: the same at any thread count, its fallbacks and bad input") {
  const Index N = 2, H = 64, W = 80;
  const Eigen::Matrix3d K = intrinsics(H, W);
  AlignOptions epi;
  epi.method = AlignMethod::Epipolar;
  Tensor<float> tgt({N, 1, H, W}), ref({N, 1, H, W}), Kt({N, 3, 3});
  for (Index n = 0; n < N; ++n) {
    std::vector<float> a, b;
    render_corridor(H, W, K, euler_to_rotation(0.01 * double(n), -0.02, 0.0),
                    Eigen::Vector3d(0.01, 0, 0.1), a, b);
    std::copy(a.begin(), a.end(), tgt.data() + n * H * W);
    std::copy(b.begin(), b.end(), ref.data() + n * H * W);
    for (int i = 0; i < 9; ++i) Kt[n * 9 + i] = float(K(i / 3, i % 3));
  }
  const int threads = max_threads();
  set_threads(1);
  const Tensor<float> R1 = align_rotations(tgt, ref, Kt, epi);
  set_threads(std::max(2, threads));
  const Tensor<float> R2 = align_rotations(tgt, ref, Kt, epi);
  set_threads(threads);
  CHECK(R1.vec().cwiseEqual(R2.vec()).all());
  const Eigen::Matrix3d Kf = K.cast<float>().cast<double>();
  for (Index n = 0; n < N; ++n) {
    CAPTURE(n);
    Eigen::Matrix3d Rn;
    for (int i = 0; i < 9; ++i) Rn(i / 3, i % 3) = double(R1[n * 9 + i]);
    const Eigen::Matrix3d single =
        align_rotation(tgt.data() + n * H * W, ref.data() + n * H * W, H, W, Kf, epi);
    CHECK((single.cast<float>().cast<double>() - Rn).norm() == 0);
  }
  // Too small an image for a patch: the direct alignment's rotation; a flat one: the identity;
  // a non-finite pixel: never NaN.
  const Index h = 8, w = 10;
  std::vector<float> a, b;
  render_pair(h, w, intrinsics(h, w), euler_to_rotation(0.0, 0.02, 0.0), a, b);
  CHECK(align_rotation(a.data(), b.data(), h, w, intrinsics(h, w), epi) ==
        align_rotation(a.data(), b.data(), h, w, intrinsics(h, w)));
  const std::vector<float> flat(std::size_t(H * W), 0.5f);
  CHECK(align_rotation(flat.data(), flat.data(), H, W, K, epi) == Eigen::Matrix3d::Identity());
  std::vector<float> nan_img(tgt.data(), tgt.data() + H * W);
  nan_img[1000] = std::nanf("");
  CHECK(align_rotation(nan_img.data(), ref.data(), H, W, K, epi).allFinite());
  AlignOptions bad = epi;
  bad.epipolar_grid = 0;
  CHECK_THROWS_WITH_AS(align_rotation(tgt.data(), ref.data(), H, W, K, bad),
                       "align_rotation: epipolar_grid, epipolar_radius and epipolar_levels must be "
                       "at least 1, got 0, 5, 2",
                       Error);
  bad = epi;
  bad.epipolar_cauchy = 0;
  CHECK_THROWS_WITH_AS(align_rotation(tgt.data(), ref.data(), H, W, K, bad),
                       "align_rotation: epipolar_floor and epipolar_switch must be at least 0 and "
                       "epipolar_cauchy positive, got 0.02, 0.7, 0",
                       Error);
  CHECK_THROWS_WITH_AS(align_rotation(tgt.data(), ref.data(), 1, W, K, epi),
                       "align_rotation: images must be at least 2 x 2, got 1 x 80", Error);
  CHECK_THROWS_WITH_AS(align_rotations(tgt, Tensor<float>({N, 1, H, W + 1}), Kt, epi),
                       "align_rotations: tgt (2, 1, 64, 80) and ref (2, 1, 64, 81) must be the "
                       "same (N, C, H, W)",
                       Error);
}

TEST_CASE(
    "rotate_images undoes the rotation; the batch aligns each pair alone, at any thread count") {
  const Index N = 3, H = 64, W = 80;
  const Eigen::Matrix3d K = intrinsics(H, W);
  const Eigen::Matrix3d Rs[N] = {euler_to_rotation(0.0, 0.0, 0.0),
                                 euler_to_rotation(0.02, -0.05, 0.0),
                                 euler_to_rotation(-0.03, 0.01, 0.04)};
  Tensor<float> tgt({N, 1, H, W}), ref({N, 1, H, W}), Kt({N, 3, 3});
  for (Index n = 0; n < N; ++n) {
    std::vector<float> a, b;
    render_pair(H, W, K, Rs[n], a, b);
    std::copy(a.begin(), a.end(), tgt.data() + n * H * W);
    std::copy(b.begin(), b.end(), ref.data() + n * H * W);
    for (int i = 0; i < 9; ++i) Kt[n * 9 + i] = float(K(i / 3, i % 3));
  }
  const int threads = max_threads();
  set_threads(1);
  const Tensor<float> R1 = align_rotations(tgt, ref, Kt);
  set_threads(std::max(2, threads));
  const Tensor<float> R2 = align_rotations(tgt, ref, Kt);
  set_threads(threads);
  CHECK(R1.vec().cwiseEqual(R2.vec()).all());
  for (Index n = 0; n < N; ++n) {
    CAPTURE(n);
    Eigen::Matrix3d Rn;
    for (int i = 0; i < 9; ++i) Rn(i / 3, i % 3) = double(R1[n * 9 + i]);
    CHECK(angle_between(Rn, Rs[n]) < 2e-4);
    // The batch reads K from the float tensor: the same K here.
    const Eigen::Matrix3d Kf = K.cast<float>().cast<double>();
    const Eigen::Matrix3d single =
        align_rotation(tgt.data() + n * H * W, ref.data() + n * H * W, H, W, Kf);
    CHECK((single.cast<float>().cast<double>() - Rn).norm() == 0);
  }
  // The reference resampled by its rotation is the target, up to bilinear error, away from the
  // border that the rotation brings in; the identity leaves an image as it is, bit for bit.
  const Tensor<float> back = rotate_images(ref, Kt, R1);
  for (Index n = 0; n < N; ++n) {
    CAPTURE(n);
    double worst = 0;
    for (Index y = 8; y < H - 8; ++y)
      for (Index x = 8; x < W - 8; ++x) {
        const Index i = n * H * W + y * W + x;
        worst = std::max(worst, double(std::abs(back[i] - tgt[i])));
      }
    CHECK(worst < 0.05);  // the texture spans about ±2.5
  }
  Tensor<float> id({N, 3, 3});
  for (Index n = 0; n < N; ++n)
    for (int i = 0; i < 3; ++i) id[n * 9 + i * 4] = 1;
  CHECK(rotate_images(ref, Kt, id).vec().cwiseEqual(ref.vec()).all());
  CHECK_THROWS_WITH_AS(rotate_images(ref, Kt, Tensor<float>({2, 3, 3})),
                       "rotate_images: R must be (3, 3, 3), got (2, 3, 3)", Error);
  CHECK_THROWS_WITH_AS(
      align_rotations(tgt, Tensor<float>({N, 1, H, W + 1}), Kt),
      "align_rotations: tgt (3, 1, 64, 80) and ref (3, 1, 64, 81) must be the same "
      "(N, C, H, W)",
      Error);
}

}  // namespace test_derotate
