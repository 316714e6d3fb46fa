// The synthetic world: a dataset it writes reads back through the loader with its ground truth;
// rendering is deterministic; the thermal and visible images have the intended statistics; and
// the ground truth is geometrically consistent through the engine's own warps:
//  (a) warping frame t+k to t with GT depth and GT pose gives a photometric error far below what a
//      perturbed pose gives, in thermal and in RGB;
//  (b) thermal depth carried into the RGB camera with the GT extrinsic (forward_depth_warp) agrees
//      with depth rendered directly in the RGB camera.
#include <doctest/doctest.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <string>
#include <tsfm/core/parallel.hpp>
#include <tsfm/data/dataset.hpp>
#include <tsfm/data/loader.hpp>
#include <tsfm/data/pose.hpp>
#include <tsfm/geometry/forward_warp.hpp>
#include <tsfm/geometry/inverse_warp.hpp>
#include <tsfm/synth/ms2_layout.hpp>
#include <tsfm/synth/vivid_layout.hpp>
#include <tsfm/synth/world.hpp>
#include <vector>

// Its own namespace: the tests of a layer compile as one translation unit.
namespace test_synth {

using namespace tsfm;
namespace fs = std::filesystem;

namespace {
struct World {
  std::string root;
  synth::SynthOptions opt;
  std::vector<synth::SequenceSpec> specs;
  synth::Rig rig;
};

// One small dataset (one sequence per split group, 128 x 160, 8 frames), written once.
const World& world() {
  static const World w = [] {
    World x;
    x.root =
        (fs::temp_directory_path() / ("tsfm_test_synth_" + std::to_string(::getpid()))).string();
    fs::remove_all(x.root);
    x.opt.width = 160;
    x.opt.height = 128;
    x.opt.frames = 8;
    x.opt.seed = 11;
    x.opt.indoor_train = x.opt.indoor_test = x.opt.outdoor_train = x.opt.outdoor_test = 1;
    x.specs = synth::write_dataset(x.root, x.opt);
    std::atexit([] {
      fs::remove_all(fs::temp_directory_path() / ("tsfm_test_synth_" + std::to_string(::getpid())));
    });
    x.rig = synth::make_rig(x.opt.width, x.opt.height, x.opt.seed);
    return x;
  }();
  return w;
}

const synth::SequenceSpec& spec_named(const std::string& name) {
  for (const auto& s : world().specs)
    if (s.name == name) return s;
  throw Error("no spec " + name);
}

data::DatasetOptions options_for(const std::string& split) {
  data::DatasetOptions o;
  o.split = split;
  o.height = world().opt.height;
  o.width = world().opt.width;
  o.range = thermal::ThermalRange::of(scene_of_split(split));
  return o;
}

Eigen::Matrix4d mat4(const Tensor<float>& t, Index n) {
  Eigen::Matrix4d m;
  for (int i = 0; i < 16; ++i) m(i / 4, i % 4) = t[n * 16 + i];
  return m;
}

// Mean over channels and over pixels where mask > 0 of |a - b|.
double masked_l1(const Tensor<float>& a, const Tensor<float>& b, const Tensor<float>& mask) {
  const Index C = a.c(), hw = a.h() * a.w();
  double s = 0, n = 0;
  for (Index i = 0; i < hw; ++i) {
    if (mask[i] <= 0) continue;
    for (Index c = 0; c < C; ++c) s += std::abs(a[c * hw + i] - b[c * hw + i]);
    n += double(C);
  }
  return n > 0 ? s / n : 0;
}
}  // namespace

TEST_CASE("synth: a written dataset reads back through the loader with its ground truth") {
  const World& w = world();
  for (const char* f : {"train_indoor.txt", "val_indoor.txt", "test_indoor.txt",
                        "train_outdoor.txt", "val_outdoor.txt", "synth.json"})
    CHECK(fs::exists(w.root + "/" + f));
  for (const std::string split :
       {"train_indoor.txt", "val_indoor.txt", "train_outdoor.txt", "val_outdoor.txt"}) {
    CAPTURE(split);
    const data::Dataset ds = data::Dataset::open(w.root, options_for(split));
    REQUIRE(ds.sequences().size() == 1);
    const data::Sequence& seq = ds.sequences()[0];
    const synth::SequenceSpec& spec = spec_named(seq.name);
    CHECK(seq.size() == w.opt.frames);
    CHECK(ds.size() == w.opt.frames - 2);
    CHECK((seq.K_T - w.rig.thermal.K).cwiseAbs().maxCoeff() < 1e-9);
    CHECK((seq.K_RGB - w.rig.rgb.K).cwiseAbs().maxCoeff() < 1e-9);
    CHECK((seq.T_T2RGB - w.rig.T_T2RGB).cwiseAbs().maxCoeff() < 1e-12);
    const synth::Scene sc = synth::make_scene(spec);
    const auto poses = synth::make_trajectory(sc, spec);
    data::LoaderOptions lo;
    lo.batch_size = 2;
    lo.shuffle = false;
    data::BatchLoader loader(ds, lo);
    const data::Batch b = loader.next();
    REQUIRE(b.has_depth());
    REQUIRE(b.has_poses());
    for (Index n = 0; n < b.size(); ++n)
      for (int v = 0; v < b.views(); ++v) {
        const int f = int(b.info[std::size_t(n)].frames[std::size_t(v)]);
        const auto& P = poses[std::size_t(f)];
        for (int i = 0; i < 12; ++i)
          CHECK(b.pose[std::size_t(v)][n * 12 + i] ==
                doctest::Approx(P(i / 4, i % 4)).epsilon(1e-6));
        std::vector<float> depth(std::size_t(w.opt.width) * w.opt.height);
        synth::render_depth(sc, P, w.rig.thermal, depth.data());
        const Index hw = Index(depth.size());
        Index same = 0;
        for (Index i = 0; i < hw; ++i)
          same += b.depth[std::size_t(v)][n * hw + i] == depth[std::size_t(i)];
        CHECK(same == hw);
      }
    // The stored frames are exactly what the renderer makes for them.
    const int f = 3;
    std::vector<std::uint16_t> raw(std::size_t(w.opt.width) * w.opt.height);
    synth::render_thermal(sc, poses[f], w.rig.thermal, w.opt.sensor, synth::frame_seed(spec, f, 0),
                          raw.data());
    CHECK(io::read_thermal_png(seq.thermal_path(f)).data == raw);
    std::vector<std::uint8_t> rgb(raw.size() * 3);
    synth::render_rgb(sc, synth::rgb_pose(poses[f], w.rig), w.rig.rgb,
                      synth::light_state(sc, spec.lighting, f), synth::frame_seed(spec, f, 1),
                      rgb.data());
    CHECK(io::read_rgb_png(seq.rgb_path(f)).data == rgb);
  }
}

TEST_CASE("synth: deterministic by seed, whatever the thread count") {
  synth::SequenceSpec s;
  s.scene = synth::SceneKind::Street;
  s.lighting = synth::Lighting::Day;
  s.frames = 4;
  s.seed = 5;
  const synth::Rig rig = synth::make_rig(96, 64, 2);
  const synth::Scene sc = synth::make_scene(s);
  const auto P = synth::make_trajectory(sc, s)[2];
  const auto render = [&](int threads, std::uint64_t seed) {
    const int prev = max_threads();
    set_threads(threads);
    std::vector<std::uint16_t> t(96 * 64);
    std::vector<std::uint8_t> c(96 * 64 * 3);
    synth::render_thermal(sc, P, rig.thermal, {}, seed, t.data());
    synth::render_rgb(sc, synth::rgb_pose(P, rig), rig.rgb, synth::light_state(sc, s.lighting, 2),
                      seed, c.data());
    set_threads(prev);
    return std::make_pair(t, c);
  };
  const auto a = render(1, 9), b = render(2, 9), c = render(2, 10);
  CHECK(a.first == b.first);
  CHECK(a.second == b.second);
  CHECK(a.first != c.first);
  CHECK(a.second != c.second);
  synth::SequenceSpec s2 = s;
  s2.seed = 6;
  CHECK(synth::make_scene(s2).boxes.size() != sc.boxes.size());
  const auto specs1 = synth::demo_sequences(world().opt),
             specs2 = synth::demo_sequences(world().opt);
  CHECK(specs1[0].seed == specs2[0].seed);
  CHECK(specs1[0].seed != specs1[1].seed);
}

TEST_CASE(
    "synth: thermal is smooth and low-contrast around ambient, with hot objects; NETD as set") {
  const World& w = world();
  for (const auto& spec : w.specs) {
    CAPTURE(spec.name);
    const synth::Scene sc = synth::make_scene(spec);
    const auto poses = synth::make_trajectory(sc, spec);
    synth::ThermalSensor clean = w.opt.sensor;
    clean.netd = 0;
    clean.blur_sigma = 0;
    const int W = w.opt.width, H = w.opt.height;
    std::vector<std::uint16_t> raw(std::size_t(W) * H), noisy2(raw.size()), noisy1(raw.size());
    std::vector<float> depth(raw.size());
    std::vector<double> near_ambient;
    for (int f = 0; f < spec.frames; f += 2) {
      synth::render_thermal(sc, poses[std::size_t(f)], w.rig.thermal, clean, 0, raw.data(),
                            depth.data());
      for (std::size_t i = 0; i < raw.size(); ++i)
        if (depth[i] > 0)
          near_ambient.push_back(std::abs(clean.camera.celsius(raw[i]) - sc.ambient_c));
    }
    // Hot objects: a look around from the first pose, level and upwards.
    double hottest = -100;
    for (int k = 0; k < 16; ++k) {
      Eigen::Matrix4d P = poses[0];
      P.topLeftCorner<3, 3>() = (Eigen::AngleAxisd(0.785 * k, Eigen::Vector3d::UnitY()) *
                                 Eigen::AngleAxisd(k % 2 ? 0.6 : -0.2, Eigen::Vector3d::UnitX()))
                                    .toRotationMatrix();
      synth::render_thermal(sc, P, w.rig.thermal, clean, 0, raw.data(), depth.data());
      for (std::size_t i = 0; i < raw.size(); ++i)
        if (depth[i] > 0) hottest = std::max(hottest, clean.camera.celsius(raw[i]));
    }
    std::sort(near_ambient.begin(), near_ambient.end());
    CHECK(near_ambient[near_ambient.size() / 2] < 5.0);       // median within 5 °C of ambient
    CHECK(near_ambient[near_ambient.size() * 8 / 10] < 7.0);  // most of the scene too
    CHECK(hottest >= 35.0);                                   // hot objects
    CHECK(hottest <= 46.5);
    // Sensor noise: two noise draws of one frame differ by sqrt(2)·NETD per pixel.
    synth::render_thermal(sc, poses[1], w.rig.thermal, w.opt.sensor, 1, noisy1.data(),
                          depth.data());
    synth::render_thermal(sc, poses[1], w.rig.thermal, w.opt.sensor, 2, noisy2.data());
    double s2 = 0;
    int n = 0;
    for (std::size_t i = 0; i < raw.size(); ++i) {
      if (depth[i] <= 0) continue;
      const double c = w.opt.sensor.camera.celsius(noisy1[i]);
      const double d = (double(noisy1[i]) - noisy2[i]) / w.opt.sensor.camera.counts_per_kelvin(c);
      s2 += d * d;
      ++n;
    }
    CHECK(std::sqrt(s2 / n) / std::sqrt(2.0) == doctest::Approx(0.05).epsilon(0.2));
  }
}

TEST_CASE("synth: RGB is richly textured where thermal is smooth; dark and night RGB near-black") {
  const World& w = world();
  for (const auto& spec : w.specs) {
    CAPTURE(spec.name);
    const data::Sequence seq = data::open_sequence(w.root + "/" + spec.name, spec.name);
    const io::Image8 c = io::read_rgb_png(seq.rgb_path(4));
    const io::ThermalImage t = io::read_thermal_png(seq.thermal_path(4));
    const thermal::ThermalRange range =
        spec.outdoor() ? thermal::ThermalRange::outdoor() : thermal::ThermalRange::indoor();
    const double lo = w.opt.sensor.camera.raw(range.min_c),
                 hi = w.opt.sensor.camera.raw(range.max_c);
    double mean = 0, grad_rgb = 0, grad_t = 0;
    const int W = c.width, H = c.height;
    const auto lum = [&](int y, int x) {
      const std::size_t i = (std::size_t(y) * W + x) * 3;
      return (0.299 * c.data[i] + 0.587 * c.data[i + 1] + 0.114 * c.data[i + 2]) / 255.0;
    };
    const auto nc = [&](int y, int x) {
      return (std::clamp<double>(t.data[std::size_t(y) * W + x], lo, hi) - lo) / (hi - lo);
    };
    for (int y = 0; y < H; ++y)
      for (int x = 0; x + 1 < W; ++x) {
        mean += lum(y, x);
        grad_rgb += std::abs(lum(y, x + 1) - lum(y, x));
        grad_t += std::abs(nc(y, x + 1) - nc(y, x));
      }
    mean /= double(W - 1) * H;
    grad_rgb /= double(W - 1) * H;
    grad_t /= double(W - 1) * H;
    MESSAGE(spec.name << ": RGB mean " << mean << ", mean |dx| RGB " << grad_rgb << " thermal N_NC "
                      << grad_t);
    if (spec.lighting == synth::Lighting::Dark || spec.lighting == synth::Lighting::Night) {
      CHECK(mean < (spec.lighting == synth::Lighting::Dark ? 0.06 : 0.2));
    } else {
      CHECK(mean > 0.2);
      CHECK(grad_rgb > 2.5 * grad_t);
    }
  }
}

TEST_CASE("synth: the rig and the depth ranges") {
  const synth::Rig r = synth::make_rig(320, 256, 1);
  const double baseline = r.T_T2RGB.topRightCorner<3, 1>().norm();
  CHECK(baseline >= 0.05);
  CHECK(baseline <= 0.10);
  const double angle = Eigen::AngleAxisd(Eigen::Matrix3d(r.T_T2RGB.topLeftCorner<3, 3>())).angle();
  CHECK(angle > 0.005);
  CHECK(angle < 0.035);
  CHECK(r.rgb.K(0, 0) != r.thermal.K(0, 0));
  CHECK(r.rgb.K(0, 2) != r.thermal.K(0, 2));
  const World& w = world();
  for (const auto& spec : w.specs) {
    CAPTURE(spec.name);
    const synth::Scene sc = synth::make_scene(spec);
    const auto poses = synth::make_trajectory(sc, spec);
    std::vector<float> d(std::size_t(w.opt.width) * w.opt.height);
    float lo = 1e9f, hi = 0;
    int sky = 0;
    for (const auto& P : poses) {
      synth::render_depth(sc, P, w.rig.thermal, d.data());
      for (float v : d) {
        if (v <= 0)
          ++sky;
        else
          lo = std::min(lo, v), hi = std::max(hi, v);
      }
    }
    CHECK(lo > 0.2f);
    if (spec.outdoor()) {
      CHECK(sky > 0);
      CHECK(hi > 50.0f);
      CHECK(hi < 200.0f);
    } else {
      CHECK(sky == 0);
      CHECK(hi > 3.0f);
      CHECK(hi < 30.0f);
    }
  }
  const io::Image8 sheet = synth::contact_sheet({w.specs[0], w.specs[2]}, w.rig, w.opt.sensor);
  CHECK(sheet.width == 3 * w.opt.width + 16);
  CHECK(sheet.height == 2 * (w.opt.height + 4) + 4);
}

TEST_CASE("consistency (a): warping t+k to t with GT depth and pose beats a perturbed pose") {
  const World& w = world();
  for (const auto& spec : w.specs) {
    CAPTURE(spec.name);
    const std::string split = std::string(spec.train ? "train_" : "val_") +
                              (spec.outdoor() ? "outdoor" : "indoor") + ".txt";
    data::DatasetOptions o = options_for(split);
    const data::Dataset ds = data::Dataset::open(w.root, o);
    const synth::Scene sc = synth::make_scene(spec);
    const auto poses = synth::make_trajectory(sc, spec);
    std::vector<data::Batch> items;
    for (Index i = 0; i < ds.size(); ++i) items.push_back(ds.get(i));
    const data::Batch b = data::collate(items);
    const Index N = b.size();
    const int ref = 2;  // t + k
    const Tensor<float> pose = data::gt_relative_pose(b, ref);
    Tensor<float> bad = pose;
    for (Index n = 0; n < N; ++n) bad[n * 6 + 0] += 0.05f, bad[n * 6 + 4] += 0.01f;  // 5 cm, 0.57°
    // Pixels with a GT depth (not sky).
    Tensor<float> has(b.depth[0].shape());
    for (Index i = 0; i < has.numel(); ++i) has[i] = b.depth[0][i] > 0 ? 1.0f : 0.0f;
    const auto thermal_err = [&](const Tensor<float>& P) {
      const WarpResult<float> r =
          inverse_warp(Var<float>(b.thermal_loss[ref]), Var<float>(b.depth[0]),
                       Var<float>(b.depth[ref]), Var<float>(P), b.K_T);
      Tensor<float> m = r.valid;
      for (Index i = 0; i < m.numel(); ++i) m[i] *= has[i];
      double e = 0;
      const Index chw = b.thermal_loss[0].numel() / N, hw = m.numel() / N;
      for (Index n = 0; n < N; ++n) {
        Tensor<float> a({1, 3, o.height, o.width}), c = a, mm({1, 1, o.height, o.width});
        std::copy(b.thermal_loss[0].data() + n * chw, b.thermal_loss[0].data() + (n + 1) * chw,
                  a.data());
        std::copy(r.warped.value().data() + n * chw, r.warped.value().data() + (n + 1) * chw,
                  c.data());
        std::copy(m.data() + n * hw, m.data() + (n + 1) * hw, mm.data());
        e += masked_l1(a, c, mm) / double(N);
      }
      return e;
    };
    const double t_gt = thermal_err(pose), t_bad = thermal_err(bad);
    // RGB: depth rendered in the RGB camera, the pose carried into it, P_V = T·P_T·T⁻¹.
    Tensor<float> dv({N, 1, o.height, o.width}), dvr = dv, pv({N, 3, 4}), pvb = pv;
    const Index hw = Index(o.height) * o.width;
    for (Index n = 0; n < N; ++n) {
      const auto& fr = b.info[std::size_t(n)].frames;
      synth::render_depth(sc, synth::rgb_pose(poses[std::size_t(fr[0])], w.rig), w.rig.rgb,
                          dv.data() + n * hw);
      synth::render_depth(sc, synth::rgb_pose(poses[std::size_t(fr[ref])], w.rig), w.rig.rgb,
                          dvr.data() + n * hw);
      const Eigen::Matrix4d T = mat4(b.T_T2RGB, n), Ti = data::rigid_inverse(T);
      data::Vec6 g, q;
      for (int i = 0; i < 6; ++i) g(i) = pose[n * 6 + i], q(i) = bad[n * 6 + i];
      const Eigen::Matrix4d Pg = T * data::pose_mat(g) * Ti, Pb = T * data::pose_mat(q) * Ti;
      for (int i = 0; i < 12; ++i)
        pv[n * 12 + i] = float(Pg(i / 4, i % 4)), pvb[n * 12 + i] = float(Pb(i / 4, i % 4));
    }
    const auto rgb_err = [&](const Tensor<float>& P) {
      const WarpResult<float> r = inverse_warp(Var<float>(b.rgb[ref]), Var<float>(dv),
                                               Var<float>(dvr), Var<float>(P), b.K_RGB);
      Tensor<float> m = r.valid;
      for (Index i = 0; i < m.numel(); ++i) m[i] *= dv[i] > 0 ? 1.0f : 0.0f;
      double e = 0;
      const Index chw = 3 * hw;
      for (Index n = 0; n < N; ++n) {
        Tensor<float> a({1, 3, o.height, o.width}), c = a, mm({1, 1, o.height, o.width});
        std::copy(b.rgb[0].data() + n * chw, b.rgb[0].data() + (n + 1) * chw, a.data());
        std::copy(r.warped.value().data() + n * chw, r.warped.value().data() + (n + 1) * chw,
                  c.data());
        std::copy(m.data() + n * hw, m.data() + (n + 1) * hw, mm.data());
        e += masked_l1(a, c, mm) / double(N);
      }
      return e;
    };
    const double c_gt = rgb_err(pv), c_bad = rgb_err(pvb);
    MESSAGE(spec.name << ": thermal L1 GT " << t_gt << " vs perturbed " << t_bad << " (ratio "
                      << t_gt / t_bad << "); RGB L1 GT " << c_gt << " vs perturbed " << c_bad
                      << " (ratio " << c_gt / c_bad << ")");
    CHECK(t_gt < 0.6 * t_bad);
    if (spec.train) CHECK(c_gt < 0.35 * c_bad);  // dark and night RGB is mostly noise
  }
}

TEST_CASE(
    "consistency (b): thermal depth carried into the RGB camera agrees with depth rendered there") {
  const World& w = world();
  for (const auto& spec : w.specs) {
    CAPTURE(spec.name);
    const synth::Scene sc = synth::make_scene(spec);
    const auto poses = synth::make_trajectory(sc, spec);
    const int W = w.opt.width, H = w.opt.height, N = 3;
    const Index hw = Index(W) * H;
    Tensor<float> dt({N, 1, H, W}), dv = dt, T({N, 4, 4}), Kv({N, 3, 3}), Kt({N, 3, 3});
    for (int n = 0; n < N; ++n) {
      const auto& P = poses[std::size_t(2 * n + 1)];
      synth::render_depth(sc, P, w.rig.thermal, dt.data() + n * hw);
      synth::render_depth(sc, synth::rgb_pose(P, w.rig), w.rig.rgb, dv.data() + n * hw);
      for (int i = 0; i < 16; ++i) T[n * 16 + i] = float(w.rig.T_T2RGB(i / 4, i % 4));
      for (int i = 0; i < 9; ++i)
        Kv[n * 9 + i] = float(w.rig.rgb.K(i / 3, i % 3)),
                   Kt[n * 9 + i] = float(w.rig.thermal.K(i / 3, i % 3));
    }
    const auto compare = [&](const ForwardWarpOptions& opt, const std::string& what) {
      const ForwardWarpResult<float> r = forward_depth_warp(Var<float>(dt), T, Kv, Kt, opt);
      std::vector<double> rel;
      for (Index i = 0; i < dt.numel(); ++i) {
        const float got = r.depth_v.value()[i], want = dv[i];
        if (r.hole_mask[i] <= 0 || want <= 0 || got <= 0) continue;
        rel.push_back(std::abs(got - want) / want);
      }
      std::sort(rel.begin(), rel.end());
      const double median = rel[rel.size() / 2];
      const double within =
          double(std::lower_bound(rel.begin(), rel.end(), 0.05) - rel.begin()) / double(rel.size());
      MESSAGE(spec.name << " " << what << ": median |D~_V - D_V| / D_V " << median << ", "
                        << 100 * within << " % of " << rel.size() << " pixels within 5 %");
      return std::make_pair(median, within);
    };
    const auto paper = compare({}, "paper (thermal Z, no ordering)");
    ForwardWarpOptions best;
    best.mask_holes = true;
    best.carried = CarriedDepth::Visible;
    best.depth_order = true;
    const auto fixed = compare(best, "visible Z + depth order");
    CHECK(paper.first < 0.03);
    CHECK(paper.second > 0.75);
    CHECK(fixed.first < 0.01);
    CHECK(fixed.second > 0.9);
  }
}

TEST_CASE("synth: thermal detail adds fine surface texture and changes nothing else") {
  const World& w = world();
  synth::ThermalSensor clean = w.opt.sensor;
  clean.netd = 0;
  clean.blur_sigma = 0;
  const int W = w.opt.width, H = w.opt.height;
  for (const char* name : {"indoor_welllit_slow_00", "indoor_dark_slow_00"}) {
    CAPTURE(name);
    synth::SequenceSpec spec = spec_named(name);
    const auto poses = synth::make_trajectory(synth::make_scene(spec), spec);
    // Mean |dx| of the clipped thermal image (N_NC, indoor τ), and the depth, with detail d.
    const auto render = [&](double d, std::vector<float>& depth) {
      spec.thermal_detail = d;
      const synth::Scene sc = synth::make_scene(spec);
      std::vector<std::uint16_t> raw(std::size_t(W) * H);
      depth.assign(raw.size(), 0);
      synth::render_thermal(sc, poses[3], w.rig.thermal, clean, 0, raw.data(), depth.data());
      const double lo = clean.camera.raw(10), hi = clean.camera.raw(40);
      const auto nc = [&](int y, int x) {
        return (std::clamp<double>(raw[std::size_t(y) * W + x], lo, hi) - lo) / (hi - lo);
      };
      double g = 0;
      for (int y = 0; y < H; ++y)
        for (int x = 0; x + 1 < W; ++x) g += std::abs(nc(y, x + 1) - nc(y, x));
      return g / (double(W - 1) * H);
    };
    std::vector<float> d0, d3;
    const double g0 = render(0, d0), g3 = render(3, d3);
    MESSAGE(std::string(name) << ": mean |dx| N_NC " << g0 << " without detail, " << g3
                              << " with 3 °C");
    CHECK(g3 > 1.3 * g0);
    CHECK(d0 == d3);  // geometry untouched
  }
  // The option reaches every sequence and synth.json.
  synth::SynthOptions o = w.opt;
  o.thermal_detail = 2.5;
  for (const auto& s : synth::demo_sequences(o)) CHECK(s.thermal_detail == 2.5);
}

TEST_CASE("synth: the speed scale multiplies the travel per frame and nothing else") {
  for (const char* name : {"indoor_welllit_slow_00", "outdoor_day_slow_00"}) {
    CAPTURE(name);
    synth::SequenceSpec spec = spec_named(name);
    spec.frames = 40;
    const auto poses_at = [&](double scale) {
      spec.speed_scale = scale;
      return synth::make_trajectory(synth::make_scene(spec), spec);
    };
    const auto a = poses_at(1), b = poses_at(3);
    spec.speed_scale = 1;
    const double v1 = synth::speed(spec);
    for (const auto* p : {&a, &b}) {
      const double v = p == &a ? v1 : 3 * v1;
      double path = 0;
      for (std::size_t i = 1; i < p->size(); ++i)
        path += ((*p)[i].topRightCorner<3, 1>() - (*p)[i - 1].topRightCorner<3, 1>()).norm();
      CHECK(path / double(p->size() - 1) == doctest::Approx(v).epsilon(0.25));
      if (spec.outdoor())  // a straight path: z advances by exactly the speed
        CHECK((*p)[30](2, 3) - (*p)[10](2, 3) == doctest::Approx(20 * v).epsilon(1e-9));
    }
    // The camera's own oscillations are per frame, not per metre: pitch and roll, which do not
    // follow the path, are the same frame by frame (R(1, 2) = -sin(pitch)).
    for (int f : {0, 17, 39}) CHECK(std::abs(a[f](1, 2) - b[f](1, 2)) < 1e-12);
  }
  synth::SynthOptions o = world().opt;
  o.speed_scale = 2;
  for (const auto& s : synth::demo_sequences(o)) CHECK(s.speed_scale == 2);
}

TEST_CASE("synth: the scene and motion mix choose what the sequences cycle through") {
  using SM = synth::SynthOptions::SceneMix;
  using MM = synth::SynthOptions::MotionMix;
  synth::SynthOptions o;
  o.indoor_train = 4, o.indoor_test = 2, o.outdoor_train = 2, o.outdoor_test = 2;
  // Mixed (the default): rooms and corridors, slow and aggressive, in turn.
  const auto mixed = synth::demo_sequences(o);
  int rooms = 0, corridors = 0, slow = 0, aggressive = 0;
  for (const auto& s : mixed) {
    if (!s.outdoor()) (s.scene == synth::SceneKind::Room ? rooms : corridors) += 1;
    (s.motion == synth::Motion::Slow ? slow : aggressive) += 1;
  }
  CHECK(rooms == 3);
  CHECK(corridors == 3);
  CHECK(slow == 5);
  CHECK(aggressive == 5);
  o.indoor_scenes = SM::Corridors;
  o.motion = MM::Slow;
  const auto chosen = synth::demo_sequences(o);
  REQUIRE(chosen.size() == mixed.size());
  for (std::size_t i = 0; i < chosen.size(); ++i) {
    CAPTURE(chosen[i].name);
    // Outdoors stays a street; motion applies everywhere; lighting, split and seed are unchanged.
    CHECK(chosen[i].scene ==
          (chosen[i].outdoor() ? synth::SceneKind::Street : synth::SceneKind::Corridor));
    CHECK(chosen[i].motion == synth::Motion::Slow);
    CHECK(chosen[i].lighting == mixed[i].lighting);
    CHECK(chosen[i].train == mixed[i].train);
    CHECK(chosen[i].seed == mixed[i].seed);
  }
  o.indoor_scenes = SM::Rooms;
  o.motion = MM::Aggressive;
  for (const auto& s : synth::demo_sequences(o)) {
    CAPTURE(s.name);
    if (!s.outdoor()) CHECK(s.scene == synth::SceneKind::Room);
    CHECK(s.motion == synth::Motion::Aggressive);
    CHECK(s.name.find("aggressive") != std::string::npos);
  }
  const auto j = synth::describe(o, synth::demo_sequences(o), synth::make_rig(64, 48, o.seed));
  CHECK(j["indoor_scenes"] == "rooms");
  CHECK(j["motion"] == "aggressive");
}

TEST_CASE("synth: held-out lit test sequences: their own split files; the others unchanged") {
  synth::SynthOptions o;
  o.width = 32, o.height = 32, o.frames = 3, o.seed = 5;
  o.indoor_train = 2, o.indoor_test = 1, o.outdoor_train = 1, o.outdoor_test = 1;
  const auto before = synth::demo_sequences(o);
  o.indoor_lit_test = 2, o.outdoor_lit_test = 1;
  const auto after = synth::demo_sequences(o);
  REQUIRE(after.size() == before.size() + 3);
  for (std::size_t i = 0; i < before.size(); ++i) {
    CAPTURE(before[i].name);
    CHECK(after[i].name == before[i].name);
    CHECK(after[i].seed == before[i].seed);
    CHECK(!after[i].lit_test);
  }
  std::vector<std::string> names;
  for (const auto& s : after) names.push_back(s.name);
  std::sort(names.begin(), names.end());
  CHECK(std::adjacent_find(names.begin(), names.end()) == names.end());
  const synth::SequenceSpec &room = after[before.size()], &corridor = after[before.size() + 1],
                            &street = after[before.size() + 2];
  CHECK(room.name == "indoor_welllit_slow_test00");
  CHECK(room.scene == synth::SceneKind::Room);
  CHECK(corridor.name == "indoor_welllit_aggressive_test01");
  CHECK(corridor.lighting == synth::Lighting::WellLit);
  CHECK(street.name == "outdoor_day_slow_test00");
  CHECK(street.lighting == synth::Lighting::Day);
  for (const auto* s : {&room, &corridor, &street}) {
    CHECK(s->lit_test);
    CHECK(!s->train);
  }
  // The seeds of the lit tests are new ones, not those of the sequences of their kind.
  for (const auto& s : before) CHECK(s.seed != room.seed);

  const fs::path root = fs::temp_directory_path() / ("tsfm_test_lit_" + std::to_string(::getpid()));
  fs::remove_all(root);
  synth::write_dataset(root.string(), o);
  const auto lines = [&](const char* file) {
    std::ifstream f(root / file);
    std::vector<std::string> v;
    for (std::string l; std::getline(f, l);) v.push_back(l);
    return v;
  };
  CHECK(lines("test_indoor_welllit.txt") ==
        std::vector<std::string>{"indoor_welllit_slow_test00", "indoor_welllit_aggressive_test01"});
  CHECK(lines("test_outdoor_day.txt") == std::vector<std::string>{"outdoor_day_slow_test00"});
  CHECK(lines("test_indoor.txt") == std::vector<std::string>{"indoor_dark_slow_00"});
  CHECK(lines("val_outdoor.txt") == std::vector<std::string>{"outdoor_night_slow_00"});
  CHECK(lines("train_indoor.txt").size() == 2);
  // They read back through the loader as a split of their own, with ground truth.
  data::DatasetOptions dso;
  dso.split = "test_outdoor_day.txt";
  dso.height = dso.width = 32;
  const data::Dataset day = data::Dataset::open(root.string(), dso);
  REQUIRE(day.sequences().size() == 1);
  CHECK(day.sequences()[0].name == "outdoor_day_slow_test00");
  CHECK(day.sequences()[0].any_depth());
  CHECK(day.sequences()[0].has_poses());
  fs::remove_all(root);

  // The layouts as distributed have no such scenes: a clear error, not a silent drop.
  const auto message = [&](auto&& f) {
    try {
      f();
    } catch (const std::exception& e) { return std::string(e.what()); }
    return std::string();
  };
  CHECK(message([&] { synth::vivid_sequences(o); }).find("--indoor-lit-test") != std::string::npos);
  CHECK(message([&] { synth::ms2_sequences(o); }).find("--outdoor-lit-test") != std::string::npos);
}

TEST_CASE("synth: a ray grazing a box edge hits in float and misses in double: a finite hit") {
  // The grid walk tests boxes in float and recomputes the winner's t in double. This ray passes
  // 1e-9 m above the top face of the unit box, which float rounds onto the face: the float test
  // hits it at t = 1 and the double one misses. The hit must keep a finite t on the edge (an
  // infinite one gave a NaN colour and an out-of-range gamma lookup).
  using synth::Vec3;
  synth::Scene sc;
  const int mat = sc.add(synth::Material{});
  sc.add_box(Vec3(0, 0, 0), Vec3(1, 1, 1), mat);
  sc.build_grid(1.5);
  REQUIRE(sc.global_boxes.empty());  // the box is in the grid, tested in float
  const Vec3 o(-1, 1 + 1e-9, 0.5), d(1, -1e-10, 0);
  synth::Hit h;
  REQUIRE(synth::trace(sc, o, d, h));
  CHECK(h.t == doctest::Approx(1.0).epsilon(1e-6));
  CHECK(h.p.x() == doctest::Approx(0.0).epsilon(1e-6));
  CHECK(h.p.y() == doctest::Approx(1.0).epsilon(1e-6));
  CHECK(h.n.norm() == doctest::Approx(1.0));
  CHECK(h.mat == mat);
  // Well inside the face, float and double agree: the double t stands.
  REQUIRE(synth::trace(sc, Vec3(-1, 0.5, 0.5), Vec3(1, 0.1, 0), h));
  CHECK(h.t == doctest::Approx(1.0).epsilon(1e-12));
  CHECK(h.n.x() == -1.0);
}

}  // namespace test_synth
