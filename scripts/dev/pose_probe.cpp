// Supervised pose probe (a development aid, not built by CMake): PoseResNet from scratch trained
// on the true relative poses of a prepared dataset (a weighted L2: translations / 0.03 m,
// rotations / 0.02 rad), then its error on the validation split against predicting no motion.
// It asks whether the pose network can learn a motion at all, apart from the photometric loss.
// docs/experiments.md ("Poses under rotation") gives its runs.
//   g++ -std=c++17 -O2 -march=native -fopenmp -DNDEBUG -DTSFM_COMPILED -I include \
//     -isystem /usr/include/eigen3 -isystem /usr/include/stb scripts/dev/pose_probe.cpp \
//     build/libtsfm_compiled.a -o /tmp/pose_probe
//   OMP_NUM_THREADS=1 /tmp/pose_probe DATA [--steps 300] [--std] [--lk] ...
// Variants: --std (each pair standardised by its own mean and sd), --bn-eval (batch norm at its
// initial running statistics, i.e. off), --scale S (output scale), --lr, --coord (two coordinate
// channels in the input), --diff (the pair's difference as a third channel), --rectify-gt (the
// reference resampled by the true rotation, K R K^-1: the net sees the translation alone),
// --lk (the same with the rotation estimated by direct alignment, align_rotation below; the net
// learns the residual motion; --align-zoom, --align-sigma S and --align-huber C vary it, and
// --steps 0 prints what rotation it leaves; --align-direct uses the library's align_rotation in
// its place, --align-epipolar the same with AlignMethod::Epipolar), --two-pass (the net's own rotation rectifies a second
// pass of it).
// Prints, every --eval-every steps: the translation's and rotation's RMS error over zero motion's,
// the fraction of pairs whose forward translation has the right sign, and the mean cosine between
// predicted and true translation.
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>
#include <tsfm/tsfm.hpp>

using namespace tsfm;

struct Opt {
  std::string root, split = "train_indoor.txt", val = "val_indoor.txt";
  int steps = 200, batch = 4, H = 128, W = 160, eval_every = 50;
  double lr = 1e-4, scale = 0.01, rot_w = 1;
  bool bn_eval = false, standardise = false, diff = false, coord = false, flat = false,
       rectify = false, two_pass = false, lk = false;
  unsigned seed = 0;
};

static Tensor<float> stack(const std::vector<const Tensor<float>*>& v) {
  Shape s = v[0]->shape();
  const Index per = v[0]->numel();
  Tensor<float> out({s[0] * Index(v.size()), s[1], s[2], s[3]});
  for (std::size_t k = 0; k < v.size(); ++k)
    std::copy(v[k]->data(), v[k]->data() + per, out.data() + Index(k) * per);
  return out;
}

// per image: subtract mean and divide by std of the pair (both images together)
// ref(N,1,H,W) resampled at K R K^-1 p (the rotation part of the motion target -> ref), border
// clamped: what the reference would look like had the camera only translated.
static void rectify(Tensor<float>& ref, const Tensor<float>& K, const Tensor<float>& pose, Index n0,
                    Index kidx) {
  const Index H = ref.shape()[2], W = ref.shape()[3];
  Eigen::Matrix3d Km;
  for (int i = 0; i < 9; ++i) Km(i / 3, i % 3) = K[kidx * 9 + i];
  const Eigen::Matrix3d R =
      data::rotation_xyz(pose[n0 * 6 + 3], pose[n0 * 6 + 4], pose[n0 * 6 + 5]);
  const Eigen::Matrix3d Hm = Km * R * Km.inverse();
  std::vector<float> src(ref.data() + n0 * H * W, ref.data() + (n0 + 1) * H * W);
  for (Index y = 0; y < H; ++y)
    for (Index x = 0; x < W; ++x) {
      const Eigen::Vector3d q = Hm * Eigen::Vector3d(double(x), double(y), 1);
      double u = std::clamp(q(0) / q(2), 0.0, double(W - 1)),
             v = std::clamp(q(1) / q(2), 0.0, double(H - 1));
      const Index x0 = std::min(Index(u), W - 2), y0 = std::min(Index(v), H - 2);
      const double a = u - double(x0), b = v - double(y0);
      const float* s = src.data();
      ref[n0 * H * W + y * W + x] =
          float((1 - a) * (1 - b) * s[y0 * W + x0] + a * (1 - b) * s[y0 * W + x0 + 1] +
                (1 - a) * b * s[(y0 + 1) * W + x0] + a * b * s[(y0 + 1) * W + x0 + 1]);
    }
}

// bilinear sample of img (H, W) at (u, v); false when outside
static bool sample(const float* img, Index H, Index W, double u, double v, double& out) {
  if (!(u >= 0 && v >= 0 && u <= W - 1 && v <= H - 1)) return false;
  const Index x0 = std::min(Index(u), W - 2), y0 = std::min(Index(v), H - 2);
  const double a = u - double(x0), b = v - double(y0);
  out = (1 - a) * (1 - b) * img[y0 * W + x0] + a * (1 - b) * img[y0 * W + x0 + 1] +
        (1 - a) * b * img[(y0 + 1) * W + x0] + a * b * img[(y0 + 1) * W + x0 + 1];
  return true;
}

// Variants of the alignment (docs/experiments.md, "Derotated pairs at 400 steps"): a zoom about
// the principal point as a fourth parameter (forward motion towards a plane), pixels weighted by
// a Gaussian about the principal point (sigma, a fraction of the width), a Huber weight on the
// residual (its c).
static struct {
  bool zoom = false;
  double sigma = 0, huber = 0, shrink = 0;
  int library = 0;  // 1: the library's align_rotation in place of probe_align; 2: its epipolar one
} g_align;

// Rotation-only alignment (Gauss-Newton, numeric Jacobian, 3-level pyramid) of ref to tgt:
// the euler angles r with ref(K Z R(r) K^-1 p) ~ tgt(p), Z = diag(e^z, e^z, 1) with --align-zoom.
static Eigen::Vector3d probe_align(const float* tgt, const float* ref, Index H, Index W,
                                   const Eigen::Matrix3d& K) {
  std::vector<std::vector<float>> T{std::vector<float>(tgt, tgt + H * W)},
      R{std::vector<float>(ref, ref + H * W)};
  std::vector<Index> hs{H}, ws{W};
  for (int l = 1; l < 3; ++l) {
    const Index h = hs.back() / 2, w = ws.back() / 2;
    std::vector<float> t(h * w), r(h * w);
    for (Index y = 0; y < h; ++y)
      for (Index x = 0; x < w; ++x) {
        const Index W0 = ws.back();
        auto avg = [&](const std::vector<float>& s) {
          return 0.25f * (s[2 * y * W0 + 2 * x] + s[2 * y * W0 + 2 * x + 1] +
                          s[(2 * y + 1) * W0 + 2 * x] + s[(2 * y + 1) * W0 + 2 * x + 1]);
        };
        t[y * w + x] = avg(T.back()), r[y * w + x] = avg(R.back());
      }
    T.push_back(t), R.push_back(r), hs.push_back(h), ws.push_back(w);
  }
  Eigen::Vector3d r = Eigen::Vector3d::Zero();
  double z = 0;
  const int P = g_align.zoom ? 4 : 3;
  for (int l = 2; l >= 0; --l) {
    const double sc = 1.0 / double(1 << l);
    Eigen::Matrix3d Kl = K;
    Kl.row(0) *= sc, Kl.row(1) *= sc;
    Kl(0, 2) = (K(0, 2) + 0.5) * sc - 0.5, Kl(1, 2) = (K(1, 2) + 0.5) * sc - 0.5;
    const Eigen::Matrix3d Ki = Kl.inverse();
    const Index h = hs[l], w = ws[l];
    for (int it = 0; it < 8; ++it) {
      const double eps = 1e-3;
      Eigen::Matrix3d Hs[9];
      for (int k = 0; k < 1 + 2 * P; ++k) {
        Eigen::Vector4d rr(r(0), r(1), r(2), z);
        if (k > 0) rr((k - 1) / 2) += ((k - 1) % 2 ? -eps : eps);
        Eigen::Matrix3d Z = Eigen::Matrix3d::Identity();
        Z(0, 0) = Z(1, 1) = std::exp(rr(3));
        Hs[k] = Kl * Z * data::rotation_xyz(rr(0), rr(1), rr(2)) * Ki;
      }
      Eigen::Matrix4d A = Eigen::Matrix4d::Zero();
      Eigen::Vector4d g = Eigen::Vector4d::Zero();
      for (Index y = 0; y < h; ++y)
        for (Index x = 0; x < w; ++x) {
          double val[9];
          bool ok = true;
          for (int k = 0; k < 1 + 2 * P && ok; ++k) {
            const Eigen::Vector3d q = Hs[k] * Eigen::Vector3d(double(x), double(y), 1);
            ok = sample(R[l].data(), h, w, q(0) / q(2), q(1) / q(2), val[k]);
          }
          if (!ok) continue;
          Eigen::Vector4d J = Eigen::Vector4d::Zero();
          for (int c = 0; c < P; ++c) J(c) = (val[1 + 2 * c] - val[2 + 2 * c]) / (2 * eps);
          const double e = val[0] - T[l][y * w + x];
          double wt = 1;
          if (g_align.sigma > 0) {
            const double sx = g_align.sigma * double(w), dx = double(x) - Kl(0, 2),
                         dy = double(y) - Kl(1, 2);
            wt = std::exp(-(dx * dx + dy * dy) / (2 * sx * sx));
          }
          if (g_align.huber > 0 && std::abs(e) > g_align.huber) wt *= g_align.huber / std::abs(e);
          A += wt * J * J.transpose(), g += wt * J * e;
        }
      if (P == 3) A(3, 3) = 1;
      const Eigen::Vector4d d = -(A + 1e-9 * Eigen::Matrix4d::Identity()).ldlt().solve(g);
      r += d.head<3>();
      z += d(3);
      if (d.norm() < 1e-6) break;
    }
  }
  return r;
}

static void standardise_pair(Tensor<float>& a, Tensor<float>& b) {
  const Index N = a.shape()[0], per = a.numel() / N;
  for (Index n = 0; n < N; ++n) {
    double s = 0, ss = 0;
    for (Tensor<float>* t : {&a, &b})
      for (Index i = 0; i < per; ++i) {
        const double x = t->data()[n * per + i];
        s += x, ss += x * x;
      }
    const double m = s / (2 * per), sd = std::sqrt(std::max(1e-12, ss / (2 * per) - m * m));
    for (Tensor<float>* t : {&a, &b})
      for (Index i = 0; i < per; ++i)
        t->data()[n * per + i] = float((t->data()[n * per + i] - m) / sd);
  }
}

int main(int argc, char** argv) {
  Opt o;
  o.root = argv[1];
  for (int i = 2; i < argc; ++i) {
    std::string a = argv[i];
    auto next = [&] { return std::string(argv[++i]); };
    if (a == "--steps")
      o.steps = std::stoi(next());
    else if (a == "--lr")
      o.lr = std::stod(next());
    else if (a == "--scale")
      o.scale = std::stod(next());
    else if (a == "--bn-eval")
      o.bn_eval = true;
    else if (a == "--std")
      o.standardise = true;
    else if (a == "--coord")
      o.coord = true;
    else if (a == "--rectify-gt")
      o.rectify = true;
    else if (a == "--two-pass")
      o.two_pass = true;
    else if (a == "--align-zoom")
      g_align.zoom = true;
    else if (a == "--align-sigma")
      g_align.sigma = std::stod(next());
    else if (a == "--align-huber")
      g_align.huber = std::stod(next());
    else if (a == "--align-shrink")
      g_align.shrink = std::stod(next());
    else if (a == "--align-direct")
      g_align.library = 1;
    else if (a == "--align-epipolar")
      g_align.library = 2;
    else if (a == "--lk")
      o.lk = true;
    else if (a == "--val")
      o.val = next();
    else if (a == "--diff")
      o.diff = true;
    else if (a == "-b")
      o.batch = std::stoi(next());
    else if (a == "--seed")
      o.seed = unsigned(std::stoi(next()));
    else if (a == "--eval-every")
      o.eval_every = std::stoi(next());
    else if (a == "--rot-w")
      o.rot_w = std::stod(next());
    else {
      std::fprintf(stderr, "unknown %s\n", a.c_str());
      return 2;
    }
  }
  data::DatasetOptions dopt;
  dopt.split = o.split, dopt.height = o.H, dopt.width = o.W, dopt.load_depth = false;
  const data::Dataset train = data::Dataset::open(o.root, dopt);
  dopt.split = o.val;
  const data::Dataset val = data::Dataset::open(o.root, dopt);
  data::LoaderOptions lopt;
  lopt.batch_size = o.batch, lopt.seed = o.seed;
  data::BatchLoader loader(train, lopt);

  nn::PoseResNet<float> net(1, 1000 + o.seed);
  {
    Rng rng(77 + o.seed);
    const Index extra = (o.coord ? 2 : 0) + (o.diff ? 1 : 0);
    if (extra) net.encoder = nn::ResNet18Encoder<float>(2 + extra, rng);
  }
  if (o.scale != 0.01) net.set_output_scale(o.scale);
  Tensor<float> coords, lk_rot;
  double lk_res_rot = 0, lk_gt_rot = 0, lk_pairs = 0;
  auto forward = [&](const Tensor<float>& tgt, const Tensor<float>& ref) {
    if (!o.coord && !o.diff) return net(Var<float>(tgt), Var<float>(ref));
    const Index N = tgt.shape()[0], H = tgt.shape()[2], W = tgt.shape()[3];
    std::vector<Var<float>> in{Var<float>(tgt), Var<float>(ref)};
    if (o.diff) {
      Tensor<float> d({N, 1, H, W});
      for (Index i = 0; i < d.numel(); ++i) d[i] = 4 * (ref[i] - tgt[i]);
      in.push_back(Var<float>(d));
    }
    if (o.coord) {
      Tensor<float> c({N, 2, H, W});
      for (Index n = 0; n < N; ++n)
        for (Index y = 0; y < H; ++y)
          for (Index x = 0; x < W; ++x) {
            c[((n * 2 + 0) * H + y) * W + x] = float(2.0 * x / (W - 1) - 1);
            c[((n * 2 + 1) * H + y) * W + x] = float(2.0 * y / (H - 1) - 1);
          }
      in.push_back(Var<float>(c));
    }
    return nn::PoseResNet<float>::head(net.net, net.encoder(concat_channels(in), net.mode)[4],
                                       net.output_scale);
  };
  std::vector<std::pair<std::string, Var<float>*>> params;
  net.visit("", [&](const std::string& n, nn::StateRef<float> s) {
    if (s.is_param()) params.push_back({n, s.param});
  });
  AdamOptions aopt;
  aopt.lr = o.lr;
  Adam<float> adam(params, aopt);

  // component weights: translations / 0.03 m, rotations / 0.02 rad
  const float wt = 1 / 0.03f, wr = float(o.rot_w) / 0.02f;
  auto pairs = [&](const data::Batch& b, Tensor<float>& tgt, Tensor<float>& ref,
                   Tensor<float>& gt) {
    tgt = stack({&b.thermal[0], &b.thermal[0]});
    ref = stack({&b.thermal[1], &b.thermal[2]});
    const Tensor<float> g1 = data::gt_relative_pose(b, 1), g2 = data::gt_relative_pose(b, 2);
    gt = Tensor<float>({2 * b.size(), 6});
    std::copy(g1.data(), g1.data() + g1.numel(), gt.data());
    std::copy(g2.data(), g2.data() + g2.numel(), gt.data() + g1.numel());
    if (o.rectify)
      for (Index n = 0; n < gt.shape()[0]; ++n) rectify(ref, b.K_T, gt, n, n % b.size());
    if (o.lk) {
      const Index HW = tgt.numel() / tgt.shape()[0];
      lk_rot = Tensor<float>(gt.shape());
      for (Index n = 0; n < gt.shape()[0]; ++n) {
        Eigen::Matrix3d Km;
        for (int i = 0; i < 9; ++i) Km(i / 3, i % 3) = b.K_T[(n % b.size()) * 9 + i];
        Eigen::Vector3d r;
        if (g_align.library) {
          AlignOptions ao;
          if (g_align.library == 2) ao.method = AlignMethod::Epipolar;
          r = data::euler_xyz(align_rotation(tgt.data() + n * HW, ref.data() + n * HW,
                                             tgt.shape()[2], tgt.shape()[3], Km, ao));
        } else {
          r = probe_align(tgt.data() + n * HW, ref.data() + n * HW, tgt.shape()[2], tgt.shape()[3],
                          Km);
        }
        if (g_align.shrink > 0)  // an angle near the alignment's error is shrunk towards none
          r *= r.squaredNorm() / (r.squaredNorm() + g_align.shrink * g_align.shrink);
        for (int c = 0; c < 3; ++c) lk_rot[n * 6 + 3 + c] = float(r(c));
        rectify(ref, b.K_T, lk_rot, n, n % b.size());
      }
      // the target becomes the residual motion
      const Tensor<float> g0 = gt;
      for (Index n = 0; n < gt.shape()[0]; ++n) {
        const Eigen::Matrix3d R1 =
            data::rotation_xyz(lk_rot[n * 6 + 3], lk_rot[n * 6 + 4], lk_rot[n * 6 + 5]);
        const Eigen::Matrix3d Rg = data::rotation_xyz(g0[n * 6 + 3], g0[n * 6 + 4], g0[n * 6 + 5]);
        const Eigen::Vector3d t =
            R1.transpose() * Eigen::Vector3d(g0[n * 6], g0[n * 6 + 1], g0[n * 6 + 2]);
        const Eigen::Vector3d e = data::euler_xyz(R1.transpose() * Rg);
        for (int c = 0; c < 3; ++c) gt[n * 6 + c] = float(t(c)), gt[n * 6 + 3 + c] = float(e(c));
        lk_pairs += 1;
        lk_res_rot += e.squaredNorm(),
            lk_gt_rot += Eigen::Vector3d(g0[n * 6 + 3], g0[n * 6 + 4], g0[n * 6 + 5]).squaredNorm();
      }
    }
    if (o.standardise && !o.two_pass) standardise_pair(tgt, ref);
  };
  // two-pass: returns the composed pose (values) and, through p1/p2, the passes' outputs
  auto two_pass = [&](const data::Batch& b, const Tensor<float>& tgt0, const Tensor<float>& ref0,
                      Var<float>& p1, Var<float>& p2) {
    Tensor<float> a = tgt0, r = ref0;
    if (o.standardise) standardise_pair(a, r);
    p1 = forward(a, r);
    Tensor<float> a2 = tgt0, r2 = ref0;
    const Tensor<float> v1 = p1.value();
    for (Index n = 0; n < v1.shape()[0]; ++n) rectify(r2, b.K_T, v1, n, n % b.size());
    if (o.standardise) standardise_pair(a2, r2);
    p2 = forward(a2, r2);
    const Tensor<float> v2 = p2.value();
    Tensor<float> out(v1.shape());
    for (Index n = 0; n < v1.shape()[0]; ++n) {
      const Eigen::Matrix3d R1 = data::rotation_xyz(v1[n * 6 + 3], v1[n * 6 + 4], v1[n * 6 + 5]);
      const Eigen::Matrix3d R2 = data::rotation_xyz(v2[n * 6 + 3], v2[n * 6 + 4], v2[n * 6 + 5]);
      const Eigen::Vector3d t = R1 * Eigen::Vector3d(v2[n * 6], v2[n * 6 + 1], v2[n * 6 + 2]);
      const Eigen::Vector3d e = data::euler_xyz(R1 * R2);
      for (int c = 0; c < 3; ++c) out[n * 6 + c] = float(t(c)), out[n * 6 + 3 + c] = float(e(c));
    }
    return out;
  };
  auto residual = [&](const Tensor<float>& gt, const Tensor<float>& v1) {
    Tensor<float> res(gt.shape());
    for (Index n = 0; n < gt.shape()[0]; ++n) {
      const Eigen::Matrix3d R1 = data::rotation_xyz(v1[n * 6 + 3], v1[n * 6 + 4], v1[n * 6 + 5]);
      const Eigen::Matrix3d Rg = data::rotation_xyz(gt[n * 6 + 3], gt[n * 6 + 4], gt[n * 6 + 5]);
      const Eigen::Vector3d t =
          R1.transpose() * Eigen::Vector3d(gt[n * 6], gt[n * 6 + 1], gt[n * 6 + 2]);
      const Eigen::Vector3d e = data::euler_xyz(R1.transpose() * Rg);
      for (int c = 0; c < 3; ++c) res[n * 6 + c] = float(t(c)), res[n * 6 + 3 + c] = float(e(c));
    }
    return res;
  };
  auto evaluate = [&](int step) {
    const Mode keep = net.mode;
    net.mode = Mode::Eval;
    double et = 0, zt = 0, er = 0, zr = 0, cos_num = 0, sign_ok = 0, cnt = 0;
    for (Index i = 0; i < val.size(); i += 5) {
      const data::Batch b = val.get(i);
      Tensor<float> tgt, ref, gt;
      pairs(b, tgt, ref, gt);
      Var<float> q1, q2;
      const Tensor<float> p =
          o.two_pass ? two_pass(b, tgt, ref, q1, q2) : forward(tgt, ref).value();
      for (Index n = 0; n < gt.shape()[0]; ++n) {
        double pt2 = 0, gt2 = 0, dot = 0;
        for (int c = 0; c < 6; ++c) {
          const double d = p[n * 6 + c] - gt[n * 6 + c], z = gt[n * 6 + c];
          (c < 3 ? et : er) += d * d;
          (c < 3 ? zt : zr) += z * z;
          if (c < 3) pt2 += p[n * 6 + c] * p[n * 6 + c], gt2 += z * z, dot += p[n * 6 + c] * z;
        }
        cos_num += dot / std::sqrt(std::max(1e-20, pt2 * gt2));
        sign_ok += (p[n * 6 + 2] > 0) == (gt[n * 6 + 2] > 0);
        cnt += 1;
      }
    }
    net.mode = keep;
    std::printf("step %4d  val trans err/zero %.3f  rot err/zero %.3f  tz sign %.3f  cos %.3f\n",
                step, std::sqrt(et / zt), std::sqrt(er / zr), sign_ok / cnt, cos_num / cnt);
    std::fflush(stdout);
  };
  evaluate(0);
  if (o.lk)
    std::printf("LK residual rotation / rotation (val): %.3f (RMS %.4f / %.4f rad)\n",
                std::sqrt(lk_res_rot / lk_gt_rot), std::sqrt(lk_res_rot / lk_pairs),
                std::sqrt(lk_gt_rot / lk_pairs));
  for (int s = 1; s <= o.steps; ++s) {
    const data::Batch b = loader.next();
    Tensor<float> tgt, ref, gt;
    pairs(b, tgt, ref, gt);
    net.mode = o.bn_eval ? Mode::Eval : Mode::Train;
    adam.zero_grad();
    Var<float> p, p2;
    if (o.two_pass)
      two_pass(b, tgt, ref, p, p2);
    else
      p = forward(tgt, ref);
    Tensor<float> w({1, 6}, std::vector<float>{wt, wt, wt, wr, wr, wr});
    Tensor<float> target = gt, wfull({gt.shape()[0], 6});
    for (Index n = 0; n < gt.shape()[0]; ++n)
      for (int c = 0; c < 6; ++c) {
        wfull[n * 6 + c] = w[c];
        target[n * 6 + c] = gt[n * 6 + c] * w[c];
      }
    const Var<float> d = mul(p, Var<float>(wfull)) - Var<float>(target);
    Var<float> loss = mean(square(d));
    if (o.two_pass) {
      const Tensor<float> res = residual(gt, p.value());
      Tensor<float> t2(res.shape());
      for (Index i = 0; i < res.numel(); ++i) t2[i] = res[i] * wfull[i];
      loss = loss + mean(square(mul(p2, Var<float>(wfull)) - Var<float>(t2)));
    }
    loss.backward();
    adam.step();
    if (s % 25 == 0) std::printf("  step %d loss %.4f\n", s, double(loss.value()[0]));
    if (s % o.eval_every == 0) evaluate(s);
  }
}
