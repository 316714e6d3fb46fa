// The synthetic RGB-thermal world, written in the prepared ViViD layout (layout.hpp) with exact
// ground truth: Depth_T (thermal camera, metres, 0 = sky) and poses_T.txt (camera-to-world, 3 x 4
// rows). A sequence is a scene (room, corridor or street; scene.hpp), a lighting (well-lit,
// varying or dark indoors; day or night outdoors), a motion (slow or aggressive) and a seed; the
// rig is a thermal camera and an RGB camera with its own intrinsics, offset by 5-10 cm and about
// a degree (Tr_T2RGB). The demo dataset follows the paper's splits: train on well-lit and day
// sequences, validate and test on dark and night ones. Everything is deterministic by seed; frames
// render in parallel (OpenMP over frames, each frame's noise seeded by its index).
#pragma once
#include <Eigen/Core>
#include <algorithm>
#include <chrono>
#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <functional>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "../core/error.hpp"
#include "../core/parallel.hpp"
#include "../core/rng.hpp"
#include "../data/calib.hpp"
#include "../data/layout.hpp"
#include "../data/pose.hpp"
#include "../io/detail/file.hpp"
#include "../io/image.hpp"
#include "../io/npy.hpp"
#include "../thermal/colormap.hpp"
#include "../thermal/representation.hpp"
#include "raycast.hpp"
#include "scene.hpp"
#include "sensor.hpp"
#include "texture.hpp"

namespace tsfm::synth {

enum class Motion { Slow, Aggressive };

inline const char* motion_name(Motion m) { return m == Motion::Slow ? "slow" : "aggressive"; }
inline const char* scene_name(SceneKind k) {
  return k == SceneKind::Room ? "room" : k == SceneKind::Corridor ? "corridor" : "street";
}

struct SequenceSpec {
  std::string name;
  SceneKind scene = SceneKind::Room;
  Lighting lighting = Lighting::WellLit;
  Motion motion = Motion::Slow;
  int frames = 200;
  std::uint64_t seed = 1;
  bool train = true;  // in the train split, or in val/test
  // A held-out well-lit (indoor) or day (outdoor) sequence: in test_indoor_welllit.txt or
  // test_outdoor_day.txt only, not in train, val or test (train is false). It is what an RGB
  // network is measured on where it can see, beside the dark test split where it cannot.
  bool lit_test = false;
  double thermal_detail = 0;  // °C of fine surface heterogeneity (Scene::thermal_detail)
  double speed_scale = 1;     // multiplies the camera's speed along its path (speed())

  bool outdoor() const { return scene == SceneKind::Street; }
};

// The two cameras. T_T2RGB maps thermal camera coordinates to RGB camera coordinates.
struct Rig {
  Camera thermal, rgb;
  Eigen::Matrix4d T_T2RGB = Eigen::Matrix4d::Identity();
};

// Intrinsics scale with the image width (about 56° and 61° horizontal fields of view).
inline Rig make_rig(int width, int height, std::uint64_t seed) {
  Rng rng(seed ^ 0x51C0FFEEull);
  Rig r;
  const double W = width, H = height;
  r.thermal.width = r.rgb.width = width;
  r.thermal.height = r.rgb.height = height;
  r.thermal.K << 0.94 * W, 0, (W - 1) / 2 + 0.012 * W, 0, 0.94 * W, (H - 1) / 2 - 0.01 * H, 0, 0, 1;
  r.rgb.K << 0.85 * W, 0, (W - 1) / 2 - 0.015 * W, 0, 0.853 * W, (H - 1) / 2 + 0.012 * H, 0, 0, 1;
  r.T_T2RGB.topLeftCorner<3, 3>() = data::rotation_xyz(
      rng.uniform(0.005, 0.015), rng.uniform(-0.02, -0.01), rng.uniform(0.002, 0.01));
  r.T_T2RGB.topRightCorner<3, 1>() =
      Vec3(rng.uniform(0.06, 0.08), rng.uniform(-0.02, -0.01), rng.uniform(-0.01, 0.01));
  return r;
}

// Metres per frame along the path (the rotations' own oscillations do not scale with it).
inline double speed(const SequenceSpec& s) {
  if (s.outdoor()) return s.speed_scale * (s.motion == Motion::Slow ? 0.25 : 0.5);
  return s.speed_scale * (s.motion == Motion::Slow ? 0.025 : 0.06);
}

inline Scene make_scene(const SequenceSpec& s) {
  const double len = speed(s) * s.frames + 2;
  const bool lit = s.lighting != Lighting::Dark;
  Scene sc = s.scene == SceneKind::Corridor ? make_corridor(s.seed, len, lit)
             : s.scene == SceneKind::Street
                 ? make_street(s.seed, len, s.lighting == Lighting::Night)
                 : make_room(s.seed, lit);
  sc.thermal_detail = s.thermal_detail;
  return sc;
}

// Camera-to-world thermal poses: along the scene's path at the sequence's speed, looking ahead,
// with gentle (slow) or strong, fast (aggressive) rotations and bobbing. R =
// Ry(yaw)·Rx(pitch)·Rz(roll) in the y-down world; pitch > 0 looks up.
inline std::vector<Eigen::Matrix4d> make_trajectory(const Scene& sc, const SequenceSpec& s) {
  Rng rng(s.seed ^ 0x7A3C5E11ull);
  double ph[10];
  for (double& p : ph) p = rng.uniform(0, 6.283185307179586);
  const double v = speed(s), tau = 6.283185307179586;
  const bool aggr = s.motion == Motion::Aggressive;
  const Path& P = sc.path;
  const double dir = rng.uniform() < 0.5 ? 1 : -1;
  const double perim = tau * std::sqrt((P.rx * P.rx + P.rz * P.rz) / 2);
  std::vector<Eigen::Matrix4d> poses;
  for (int i = 0; i < s.frames; ++i) {
    Vec3 p;
    double yaw, pitch = 0, roll = 0;
    if (P.kind == Path::Kind::Loop) {
      const double a = ph[0] + dir * tau * v * i / perim;
      p = P.center + Vec3(P.rx * std::cos(a), -P.height, P.rz * std::sin(a));
      yaw = std::atan2(-dir * P.rx * std::sin(a), dir * P.rz * std::cos(a)) +
            0.35 * std::sin(tau * i / 300.0 + ph[1]);
    } else {
      p = Vec3(P.x + P.lateral * std::sin(tau * i / 180.0 + ph[0]), -P.height, P.z0 + v * i);
      yaw = 0.06 * std::sin(tau * i / 220.0 + ph[1]);
    }
    pitch = 0.03 * std::sin(tau * i / 150.0 + ph[2]);
    roll = 0.01 * std::sin(tau * i / 130.0 + ph[3]);
    if (aggr) {
      yaw += 0.28 * std::sin(tau * i / 40.0 + ph[4]) + 0.10 * std::sin(tau * i / 17.0 + ph[5]);
      pitch += 0.10 * std::sin(tau * i / 27.0 + ph[6]) + 0.04 * std::sin(tau * i / 11.0 + ph[7]);
      roll += 0.07 * std::sin(tau * i / 33.0 + ph[8]);
      p.y() += (s.outdoor() ? 0.08 : 0.04) * std::sin(tau * i / 13.0 + ph[9]);
    }
    Eigen::Matrix4d T = Eigen::Matrix4d::Identity();
    T.topLeftCorner<3, 3>() =
        (Eigen::AngleAxisd(yaw, Vec3::UnitY()) * Eigen::AngleAxisd(pitch, Vec3::UnitX()) *
         Eigen::AngleAxisd(roll, Vec3::UnitZ()))
            .toRotationMatrix();
    T.topRightCorner<3, 1>() = p;
    poses.push_back(T);
  }
  return poses;
}

// The RGB camera's camera-to-world pose for a thermal one: P_RGB = P_T · inv(T_T2RGB).
inline Eigen::Matrix4d rgb_pose(const Eigen::Matrix4d& c2w_thermal, const Rig& rig) {
  return c2w_thermal * data::rigid_inverse(rig.T_T2RGB);
}

struct SynthOptions {
  int width = 320, height = 256, frames = 200;
  std::uint64_t seed = 1;
  int indoor_train = 2, indoor_test = 1, outdoor_train = 2, outdoor_test = 1;
  // Held-out well-lit indoor and day outdoor test sequences (SequenceSpec::lit_test). They come
  // after the others and take their own seeds, so adding them changes no other sequence.
  int indoor_lit_test = 0, outdoor_lit_test = 0;
  ThermalSensor sensor;
  // °C of fine thermal surface heterogeneity (0: the smooth fields only); see Scene.
  double thermal_detail = 0;
  // Multiplies every sequence's speed along its path: more parallax per frame, same rotations.
  double speed_scale = 1;
  // Which indoor scenes and which motions the sequences cycle through (Mixed: all of them, as
  // below). Corridors with slow motion travel straight ahead, so the motion between frames is
  // mostly forward translation; rooms turn as they go, and aggressive motion adds fast shaking.
  enum class SceneMix { Mixed, Rooms, Corridors };
  enum class MotionMix { Mixed, Slow, Aggressive };
  SceneMix indoor_scenes = SceneMix::Mixed;
  MotionMix motion = MotionMix::Mixed;
  // PNG compression. By default the PNGs are stored uncompressed: with sensor noise and rich
  // texture zlib saves ~12 % on RGB and ~45 % on thermal, and costs more than the rendering of a
  // frame's thermal image. compact compresses both at full effort (smaller, slower).
  bool compact = false;
  io::PngOptions png() const { return compact ? io::PngOptions{8, -1} : io::PngOptions{0, 0}; }
};

inline const char* scene_mix_name(SynthOptions::SceneMix m) {
  using SM = SynthOptions::SceneMix;
  return m == SM::Mixed ? "mixed" : m == SM::Rooms ? "rooms" : "corridors";
}
inline const char* motion_mix_name(SynthOptions::MotionMix m) {
  using MM = SynthOptions::MotionMix;
  return m == MM::Mixed ? "mixed" : m == MM::Slow ? "slow" : "aggressive";
}

inline std::uint64_t spec_seed(std::uint64_t seed, int group, int index) {
  Rng r(seed * 0x100000001B3ull + static_cast<std::uint64_t>(group * 1000 + index));
  return r.next_u64();
}

// The split file stem of the held-out lit test sequences (SequenceSpec::lit_test).
inline const char* lit_split_stem(bool outdoor) {
  return outdoor ? "test_outdoor_day" : "test_indoor_welllit";
}

// A distributed layout's refusal of held-out lit test sequences, which it has no place for
// (`layout` names the tsfm-synth layout, `why` says so).
inline void check_no_lit_tests(const SynthOptions& o, const char* layout, const char* why) {
  check(o.indoor_lit_test == 0 && o.outdoor_lit_test == 0, "tsfm-synth --layout ", layout, ": ",
        why, "; --indoor-lit-test and --outdoor-lit-test must be 0, got ", o.indoor_lit_test,
        " and ", o.outdoor_lit_test);
}

// The demo sequences: indoor train cycles well-lit/varying rooms and corridors, slow and
// aggressive; indoor test is dark; outdoor train is day, outdoor test night; the held-out lit
// tests are well-lit rooms and corridors, and streets by day.
inline std::vector<SequenceSpec> demo_sequences(const SynthOptions& o) {
  struct Kind {
    SceneKind scene;
    Lighting light;
    Motion motion;
  };
  const std::vector<Kind> kinds[6] = {
      {{SceneKind::Room, Lighting::WellLit, Motion::Slow},
       {SceneKind::Corridor, Lighting::Varying, Motion::Aggressive},
       {SceneKind::Room, Lighting::Varying, Motion::Slow},
       {SceneKind::Corridor, Lighting::WellLit, Motion::Aggressive}},
      {{SceneKind::Room, Lighting::Dark, Motion::Slow},
       {SceneKind::Corridor, Lighting::Dark, Motion::Aggressive}},
      {{SceneKind::Street, Lighting::Day, Motion::Slow},
       {SceneKind::Street, Lighting::Day, Motion::Aggressive}},
      {{SceneKind::Street, Lighting::Night, Motion::Slow},
       {SceneKind::Street, Lighting::Night, Motion::Aggressive}},
      {{SceneKind::Room, Lighting::WellLit, Motion::Slow},
       {SceneKind::Corridor, Lighting::WellLit, Motion::Aggressive}},
      {{SceneKind::Street, Lighting::Day, Motion::Slow},
       {SceneKind::Street, Lighting::Day, Motion::Aggressive}}};
  const int counts[6] = {o.indoor_train, o.indoor_test,     o.outdoor_train,
                         o.outdoor_test, o.indoor_lit_test, o.outdoor_lit_test};
  std::vector<SequenceSpec> out;
  for (int g = 0; g < 6; ++g)
    for (int i = 0; i < counts[g]; ++i) {
      Kind k = kinds[g][static_cast<std::size_t>(i) % kinds[g].size()];
      using SM = SynthOptions::SceneMix;
      using MM = SynthOptions::MotionMix;
      const bool indoor = g < 2 || g == 4;
      if (indoor && o.indoor_scenes != SM::Mixed)
        k.scene = o.indoor_scenes == SM::Rooms ? SceneKind::Room : SceneKind::Corridor;
      if (o.motion != MM::Mixed)
        k.motion = o.motion == MM::Slow ? Motion::Slow : Motion::Aggressive;
      SequenceSpec s;
      s.scene = k.scene;
      s.lighting = k.light;
      s.motion = k.motion;
      s.frames = o.frames;
      s.seed = spec_seed(o.seed, g, i);
      s.train = g == 0 || g == 2;
      s.lit_test = g >= 4;
      s.thermal_detail = o.thermal_detail;
      s.speed_scale = o.speed_scale;
      char idx[16];
      std::snprintf(idx, sizeof idx, "%02d", i);
      s.name = std::string(indoor ? "indoor_" : "outdoor_") + lighting_name(k.light) + "_" +
               motion_name(k.motion) + (s.lit_test ? "_test" : "_") + idx;
      out.push_back(s);
    }
  return out;
}

inline std::string frame_stem(int i) {
  char b[16];
  std::snprintf(b, sizeof b, "%06d", i);
  return b;
}

inline std::uint64_t frame_seed(const SequenceSpec& s, int frame, int stream) {
  Rng r(s.seed ^ (0xD1B54A32D192ED03ull * static_cast<std::uint64_t>(frame * 2 + stream + 1)));
  return r.next_u64();
}

// One rendered frame: thermal raw counts and its depth (metres, 0 = sky), and the RGB image.
struct RenderedFrame {
  io::Image16 thermal;       // (H, W) raw counts
  io::Image8 rgb;            // (H, W, 3)
  std::vector<float> depth;  // (H, W) in the thermal camera
};

// A thermal frame as the camera stores it: 16-bit, or 8-bit for the agc8 camera.
inline void write_thermal_png(const std::string& path, const io::Image16& th,
                              const thermal::Camera& camera, const io::PngOptions& png) {
  if (camera.bits() == 16) return io::write_png(path, th, png);
  io::Image8 t8{th.width, th.height, 1, std::vector<std::uint8_t>(th.data.begin(), th.data.end())};
  io::write_png(path, t8, png);
}

// Frame f of sequence s (scene sc, camera-to-world poses of its thermal camera).
inline RenderedFrame render_frame(const Scene& sc, const std::vector<Eigen::Matrix4d>& poses,
                                  const SequenceSpec& s, const Rig& rig,
                                  const ThermalSensor& sensor, int f) {
  const int W = rig.thermal.width, H = rig.thermal.height;
  RenderedFrame fr;
  fr.thermal = {W, H, 1, std::vector<std::uint16_t>(static_cast<std::size_t>(W) * H)};
  fr.rgb = {
      rig.rgb.width, rig.rgb.height, 3,
      std::vector<std::uint8_t>(static_cast<std::size_t>(rig.rgb.width) * rig.rgb.height * 3)};
  fr.depth.resize(static_cast<std::size_t>(W) * H);
  const Eigen::Matrix4d& P = poses[static_cast<std::size_t>(f)];
  render_thermal(sc, P, rig.thermal, sensor, frame_seed(s, f, 0), fr.thermal.data.data(),
                 fr.depth.data());
  render_rgb(sc, rgb_pose(P, rig), rig.rgb, light_state(sc, s.lighting, f), frame_seed(s, f, 1),
             fr.rgb.data.data());
  return fr;
}

// Renders one sequence into dir (created) in the ViViD layout.
inline void write_sequence(const std::string& dir, const SequenceSpec& s, const Rig& rig,
                           const ThermalSensor& sensor, const io::PngOptions& png = {0, 0}) {
  namespace fs = std::filesystem;
  for (const char* sub : {data::layout::kThermal, data::layout::kRGB, data::layout::kDepth})
    fs::create_directories(fs::path(dir) / sub);
  const Scene sc = make_scene(s);
  const std::vector<Eigen::Matrix4d> poses = make_trajectory(sc, s);
  data::write_matrix(dir + "/" + data::layout::kCamT, rig.thermal.K);
  data::write_matrix(dir + "/" + data::layout::kCamRGB, rig.rgb.K);
  data::write_matrix(dir + "/" + data::layout::kT2RGB, rig.T_T2RGB);
  std::vector<data::Mat34> rows;
  for (const auto& P : poses) rows.push_back(P.topRows<3>());
  data::write_poses(dir + "/" + data::layout::kPoses, rows);

  parallel_for_items(s.frames, 1, [&](Index fi) {
    const int f = static_cast<int>(fi);
    const RenderedFrame fr = render_frame(sc, poses, s, rig, sensor, f);
    const std::string stem = frame_stem(f);
    write_thermal_png(dir + "/" + data::layout::kThermal + "/" + stem + ".png", fr.thermal,
                      sensor.camera, png);
    io::write_png(dir + "/" + data::layout::kRGB + "/" + stem + ".png", fr.rgb, png);
    io::write_npy(dir + "/" + data::layout::kDepth + "/" + stem + ".npy", fr.depth.data(),
                  {static_cast<std::int64_t>(fr.thermal.height),
                   static_cast<std::int64_t>(fr.thermal.width)});
  });
}

inline nlohmann::json describe(const SynthOptions& o, const std::vector<SequenceSpec>& specs,
                               const Rig& rig) {
  nlohmann::json j;
  j["generator"] = "tsfm-synth";
  j["seed"] = o.seed;
  j["width"] = o.width;
  j["height"] = o.height;
  j["frames"] = o.frames;
  j["netd_c"] = o.sensor.netd;
  j["blur_sigma_px"] = o.sensor.blur_sigma;
  j["thermal_detail_c"] = o.thermal_detail;
  j["speed_scale"] = o.speed_scale;
  j["indoor_scenes"] = scene_mix_name(o.indoor_scenes);
  j["motion"] = motion_mix_name(o.motion);
  j["compact"] = o.compact;
  j["planck"] = {{"R", o.sensor.camera.planck.R},
                 {"B", o.sensor.camera.planck.B},
                 {"F", o.sensor.camera.planck.F},
                 {"O", o.sensor.camera.planck.O}};
  if (o.sensor.camera.kind != thermal::Camera::Kind::Planck)
    j["camera"] = thermal::camera_spec(o.sensor.camera);
  j["baseline_m"] = rig.T_T2RGB.topRightCorner<3, 1>().norm();
  for (const auto& s : specs)
    j["sequences"].push_back({{"name", s.name},
                              {"scene", scene_name(s.scene)},
                              {"lighting", lighting_name(s.lighting)},
                              {"motion", motion_name(s.motion)},
                              {"seed", s.seed},
                              {"split", s.train      ? "train"
                                        : s.lit_test ? lit_split_stem(s.outdoor())
                                                     : "val/test"}});
  return j;
}

// The size every layout's writer needs (`who` names the writer in the message).
inline void check_dataset_size(const SynthOptions& o, const char* who) {
  check(o.width >= 16 && o.height >= 16 && o.frames >= 3, who,
        ": need at least 16 x 16 pixels and 3 frames, got ", o.width, " x ", o.height, " and ",
        o.frames);
}

// Writes the whole dataset under root: sequences, split files (train_*, val_* and test_*, the
// last two alike, each written when it has sequences; test_indoor_welllit.txt and
// test_outdoor_day.txt for the held-out lit sequences) and synth.json (how it was made).
// `progress`, if set, is called after each sequence with its wall time in seconds.
inline std::vector<SequenceSpec> write_dataset(
    const std::string& root, const SynthOptions& o,
    const std::function<void(const SequenceSpec&, double)>& progress = {}) {
  check_dataset_size(o, "write_dataset");
  std::filesystem::create_directories(root);
  const std::vector<SequenceSpec> specs = demo_sequences(o);
  const Rig rig = make_rig(o.width, o.height, o.seed);
  for (const SequenceSpec& s : specs) {
    const auto t0 = std::chrono::steady_clock::now();
    write_sequence(root + "/" + s.name, s, rig, o.sensor, o.png());
    if (progress)
      progress(s, std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
  }
  for (const bool outdoor : {false, true}) {
    std::string train, test, lit;
    for (const SequenceSpec& s : specs)
      if (s.outdoor() == outdoor) (s.train ? train : s.lit_test ? lit : test) += s.name + "\n";
    const std::string where = outdoor ? "outdoor" : "indoor";
    if (!train.empty()) io::detail::write_file_atomic(root + "/train_" + where + ".txt", train);
    if (!lit.empty())
      io::detail::write_file_atomic(root + "/" + lit_split_stem(outdoor) + ".txt", lit);
    if (!test.empty()) {
      io::detail::write_file_atomic(root + "/val_" + where + ".txt", test);
      io::detail::write_file_atomic(root + "/test_" + where + ".txt", test);
    }
  }
  io::detail::write_file_atomic(root + "/synth.json", describe(o, specs, rig).dump(2) + "\n");
  return specs;
}

// A contact sheet: one row per sequence (its middle frame), columns RGB | thermal (N_CC with the
// scene's τ) | thermal-camera disparity (magma, scaled to its 95th percentile).
inline io::Image8 contact_sheet(const std::vector<SequenceSpec>& specs, const Rig& rig,
                                const ThermalSensor& sensor) {
  const int W = rig.thermal.width, H = rig.thermal.height, gap = 4;
  const int SW = 3 * W + 4 * gap, SH = static_cast<int>(specs.size()) * (H + gap) + gap;
  io::Image8 sheet{SW, SH, 3, std::vector<std::uint8_t>(static_cast<std::size_t>(SW) * SH * 3, 40)};
  const auto put = [&](int row, int col, int x, int y, const double* c) {
    const std::size_t i =
        (static_cast<std::size_t>(gap + row * (H + gap) + y) * SW + gap + col * (W + gap) + x) * 3;
    for (int k = 0; k < 3; ++k)
      sheet.data[i + k] = static_cast<std::uint8_t>(std::lround(255 * std::clamp(c[k], 0.0, 1.0)));
  };
  for (std::size_t r = 0; r < specs.size(); ++r) {
    const SequenceSpec& s = specs[r];
    const Scene sc = make_scene(s);
    const int f = s.frames / 2;
    const Eigen::Matrix4d P = make_trajectory(sc, s)[static_cast<std::size_t>(f)];
    std::vector<std::uint16_t> raw(static_cast<std::size_t>(W) * H);
    std::vector<float> depth(raw.size()), rawf(raw.size()), cc(3 * raw.size());
    std::vector<std::uint8_t> rgb(static_cast<std::size_t>(rig.rgb.width) * rig.rgb.height * 3);
    render_thermal(sc, P, rig.thermal, sensor, frame_seed(s, f, 0), raw.data(), depth.data());
    render_rgb(sc, rgb_pose(P, rig), rig.rgb, light_state(sc, s.lighting, f), frame_seed(s, f, 1),
               rgb.data());
    for (std::size_t i = 0; i < raw.size(); ++i) rawf[i] = raw[i];
    const Index n = static_cast<Index>(raw.size());
    thermal::thermal_representation(
        rawf.data(), n, thermal::Representation::ClipColour,
        s.outdoor() ? thermal::ThermalRange::outdoor() : thermal::ThermalRange::indoor(),
        sensor.camera, cc.data());
    std::vector<float> disp(raw.size());
    for (std::size_t i = 0; i < raw.size(); ++i) disp[i] = depth[i] > 0 ? 1.0f / depth[i] : 0.0f;
    std::vector<float> sorted = disp;
    std::nth_element(sorted.begin(),
                     sorted.begin() + static_cast<std::ptrdiff_t>(sorted.size() * 95 / 100),
                     sorted.end());
    const float vmax = std::max(sorted[sorted.size() * 95 / 100], 1e-6f);
    const thermal::ColorTable& magma = thermal::color_table(thermal::Colormap::Magma);
    for (int y = 0; y < H; ++y)
      for (int x = 0; x < W; ++x) {
        const std::size_t i = static_cast<std::size_t>(y) * W + x;
        const double c0[3] = {rgb[3 * i] / 255.0, rgb[3 * i + 1] / 255.0, rgb[3 * i + 2] / 255.0};
        const double c1[3] = {cc[i], cc[raw.size() + i], cc[2 * raw.size() + i]};
        const int k = thermal::colormap_index(disp[i] / vmax);
        const double c2[3] = {magma[static_cast<std::size_t>(k)][0],
                              magma[static_cast<std::size_t>(k)][1],
                              magma[static_cast<std::size_t>(k)][2]};
        put(static_cast<int>(r), 0, x, y, c0);
        put(static_cast<int>(r), 1, x, y, c1);
        put(static_cast<int>(r), 2, x, y, c2);
      }
  }
  return sheet;
}

}  // namespace tsfm::synth
