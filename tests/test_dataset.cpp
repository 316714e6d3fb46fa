// The prepared ViViD layout: reading sequences back with their ground truth, resizing and
// augmentation (flip and zoom-crop) with consistent intrinsics, extrinsic and poses, the
// deterministic background loader, and an error naming the file for every kind of bad input.
#include <doctest/doctest.h>

#include <filesystem>
#include <fstream>
#include <functional>
#include <string>
#include <tsfm/data/dataset.hpp>
#include <tsfm/data/loader.hpp>
#include <tsfm/data/pose.hpp>
#include <vector>

#include "test_util.hpp"

// Its own namespace: the tests of a layer compile as one translation unit.
namespace test_dataset {

using namespace tsfm;
using namespace tsfm::data;
namespace fs = std::filesystem;

namespace {
constexpr int kW = 16, kH = 12, kFrames = 6;

using test::fresh_dir;
void text(const std::string& path, const std::string& s) { std::ofstream(path) << s; }

// Thermal raw counts, RGB and depth with known content; pose i translates by 0.1·i along z and
// yaws by 0.01·i.
std::uint16_t raw_at(int f, int y, int x) { return std::uint16_t(2000 + 40 * x + 15 * y + 7 * f); }
std::uint8_t rgb_at(int f, int y, int x, int c) {
  return std::uint8_t((13 * x + 7 * y + 50 * c + f) % 256);
}
float depth_at(int f, int y, int x) {
  return 1.0f + 0.1f * float(x) + 0.05f * float(y) + 0.01f * float(f);
}

Mat34 pose_at(int f) {
  Mat34 P;
  P.leftCols<3>() = rotation_xyz(0.003 * f, 0.01 * f, -0.002 * f);
  P.col(3) = Eigen::Vector3d(0.02 * f, -0.01 * f, 0.1 * f);
  return P;
}

void write_sequence(const std::string& root, const std::string& name, int frames = kFrames,
                    int w = kW, int h = kH) {
  const std::string d = root + "/" + name;
  for (const char* sub : {"Thermal", "RGB", "Depth_T"}) fs::create_directories(d + "/" + sub);
  std::vector<Mat34> poses;
  for (int f = 0; f < frames; ++f) {
    char stem[16];
    std::snprintf(stem, sizeof stem, "%06d", f);
    io::Image16 t{w, h, 1, {}};
    io::Image8 c{w, h, 3, {}};
    Tensor<float> dep({h, w});
    for (int y = 0; y < h; ++y)
      for (int x = 0; x < w; ++x) {
        t.data.push_back(raw_at(f, y, x));
        for (int k = 0; k < 3; ++k) c.data.push_back(rgb_at(f, y, x, k));
        dep[y * w + x] = depth_at(f, y, x);
      }
    io::write_png(d + "/Thermal/" + stem + ".png", t);
    io::write_png(d + "/RGB/" + stem + ".png", c);
    io::write_npy(d + "/Depth_T/" + stem + ".npy", dep);
    poses.push_back(pose_at(f));
  }
  text(d + "/cam_T.txt", "20 0 7.5\n0 21 5.5\n0 0 1\n");
  text(d + "/cam_RGB.txt", "18 0 8.25\n0 18.5 6\n0 0 1\n");
  Eigen::Matrix4d T = Eigen::Matrix4d::Identity();
  T.topLeftCorner<3, 3>() = rotation_xyz(0.01, -0.02, 0.005);
  T.topRightCorner<3, 1>() = Eigen::Vector3d(0.07, 0.01, -0.005);
  write_matrix(d + "/Tr_T2RGB.txt", T);
  write_poses(d + "/poses_T.txt", poses);
}

std::string make_root(const std::string& tag, int frames = kFrames) {
  const std::string root = fresh_dir(tag);
  write_sequence(root, "seq_a", frames);
  text(root + "/train_indoor.txt", "seq_a\n\n");
  return root;
}

DatasetOptions small_options() {
  DatasetOptions o;
  o.height = kH;
  o.width = kW;
  return o;
}

std::string error_of(const std::function<void()>& f) {
  try {
    f();
  } catch (const Error& e) { return e.what(); }
  return "(no error)";
}

#define CHECK_ERROR(expr, file, msg)                                 \
  do {                                                               \
    const std::string tsfm_e_ = error_of([&] { (void)(expr); });     \
    CHECK_MESSAGE(tsfm_e_.find(file) != std::string::npos, tsfm_e_); \
    CHECK_MESSAGE(tsfm_e_.find(msg) != std::string::npos, tsfm_e_);  \
  } while (0)
}  // namespace

TEST_CASE("dataset: a sequence reads back exactly at its stored size, with its ground truth") {
  const std::string root = make_root("exact");
  DatasetOptions o = small_options();
  o.interval = 2;
  const Dataset ds = Dataset::open(root, o);
  REQUIRE(ds.sequences().size() == 1);
  const Sequence& s = ds.sequences()[0];
  CHECK(s.size() == kFrames);
  CHECK(s.frames[0] == "000000");
  CHECK(s.thermal_width == kW);
  CHECK(ds.size() == kFrames - 4);  // targets 2 and 3 with references t - 2, t + 2
  const Batch b = ds.get(1);
  REQUIRE(b.views() == 3);
  CHECK(b.info[0].frames == std::vector<Index>{3, 1, 5});
  CHECK(b.thermal[0].shape() == Shape{1, 1, kH, kW});
  CHECK(b.thermal_loss[0].shape() == Shape{1, 3, kH, kW});
  CHECK(b.rgb[0].shape() == Shape{1, 3, kH, kW});
  REQUIRE(b.has_depth());
  REQUIRE(b.has_poses());
  const thermal::Planck p;
  const double lo = p.raw(10), hi = p.raw(40);
  for (int v = 0; v < 3; ++v) {
    const int f = int(b.info[0].frames[std::size_t(v)]);
    CAPTURE(v);
    for (int y = 0; y < kH; y += 5)
      for (int x = 0; x < kW; x += 3) {
        const double nc = (std::clamp<double>(raw_at(f, y, x), lo, hi) - lo) / (hi - lo);
        CHECK(b.thermal[v].at(0, 0, y, x) == doctest::Approx((nc - 0.45) / 0.225).epsilon(1e-5));
        const int k = thermal::colormap_index(static_cast<float>(nc));
        const auto& jet = thermal::color_table(thermal::Colormap::Jet)[std::size_t(k)];
        CHECK(b.thermal_loss[v].at(0, 1, y, x) ==
              doctest::Approx((jet[1] - 0.45) / 0.225).epsilon(1e-5));
        CHECK(b.rgb[v].at(0, 2, y, x) ==
              doctest::Approx((rgb_at(f, y, x, 2) / 255.0 - 0.45) / 0.225).epsilon(1e-5));
        CHECK(b.depth[v].at(0, 0, y, x) == depth_at(f, y, x));
      }
    for (int i = 0; i < 12; ++i) CHECK(b.pose[v][i] == doctest::Approx(pose_at(f)(i / 4, i % 4)));
  }
  CHECK(b.K_T[0] == 20.0f);
  CHECK(b.K_T[2] == 7.5f);
  CHECK(b.K_RGB[5] == 6.0f);
  CHECK(b.T_T2RGB[3] == doctest::Approx(0.07));
  // The GT motion target -> reference: inv(P_ref)·P_tgt as [t, Rx·Ry·Rz angles].
  const Tensor<float> rel = gt_relative_pose(b, 1);
  const Vec6 want = pose_vec(rigid_inverse(homogeneous(pose_at(1))) * homogeneous(pose_at(3)));
  for (int i = 0; i < 6; ++i) CHECK(rel[i] == doctest::Approx(want(i)).epsilon(1e-5));
  CHECK(rel[2] == doctest::Approx(0.2).epsilon(0.02));
}

TEST_CASE("dataset: resizing and augmentation keep images, intrinsics and extrinsic consistent") {
  const std::string root = make_root("augment");
  const Sequence s = Dataset::open(root, small_options()).sequences()[0];
  struct Case {
    int H, W;
    Augmentation g;
    double tol;  // px; a non-integer shrink factor biases the triangle filter slightly
  };
  const std::vector<Case> cases = {
      {kH, kW, {}, 1e-3},
      {6, 8, {}, 1e-3},
      {24, 32, {}, 1e-3},
      {kH, kW, {true, 0, 0, 0, 0}, 1e-3},
      {kH, kW, {false, 18, 13, 2, 1}, 1e-3},
      {kH, kW, {true, 17, 13, 1, 1}, 1e-3},
      {6, 8, {true, 9, 6, 1, 0}, 0.15},
  };
  for (const Case& c : cases) {
    CAPTURE(c.H);
    CAPTURE(c.W);
    CAPTURE(c.g.flip);
    CAPTURE(c.g.zoomed_w);
    DatasetOptions o = small_options();
    o.height = c.H;
    o.width = c.W;
    o.input = thermal::Representation::Whole;
    o.normalise_input = false;
    const Dataset ds(std::vector<Sequence>{s}, o);
    const Batch b = ds.make(0, c.g);
    REQUIRE(b.thermal[0].shape() == Shape{1, 1, c.H, c.W});
    const int f = int(b.info[0].frames[0]);
    const AxisMap mx = axis_map(kW, c.W, c.g.zoomed_w, c.g.crop_x);
    const AxisMap my = axis_map(kH, c.H, c.g.zoomed_h, c.g.crop_y);
    for (const auto* Kt : {&b.K_T, &b.K_RGB}) {
      const Eigen::Matrix3d K0 = Kt == &b.K_T ? s.K_T : s.K_RGB;
      Eigen::Matrix3d K;
      for (int i = 0; i < 9; ++i) K(i / 3, i % 3) = (*Kt)[i];
      for (int y = 0; y < c.H; ++y)
        for (int x = 0; x < c.W; ++x) {
          // The ray through output pixel (x, y), mirrored back under a flip, is the ray through
          // the source position the pixel samples.
          const double src_x = mx.a * (c.g.flip ? c.W - 1 - x : x) + mx.b, src_y = my.a * y + my.b;
          CHECK((c.g.flip ? -1 : 1) * (x - K(0, 2)) / K(0, 0) ==
                doctest::Approx((src_x - K0(0, 2)) / K0(0, 0)));
          CHECK((y - K(1, 2)) / K(1, 1) == doctest::Approx((src_y - K0(1, 2)) / K0(1, 1)));
          // The thermal raw ramp 2000 + 40x + 15y + 7f, resampled, reads out that position where
          // the filter stays inside the image.
          const double rx = std::max(1.0, mx.a), ry = std::max(1.0, my.a);
          if (Kt == &b.K_T && src_x >= rx && src_x <= kW - 1 - rx && src_y >= ry &&
              src_y <= kH - 1 - ry) {
            const double raw = b.thermal[0].at(0, 0, y, x) * 16384.0;
            CHECK(std::abs(raw - (2000 + 40 * src_x + 15 * src_y + 7 * f)) <= 40 * c.tol + 1e-3);
          }
          // Depth takes the nearest source pixel.
          const int nx = std::clamp(int(std::floor(src_x + 0.5)), 0, kW - 1);
          const int ny = std::clamp(int(std::floor(src_y + 0.5)), 0, kH - 1);
          CHECK(b.depth[0].at(0, 0, y, x) == depth_at(f, ny, nx));
        }
    }
    // The extrinsic and the poses are mirrored by M = diag(-1, 1, 1, 1) under a flip.
    Eigen::Matrix4d T;
    for (int i = 0; i < 16; ++i) T(i / 4, i % 4) = b.T_T2RGB[i];
    const Eigen::Matrix4d want = c.g.flip ? mirror_x(s.T_T2RGB) : s.T_T2RGB;
    CHECK((T - want).cwiseAbs().maxCoeff() < 1e-6);
    const Tensor<float> rel = gt_relative_pose(b, 2);
    const Vec6 r0 = relative_pose_vec(pose_at(f), pose_at(f + 1));
    const double sx = c.g.flip ? -1 : 1;
    CHECK(rel[0] == doctest::Approx(sx * r0(0)).epsilon(1e-4));
    CHECK(rel[1] == doctest::Approx(r0(1)).epsilon(1e-4));
    CHECK(rel[3] == doctest::Approx(r0(3)).epsilon(1e-3));
    CHECK(rel[4] == doctest::Approx(sx * r0(4)).epsilon(1e-4));
    CHECK(rel[5] == doctest::Approx(sx * r0(5)).epsilon(1e-4));
  }
}

TEST_CASE("dataset: augmentation draws are seeded and shared by every view and both cameras") {
  const std::string root = make_root("draws", 8);
  DatasetOptions o = small_options();
  o.augment = true;
  const Dataset ds = Dataset::open(root, o);
  Rng r1(5);
  int flips = 0;
  for (int i = 0; i < 40; ++i) {
    const Augmentation a = Augmentation::draw(r1, kW, kH, 1.15, 0.5);
    CHECK(a.zoomed_w >= kW);
    CHECK(a.zoomed_w <= int(kW * 1.15));
    CHECK(a.crop_x <= a.zoomed_w - kW);
    CHECK(a.crop_y <= a.zoomed_h - kH);
    flips += a.flip;
  }
  CHECK(flips > 5);
  CHECK(flips < 35);
  Rng a(11), b(11);
  const Batch x = ds.get(2, a), y = ds.get(2, b);
  for (int v = 0; v < 3; ++v)
    CHECK(x.rgb[std::size_t(v)].vec().isApprox(y.rgb[std::size_t(v)].vec()));
  CHECK(x.info[0].augmentation.crop_x == y.info[0].augmentation.crop_x);
  // Without augment in the options, a Rng changes nothing.
  Rng c(11);
  const Dataset plain = Dataset::open(root, small_options());
  const Batch z = plain.get(2, c);
  CHECK(!z.info[0].augmentation.flip);
  CHECK(z.info[0].augmentation.zoomed_w == 0);
}

TEST_CASE("loader: batches depend only on seed and index, prepared in the background") {
  const std::string root = make_root("loader", 9);
  DatasetOptions o = small_options();
  o.augment = true;
  const Dataset ds = Dataset::open(root, o);  // 7 samples
  LoaderOptions lo;
  lo.batch_size = 3;
  lo.seed = 42;
  BatchLoader a(ds, lo), b(ds, lo);
  CHECK(a.batches_per_epoch() == 2);
  std::vector<Batch> first;
  for (int j = 0; j < 5; ++j) {
    CAPTURE(j);
    Batch x = a.next();
    const Batch y = b.batch(std::uint64_t(j));
    REQUIRE(x.size() == 3);
    CHECK(x.thermal[0].shape() == Shape{3, 1, kH, kW});
    CHECK(x.K_T.shape() == Shape{3, 3, 3});
    CHECK(x.pose[1].shape() == Shape{3, 3, 4});
    for (int v = 0; v < 3; ++v) {
      CHECK(x.thermal[std::size_t(v)].vec().isApprox(y.thermal[std::size_t(v)].vec(), 0));
      CHECK(x.rgb[std::size_t(v)].vec().isApprox(y.rgb[std::size_t(v)].vec(), 0));
      CHECK(x.depth[std::size_t(v)].vec().isApprox(y.depth[std::size_t(v)].vec(), 0));
    }
    CHECK(x.K_RGB.vec().isApprox(y.K_RGB.vec(), 0));
    first.push_back(std::move(x));
  }
  // An epoch visits every sample once (7 samples, 2 full batches of 3: one is left out).
  std::vector<int> seen(7, 0);
  for (int j = 0; j < 2; ++j)
    for (const auto& inf : first[std::size_t(j)].info) ++seen[std::size_t(inf.frames[0] - 1)];
  CHECK(std::count(seen.begin(), seen.end(), 1) == 6);
  // seek resumes exactly; another seed gives other batches.
  a.seek(3);
  CHECK(a.position() == 3);
  const Batch again = a.next();
  CHECK(again.rgb[0].vec().isApprox(first[3].rgb[0].vec(), 0));
  LoaderOptions other = lo;
  other.seed = 43;
  BatchLoader c(ds, other);
  bool differs = false;
  for (int j = 0; j < 3; ++j)
    differs = differs || !c.next().rgb[0].vec().isApprox(first[std::size_t(j)].rgb[0].vec(), 0);
  CHECK(differs);
  LoaderOptions sync = lo;
  sync.background = false;
  BatchLoader d(ds, sync);
  CHECK(d.next().thermal_loss[2].vec().isApprox(first[0].thermal_loss[2].vec(), 0));
  LoaderOptions keep = lo;
  keep.drop_last = false;
  keep.shuffle = false;
  BatchLoader e(ds, keep);
  CHECK(e.batches_per_epoch() == 3);
  CHECK(e.batch(2).size() == 1);
  CHECK(e.batch(0).info[0].frames[0] == 1);
}

// Data-parallel shards: shard s of k holds items s·B/k .. of each whole batch, augmented alike.
TEST_CASE("loader: shards are slices of the whole batch; bad shards are refused") {
  const std::string root = make_root("shards", 9);
  DatasetOptions o = small_options();
  o.augment = true;
  const Dataset ds = Dataset::open(root, o);  // 7 samples
  LoaderOptions lo;
  lo.batch_size = 4, lo.seed = 7, lo.background = false;
  BatchLoader whole(ds, lo);
  const Index plane = kH * kW;
  for (int shards : {2, 4}) {
    CAPTURE(shards);
    for (int s = 0; s < shards; ++s) {
      CAPTURE(s);
      LoaderOptions so = lo;
      so.shard = s, so.shards = shards;
      so.background = s % 2 == 0;  // either way
      BatchLoader part(ds, so);
      for (std::uint64_t j : {0u, 1u, 3u}) {
        CAPTURE(j);
        const Batch w = whole.batch(j), p = part.batch(j);
        const Index n = 4 / shards;
        REQUIRE(p.size() == n);
        for (Index i = 0; i < n; ++i) {
          const Index at = s * n + i;
          CHECK(p.info[std::size_t(i)].frames == w.info[std::size_t(at)].frames);
          CHECK(std::equal(p.thermal[1].data() + i * plane, p.thermal[1].data() + (i + 1) * plane,
                           w.thermal[1].data() + at * plane));
          CHECK(p.K_T[i * 9 + 4] == w.K_T[at * 9 + 4]);
        }
      }
      CHECK(part.next().info[0].frames ==
            whole.batch(0).info[std::size_t(s * (4 / shards))].frames);
    }
  }
  LoaderOptions bad = lo;
  bad.shards = 3;
  CHECK_THROWS_WITH(BatchLoader(ds, bad),
                    "BatchLoader: a batch of 4 does not split into 3 equal shards");
  bad.shards = 2, bad.shard = 2;
  CHECK_THROWS_WITH(BatchLoader(ds, bad), "BatchLoader: shard 2 of 2 does not exist");
  bad.shard = 0, bad.drop_last = false;
  CHECK_THROWS_WITH(BatchLoader(ds, bad), "BatchLoader: shards need drop_last");
}

TEST_CASE("dataset: missing folders and files are named") {
  {
    const std::string root = fresh_dir("nosplit");
    CHECK_ERROR(Dataset::open(root, small_options()), "nosplit/train_indoor.txt",
                "missing split file");
    text(root + "/train_indoor.txt", "\n  \n");
    CHECK_ERROR(Dataset::open(root, small_options()), "train_indoor.txt", "lists no sequences");
    text(root + "/train_indoor.txt", "ghost\n");
    CHECK_ERROR(Dataset::open(root, small_options()), "nosplit/ghost", "missing sequence folder");
  }
  const auto broken = [](const std::string& tag,
                         const std::function<void(const std::string&)>& edit) {
    const std::string root = make_root(tag);
    edit(root + "/seq_a");
    return root;
  };
  CHECK_ERROR(Dataset::open(broken("nothermal", [](auto d) { fs::remove_all(d + "/Thermal"); }),
                            small_options()),
              "seq_a/Thermal", "missing folder");
  CHECK_ERROR(
      Dataset::open(broken("norgb", [](auto d) { fs::remove_all(d + "/RGB"); }), small_options()),
      "seq_a/RGB", "missing folder");
  CHECK_ERROR(Dataset::open(broken("emptyth",
                                   [](auto d) {
                                     fs::remove_all(d + "/Thermal");
                                     fs::create_directories(d + "/Thermal");
                                   }),
                            small_options()),
              "seq_a/Thermal", "no .png frames");
  for (const char* f : {"cam_T.txt", "cam_RGB.txt", "Tr_T2RGB.txt"}) {
    CAPTURE(f);
    CHECK_ERROR(
        Dataset::open(broken(std::string("no_") + f, [&](auto d) { fs::remove(d + "/" + f); }),
                      small_options()),
        std::string("seq_a/") + f, "missing file");
  }
  // Depth_T and poses_T.txt are optional: without them the batch holds no ground truth.
  const std::string nogt = broken("nogt", [](auto d) {
    fs::remove_all(d + "/Depth_T");
    fs::remove(d + "/poses_T.txt");
  });
  const Batch b = Dataset::open(nogt, small_options()).get(0);
  CHECK(!b.has_depth());
  CHECK(!b.has_poses());
  CHECK_ERROR(gt_relative_pose(b, 1), "gt_relative_pose", "no ground-truth poses");
  // A missing depth file leaves that view without measurements (zeros).
  const std::string onedepth =
      broken("onedepth", [](auto d) { fs::remove(d + "/Depth_T/000002.npy"); });
  const Batch c = Dataset::open(onedepth, small_options()).get(1);  // target 2
  CHECK(c.depth[0].vec().abs().maxCoeff() == 0.0f);
  CHECK(c.depth[1].vec().abs().maxCoeff() > 0.0f);
}

TEST_CASE("dataset: frame counts, names and sizes must agree") {
  const auto broken = [](const std::string& tag,
                         const std::function<void(const std::string&)>& edit) {
    const std::string root = make_root(tag);
    edit(root + "/seq_a");
    return root;
  };
  CHECK_ERROR(Dataset::open(broken("count", [](auto d) { fs::remove(d + "/RGB/000005.png"); }),
                            small_options()),
              "seq_a", "Thermal/ holds 6 frames but RGB/ holds 5");
  CHECK_ERROR(
      Dataset::open(
          broken("names", [](auto d) { fs::rename(d + "/RGB/000003.png", d + "/RGB/000009.png"); }),
          small_options()),
      "seq_a", "frame 3 is Thermal/000003.png but RGB/000004.png");
  CHECK_ERROR(Dataset::open(broken("tsize",
                                   [](auto d) {
                                     io::write_png(d + "/Thermal/000004.png",
                                                   io::Image16{kW, kH + 1, 1,
                                                               std::vector<std::uint16_t>(
                                                                   kW * (kH + 1), 3000)});
                                   }),
                            small_options()),
              "seq_a/Thermal/000004.png", "frame is 16 x 13, expected 16 x 12 like");
  CHECK_ERROR(Dataset::open(broken("csize",
                                   [](auto d) {
                                     io::write_png(d + "/RGB/000001.png",
                                                   io::Image8{kW + 2, kH, 3,
                                                              std::vector<std::uint8_t>(
                                                                  (kW + 2) * kH * 3, 9)});
                                   }),
                            small_options()),
              "seq_a/RGB/000001.png", "frame is 18 x 12, expected 16 x 12");
  CHECK_ERROR(Dataset::open(broken("poses_n",
                                   [](auto d) {
                                     std::vector<Mat34> p(5, pose_at(0));
                                     write_poses(d + "/poses_T.txt", p);
                                   }),
                            small_options()),
              "seq_a/poses_T.txt", "holds 5 poses, expected 6");
  const std::string dsz = broken("dsize", [](auto d) {
    io::write_npy(d + "/Depth_T/000002.npy", Tensor<float>({kH, kW + 1}));
  });
  CHECK_ERROR(Dataset::open(dsz, small_options()).get(1), "seq_a/Depth_T/000002.npy",
              "depth is (12, 17), expected (12, 16)");
  // 8-bit thermal: refused at opening unless allowed.
  const std::string eight = broken("eight", [](auto d) {
    for (int f = 0; f < kFrames; ++f) {
      char stem[16];
      std::snprintf(stem, sizeof stem, "%06d", f);
      io::Image8 t{kW, kH, 1, std::vector<std::uint8_t>(kW * kH, std::uint8_t(100 + f))};
      io::write_png(d + "/Thermal/" + stem + ".png", t);
    }
  });
  CHECK_ERROR(Dataset::open(eight, small_options()), "seq_a/Thermal/000000.png",
              "thermal PNG is 8-bit, expected 16-bit raw counts");
  DatasetOptions allow = small_options();
  allow.allow_8bit_thermal = true;
  const Batch e = Dataset::open(eight, allow).get(0);
  CHECK(e.thermal[0][0] == doctest::Approx((101 / 255.0 - 0.45) / 0.225));
}

TEST_CASE("dataset: malformed calibration and pose text is named with the problem") {
  const auto with = [](const std::string& tag, const std::string& file,
                       const std::string& content) {
    const std::string root = make_root(tag);
    text(root + "/seq_a/" + file, content);
    return root;
  };
  const DatasetOptions o = small_options();
  CHECK_ERROR(Dataset::open(with("k8", "cam_T.txt", "20 0 7.5\n0 21 5.5\n0 0\n"), o),
              "seq_a/cam_T.txt", "expected 9 numbers (a 3 x 3 intrinsics matrix), found 8");
  CHECK_ERROR(Dataset::open(with("kword", "cam_RGB.txt", "20 0 7.5\n0 21 5.5,\n0 0 1\n"), o),
              "seq_a/cam_RGB.txt", "line 2: '5.5,' is not a finite number");
  CHECK_ERROR(Dataset::open(with("knan", "cam_T.txt", "20 0 7.5 0 21 nan 0 0 1"), o), "cam_T.txt",
              "'nan' is not a finite number");
  CHECK_ERROR(Dataset::open(with("krow", "cam_T.txt", "20 0 7.5\n0 21 5.5\n0 0 2\n"), o),
              "cam_T.txt", "intrinsics must end with the row 0 0 1, found 0 0 2");
  CHECK_ERROR(Dataset::open(with("kneg", "cam_T.txt", "-20 0 7.5\n0 21 5.5\n0 0 1\n"), o),
              "cam_T.txt", "focal lengths must be positive");
  CHECK_ERROR(Dataset::open(with("t15", "Tr_T2RGB.txt", "1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0\n"), o),
              "seq_a/Tr_T2RGB.txt", "expected 16 numbers (a 4 x 4 rigid transform), found 15");
  CHECK_ERROR(
      Dataset::open(with("trow", "Tr_T2RGB.txt", "1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 1 1\n"), o),
      "Tr_T2RGB.txt", "must end with the row 0 0 0 1");
  CHECK_ERROR(
      Dataset::open(with("trot", "Tr_T2RGB.txt", "1 0 0 0\n0 2 0 0\n0 0 1 0\n0 0 0 1\n"), o),
      "Tr_T2RGB.txt", "the rotation part is not a rotation");
  std::string poses;
  for (int i = 0; i < kFrames; ++i) poses += "1 0 0 0 0 1 0 0 0 0 1 " + std::to_string(i) + "\n";
  CHECK(Dataset::open(with("pgood", "poses_T.txt", poses), o).sequences()[0].poses[5](2, 3) == 5);
  std::string p11 = poses;
  p11.replace(p11.find("1 0 0 0 0 1 0 0 0 0 1 3"), 23, "1 0 0 0 0 1 0 0 0 0 3");
  CHECK_ERROR(Dataset::open(with("p11", "poses_T.txt", p11), o), "seq_a/poses_T.txt",
              "line 4 has 11 numbers, expected 12");
  CHECK_ERROR(Dataset::open(with("pword", "poses_T.txt", "1 0 0 0 0 1 0 0 0 0 1 x\n"), o),
              "poses_T.txt", "line 1: 'x' is not a finite number");
  CHECK_ERROR(Dataset::open(with("prot", "poses_T.txt", "2 0 0 0 0 1 0 0 0 0 1 0\n"), o),
              "poses_T.txt", "line 1: the rotation part is not a rotation");
}

TEST_CASE("dataset: truncated PNG and NPY frames fail when read, naming the file") {
  const auto truncate = [](const std::string& path) {
    const auto size = fs::file_size(path);
    fs::resize_file(path, size * 2 / 3);
  };
  const std::string root = make_root("trunc");
  truncate(root + "/seq_a/Thermal/000003.png");
  truncate(root + "/seq_a/RGB/000001.png");
  truncate(root + "/seq_a/Depth_T/000004.npy");
  const Dataset ds = Dataset::open(root, small_options());              // headers are intact
  CHECK_ERROR(ds.get(0), "seq_a/RGB/000001.png", "truncated PNG");      // target 1
  CHECK_ERROR(ds.get(2), "seq_a/Thermal/000003.png", "truncated PNG");  // target 3
  CHECK_ERROR(ds.get(3), "seq_a/Depth_T/000004.npy", "truncated npy");  // target 4
  // A frame that disappears after opening.
  const std::string gone = make_root("gone");
  const Dataset gds = Dataset::open(gone, small_options());
  fs::remove(gone + "/seq_a/RGB/000005.png");
  CHECK_ERROR(gds.get(3), "seq_a/RGB/000005.png", "cannot open for reading");
  const std::string hdr = make_root("trunc_header");
  fs::resize_file(hdr + "/seq_a/Thermal/000002.png", 20);
  CHECK_ERROR(Dataset::open(hdr, small_options()), "seq_a/Thermal/000002.png",
              "truncated PNG: 20 bytes, the IHDR chunk needs 33");
  // The background loader hands the error to the consumer of that batch.
  LoaderOptions lo;
  lo.batch_size = 1;
  lo.shuffle = false;
  BatchLoader loader(ds, lo);
  CHECK_ERROR(loader.next(), "seq_a/RGB/000001.png", "truncated PNG");
  CHECK_ERROR(loader.next(), "seq_a/RGB/000001.png", "truncated PNG");      // frames 2, 1, 3
  CHECK_ERROR(loader.next(), "seq_a/Thermal/000003.png", "truncated PNG");  // frames 3, 2, 4
}

TEST_CASE(
    "pose: 6-vectors and the Euler decomposition R = Rx·Ry·Rz match the pose_vec2mat fixture") {
  const auto st = test::fixture("pose_vec2mat");
  const Tensor<double> pose = st.tensor<double>("pose"), mat = st.tensor<double>("mat");
  for (Index n = 0; n < pose.dim(0); ++n) {
    CAPTURE(n);
    Vec6 v;
    for (int i = 0; i < 6; ++i) v(i) = pose[n * 6 + i];
    const Eigen::Matrix4d T = pose_mat(v);
    for (int i = 0; i < 12; ++i)
      CHECK(T(i / 4, i % 4) == doctest::Approx(mat[n * 12 + i]).epsilon(1e-12));
    Mat34 M;
    for (int i = 0; i < 12; ++i) M(i / 4, i % 4) = mat[n * 12 + i];
    const Vec6 back = pose_vec(M);
    for (int i = 0; i < 6; ++i) CHECK(back(i) == doctest::Approx(v(i)).epsilon(1e-10));
  }
  // Round trips over many angles, and gimbal lock (ry = ±pi/2) still rebuilds the rotation.
  Rng rng(3);
  for (int k = 0; k < 200; ++k) {
    Vec6 v;
    for (int i = 0; i < 3; ++i) v(i) = rng.uniform(-2, 2);
    v(3) = rng.uniform(-3, 3), v(4) = rng.uniform(-1.5, 1.5), v(5) = rng.uniform(-3, 3);
    CHECK((pose_vec(pose_mat(v)) - v).cwiseAbs().maxCoeff() < 1e-9);
  }
  for (const double ry : {1.5707963267948966, -1.5707963267948966}) {
    const Eigen::Matrix3d R = rotation_xyz(0.3, ry, -0.2);
    const Eigen::Vector3d e = euler_xyz(R);
    CHECK((rotation_xyz(e(0), e(1), e(2)) - R).cwiseAbs().maxCoeff() < 1e-9);
  }
  // relative_pose: maps target-camera points to reference-camera points.
  const Eigen::Matrix4d A = pose_mat((Vec6() << 1, 2, 3, 0.1, -0.2, 0.3).finished());
  const Eigen::Matrix4d B = pose_mat((Vec6() << 1.5, 2, 2, 0.2, -0.1, 0.25).finished());
  const Eigen::Vector4d X(0.3, -0.4, 5, 1);
  CHECK(((B * (relative_pose(A, B) * X)) - A * X).norm() < 1e-12);
  CHECK((mirror_x(mirror_x(A)) - A).norm() < 1e-15);
}

TEST_CASE("dataset: the shipped sample (data/sample) reads back through the loader with its GT") {
  const std::string root = test::data_path("sample");
  for (const std::string split : {"train_indoor.txt", "val_indoor.txt", "test_indoor.txt",
                                  "train_outdoor.txt", "val_outdoor.txt", "test_outdoor.txt"}) {
    CAPTURE(split);
    DatasetOptions o;
    o.split = split;
    o.height = 96;
    o.width = 128;
    o.range = thermal::ThermalRange::of(scene_of_split(split));
    o.augment = true;
    const Dataset ds = Dataset::open(root, o);
    REQUIRE(ds.sequences().size() == 1);
    const Sequence& s = ds.sequences()[0];
    CHECK(s.size() == 5);
    CHECK(s.thermal_bits == 16);
    CHECK(ds.size() == 3);
    LoaderOptions lo;
    lo.batch_size = 3;
    lo.seed = 1;
    BatchLoader loader(ds, lo);
    const Batch b = loader.next();
    REQUIRE(b.has_depth());
    REQUIRE(b.has_poses());
    CHECK(b.thermal[1].shape() == Shape{3, 1, 96, 128});
    CHECK(b.thermal_loss[2].shape() == Shape{3, 3, 96, 128});
    CHECK(b.rgb[0].shape() == Shape{3, 3, 96, 128});
    CHECK(b.depth[0].shape() == Shape{3, 1, 96, 128});
    const bool outdoor = split.find("outdoor") != std::string::npos;
    float lo_d = 1e9f, hi_d = 0;
    Index sky = 0;
    for (Index i = 0; i < b.depth[0].numel(); ++i) {
      const float d = b.depth[0][i];
      if (d <= 0)
        ++sky;
      else
        lo_d = std::min(lo_d, d), hi_d = std::max(hi_d, d);
    }
    CHECK(lo_d > 0.2f);
    CHECK(hi_d < (outdoor ? 200.0f : 30.0f));
    CHECK((sky > 0) == outdoor);
    CHECK(b.thermal[0].vec().maxCoeff() > b.thermal[0].vec().minCoeff());
    // GT motion between neighbouring frames: the sequence's speed (m / frame).
    const Tensor<float> rel = gt_relative_pose(b, 2);
    const double step = std::sqrt(rel[0] * rel[0] + rel[1] * rel[1] + rel[2] * rel[2]);
    CHECK(step > (outdoor ? 0.15 : 0.015));
    CHECK(step < (outdoor ? 0.6 : 0.08));
    const double baseline = std::sqrt(b.T_T2RGB[3] * b.T_T2RGB[3] + b.T_T2RGB[7] * b.T_T2RGB[7] +
                                      b.T_T2RGB[11] * b.T_T2RGB[11]);
    CHECK(baseline > 0.05);
    CHECK(baseline < 0.1);
  }
}

}  // namespace test_dataset
