// Inference on a folder of thermal frames: the trajectory writers (KITTI, TUM), pose chaining, the
// top-down plot, train/infer preprocessing parity on data/sample, the full run with fresh networks
// (the files it writes and their values), and an error naming the file or flag for bad input.
#include <doctest/doctest.h>

#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>
#include <tsfm/data/dataset.hpp>
#include <tsfm/eval/infer.hpp>
#include <tsfm/eval/pose_metrics.hpp>
#include <tsfm/eval/trajectory.hpp>
#include <tsfm/nn/net_files.hpp>
#include <tsfm/nn/weights.hpp>
#include <vector>

#include "test_util.hpp"

// Its own namespace: the tests of a layer compile as one translation unit.
namespace test_infer {

using namespace tsfm;
namespace fs = std::filesystem;

namespace {
using test::fresh_dir;
using test::scratch_dir;

const char* kSeq = "indoor_dark_slow_00";
std::string sample_thermal() { return test::data_path(std::string("sample/") + kSeq + "/Thermal"); }

// A copy of data/sample/<kSeq>/Thermal.
std::string thermal_copy(const std::string& tag) {
  const std::string d = fresh_dir(tag);
  for (const auto& e : fs::directory_iterator(sample_thermal()))
    fs::copy_file(e.path(), fs::path(d) / e.path().filename());
  return d;
}

std::vector<std::vector<double>> number_lines(const std::string& path) {
  std::ifstream in(path);
  REQUIRE(in.is_open());
  std::vector<std::vector<double>> rows;
  for (std::string line; std::getline(in, line);) {
    std::istringstream ls(line);
    std::vector<double> r;
    for (double v; ls >> v;) r.push_back(v);
    if (!r.empty()) rows.push_back(r);
  }
  return rows;
}

Eigen::Matrix4d rigid(const Eigen::Matrix3d& R, const Eigen::Vector3d& t) {
  Eigen::Matrix4d G = Eigen::Matrix4d::Identity();
  G.topLeftCorner<3, 3>() = R;
  G.topRightCorner<3, 1>() = t;
  return G;
}
Eigen::Matrix3d axis_angle(double angle, const Eigen::Vector3d& axis) {
  return Eigen::AngleAxisd(angle, axis.normalized()).toRotationMatrix();
}

// A fresh thermal DispResNet saved to safetensors and opened as tsfm-infer opens it (once: building
// and reading 14 M parameters is most of this file's run time).
nn::DispResNet<float>& fresh_disp_net() {
  static nn::DispResNet<float> net = [] {
    const std::string file = scratch_dir().string() + "/disp.safetensors";
    nn::DispResNet<float> d(1, 7);
    nn::save_state<float>(d, file);
    return nn::open_disp_net<float>(file);
  }();
  return net;
}

// doctest::Contains of a built message.
doctest::Contains has(const std::string& s) { return doctest::Contains(s.c_str()); }

eval::Rgb8 pixel(const io::Image8& img, int x, int y) {
  const std::size_t i = (static_cast<std::size_t>(y) * img.width + x) * 3;
  return {img.data[i], img.data[i + 1], img.data[i + 2]};
}
}  // namespace

TEST_CASE("trajectory: KITTI and TUM files hold the poses, quaternions unit with w >= 0") {
  // A 90° turn about y, then 200° about (1, 1, 1): Eigen's matrix-to-quaternion gives that one
  // from its trace < 0 branch, where the sign is free.
  const Eigen::Vector3d a = Eigen::Vector3d(1, 1, 1).normalized();
  const std::vector<Eigen::Matrix4d> G = {
      Eigen::Matrix4d::Identity(), rigid(axis_angle(M_PI / 2, Eigen::Vector3d::UnitY()), {1, 2, 3}),
      rigid(axis_angle(200 * M_PI / 180, a), {-0.5, 0.25, 7.125})};
  const std::string dir = fresh_dir("writers");

  eval::write_trajectory_kitti(dir + "/kitti.txt", G);
  const auto k = number_lines(dir + "/kitti.txt");
  REQUIRE(k.size() == 3);
  for (std::size_t i = 0; i < 3; ++i) {
    CAPTURE(i);
    REQUIRE(k[i].size() == 12);
    for (int j = 0; j < 12; ++j)
      CHECK(k[i][j] == doctest::Approx(G[i](j / 4, j % 4)).epsilon(1e-12));
  }

  eval::write_trajectory_tum(dir + "/tum.txt", G, {0, 1.5, 3});
  const auto t = number_lines(dir + "/tum.txt");
  REQUIRE(t.size() == 3);
  // [x, y, z, w] of each rotation: axis · sin(θ/2), cos(θ/2), the sign flipped where w < 0.
  const double s45 = std::sin(M_PI / 4), s100 = std::sin(100 * M_PI / 180),
               c100 = std::cos(100 * M_PI / 180);
  const std::vector<std::array<double, 4>> q = {
      {0, 0, 0, 1}, {0, s45, 0, s45}, {-a.x() * s100, -a.y() * s100, -a.z() * s100, -c100}};
  const std::vector<double> stamp = {0, 1.5, 3};
  for (std::size_t i = 0; i < 3; ++i) {
    CAPTURE(i);
    REQUIRE(t[i].size() == 8);
    CHECK(t[i][0] == stamp[i]);
    for (int j = 0; j < 3; ++j) CHECK(t[i][1 + j] == doctest::Approx(G[i](j, 3)).epsilon(1e-12));
    double norm = 0;
    for (int j = 0; j < 4; ++j) {
      CHECK(t[i][4 + j] == doctest::Approx(q[i][j]).epsilon(1e-12));
      norm += t[i][4 + j] * t[i][4 + j];
    }
    CHECK(norm == doctest::Approx(1).epsilon(1e-12));
    CHECK(t[i][7] >= 0);
    // The quaternion gives back the rotation.
    const Eigen::Quaterniond qq(t[i][7], t[i][4], t[i][5], t[i][6]);
    CHECK((qq.toRotationMatrix() - G[i].topLeftCorner<3, 3>()).cwiseAbs().maxCoeff() < 1e-12);
  }
  CHECK(c100 < 0);  // the third case does exercise the sign flip

  CHECK_THROWS_WITH_AS(eval::write_trajectory_tum(dir + "/bad.txt", G, {0, 1}),
                       doctest::Contains("bad.txt: 3 poses but 2 timestamps"), Error);
  std::vector<Eigen::Matrix4d> nan = G;
  nan[1](0, 3) = std::nan("");
  CHECK_THROWS_WITH_AS(eval::write_trajectory_kitti(dir + "/nan.txt", nan),
                       doctest::Contains("nan.txt: pose 1 has a non-finite entry"), Error);
  CHECK_FALSE(fs::exists(dir + "/nan.txt"));
}

TEST_CASE("trajectory: chaining relative motions gives camera-to-world poses") {
  SUBCASE("by hand: forward 1, a quarter turn, forward 1") {
    // Camera 0 -> 1 moves the camera 1 along z: X_1 = X_0 - (0, 0, 1).
    const Eigen::Matrix4d fwd = rigid(Eigen::Matrix3d::Identity(), {0, 0, -1});
    // The camera turns by +90° about its y axis: X_2 = R_y(-90°)·X_1.
    const Eigen::Matrix4d turn = rigid(axis_angle(-M_PI / 2, Eigen::Vector3d::UnitY()), {0, 0, 0});
    const auto G = eval::chain_poses({fwd, turn, fwd});
    REQUIRE(G.size() == 4);
    CHECK(G[0].isApprox(Eigen::Matrix4d::Identity()));
    CHECK((G[1].topRightCorner<3, 1>() - Eigen::Vector3d(0, 0, 1)).norm() < 1e-12);
    // After the turn the camera's z axis is the world's +x (R_y(90°)·e_z), so forward 1 lands at
    // (1, 0, 1).
    CHECK((G[3].topRightCorner<3, 1>() - Eigen::Vector3d(1, 0, 1)).norm() < 1e-12);
    CHECK((G[3].topLeftCorner<3, 3>() - axis_angle(M_PI / 2, Eigen::Vector3d::UnitY()))
              .cwiseAbs()
              .maxCoeff() < 1e-12);
  }
  SUBCASE("relative poses of a known trajectory chain back to it") {
    std::vector<Eigen::Matrix4d> G, rel;
    for (int i = 0; i < 6; ++i)
      G.push_back(rigid(data::rotation_xyz(0.05 * i, -0.3 * i, 0.02 * i * i),
                        {0.1 * i, -0.02 * i * i, 0.5 * i}));
    const Eigen::Matrix4d G0i = data::rigid_inverse(G[0]);
    for (auto& g : G) g = G0i * g;  // the first camera as the world
    for (int i = 0; i + 1 < 6; ++i) rel.push_back(data::relative_pose(G[i], G[i + 1]));
    const auto back = eval::chain_poses(rel);
    REQUIRE(back.size() == G.size());
    for (std::size_t i = 0; i < G.size(); ++i) {
      CAPTURE(i);
      CHECK((back[i] - G[i]).cwiseAbs().maxCoeff() < 1e-12);
    }
  }
}

TEST_CASE("trajectory: the top-down plot keeps the aspect and marks start and end") {
  // (0, 0) -> (0, 10) -> (5, 10) in (x, z).
  const std::vector<Eigen::Matrix4d> G = {rigid(Eigen::Matrix3d::Identity(), {0, 0, 0}),
                                          rigid(Eigen::Matrix3d::Identity(), {0, 0, 10}),
                                          rigid(Eigen::Matrix3d::Identity(), {5, 0, 10})};
  eval::PlotOptions opt;
  opt.width = 200, opt.height = 160, opt.margin = 20;
  const io::Image8 img = eval::plot_trajectory(G, opt);
  REQUIRE(img.width == 200);
  REQUIRE(img.height == 160);
  REQUIRE(img.channels == 3);
  namespace pc = eval::plot_colour;

  // One scale: z spans 10 over 159 - 40 rows, so s = 11.9 and x spans 59.5 columns.
  const eval::PlotFrame f = eval::plot_frame(G, opt);
  CHECK(f.s == doctest::Approx(11.9));
  CHECK(f.px(0) == doctest::Approx(99.5 - 2.5 * 11.9));
  CHECK(f.py(0) == doctest::Approx(79.5 + 5 * 11.9));
  CHECK(f.px(5) - f.px(0) == doctest::Approx(0.5 * (f.py(0) - f.py(10))));
  CHECK(f.step == doctest::Approx(2));  // 199 / 11.9 = 16.7 units across: 2 a cell

  // Start bottom left (green), end top right (red).
  CHECK(pixel(img, 70, 139) == pc::kStart);
  CHECK(pixel(img, 129, 20) == pc::kEnd);
  // The path between them, in its colour, away from the markers.
  for (int k = 1; k < 10; ++k) {
    const double z = 10.0 * k / 10, x = 5.0 * k / 10;
    CAPTURE(k);
    CHECK(pixel(img, int(std::lround(f.px(0))), int(std::lround(f.py(z)))) == pc::kPath);
    if (k >= 2 && k <= 8)
      CHECK(pixel(img, int(std::lround(f.px(x))), int(std::lround(f.py(10)))) == pc::kPath);
  }
  // Off the path: background, grid or axis only; the x = 0 axis runs under the first segment and
  // the z = 0 axis through the start.
  int path = 0, grid = 0, other = 0;
  for (int y = 0; y < img.height; ++y)
    for (int x = 0; x < img.width; ++x) {
      const eval::Rgb8 c = pixel(img, x, y);
      path += c == pc::kPath;
      grid += c == pc::kGrid;
      other += !(c == pc::kPath || c == pc::kGrid || c == pc::kAxis || c == pc::kBackground ||
                 c == pc::kStart || c == pc::kEnd);
    }
  CHECK(path > 150);  // 119 + 59.5 px of path, 3 px wide, less the markers
  CHECK(grid > 0);
  CHECK(other == 0);
  CHECK(pixel(img, 70, 2) == pc::kAxis);     // x = 0, above the path's end
  CHECK(pixel(img, 190, 139) == pc::kAxis);  // z = 0, right of the start
  CHECK(pixel(img, 190, 100) == pc::kBackground);

  // A single pose: a start and end marker on one spot, no failure.
  const io::Image8 one = eval::plot_trajectory({G[1]}, opt);
  CHECK(pixel(one, 99, 79) == pc::kEnd);
  CHECK_THROWS_WITH_AS(eval::plot_trajectory({}, opt), doctest::Contains("no poses"), Error);
}

TEST_CASE("infer: preprocessing equals the dataset's network input (train/infer parity)") {
  struct Case {
    const char* split;
    const char* seq;
    thermal::ThermalRange range;
    int h, w;
  };
  for (const Case& c :
       {Case{"val_indoor.txt", "indoor_dark_slow_00", thermal::ThermalRange::indoor(), 96, 128},
        Case{"val_indoor.txt", "indoor_dark_slow_00", thermal::ThermalRange::indoor(), 64, 160},
        Case{"val_outdoor.txt", "outdoor_night_slow_00", thermal::ThermalRange::outdoor(), 128,
             96}}) {
    CAPTURE(c.split);
    CAPTURE(c.h);
    CAPTURE(c.w);
    data::DatasetOptions o;
    o.split = c.split;
    o.height = c.h, o.width = c.w;
    o.load_depth = o.load_poses = false;
    const data::Dataset ds = data::Dataset::open(test::data_path("sample"), o);
    REQUIRE(ds.sequences()[0].name == c.seq);
    for (Index i : {Index(0), ds.size() - 1}) {
      const data::Batch b = ds.get(i);
      const std::string frame = ds.sequences()[0].thermal_path(b.info[0].frames[0]);
      CAPTURE(frame);
      const Tensor<float> x = eval::thermal_input(io::read_thermal_png(frame), c.h, c.w, c.range);
      REQUIRE(x.shape() == b.thermal[0].shape());
      float worst = 0;
      for (Index k = 0; k < x.numel(); ++k)
        worst = std::max(worst, std::abs(x[k] - b.thermal[0][k]));
      CHECK(worst <= 1e-6f);
    }
    // The intrinsics follow the resize as the dataset's do.
    const data::Batch b = ds.get(0);
    const data::Sequence& s = ds.sequences()[0];
    const Eigen::Matrix3d K =
        eval::scale_intrinsics(s.K_T, s.thermal_width, s.thermal_height, c.w, c.h);
    for (int k = 0; k < 9; ++k) CHECK(K(k / 3, k % 3) == doctest::Approx(b.K_T[k]).epsilon(1e-6));
  }
  // By hand: 128 x 96 to 256 x 192 doubles f and maps c to 2·(c + 0.5) - 0.5.
  Eigen::Matrix3d K;
  K << 120, 0, 65, 0, 110, 46, 0, 0, 1;
  const Eigen::Matrix3d K2 = eval::scale_intrinsics(K, 128, 96, 256, 192);
  CHECK(K2(0, 0) == doctest::Approx(240));
  CHECK(K2(1, 1) == doctest::Approx(220));
  CHECK(K2(0, 2) == doctest::Approx(130.5));
  CHECK(K2(1, 2) == doctest::Approx(92.5));
}

TEST_CASE("infer: a run over data/sample with fresh networks writes depth, pictures, trajectory") {
  const std::string in = thermal_copy("run_in"), out = scratch_dir().string() + "/run_out";
  nn::DispResNet<float>& disp = fresh_disp_net();
  nn::PoseResNet<float> pose(1, 11);  // in train mode: infer_folder runs it in eval mode
  eval::InferOptions opt;
  opt.height = 96, opt.width = 128;
  opt.batch = 2;  // 5 frames: batches of 2, 2, 1, so pose pairs cross batches
  opt.intrinsics = test::data_path(std::string("sample/") + kSeq + "/cam_T.txt");
  opt.plot.width = opt.plot.height = 128;
  Index calls = 0;
  const eval::InferResult r =
      eval::infer_folder(in, out, disp, &pose, opt, [&](Index done, Index total) {
        ++calls;
        CHECK(total == 5);
        CHECK(done == std::min<Index>(5, 2 * calls));
      });
  CHECK(calls == 3);
  CHECK(pose.mode == Mode::Train);  // restored
  pose.mode = Mode::Eval;
  CHECK(r.frames == 5);
  CHECK(r.input_width == 128);
  CHECK(r.input_height == 96);

  // The file set, all present, no temporaries left.
  std::vector<std::string> want = {"cam.txt",        "contact_sheet.png",    "point_cloud.ply",
                                   "trajectory.png", "trajectory_kitti.txt", "trajectory_tum.txt"};
  for (int i = 0; i < 5; ++i)
    for (const char* f : {"depth/%06d.npy", "depth/%06d.png", "disp/%06d.png"}) {
      char s[32];
      std::snprintf(s, sizeof s, f, i);
      want.push_back(s);
    }
  std::vector<std::string> got = r.files, on_disk;
  for (const auto& e : fs::recursive_directory_iterator(out))
    if (e.is_regular_file()) on_disk.push_back(fs::relative(e.path(), out).generic_string());
  std::sort(want.begin(), want.end());
  std::sort(got.begin(), got.end());
  std::sort(on_disk.begin(), on_disk.end());
  CHECK(got == want);
  CHECK(on_disk == want);

  // Depth is 1 / disp of a direct network call on the same input, the 16-bit PNG its rounded
  // millimetres.
  const std::string frame2 = in + "/000002.png";
  const Tensor<float> x2 =
      eval::thermal_input(io::read_thermal_png(frame2), 96, 128, thermal::ThermalRange::indoor());
  Tensor<float> d2;
  {
    NoGradGuard g;
    d2 = disp(Var<float>(x2))[0].value();
  }
  const Tensor<float> depth = io::read_npy<float>(out + "/depth/000002.npy");
  REQUIRE(depth.shape() == Shape{96, 128});
  Tensor<float> want_depth({96, 128});
  for (Index i = 0; i < want_depth.numel(); ++i) want_depth[i] = 1.0f / d2[i];
  TSFM_CHECK_CLOSE(depth, want_depth, 1e-5);
  const io::ThermalImage mm = io::read_thermal_png(out + "/depth/000002.png");
  REQUIRE(mm.width == 128);
  REQUIRE(mm.height == 96);
  Index in_range = 0, mismatched = 0;
  for (Index i = 0; i < depth.numel(); ++i) {
    const double v = std::round(double(depth[i]) * 1000);
    const std::uint16_t want_mm = v > 65535 ? 65535 : std::uint16_t(v);
    in_range += v <= 65535;
    mismatched += mm.data[static_cast<std::size_t>(i)] != want_mm;
  }
  CHECK(in_range > 0);
  CHECK(mismatched == 0);

  // Disparity picture: magma, the pixels at or above the 95th percentile its last colour.
  const io::Image8 dp = io::read_rgb_png(out + "/disp/000002.png");
  REQUIRE(dp.width == 128);
  REQUIRE(dp.height == 96);
  const Index top = std::max_element(d2.data(), d2.data() + d2.numel()) - d2.data();
  const Index bottom = std::min_element(d2.data(), d2.data() + d2.numel()) - d2.data();
  const auto& magma = thermal::color_table(thermal::Colormap::Magma);
  for (int c = 0; c < 3; ++c) {
    CHECK(dp.data[static_cast<std::size_t>(3 * top + c)] == std::uint8_t(magma[255][c] * 255));
    CHECK(dp.data[static_cast<std::size_t>(3 * bottom + c)] == std::uint8_t(magma[0][c] * 255));
  }

  // Contact sheet: 5 frames, two (thermal | disparity) pairs a row.
  const io::Image8 sheet = io::read_rgb_png(out + "/contact_sheet.png");
  CHECK(sheet.width == 2 * (2 * 128 + 4) + 3 * 4);
  CHECK(sheet.height == 3 * 96 + 4 * 4);

  // Trajectory: G_0 = I, G_1 = inv(pose_vec2mat(pose(frame 0, frame 1))).
  const auto kitti = number_lines(out + "/trajectory_kitti.txt");
  REQUIRE(kitti.size() == 5);
  REQUIRE(r.trajectory.size() == 5);
  for (int j = 0; j < 12; ++j) CHECK(kitti[0][j] == (j % 5 == 0 ? 1.0 : 0.0));
  {
    NoGradGuard g;
    const Tensor<float> x0 = eval::thermal_input(io::read_thermal_png(in + "/000000.png"), 96, 128,
                                                 thermal::ThermalRange::indoor());
    const Tensor<float> x1 = eval::thermal_input(io::read_thermal_png(in + "/000001.png"), 96, 128,
                                                 thermal::ThermalRange::indoor());
    const Tensor<float> m = pose_vec2mat(pose(Var<float>(x0), Var<float>(x1))).value();
    const Eigen::Matrix4d G1 = se3_inverse<double>(se3_at(m, 0).cast<double>());
    for (int j = 0; j < 12; ++j)
      CHECK(kitti[1][j] == doctest::Approx(G1(j / 4, j % 4)).epsilon(1e-5));
    CHECK((r.trajectory[1] - G1).cwiseAbs().maxCoeff() < 1e-5);
  }
  const auto tum = number_lines(out + "/trajectory_tum.txt");
  REQUIRE(tum.size() == 5);
  for (int i = 0; i < 5; ++i) {
    CHECK(tum[static_cast<std::size_t>(i)][0] == i);
    for (int j = 0; j < 3; ++j)
      CHECK(tum[static_cast<std::size_t>(i)][1 + j] ==
            doctest::Approx(r.trajectory[static_cast<std::size_t>(i)](j, 3)));
  }
  const io::PngInfo plot = io::png_info(out + "/trajectory.png");
  CHECK(plot.width == 128);
  CHECK(plot.height == 128);

  // cam.txt: K itself (no resize); the point cloud: every pixel of frame 0 back-projected.
  const Eigen::Matrix3d K = data::read_intrinsics(out + "/cam.txt");
  CHECK(K.isApprox(data::read_intrinsics(opt.intrinsics)));
  std::ifstream ply(out + "/point_cloud.ply");
  std::string line, vertices;
  std::getline(ply, line);
  CHECK(line == "ply");
  while (std::getline(ply, line) && line != "end_header")
    if (line.rfind("element vertex ", 0) == 0) vertices = line.substr(15);
  CHECK(vertices == "12288");
  double X, Y, Z;
  int cr, cg, cb;
  ply >> X >> Y >> Z >> cr >> cg >> cb;
  const Tensor<float> depth0 = io::read_npy<float>(out + "/depth/000000.npy");
  const Eigen::Vector3d P = double(depth0[0]) * (K.inverse() * Eigen::Vector3d(0, 0, 1));
  CHECK(X == doctest::Approx(P.x()).epsilon(1e-5));
  CHECK(Y == doctest::Approx(P.y()).epsilon(1e-5));
  CHECK(Z == doctest::Approx(P.z()).epsilon(1e-5));

  {  // --every 3 without a pose net or intrinsics
    const std::string out2 = scratch_dir().string() + "/run_every";
    eval::InferOptions o2 = opt;
    o2.every = 3;
    o2.intrinsics.clear();
    const eval::InferResult r2 = eval::infer_folder(in, out2, disp, nullptr, o2);
    CHECK(r2.frames == 2);
    CHECK(r2.trajectory.empty());
    std::vector<std::string> files = r2.files;
    std::sort(files.begin(), files.end());
    CHECK(files == std::vector<std::string>{"contact_sheet.png", "depth/000000.npy",
                                            "depth/000000.png", "depth/000003.npy",
                                            "depth/000003.png", "disp/000000.png",
                                            "disp/000003.png"});
    // The same frame gives the same depth whatever the batch around it.
    TSFM_CHECK_CLOSE(io::read_npy<float>(out2 + "/depth/000003.npy"),
                     io::read_npy<float>(out + "/depth/000003.npy"), 1e-6);
  }
  {  // The outputs take the input frames' names, whatever their numbering.
    const std::string named = fresh_dir("named_frames"), out3 = scratch_dir().string() + "/named";
    fs::copy_file(in + "/000000.png", named + "/000001.png");
    fs::copy_file(in + "/000003.png", named + "/frame_b.png");
    eval::InferOptions o3 = opt;
    o3.intrinsics.clear();
    const eval::InferResult r3 = eval::infer_folder(named, out3, disp, nullptr, o3);
    std::vector<std::string> files = r3.files;
    std::sort(files.begin(), files.end());
    CHECK(files == std::vector<std::string>{"contact_sheet.png", "depth/000001.npy",
                                            "depth/000001.png", "depth/frame_b.npy",
                                            "depth/frame_b.png", "disp/000001.png",
                                            "disp/frame_b.png"});
    TSFM_CHECK_CLOSE(io::read_npy<float>(out3 + "/depth/frame_b.npy"),
                     io::read_npy<float>(out + "/depth/000003.npy"), 1e-6);
  }
}

TEST_CASE("infer: bad input fails with the file or flag named") {
  nn::DispResNet<float>& disp = fresh_disp_net();
  eval::InferOptions opt;
  opt.height = 96, opt.width = 128;
  const std::string out = scratch_dir().string() + "/bad_out";
  const auto run = [&](const std::string& in, const eval::InferOptions& o) {
    eval::infer_folder(in, out, disp, nullptr, o);
  };

  SUBCASE("empty folder") {
    const std::string in = fresh_dir("empty");
    CHECK_THROWS_WITH_AS(run(in, opt), has(in + ": no .png frames (the folder is empty)"), Error);
    std::ofstream(in + "/notes.txt") << "x";
    CHECK_THROWS_WITH_AS(run(in, opt),
                         doctest::Contains("no .png frames (found 1 other file, e.g. 'notes.txt')"),
                         Error);
  }
  SUBCASE("missing folder") {
    CHECK_THROWS_WITH_AS(run(scratch_dir().string() + "/nope", opt),
                         doctest::Contains("nope: not a folder"), Error);
  }
  SUBCASE("an 8-bit PNG among the frames") {
    const std::string in = thermal_copy("eight");
    io::write_png(in + "/000005.png",
                  io::Image8{128, 96, 1, std::vector<std::uint8_t>(128 * 96, 100)});
    CHECK_THROWS_WITH_AS(run(in, opt), has(in + "/000005.png: frame is 8-bit, expected 16-bit"),
                         Error);
    // First in name order, it is refused as 8-bit thermal unless allowed.
    fs::rename(in + "/000005.png", in + "/0.png");
    CHECK_THROWS_WITH_AS(run(in, opt), has(in + "/0.png: thermal PNG is 8-bit, expected 16-bit"),
                         Error);
  }
  SUBCASE("two frames of one name") {
    const std::string in = thermal_copy("twins");
    fs::copy_file(in + "/000001.png", in + "/000001.PNG");
    CHECK_THROWS_WITH_AS(run(in, opt),
                         has(in + ": two frames are named '000001' (the outputs take the frames' "
                                  "names)"),
                         Error);
  }
  SUBCASE("a file named .png that is not one") {
    const std::string in = thermal_copy("fake");
    std::ofstream(in + "/000003.png", std::ios::trunc) << "not an image";
    CHECK_THROWS_WITH_AS(run(in, opt), has(in + "/000003.png: not a PNG file"), Error);
  }
  SUBCASE("frames of different sizes") {
    const std::string in = thermal_copy("sizes");
    io::write_png(in + "/000005.png",
                  io::Image16{64, 48, 1, std::vector<std::uint16_t>(64 * 48, 7000)});
    CHECK_THROWS_WITH_AS(run(in, opt), has(in + "/000005.png: frame is 64 x 48, expected 128 x 96"),
                         Error);
  }
  SUBCASE("network size not a multiple of 32") {
    eval::InferOptions o = opt;
    o.width = 100;
    CHECK_THROWS_WITH_AS(run(sample_thermal(), o),
                         doctest::Contains("network width (InferOptions.width) must be a positive "
                                           "multiple of 32, got 100 (try 96 or 128)"),
                         Error);
    o = opt;
    o.height = 0;
    CHECK_THROWS_WITH_AS(run(sample_thermal(), o), doctest::Contains("(InferOptions.height)"),
                         Error);
  }
  SUBCASE("bad intrinsics") {
    const std::string dir = fresh_dir("intr");
    eval::InferOptions o = opt;
    o.intrinsics = dir + "/short.txt";
    std::ofstream(o.intrinsics) << "100 0 64\n0 100 48\n0 0\n";
    CHECK_THROWS_WITH_AS(
        run(sample_thermal(), o),
        doctest::Contains("short.txt: expected 9 numbers (a 3 x 3 intrinsics matrix), found 8"),
        Error);
    o.intrinsics = dir + "/big.txt";
    std::ofstream(o.intrinsics) << "240 0 320\n0 240 256\n0 0 1\n";
    CHECK_THROWS_WITH_AS(
        run(sample_thermal(), o),
        doctest::Contains("big.txt: principal point (320, 256) lies outside the 128 x 96"), Error);
    o.intrinsics = dir + "/missing.txt";
    CHECK_THROWS_WITH_AS(run(sample_thermal(), o), doctest::Contains("missing.txt: cannot open"),
                         Error);
  }
  SUBCASE("an RGB depth network") {
    nn::DispResNet<float> rgb;  // only its input channel count matters: it is checked before use
    rgb.encoder.in_channels = 3;
    CHECK_THROWS_WITH_AS(eval::infer_folder(sample_thermal(), out, rgb, nullptr, opt),
                         doctest::Contains("takes one-channel thermal input"), Error);
  }
  SUBCASE("options") {
    eval::InferOptions o = opt;
    o.every = 0;
    CHECK_THROWS_WITH_AS(run(sample_thermal(), o),
                         doctest::Contains("InferOptions.every must be at least 1, got 0"), Error);
    o = opt;
    o.range = {30, 20};
    CHECK_THROWS_WITH_AS(run(sample_thermal(), o),
                         doctest::Contains("(InferOptions.range) must have min < max"), Error);
  }
  CHECK_FALSE(fs::exists(out));  // every failure comes before anything is written
}

TEST_CASE("infer: a stream of raw frames gives the folder run's depth, frame by frame") {
  nn::DispResNet<float>& disp = fresh_disp_net();
  eval::InferOptions opt;
  opt.height = 96, opt.width = 128;
  const std::string in = thermal_copy("stream_in"), out = scratch_dir().string() + "/stream_ref";
  eval::InferOptions ref_opt = opt;
  eval::infer_folder(in, out, disp, nullptr, ref_opt);
  // Frames 0, 1 and 2 as a camera sends them: 16-bit little-endian, back to back.
  std::string raw;
  for (const char* f : {"000000", "000001", "000002"}) {
    const io::ThermalImage t = io::read_thermal_png(in + "/" + f + ".png");
    for (std::uint16_t v : t.data) {
      raw += static_cast<char>(v & 0xff);
      raw += static_cast<char>(v >> 8);
    }
  }
  eval::StreamOptions so;
  so.width = 128, so.height = 96;
  std::istringstream frames(raw);
  std::ostringstream depth;
  const eval::StreamResult r = eval::infer_stream(frames, "stdin", &depth, disp, opt, so);
  CHECK(r.frames == 3);
  const std::string bytes = depth.str();
  REQUIRE(bytes.size() == 3 * 128 * 96 * sizeof(float));
  for (int f = 0; f < 3; ++f) {
    CAPTURE(f);
    Tensor<float> d({96, 128});
    std::memcpy(d.data(), bytes.data() + std::size_t(f) * 128 * 96 * 4, 128 * 96 * 4);
    // The input is at the network size: the depth is the folder run's, unresized.
    TSFM_CHECK_CLOSE(d, io::read_npy<float>(out + "/depth/00000" + std::to_string(f) + ".npy"),
                     1e-6);
  }
  SUBCASE("to a folder") {
    so.out_dir = scratch_dir().string() + "/stream_dir";
    std::istringstream again(raw);
    CHECK(eval::infer_stream(again, "stdin", nullptr, disp, opt, so).frames == 3);
    TSFM_CHECK_CLOSE(io::read_npy<float>(so.out_dir + "/000002.npy"),
                     io::read_npy<float>(out + "/depth/000002.npy"), 1e-6);
  }
  SUBCASE("a stream that ends inside a frame") {
    std::istringstream cut(raw.substr(0, raw.size() - 100));
    std::ostringstream sink;
    CHECK_THROWS_WITH_AS(eval::infer_stream(cut, "stdin", &sink, disp, opt, so),
                         has("stdin: the stream ended 24476 bytes into frame 2 (a 128 x 96 16-bit "
                             "frame is 24576 bytes)"),
                         Error);
  }
  SUBCASE("8-bit frames only when allowed") {
    so.bits = 8;
    std::istringstream f8(std::string(128 * 96, '\x40'));
    std::ostringstream sink;
    CHECK_THROWS_WITH_AS(eval::infer_stream(f8, "stdin", &sink, disp, opt, so),
                         has("stream: 8-bit frames have no radiometry"), Error);
    opt.allow_8bit = true;
    std::istringstream f8b(std::string(2 * 128 * 96, '\x40'));
    CHECK(eval::infer_stream(f8b, "stdin", &sink, disp, opt, so).frames == 2);
    CHECK(sink.str().size() == 2 * 128 * 96 * sizeof(float));
  }
}

}  // namespace test_infer
