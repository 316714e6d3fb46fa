// Evaluation: the depth errors on hand-computed images (median scaling, the clamp after it, the
// GT range), the constant-depth floor, the snippet pose errors and the Umeyama alignment against
// known transforms, and evaluate() end to end on data/sample with freshly initialised nets.
#include <doctest/doctest.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <limits>
#include <string>
#include <tsfm/data/pose.hpp>
#include <tsfm/eval/depth_metrics.hpp>
#include <tsfm/eval/evaluate.hpp>
#include <tsfm/eval/pose_metrics.hpp>
#include <vector>

#include "test_util.hpp"

// Its own namespace: the tests of a layer compile as one translation unit.
namespace test_eval {

using namespace tsfm;
using namespace tsfm::eval;
namespace fs = std::filesystem;

namespace {
constexpr double kTol = 1e-6;  // float inputs

void check_metrics(const DepthMetrics& m, const DepthMetrics& e, double tol) {
  CHECK(m.abs_rel == doctest::Approx(e.abs_rel).epsilon(tol));
  CHECK(m.sq_rel == doctest::Approx(e.sq_rel).epsilon(tol));
  CHECK(m.rms == doctest::Approx(e.rms).epsilon(tol));
  CHECK(m.rms_log == doctest::Approx(e.rms_log).epsilon(tol));
  CHECK(m.a1 == doctest::Approx(e.a1).epsilon(tol));
  CHECK(m.a2 == doctest::Approx(e.a2).epsilon(tol));
  CHECK(m.a3 == doctest::Approx(e.a3).epsilon(tol));
  CHECK(m.images == e.images);
}

bool all_finite(const DepthMetrics& m) {
  for (double v : {m.abs_rel, m.sq_rel, m.rms, m.rms_log, m.a1, m.a2, m.a3})
    if (!std::isfinite(v)) return false;
  return true;
}

Eigen::Matrix4d rigid(double rx, double ry, double rz, const Eigen::Vector3d& t) {
  Eigen::Matrix4d T = Eigen::Matrix4d::Identity();
  T.topLeftCorner<3, 3>() = data::rotation_xyz(rx, ry, rz);
  T.topRightCorner<3, 1>() = t;
  return T;
}

// A camera-to-world trajectory of 5 frames that turns and moves on all axes.
std::vector<Eigen::Matrix4d> trajectory() {
  std::vector<Eigen::Matrix4d> P;
  for (int i = 0; i < 5; ++i)
    P.push_back(rigid(0.02 * i, -0.05 * i + 0.01 * i * i, 0.03 * i,
                      Eigen::Vector3d(0.3 * i, -0.1 * i * i, 1.0 + 0.5 * i)));
  return P;
}

std::vector<Eigen::Matrix4d> in_first(const std::vector<Eigen::Matrix4d>& P) {
  std::vector<Eigen::Matrix4d> g;
  for (const auto& p : P) g.push_back(data::relative_pose(p, P[0]));
  return g;
}

std::vector<Eigen::Matrix4d> motions_of(const std::vector<Eigen::Matrix4d>& P) {
  std::vector<Eigen::Matrix4d> m;
  for (std::size_t i = 0; i + 1 < P.size(); ++i) m.push_back(data::relative_pose(P[i], P[i + 1]));
  return m;
}

std::string sample_root() { return test::data_path("sample"); }

// Freshly initialised nets, built once (initialising ResNet-18 takes a while).
nn::DispResNet<float>& fresh_disp() {
  static nn::DispResNet<float> net(1, 3);
  return net;
}
nn::PoseResNet<float>& fresh_pose() {
  static nn::PoseResNet<float> net(1, 4);
  return net;
}

EvalOptions sample_options() {
  EvalOptions o;
  o.data.split = "test_indoor.txt";
  o.data.height = 96;
  o.data.width = 128;
  return o;
}

using test::scratch_dir;

// A root with the sample's indoor test sequence twice: "gt" as it is and "nogt" without Depth_T;
// split.txt lists the given names.
std::string two_sequence_root(const std::vector<std::string>& split) {
  const fs::path root = scratch_dir() / "two";
  if (!fs::exists(root)) {
    const fs::path src = fs::path(sample_root()) / "indoor_dark_slow_00";
    fs::create_directories(root);
    fs::copy(src, root / "gt", fs::copy_options::recursive);
    fs::copy(src, root / "nogt", fs::copy_options::recursive);
    fs::remove_all(root / "nogt" / "Depth_T");
  }
  std::ofstream out(root / "split.txt");
  for (const auto& s : split) out << s << "\n";
  return root.string();
}
}  // namespace

TEST_CASE("depth_errors: a hand-computed image") {
  SUBCASE("median scale, then the clamp to the cap") {
    // median(gt) = 2.5, median(pred) = 5: scale 0.5 gives 1, 2, 3, 6; 6 is clamped to 4.5.
    const float gt[] = {1, 2, 3, 4}, pred[] = {2, 4, 6, 12};
    const double d = 0.5;  // the one residual, at g = 4, p = 4.5
    DepthMetrics e;
    e.abs_rel = d / 4 / 4;
    e.sq_rel = d * d / 4 / 4;
    e.rms = std::sqrt(d * d / 4);
    e.rms_log = std::log(4.5 / 4) / 2;
    e.a1 = e.a2 = e.a3 = 1;
    e.images = 1;
    check_metrics(depth_errors(gt, pred, 4, 4.5), e, 1e-12);
  }
  SUBCASE("the thresholds") {
    // Scale 1; ratios 1/0.7, 1, 1, 1.8: below 1.25 half, below 1.5625 three quarters.
    const float gt[] = {1, 1, 1, 1}, pred[] = {0.7f, 1, 1, 1.8f};
    const double p0 = 0.7f, p3 = 1.8f;
    DepthMetrics e;
    e.abs_rel = ((1 - p0) + (p3 - 1)) / 4;
    e.sq_rel = ((1 - p0) * (1 - p0) + (p3 - 1) * (p3 - 1)) / 4;
    e.rms = std::sqrt(e.sq_rel);
    e.rms_log = std::sqrt((std::log(p0) * std::log(p0) + std::log(p3) * std::log(p3)) / 4);
    e.a1 = 0.5, e.a2 = 0.75, e.a3 = 1;
    e.images = 1;
    check_metrics(depth_errors(gt, pred, 4, 10), e, 1e-12);
  }
  SUBCASE("GT outside (1e-3, cap] is ignored, whatever the prediction there") {
    const float nan = std::numeric_limits<float>::quiet_NaN();
    const float gt[] = {1, 2, 3, 4, 0, 5e-4f, 4.6f, 100}, pred[] = {2, 4, 6, 12, nan, -1, 0, 1e9f};
    const float kept_gt[] = {1, 2, 3, 4}, kept_pred[] = {2, 4, 6, 12};
    check_metrics(depth_errors(gt, pred, 8, 4.5), depth_errors(kept_gt, kept_pred, 4, 4.5), 1e-15);
  }
  SUBCASE("a prediction right up to scale has no error") {
    std::vector<float> gt, pred;
    for (int i = 0; i < 101; ++i) {
      gt.push_back(0.5f + 0.0625f * float(i));
      pred.push_back(gt.back() * 0.25f);  // exact in float
    }
    const DepthMetrics m = depth_errors(gt.data(), pred.data(), 101, 10);
    CHECK(m.abs_rel == 0);
    CHECK(m.sq_rel == 0);
    CHECK(m.rms == 0);
    CHECK(m.rms_log == 0);
    CHECK(m.a1 == 1);
    CHECK(m.a2 == 1);
    CHECK(m.a3 == 1);
  }
}

TEST_CASE("depth_errors: bad input is refused with a message") {
  const Tensor<float> a({2, 3}, 1.0f), b({3, 2}, 1.0f);
  CHECK_THROWS_WITH_AS(depth_errors(a, b, 10),
                       "depth_errors: GT (2, 3) and prediction (3, 2) differ in size", tsfm::Error);
  const float gt[] = {0, 20, 1e-4f}, pred[] = {1, 1, 1};
  CHECK_THROWS_WITH_AS(depth_errors(gt, pred, 3, 10),
                       "depth_errors: no ground-truth pixel in (0.001, 10] m among the 3 pixels",
                       tsfm::Error);
  const float g2[] = {1, 2}, p2[] = {1, 0};
  CHECK_THROWS_WITH_AS(depth_errors(g2, p2, 2, 10), doctest::Contains("prediction at pixel 1 is 0"),
                       tsfm::Error);
  const float p3[] = {std::numeric_limits<float>::infinity(), 1};
  CHECK_THROWS_WITH_AS(depth_errors(g2, p3, 2, 10), doctest::Contains("at pixel 0 is inf"),
                       tsfm::Error);
  CHECK_THROWS_WITH_AS(depth_errors(g2, p2, 2, 0), doctest::Contains("cap must be finite"),
                       tsfm::Error);
}

TEST_CASE("the constant-depth floor is the errors of a constant prediction") {
  std::vector<float> gt;
  for (int i = 0; i < 50; ++i) gt.push_back(i % 7 == 0 ? 0.0f : 0.3f + 0.17f * float(i));
  const std::vector<float> c(gt.size(), 3.7f);
  const DepthMetrics floor = constant_depth_errors(gt.data(), Index(gt.size()), 8);
  check_metrics(floor, depth_errors(gt.data(), c.data(), Index(gt.size()), 8), 1e-12);
  CHECK(floor.abs_rel > 0);
}

TEST_CASE("DepthAccumulator: the mean over images, also when merging group means") {
  const DepthMetrics x{0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 1},
      y{0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1};
  DepthAccumulator group, all;
  group.add(x), group.add(y);
  all.add(group.mean());
  all.add(y);  // three images: x, y, y
  const DepthMetrics m = all.mean();
  CHECK(m.images == 3);
  CHECK(m.abs_rel == doctest::Approx((0.1 + 0.3 + 0.3) / 3).epsilon(1e-12));
  CHECK(m.a3 == doctest::Approx((0.7 + 0.9 + 0.9) / 3).epsilon(1e-12));
  CHECK(DepthAccumulator().mean().images == 0);
}

TEST_CASE("umeyama recovers a similarity and the trajectory ATE after it") {
  Eigen::Matrix3Xd x(3, 7);
  for (int i = 0; i < 7; ++i) x.col(i) = Eigen::Vector3d(std::sin(i), 0.3 * i, std::cos(2.0 * i));
  const Eigen::Matrix3d R = data::rotation_xyz(0.4, -1.1, 2.3);
  const Eigen::Vector3d t(1.5, -2, 0.25);
  const double s = 2.5;
  const Eigen::Matrix3Xd y = (s * R * x).colwise() + t;
  const Similarity sim = umeyama_alignment(x, y);
  CHECK((sim.R - R).cwiseAbs().maxCoeff() < 1e-9);
  CHECK((sim.t - t).cwiseAbs().maxCoeff() < 1e-9);
  CHECK(sim.scale == doctest::Approx(s).epsilon(1e-12));
  CHECK(trajectory_ate(y, x) < 1e-9);
  CHECK(trajectory_ate(x, y) < 1e-9);

  SUBCASE("a reflection is not a rotation") {
    Eigen::Matrix3Xd m = x;
    m.row(0) *= -1;  // mirrored: the best rotation leaves a residual
    const Similarity r = umeyama_alignment(x, m);
    CHECK(r.R.determinant() == doctest::Approx(1).epsilon(1e-12));
    CHECK(trajectory_ate(m, x) > 0.1);
  }
  SUBCASE("coincident predictions: the GT's spread about its mean") {
    const Eigen::Matrix3Xd same = Eigen::Matrix3Xd::Ones(3, 7);
    const double spread = std::sqrt((y.colwise() - y.rowwise().mean()).squaredNorm() / 7);
    CHECK(trajectory_ate(y, same) == doctest::Approx(spread).epsilon(1e-12));
  }
  CHECK_THROWS_WITH_AS(umeyama_alignment(x, y.leftCols(6)),
                       doctest::Contains("7 source points and 6"), tsfm::Error);
}

TEST_CASE("snippet_errors: ATE and RE of 5-frame snippets") {
  const std::vector<Eigen::Matrix4d> P = trajectory(), gt = in_first(P);
  std::vector<Eigen::Matrix4d> motions = motions_of(P);
  SUBCASE("exact relative poses") {
    const PoseMetrics m = snippet_errors(gt, chain_poses(motions));
    CHECK(m.ate < 1e-12);
    CHECK(m.re < 1e-7);  // atan2 near 0 of rounding-level sines
    CHECK(m.snippets == 1);
  }
  SUBCASE("translations 3 times too long: the scale is fitted") {
    for (auto& T : motions) T.topRightCorner<3, 1>() *= 3;
    const PoseMetrics m = snippet_errors(gt, chain_poses(motions));
    CHECK(m.ate < 1e-12);
    CHECK(m.re < 1e-7);
  }
  SUBCASE("a known rotation error") {
    // pred_R = E⁻¹·gt_R for frames 1..4, so gt_R·pred_R⁻¹ = E, an angle of 0.1 rad; frame 0 has
    // none: RE = 4/5 · 0.1.
    const Eigen::Matrix3d E =
        Eigen::AngleAxisd(0.1, Eigen::Vector3d(1, 2, 2) / 3).toRotationMatrix();
    std::vector<Eigen::Matrix4d> pred = gt;
    for (std::size_t i = 1; i < pred.size(); ++i)
      pred[i].topLeftCorner<3, 3>() = E.transpose() * gt[i].topLeftCorner<3, 3>();
    const PoseMetrics m = snippet_errors(gt, pred);
    CHECK(m.re == doctest::Approx(0.08).epsilon(1e-12));
    CHECK(m.ate < 1e-12);
  }
  SUBCASE("ATE is one norm over all frames, divided by the snippet length") {
    // Scale 1 (fitted on frame 1); residuals (0, 1, 0) and (0, 0, 1): ATE = √2 / 4.
    std::vector<Eigen::Matrix4d> g(4, Eigen::Matrix4d::Identity()), p = g;
    g[1](0, 3) = 1, g[2](1, 3) = 1, g[3](2, 3) = 1;
    p[1](0, 3) = 1;
    CHECK(snippet_errors(g, p).ate == doctest::Approx(std::sqrt(2.0) / 4).epsilon(1e-12));
    // No predicted motion at all: scale 0, the GT's norm.
    const std::vector<Eigen::Matrix4d> none(4, Eigen::Matrix4d::Identity());
    CHECK(snippet_errors(g, none).ate == doctest::Approx(std::sqrt(3.0) / 4).epsilon(1e-12));
  }
  CHECK(rotation_angle(Eigen::AngleAxisd(3.0, Eigen::Vector3d::UnitY()).toRotationMatrix()) ==
        doctest::Approx(3.0).epsilon(1e-12));
  CHECK_THROWS_WITH_AS(snippet_errors(gt, std::vector<Eigen::Matrix4d>(4)),
                       "snippet_errors: 5 GT poses and 4 predicted ones; expected the same "
                       "positive number",
                       tsfm::Error);
}

TEST_CASE("evaluate: fresh nets on data/sample") {
  nn::DispResNet<float>& disp = fresh_disp();
  nn::PoseResNet<float>& pose = fresh_pose();
  disp.mode = Mode::Train;
  pose.mode = Mode::Eval;
  const EvalOptions opt = sample_options();
  const EvalResult r = evaluate(disp, &pose, sample_root(), opt);
  CHECK(disp.mode == Mode::Train);
  CHECK(pose.mode == Mode::Eval);

  REQUIRE(r.sequences.size() == 1);
  const SequenceResult& s = r.sequences[0];
  CHECK(s.name == "indoor_dark_slow_00");
  CHECK(s.has_depth);
  CHECK(s.skipped == 0);
  CHECK(s.depth.images == 5);
  CHECK(r.depth.images == 5);
  CHECK(all_finite(r.depth));
  CHECK(all_finite(r.constant));
  CHECK(r.depth.abs_rel > 0);
  REQUIRE(r.has_pose);
  CHECK(s.pose.snippets == 1);  // 5 frames: one 5-frame snippet
  CHECK(r.pose.snippets == 1);
  for (double v : {r.pose.ate, r.pose.re, r.pose.trajectory_ate}) {
    CHECK(std::isfinite(v));
    CHECK(v > 0);
  }

  // The floor, straight from the GT files.
  const data::Sequence seq = data::open_sequence(sample_root() + "/indoor_dark_slow_00", "x");
  DepthAccumulator floor;
  for (Index f = 0; f < seq.size(); ++f) {
    const Tensor<float> gt = io::read_npy<float>(seq.depth_path(f));
    const std::vector<float> c(static_cast<std::size_t>(gt.numel()), 2.0f);
    floor.add(depth_errors(gt.data(), c.data(), gt.numel(), opt.depth_cap));
  }
  check_metrics(r.constant, floor.mean(), 1e-12);
  check_metrics(s.constant, floor.mean(), 1e-12);

  const EvalResult again = evaluate(disp, &pose, sample_root(), opt);
  CHECK(to_json(again).dump() == to_json(r).dump());

  const std::string table = format_table(r, "fresh");
  CHECK(table.find("| indoor_dark_slow_00 | ") != std::string::npos);
  CHECK(table.find("| constant depth: mean | ") != std::string::npos);
  CHECK(table.find("| sequence | ATE | RE | snippets | trajectory ATE |") != std::string::npos);
  const nlohmann::json j = to_json(r);
  CHECK(j["depth"]["images"] == 5);
  CHECK(j["sequences"][0]["pose"]["snippets"] == 1);
  CHECK(j["pose"]["trajectory_ate"].get<double>() == r.pose.trajectory_ate);
}

TEST_CASE("evaluate: frame step, frame cap, sequences without GT, bad options") {
  nn::DispResNet<float>& disp = fresh_disp();
  nn::PoseResNet<float>& pose = fresh_pose();
  disp.mode = Mode::Train;
  EvalOptions opt = sample_options();
  opt.data.split = "split.txt";
  opt.max_frames = 4;
  opt.frame_step = 2;
  opt.batch = 3;
  SUBCASE("depth on frames 0 and 2 of 4; a sequence without Depth_T has pose only") {
    const EvalResult r = evaluate(disp, &pose, two_sequence_root({"gt", "nogt"}), opt);
    REQUIRE(r.sequences.size() == 2);
    CHECK(r.sequences[0].depth.images == 2);
    CHECK_FALSE(r.sequences[1].has_depth);
    CHECK(r.sequences[1].depth.images == 0);
    CHECK(r.depth.images == 2);
    check_metrics(r.depth, r.sequences[0].depth, 1e-12);
    // 4 frames: no 5-frame snippet, but a trajectory of 4 centres, the same in both copies.
    CHECK(r.has_pose);
    CHECK(r.pose.snippets == 0);
    CHECK(r.sequences[1].has_pose);
    CHECK(std::isfinite(r.pose.trajectory_ate));
    CHECK(r.sequences[0].pose.trajectory_ate == r.sequences[1].pose.trajectory_ate);
    CHECK(format_table(r, "x").find("| nogt (no GT depth) |") != std::string::npos);
  }
  SUBCASE("no GT anywhere") {
    CHECK_THROWS_WITH_AS(evaluate(disp, &pose, two_sequence_root({"nogt"}), opt),
                         doctest::Contains("has Depth_T ground truth"), tsfm::Error);
    opt.depth = false;
    const EvalResult r = evaluate(disp, &pose, two_sequence_root({"nogt"}), opt);
    CHECK(r.depth.images == 0);
    CHECK(r.has_pose);
  }
  SUBCASE("bad options") {
    opt.data.height = 100;
    CHECK_THROWS_WITH_AS(evaluate(disp, &pose, sample_root(), opt),
                         "evaluate: height and width must be positive multiples of 32, got 100 x "
                         "128",
                         tsfm::Error);
    opt = sample_options();
    opt.rgb_input = true;
    CHECK_THROWS_WITH_AS(evaluate(disp, nullptr, sample_root(), opt),
                         "evaluate: the DispResNet takes 1-channel images, but RGB input has 3",
                         tsfm::Error);
    opt = sample_options();
    opt.frame_step = 0;
    CHECK_THROWS_WITH_AS(evaluate(disp, nullptr, sample_root(), opt),
                         doctest::Contains("frame_step must be at least 1"), tsfm::Error);
    nn::PoseResNet<float> rgb_pose;  // refused before it runs: no weights needed
    rgb_pose.image_channels = 3;
    CHECK_THROWS_WITH_AS(evaluate(disp, &rgb_pose, sample_root(), sample_options()),
                         "evaluate: the PoseResNet takes 3-channel images, but thermal input has 1",
                         tsfm::Error);
    CHECK(disp.mode == Mode::Train);
  }
}

}  // namespace test_eval
