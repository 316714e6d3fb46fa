// Derotation probe (a development aid, not built by CMake): the rotation that each alignment of
// geometry/derotate.hpp leaves on a prepared dataset's validation pairs, against the true
// relative rotation, and its time a pair.
// Compiled against the build's library (one command line):
//   g++ -std=gnu++17 -O3 -march=native -fopenmp -DNDEBUG -DTSFM_COMPILED -I include
//     -isystem /usr/include/eigen3 -isystem /usr/include/stb scripts/dev/derotate_probe.cpp
//     build/libtsfm_compiled.a -o /tmp/derotate_probe
//   OMP_NUM_THREADS=1 /tmp/derotate_probe DATA [--method rotation|epipolar|diag]... [--every 5]
//     [--grid G] [--radius R] [--levels L] [--floor F] [--cauchy C] [--switch S] [--noise S]
// The pairs are pose_probe's (every 5th validation sample at 128 x 160, the target with each
// reference); the leftover is euler_xyz(R_estimateᵀ·R_true), as pose_probe's --lk prints it.
// --method diag needs the true depth: the patch flow's error against the true flow (from the
// true depth and motion), and the epipolar fit on the true flow at the same patches (with
// Gaussian noise of S pixels, --noise) against the fit on the estimated flow.
#include <chrono>
#include <cstdio>
#include <string>
#include <tsfm/tsfm.hpp>

using namespace tsfm;

namespace {

struct Pair {
  std::vector<float> tgt, ref, depth;
  Eigen::Matrix3d K, R;
  Eigen::Vector3d t;
  Index H = 0, W = 0;
};

double percentile(std::vector<double> v, double q) {
  std::sort(v.begin(), v.end());
  return v.empty() ? 0 : v[std::size_t(q * double(v.size() - 1))];
}

// The reference resampled by R0, as align_rotation_epipolar does.
std::vector<float> derotated(const Pair& p, const Eigen::Matrix3d& R0) {
  std::vector<float> D(std::size_t(p.H * p.W));
  const Eigen::Matrix3d M = p.K * R0 * p.K.inverse();
  for (Index y = 0; y < p.H; ++y)
    for (Index x = 0; x < p.W; ++x) {
      const Eigen::Vector3d q = M * Eigen::Vector3d(double(x), double(y), 1);
      D[std::size_t(y * p.W + x)] = float(
          detail::bilinear(p.ref.data(), p.H, p.W, std::clamp(q(0) / q(2), 0.0, double(p.W - 1)),
                           std::clamp(q(1) / q(2), 0.0, double(p.H - 1))));
    }
  return D;
}

void diagnose(const std::vector<Pair>& pairs, const AlignOptions& o, double noise) {
  double res_lk = 0, res_true = 0, res_r0 = 0, gt = 0, fn = 0;
  std::vector<double> errs, sds;
  Rng rng(5);
  for (const Pair& p : pairs) {
    const Eigen::Matrix3d R0 =
        detail::align_rotation_direct(p.tgt.data(), p.ref.data(), p.H, p.W, p.K, o);
    const std::vector<float> D = derotated(p, R0);
    const std::vector<detail::FlowMatch> lk =
        detail::patch_flow(p.tgt.data(), D.data(), p.H, p.W, o);
    std::vector<detail::FlowMatch> tr;
    for (const detail::FlowMatch& m : lk) {
      const double d = p.depth[std::size_t(Index(m.y) * p.W + Index(m.x))];
      if (!(d > 0)) continue;
      const Eigen::Vector3d X = d * (p.K.inverse() * Eigen::Vector3d(m.x, m.y, 1));
      const Eigen::Vector3d q = p.K * (R0.transpose() * (p.R * X + p.t));
      detail::FlowMatch t = m;
      t.u = q(0) / q(2) - m.x, t.v = q(1) / q(2) - m.y;
      errs.push_back(std::hypot(t.u - m.u, t.v - m.v));
      sds.push_back(std::sqrt(m.cov.trace() / 2));
      fn += 1;
      t.cov = (noise * noise + 1e-4) * Eigen::Matrix2d::Identity();
      t.u += noise * rng.normal(), t.v += noise * rng.normal();
      tr.push_back(t);
    }
    const auto leftover = [&](const std::vector<detail::FlowMatch>& mm) {
      Eigen::Vector3d w = Eigen::Vector3d::Zero(), t(0, 0, 1);
      detail::fit_epipolar(mm, p.K, o, w, t);
      return data::euler_xyz((R0 * detail::so3_exp(w)).transpose() * p.R).squaredNorm();
    };
    res_lk += leftover(lk), res_true += leftover(tr);
    res_r0 += data::euler_xyz(R0.transpose() * p.R).squaredNorm();
    gt += data::euler_xyz(p.R).squaredNorm();
  }
  std::printf(
      "diag: %.0f matches a pair; flow error px 25/50/75/90/99%%: %.3f %.3f %.3f %.3f %.3f; "
      "its predicted sd 50%%: %.3f\n",
      fn / double(pairs.size()), percentile(errs, .25), percentile(errs, .5), percentile(errs, .75),
      percentile(errs, .9), percentile(errs, .99), percentile(sds, .5));
  std::printf(
      "diag: leftover / true: direct %.3f, epipolar on the flow %.3f, on the true flow "
      "(noise %.2f px) %.3f\n",
      std::sqrt(res_r0 / gt), std::sqrt(res_lk / gt), noise, std::sqrt(res_true / gt));
}

}  // namespace

int main(int argc, char** argv) {
  if (argc < 2) {
    std::fprintf(stderr, "usage: derotate_probe DATA [--method NAME]... [options]\n");
    return 2;
  }
  const std::string root = argv[1];
  int every = 5;
  double noise = 0;
  std::vector<std::string> methods;
  AlignOptions ao;
  for (int i = 2; i < argc; ++i) {
    const std::string a = argv[i];
    if (i + 1 >= argc) {
      std::fprintf(stderr, "%s needs a value\n", a.c_str());
      return 2;
    }
    const std::string v = argv[++i];
    if (a == "--every")
      every = std::stoi(v);
    else if (a == "--method")
      methods.push_back(v);
    else if (a == "--noise")
      noise = std::stod(v);
    else if (a == "--grid")
      ao.epipolar_grid = std::stoi(v);
    else if (a == "--radius")
      ao.epipolar_radius = std::stoi(v);
    else if (a == "--levels")
      ao.epipolar_levels = std::stoi(v);
    else if (a == "--floor")
      ao.epipolar_floor = std::stod(v);
    else if (a == "--switch")
      ao.epipolar_switch = std::stod(v);
    else if (a == "--cauchy")
      ao.epipolar_cauchy = std::stod(v);
    else {
      std::fprintf(stderr, "unknown %s\n", a.c_str());
      return 2;
    }
  }
  if (methods.empty()) methods = {"rotation", "epipolar"};
  data::DatasetOptions dopt;
  dopt.split = "val_indoor.txt", dopt.height = 128, dopt.width = 160;
  const data::Dataset val = data::Dataset::open(root, dopt);
  std::vector<Pair> pairs;
  for (Index i = 0; i < val.size(); i += every) {
    const data::Batch b = val.get(i);
    for (int v = 1; v <= 2; ++v) {
      Pair p;
      p.H = b.thermal[0].dim(2), p.W = b.thermal[0].dim(3);
      const float* t = b.thermal[0].data();
      const float* r = b.thermal[std::size_t(v)].data();
      p.tgt.assign(t, t + p.H * p.W), p.ref.assign(r, r + p.H * p.W);
      if (b.has_depth()) p.depth.assign(b.depth[0].data(), b.depth[0].data() + p.H * p.W);
      for (int k = 0; k < 9; ++k) p.K(k / 3, k % 3) = b.K_T[k];
      const Tensor<float> g = data::gt_relative_pose(b, v);
      p.R = data::rotation_xyz(g[3], g[4], g[5]);
      p.t = Eigen::Vector3d(g[0], g[1], g[2]);
      pairs.push_back(std::move(p));
    }
  }
  std::printf("%s: %zu pairs\n", root.c_str(), pairs.size());
  for (const std::string& m : methods) {
    AlignOptions o = ao;
    if (m == "diag") {
      if (pairs.empty() || pairs[0].depth.empty()) {
        std::fprintf(stderr, "diag needs the true depth\n");
        return 2;
      }
      diagnose(pairs, o, noise);
      continue;
    }
    if (m == "rotation") {
      o.method = AlignMethod::Rotation;
    } else if (m == "epipolar") {
      o.method = AlignMethod::Epipolar;
    } else {
      std::fprintf(stderr, "unknown method %s\n", m.c_str());
      return 2;
    }
    double res = 0, gt = 0, ms = 0;
    std::vector<double> per;
    for (const Pair& p : pairs) {
      const auto t0 = std::chrono::steady_clock::now();
      const Eigen::Matrix3d R = align_rotation(p.tgt.data(), p.ref.data(), p.H, p.W, p.K, o);
      ms +=
          std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
      const Eigen::Vector3d e = data::euler_xyz(R.transpose() * p.R);
      res += e.squaredNorm(), per.push_back(e.norm());
      gt += data::euler_xyz(p.R).squaredNorm();
    }
    const double n = double(pairs.size());
    std::printf(
        "%-9s leftover / true %.3f (RMS %.5f / %.5f rad), a pair's 50/90/99%%/max %.5f "
        "%.5f %.5f %.5f rad, %.1f ms a pair\n",
        m.c_str(), std::sqrt(res / gt), std::sqrt(res / n), std::sqrt(gt / n), percentile(per, .5),
        percentile(per, .9), percentile(per, .99), percentile(per, 1), ms / n);
    std::fflush(stdout);
  }
}
