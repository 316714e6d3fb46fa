// tsfm-prepare's library: OpenCV's resize (against files OpenCV wrote), ViViD as distributed and
// MS2 into the prepared layout (on the synthetic world written in their layouts), each step
// checked against the published scripts' rules, and bad input named.
#include <doctest/doctest.h>

#include <Eigen/LU>
#include <filesystem>
#include <fstream>
#include <string>
#include <tsfm/data/cv_resize.hpp>
#include <tsfm/data/layout.hpp>
#include <tsfm/data/ms2.hpp>
#include <tsfm/data/vivid.hpp>
#include <tsfm/data/yaml_intrinsics.hpp>
#include <tsfm/synth/ms2_layout.hpp>
#include <tsfm/synth/vivid_layout.hpp>
#include <vector>

#include "test_util.hpp"

// Its own namespace: the tests of a layer compile as one translation unit.
namespace test_prepare {

using namespace tsfm;
namespace fs = std::filesystem;

namespace {
const std::string kResize = std::string(TSFM_FIXTURE_DIR) + "/cv_resize/";

std::string error_of(const std::function<void()>& f) {
  try {
    f();
  } catch (const Error& e) { return e.what(); }
  return "";
}

synth::SynthOptions small_world() {
  synth::SynthOptions o;
  o.width = 32;
  o.height = 32;
  o.frames = 12;
  o.indoor_train = 1;
  o.indoor_test = 1;
  o.outdoor_train = 1;
  o.outdoor_test = 2;
  return o;
}

std::string read(const std::string& p) { return test::slurp(p); }
}  // namespace

TEST_CASE("cv resize: OpenCV's INTER_LINEAR bit for bit, 16-bit and 8-bit, shrinking") {
  for (const char* src : {"64x48", "128x96", "50x37", "41x29"}) {
    CAPTURE(src);
    const io::ThermalImage t = io::read_thermal_png(kResize + src + "_u16.png");
    const io::ThermalImage want = io::read_thermal_png(kResize + src + "_u16_to_32x24.png");
    const io::Image16 got = data::resize_linear(io::Image16{t.width, t.height, 1, t.data}, 32, 24);
    CHECK(got.data == want.data);
    const io::Image8 c = io::read_rgb_png(kResize + src + "_u8.png");
    const io::Image8 want8 = io::read_rgb_png(kResize + src + "_u8_to_32x24.png");
    CHECK(data::resize_linear(c, 32, 24).data == want8.data);
    // The plain double version of the same mapping stays within a count.
    const io::Image8 naive = data::resize_naive(c, 32, 24);
    int worst = 0;
    for (std::size_t i = 0; i < naive.data.size(); ++i)
      worst = std::max(worst, std::abs(int(naive.data[i]) - int(want8.data[i])));
    CHECK(worst <= 1);
  }
  CHECK_THROWS_WITH(data::resize_linear(io::Image8{4, 4, 3, std::vector<std::uint8_t>(5)}, 2, 2),
                    doctest::Contains("resize: the image is 4 x 4 x 3 but holds 5 values"));
}

TEST_CASE("vivid: the calibration file, read as the published pykitti-style parser reads it") {
  const std::string good =
      "%YAML:1.0\ncalib_time: 09-Jan-2019 13:20:00\n"
      "K_Thermal: 400 0 320 0 401 256 0 0 1\nK_RGB: 600 0 640 0 601 512 0 0 1\n"
      "R: 1 0 0 0 1 0 0 0 1\nT: 0.1 -0.02 0.003\n";
  const data::vivid::Calib c = data::vivid::parse_calib(good, "calib.yaml");
  CHECK(c.K_T(1, 1) == 401);
  CHECK(c.K_RGB(0, 2) == 640);
  CHECK(c.T_T2RGB(0, 3) == 0.1);
  CHECK(c.T_T2RGB(2, 3) == 0.003);
  CHECK(c.T_T2RGB(3, 3) == 1);
  const auto bad = [&](const std::string& text) {
    return error_of([&] { (void)data::vivid::parse_calib(text, "calib.yaml"); });
  };
  CHECK(bad("K_RGB: 600 0 640 0 601 512 0 0 1\nR: 1 0 0 0 1 0 0 0 1\nT: 0 0 0\n")
            .find("calib.yaml: no 'K_Thermal: ...' line of 9 numbers") == 0);
  CHECK(bad(good + "garbage line\n").find("calib.yaml: line 7: expected 'key: numbers'") == 0);
  CHECK(bad(good + "T: 1 2 3\n").find("calib.yaml: line 7: the key 'T' is given twice") == 0);
  CHECK(bad("K_Thermal: 1 2\n").find("'K_Thermal' has 2 numbers, expected 9") != std::string::npos);
  std::string skew = good;
  skew.replace(skew.find("R: 1 0 0"), 8, "R: 2 0 0");
  CHECK(bad(skew).find("is not a rotation") != std::string::npos);
}

TEST_CASE("vivid: frame selection keeps a frame when the summed speed passes 0.15") {
  // cum: 0.125, 0.25 > 0.15 (keep 1, reset), 0.0625, 0.125, 0.375 (keep 4), -0.25 (|.|: keep 5)
  CHECK(data::vivid::select_frames({0.125, 0.125, 0.0625, 0.0625, 0.25, -0.25}) ==
        std::vector<int>{1, 4, 5});
  CHECK(data::vivid::select_frames({0.15}).empty());  // "> 0.15", not ">="
  CHECK(data::vivid::select_frames({0.15, 0.001}) == std::vector<int>{1});
  CHECK(data::vivid::select_frames({}).empty());
  CHECK(data::vivid::frame_id(0) == "000001");
}

TEST_CASE("vivid: ViViD as distributed prepares as the published script does") {
  const synth::SynthOptions o = small_world();
  const std::string raw = test::fresh_dir("vivid_raw"), out = test::fresh_dir("vivid_out");
  const auto specs = synth::write_dataset_vivid(raw, o);
  REQUIRE(specs.size() == 5);
  const data::vivid::PrepareResult r = data::vivid::prepare(raw, out, {32, 32, true, true});
  CHECK(r.scenes.size() == 5);
  CHECK(r.absent.size() == 9);
  const data::vivid::Calib calib =
      data::vivid::parse_calib(read(raw + "/" + data::vivid::kCalibFile), "calib");
  for (const data::vivid::PreparedScene& s : r.scenes) {
    CAPTURE(s.name);
    const std::string src = raw + "/" + s.name, dst = out + "/" + s.name;
    std::vector<double> speeds;
    for (const auto& l : data::parse_number_lines(read(src + "/avg_velocity_thermal.txt"), "v"))
      speeds.push_back(l.values[0]);
    const std::vector<int> kept = data::vivid::select_frames(speeds);
    CHECK(s.frames == o.frames);
    CHECK(s.kept == int(kept.size()));
    if (s.name.rfind("indoor", 0) == 0) CHECK(s.kept < s.frames);  // the rule drops frames here
    REQUIRE(s.written);
    const data::Sequence q = data::open_sequence(dst, s.name);
    REQUIRE(q.size() == int(kept.size()));
    for (std::size_t k = 0; k < kept.size(); ++k)
      CHECK(q.frames[k] == data::vivid::frame_id(kept[k]));
    CHECK(q.thermal_width == 32);
    CHECK(q.rgb_height == 32);
    // Intrinsics: rows scaled by the zoom from the 64 x 64 raw frames; the extrinsic as written.
    Eigen::Matrix3d K = calib.K_T;
    K.row(0) *= 0.5;
    K.row(1) *= 0.5;
    CHECK((q.K_T - K).cwiseAbs().maxCoeff() < 1e-12);
    CHECK((q.T_T2RGB - calib.T_T2RGB).cwiseAbs().maxCoeff() < 1e-12);
    // Pixels: the raw frame resized; depth: the raw file's bytes; poses: the kept rows.
    const std::string id = q.frames[1];
    const io::ThermalImage rt = io::read_thermal_png(src + "/Thermal/data/" + id + ".png");
    CHECK(io::read_thermal_png(q.thermal_path(1)).data ==
          data::resize_linear(io::Image16{rt.width, rt.height, 1, rt.data}, 32, 32).data);
    CHECK(read(q.depth_path(1)) == read(src + "/Warped_Depth/data_THERMAL/" + id + ".npy"));
    const std::vector<data::Mat34> raw_poses = data::read_poses(src + "/poses_thermal.txt");
    REQUIRE(q.has_poses());
    CHECK((q.poses[1] - raw_poses[static_cast<std::size_t>(kept[1])]).cwiseAbs().maxCoeff() <
          1e-12);
  }
  CHECK(read(out + "/train_indoor.txt") == "indoor_robust_global\n");
  CHECK(read(out + "/val_indoor.txt") == "indoor_robust_dark\n");
  CHECK(read(out + "/test_outdoor.txt") == "outdoor_robust_night1\noutdoor_robust_night2\n");
  CHECK(read(out + "/train_outdoor.txt") == "outdoor_robust_day1\n");
}

TEST_CASE("vivid: bad input is named: missing folders and files, mismatched counts, bad YAML") {
  synth::SynthOptions o = small_world();
  o.indoor_test = o.outdoor_train = o.outdoor_test = 0;
  const std::string raw = test::fresh_dir("vivid_bad_raw"), out = test::fresh_dir("vivid_bad_out");
  synth::write_dataset_vivid(raw, o);
  const auto prep = [&] { return error_of([&] { data::vivid::prepare(raw, out, {32, 32}); }); };
  const std::string scene = raw + "/indoor_robust_global";
  CHECK(error_of([&] { data::vivid::prepare(raw + "/nothing", out); }).find("missing folder") !=
        std::string::npos);

  SUBCASE("a frame missing") {
    fs::remove(scene + "/Thermal/data/000003.png");
    CHECK(prep() == scene + "/Thermal/data: holds 11 frames, but " + scene +
                        "/avg_velocity_thermal.txt holds 12 speeds (one a frame)");
  }
  SUBCASE("a pose missing") {
    std::string p = read(scene + "/poses_RGB.txt");
    p.erase(p.rfind('\n', p.size() - 2) + 1);
    std::ofstream(scene + "/poses_RGB.txt") << p;
    CHECK(prep().find(scene + "/poses_RGB.txt: holds 11 poses, but ") == 0);
  }
  SUBCASE("a malformed calibration") {
    std::ofstream(raw + "/calibration/calib_ther_to_rgb.yaml") << "K_Thermal: [1, 2]\n";
    CHECK(prep().find("calib_ther_to_rgb.yaml: no 'K_Thermal: ...'") != std::string::npos);
  }
  SUBCASE("no calibration") {
    fs::remove(raw + "/calibration/calib_ther_to_rgb.yaml");
    CHECK(prep().find("calib_ther_to_rgb.yaml: missing calibration file") != std::string::npos);
  }
  SUBCASE("no scene") {
    fs::remove_all(scene);
    CHECK(prep().find("none of ViViD's 14 scene folders is here") != std::string::npos);
  }
  SUBCASE("a thermal frame of another size") {
    io::write_png(scene + "/Thermal/data/000004.png",
                  io::Image16{8, 8, 1, std::vector<std::uint16_t>(64, 3000)});
    CHECK(prep().find("Thermal/data/000004.png: frame is 8 x 8, frame 000002 is 64 x 64") !=
          std::string::npos);
  }
}

TEST_CASE("ms2: calib.npy's cameras, and thermal -> RGB built through the NIR camera") {
  const io::PickledDict d =
      io::read_npy_dict(std::string(TSFM_FIXTURE_DIR) + "/pickle/calib_p3.npy");
  const data::ms2::Calib c = data::ms2::calib_from_dict(d, "calib.npy");
  CHECK(c.K_thr(0, 0) == 410.25);
  CHECK(c.K_rgb(1, 2) == 255.75);
  const auto rt = [&](const char* R, const char* T) {
    Eigen::Matrix4d M = Eigen::Matrix4d::Identity();
    for (int i = 0; i < 9; ++i) M(i / 3, i % 3) = d.at(R).values[static_cast<std::size_t>(i)];
    for (int i = 0; i < 3; ++i) M(i, 3) = d.at(T).values[static_cast<std::size_t>(i)] / 1000;
    return M;
  };
  const Eigen::Matrix4d want =
      rt("R_nir2rgb", "T_nir2rgb") * rt("R_nir2thr", "T_nir2thr").inverse();
  CHECK((c.T_T2RGB - want).cwiseAbs().maxCoeff() < 1e-14);

  io::PickledDict missing = d;
  missing.erase("R_nir2thr");
  CHECK(error_of([&] {
          data::ms2::calib_from_dict(missing, "calib.npy");
        }).find("calib.npy: no key 'R_nir2thr'") == 0);
  io::PickledDict shaped = d;
  shaped["K_thrL"].shape = {9};
  CHECK(error_of([&] {
          data::ms2::calib_from_dict(shaped, "calib.npy");
        }).find("calib.npy: 'K_thrL' has shape (9), expected (3, 3)") == 0);
}

TEST_CASE("ms2: MS2 as distributed prepares into the layout, with depth, poses and splits") {
  const synth::SynthOptions o = small_world();
  const std::string raw = test::fresh_dir("ms2_raw"), out = test::fresh_dir("ms2_out");
  const auto specs = synth::write_dataset_ms2(raw, o);
  const synth::Rig rig = synth::make_rig(o.width, o.height, o.seed);
  const auto done = data::ms2::prepare(raw, out);
  REQUIRE(done.size() == specs.size());
  for (const auto& p : done) {
    CAPTURE(p.name);
    CHECK(p.frames == o.frames);
    CHECK(p.depth_frames == o.frames);
    const data::Sequence q = data::open_sequence(out + "/" + p.name, p.name);
    CHECK((q.K_T - rig.thermal.K).cwiseAbs().maxCoeff() < 1e-9);
    CHECK((q.K_RGB - rig.rgb.K).cwiseAbs().maxCoeff() < 1e-9);
    CHECK((q.T_T2RGB - rig.T_T2RGB).cwiseAbs().maxCoeff() < 1e-12);
    CHECK(read(q.thermal_path(2)) ==
          read(raw + "/sync_data/" + p.name + "/thr/img_left/" + q.frames[2] + ".png"));
    const Tensor<float> dm = io::read_npy<float>(q.depth_path(2));
    const io::ThermalImage dp = io::read_thermal_png(raw + "/proj_depth/" + p.name +
                                                     "/thr/depth_filtered/" + q.frames[2] + ".png");
    for (Index i = 0; i < dm.numel(); i += 37)
      CHECK(dm[i] == float(dp.data[std::size_t(i)] / 256.0));
    REQUIRE(q.has_poses());
    CHECK((q.poses[0] - Eigen::Matrix<double, 3, 4>::Identity()).cwiseAbs().maxCoeff() < 1e-12);
  }
  const std::string night = read(out + "/test_night_outdoor.txt");
  const std::string day = read(out + "/test_day_outdoor.txt");
  CHECK(night.find("_outdoor_night_slow_00\n") != std::string::npos);
  CHECK(night.find("_indoor_dark_slow_00\n") != std::string::npos);
  CHECK(day == "_outdoor_day_aggressive_01\n");
  CHECK(read(out + "/test_outdoor.txt") == day + night);
  CHECK(!fs::exists(out + "/test_rainy_outdoor.txt"));
  CHECK(read(out + "/train_outdoor.txt") == read(raw + "/train_list.txt"));
}

TEST_CASE("ms2: bad input is named") {
  synth::SynthOptions o = small_world();
  o.indoor_train = 1;
  o.indoor_test = o.outdoor_train = o.outdoor_test = 0;
  o.frames = 4;
  const std::string raw = test::fresh_dir("ms2_bad_raw"), out = test::fresh_dir("ms2_bad_out");
  synth::write_dataset_ms2(raw, o);
  const std::string seq = "_indoor_welllit_slow_00";
  const auto prep = [&] { return error_of([&] { data::ms2::prepare(raw, out); }); };
  REQUIRE(fs::is_directory(raw + "/sync_data/" + seq));
  SUBCASE("an RGB frame missing") {
    fs::remove(raw + "/sync_data/" + seq + "/rgb/img_left/000002.png");
    CHECK(prep() == raw + "/sync_data/" + seq +
                        "/rgb/img_left/000002.png: missing (the thermal "
                        "frame " +
                        raw + "/sync_data/" + seq + "/thr/img_left/000002.png has no RGB twin)");
  }
  SUBCASE("a listed sequence missing") {
    std::ofstream(raw + "/train_list.txt", std::ios::app) << "_2021-08-06-10-59-33\n";
    CHECK(prep() == raw +
                        "/sync_data/_2021-08-06-10-59-33: missing sequence folder (listed in a "
                        "list file)");
  }
  SUBCASE("a pose missing") {
    fs::remove(raw + "/odom/" + seq + "/thr/000001.txt");
    CHECK(prep().find("/thr/000001.txt: missing (") != std::string::npos);
  }
  SUBCASE("an 8-bit depth PNG") {
    io::write_png(raw + "/proj_depth/" + seq + "/thr/depth_filtered/000003.png",
                  io::Image8{32, 32, 1, std::vector<std::uint8_t>(1024, 7)});
    CHECK(prep().find("000003.png: depth PNG must be 16-bit one-channel (metres x 256), found "
                      "8-bit") != std::string::npos);
  }
  SUBCASE("a pickle that is not a calibration") {
    io::write_npy_dict(raw + "/sync_data/" + seq + "/calib.npy",
                       {{"K_thrL", {{3, 3}, {1, 0, 0, 0, 1, 0, 0, 0, 1}}}});
    CHECK(prep().find("calib.npy: no key 'K_rgbL'") != std::string::npos);
  }
  SUBCASE("no lists") {
    fs::remove(raw + "/train_list.txt");
    CHECK(prep().find(": no list file (train_list.txt") != std::string::npos);
  }
}

TEST_CASE("intrinsics from OpenCV's and ROS's YAML files, and cam.txt") {
  const std::string opencv =
      "%YAML:1.0\n---\nimage_width: 640\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n"
      "   dt: d\n   data: [ 4.1025e+02, 0., 3.195e+02, 0., 4.1e+02,\n       2.555e+02, 0., 0., 1. "
      "]\n"
      "distortion_coefficients: !!opencv-matrix\n   rows: 1\n   cols: 5\n   dt: d\n"
      "   data: [ -0.1, 0.01, 0., 0., 0. ]\n";
  const Eigen::Matrix3d K = data::parse_yaml_intrinsics(opencv, "cam.yaml");
  CHECK(K(0, 0) == 410.25);
  CHECK(K(1, 1) == 410);
  CHECK(K(0, 2) == 319.5);
  CHECK(K(1, 2) == 255.5);
  CHECK(K(2, 2) == 1);
  const std::string ros =
      "image_width: 640\ncamera_name: boson\ncamera_matrix:\n  rows: 3\n  cols: 3\n"
      "  data: [410.25, 0, 319.5, 0, 410.25, 255.5, 0, 0, 1]\ndistortion_model: plumb_bob\n";
  CHECK(data::parse_yaml_intrinsics(ros, "ros.yaml")(1, 2) == 255.5);
  // A single 3 x 3 matrix under another name is taken.
  CHECK(
      data::parse_yaml_intrinsics("Kthr: !!opencv-matrix\n rows: 3\n cols: 3\n data: [1, 0, 2, 0, "
                                  "1, 3, 0, 0, 1]\n",
                                  "one.yaml")(0, 2) == 2);
  const auto bad = [](const std::string& text) {
    return error_of([&] { (void)data::parse_yaml_intrinsics(text, "cam.yaml"); });
  };
  CHECK(bad("image_width: 640\n").find("cam.yaml: no camera matrix") == 0);
  CHECK(bad("camera_matrix: !!opencv-matrix\n rows: 3\n cols: 3\n data: [1, 0, 2]\n")
            .find("'camera_matrix' is 3 x 3 but its data has 3 values") != std::string::npos);
  CHECK(bad("camera_matrix:\n rows: 3\n cols: 3\n data: [1, 0, 2, 0, 1, 3, 0, 0, x]\n")
            .find("line 4: 'x' in the data of 'camera_matrix' is not a finite number") !=
        std::string::npos);
  CHECK(bad("camera_matrix:\n rows: 3\n cols: 3\n data: [1, 0, 2, 0, 1, 3, 0, 0, 1\n")
            .find("has no closing ']'") != std::string::npos);
  CHECK(bad("camera_matrix:\n rows: 3\n cols: 3\n data: [1, 0, 2, 0, 1, 3, 0, 0, 2]\n")
            .find("cam.yaml ('camera_matrix'): intrinsics must end with the row 0 0 1") == 0);
  CHECK(bad("a: !!opencv-matrix\n rows: 3\n cols: 3\n data: [1,0,2,0,1,3,0,0,1]\n"
            "b: !!opencv-matrix\n rows: 3\n cols: 3\n data: [1,0,2,0,1,3,0,0,1]\n")
            .find("found 'a', 'b'") != std::string::npos);
  // read_any_intrinsics tells the two kinds apart.
  const std::string dir = test::fresh_dir("yaml_intrinsics");
  std::ofstream(dir + "/cam.yaml") << ros;
  std::ofstream(dir + "/cam.txt") << "410.25 0 319.5\n0 410.25 255.5\n0 0 1\n";
  CHECK(data::read_any_intrinsics(dir + "/cam.yaml") ==
        data::read_any_intrinsics(dir + "/cam.txt"));
}

}  // namespace test_prepare
