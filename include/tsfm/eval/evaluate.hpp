// Evaluation of a DispResNet, and optionally a PoseResNet, on the sequences of a split in the
// prepared ViViD layout (reference-notes §6), and the results as a Markdown table (the layout of
// the paper's Table I) or JSON.
//
// - Input: each frame at the network resolution, as the Dataset makes it without augmentation
//   (thermal: opt.data.input, N_NC by default, normalised (x - 0.45) / 0.225; RGB for the RGB
//   baseline: rgb / 255, normalised the same way).
// - Depth: depth = 1 / disp at scale 0, resized to the GT's native resolution (data::resample:
//   bilinear with pixel centres at integers + 1/2 when enlarging, a triangle filter over the
//   footprint when shrinking, the identity when the sizes agree), then depth_errors. Depth, not
//   disparity, is resized. GT is Depth_T, the thermal camera's; RGB input is compared with it too
//   (the layout holds no RGB-camera depth), which assumes the two cameras nearly coincide.
// - Frames: the first max_frames frames of each sequence (0: all); depth on every frame_step-th
//   of them (0, k, 2k, ...) that has a Depth_T file; a frame whose GT holds no pixel in
//   (1e-3, cap] is skipped and counted.
// - Pose: the network on every consecutive pair (i, i + 1) of those frames; 5-frame snippets
//   start at frames 0, k, 2k, ...; the trajectory chains every pair. Needs poses_T.txt.
// - Means: depth over all images, pose ATE / RE over all snippets, trajectory ATE over sequences.
// Both nets run in eval mode under NoGradGuard, frames in batches of opt.batch; their modes are
// restored afterwards, also when an error is thrown.
#pragma once
#include <Eigen/Core>
#include <algorithm>
#include <array>
#include <cmath>
#include <cstdio>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "../core/error.hpp"
#include "../core/group.hpp"
#include "../core/scene.hpp"
#include "../core/tape.hpp"
#include "../core/tensor.hpp"
#include "../data/augment.hpp"
#include "../data/dataset.hpp"
#include "../data/frame.hpp"
#include "../data/layout.hpp"
#include "../data/pose.hpp"
#include "../geometry/derotate.hpp"
#include "../io/image.hpp"
#include "../io/npy.hpp"
#include "../nn/disp_resnet.hpp"
#include "../nn/module.hpp"
#include "../nn/pose_resnet.hpp"
#include "../ops/conv.hpp"
#include "../thermal/representation.hpp"
#include "depth_metrics.hpp"
#include "pose_metrics.hpp"

namespace tsfm::eval {

inline constexpr Index kSnippetLength = 5;

struct EvalOptions {
  data::DatasetOptions data;  // split, height, width, input representation, range (sequence_length,
                              // interval and augmentation are ignored)
  double depth_cap = scene_defaults(Scene::Indoor).depth_cap;  // metres (the scene type's)
  Index frame_step = 1;    // depth on every k-th frame; snippets start every k-th frame
  Index max_frames = 0;    // the first max_frames frames of each sequence; 0 = all
  bool rgb_input = false;  // the RGB baseline's networks take the RGB image
  Index batch = 4;         // frames per network call
  bool depth = true;       // false: pose only (the disp net is not run)
  bool derotate = false;   // the pose net takes derotated pairs (geometry/derotate.hpp)
};

// K of the network input: the sequence's intrinsics (thermal, or RGB for RGB input) scaled to
// the input size as the Dataset scales them, repeated (n, 3, 3).
inline Tensor<float> input_intrinsics(const data::Sequence& s, const EvalOptions& opt, Index n) {
  const int W = opt.data.width, H = opt.data.height;
  const data::FrameMap m = opt.rgb_input ? data::frame_map(s.rgb_width, s.rgb_height, W, H)
                                         : data::frame_map(s.thermal_width, s.thermal_height, W, H);
  const Eigen::Matrix3d K =
      data::transform_intrinsics(opt.rgb_input ? s.K_RGB : s.K_T, m.x, m.y, false, W);
  Tensor<float> out({n, 3, 3});
  for (Index b = 0; b < n; ++b)
    for (int i = 0; i < 9; ++i) out[b * 9 + i] = float(K(i / 3, i % 3));
  return out;
}

struct SequenceResult {
  std::string name;
  bool has_depth = false;  // some evaluated frame had a Depth_T file
  Index skipped = 0;       // frames with a Depth_T file but no GT pixel in (1e-3, cap]
  DepthMetrics depth, constant;
  bool has_pose = false;  // poses_T.txt present, a pose net given and at least two frames
  PoseMetrics pose;
};

struct EvalResult {
  std::vector<SequenceResult> sequences;
  DepthMetrics depth, constant;  // means over all images
  bool has_pose = false;
  PoseMetrics pose;  // ATE, RE: means over all snippets; trajectory_ate: mean over sequences
  double depth_cap = 0;
};

// The network input of frame f of s, (1, C, H, W) at opt.height × opt.width: C = 1 thermal
// (opt.input) or 3 RGB. An 8-bit thermal file (where allowed) gives its values / 255, as in the
// Dataset.
inline Tensor<float> frame_input(const data::Sequence& s, Index f, const data::DatasetOptions& opt,
                                 const thermal::ThermalRange& range, bool rgb) {
  const int H = opt.height, W = opt.width;
  if (rgb)
    return data::rgb_image(data::read_rgb_frame(s, f),
                           data::frame_map(s.rgb_width, s.rgb_height, W, H), opt.normalise_input);
  return data::thermal_image(data::read_thermal_frame(s, f, data::eight_bit_ok(opt)),
                             data::frame_map(s.thermal_width, s.thermal_height, W, H), opt.input,
                             range, opt.camera, opt.normalise_input, opt.input_norm);
}

namespace detail {

// (1, C, H, W) tensors stacked along N.
inline Tensor<float> stack(const std::vector<Tensor<float>>& xs) {
  const Shape& s = xs.front().shape();
  Tensor<float> out({static_cast<Index>(xs.size()), s[1], s[2], s[3]});
  for (std::size_t i = 0; i < xs.size(); ++i)
    std::copy(xs[i].data(), xs[i].data() + xs[i].numel(),
              out.data() + static_cast<Index>(i) * xs[i].numel());
  return out;
}

inline Index frames_in_span(const data::Sequence& s, const EvalOptions& opt) {
  return opt.max_frames > 0 ? std::min(s.size(), opt.max_frames) : s.size();
}

// The frames of s whose depth is evaluated.
inline std::vector<Index> depth_frames(const data::Sequence& s, const EvalOptions& opt) {
  std::vector<Index> fs;
  for (Index f = 0; f < frames_in_span(s, opt); f += opt.frame_step)
    if (s.has_depth[static_cast<std::size_t>(f)]) fs.push_back(f);
  return fs;
}

// Depth and constant-floor metrics of `frames` of s into out.
inline void evaluate_depth(nn::DispResNet<float>& disp, const data::Sequence& s,
                           const std::vector<Index>& frames, const EvalOptions& opt,
                           const thermal::ThermalRange& range, SequenceResult& out) {
  const int H = opt.data.height, W = opt.data.width;
  DepthAccumulator depth, constant;
  std::vector<float> pred, net_depth(static_cast<std::size_t>(H) * W);
  for (std::size_t a = 0; a < frames.size(); a += static_cast<std::size_t>(opt.batch)) {
    const std::size_t e = std::min(frames.size(), a + static_cast<std::size_t>(opt.batch));
    std::vector<Tensor<float>> xs;
    for (std::size_t i = a; i < e; ++i)
      xs.push_back(frame_input(s, frames[i], opt.data, range, opt.rgb_input));
    const Tensor<float> d = disp(Var<float>(stack(xs)), 1)[0].value();  // (B, 1, H, W)
    for (std::size_t i = a; i < e; ++i) {
      const std::string path = s.depth_path(frames[i]);
      const Tensor<float> gt = io::read_npy<float>(path);
      data::check_depth_shape(gt, s, path);  // the prediction is resized to the GT's size
      const int gh = int(gt.dim(0)), gw = int(gt.dim(1));
      const Index gn = static_cast<Index>(gh) * gw;
      pred.resize(static_cast<std::size_t>(gn));
      if (std::none_of(gt.data(), gt.data() + gn,
                       [&](float g) { return kept(g, opt.depth_cap); })) {
        ++out.skipped;
        continue;
      }
      const float* di = d.data() + static_cast<Index>(i - a) * H * W;
      for (std::size_t k = 0; k < net_depth.size(); ++k) net_depth[k] = 1.0f / di[k];
      data::resample(net_depth.data(), 1, H, W, false, pred.data(), gh, gw,
                     data::axis_map(W, gw, 0, 0), data::axis_map(H, gh, 0, 0), false);
      try {
        depth.add(depth_errors(gt.data(), pred.data(), gn, opt.depth_cap));
      } catch (const Error& err) {
        throw Error(tsfm::detail::cat("evaluate: ", s.name, " frame ", s.frames[frames[i]], ": ",
                                      err.what()));
      }
      constant.add(constant_depth_errors(gt.data(), gn, opt.depth_cap));
    }
  }
  out.depth = depth.mean();
  out.constant = constant.mean();
}

// Snippet and trajectory metrics of s into out.pose.
inline void evaluate_pose(nn::PoseResNet<float>& pose, const data::Sequence& s,
                          const EvalOptions& opt, const thermal::ThermalRange& range,
                          SequenceResult& out) {
  const Index span = frames_in_span(s, opt);
  std::vector<Eigen::Matrix4d> motions;  // [span - 1]: frame i -> i + 1
  Tensor<float> prev = frame_input(s, 0, opt.data, range, opt.rgb_input);
  for (Index a = 0; a + 1 < span; a += opt.batch) {
    const Index e = std::min(a + opt.batch, span - 1);  // pairs a .. e - 1
    std::vector<Tensor<float>> tgt{prev}, ref;
    for (Index f = a + 1; f <= e; ++f) {
      ref.push_back(frame_input(s, f, opt.data, range, opt.rgb_input));
      if (f < e) tgt.push_back(ref.back());
    }
    const Tensor<float> t = stack(tgt);
    Tensor<float> r = stack(ref), R;
    if (opt.derotate) {  // the net's motion is the residual; the pair's is R·residual
      const Tensor<float> K = input_intrinsics(s, opt, t.dim(0));
      R = align_rotations(t, r, K, derotation_options());
      r = rotate_images(r, K, R);
    }
    const Tensor<float> p = pose(Var<float>(t), Var<float>(r)).value();  // (B, 6)
    for (Index b = 0; b < p.dim(0); ++b) {
      data::Vec6 v;
      for (int k = 0; k < 6; ++k) v(k) = p[b * 6 + k];
      check(v.allFinite(), "evaluate: ", s.name, " frames ", s.frames[a + b], " -> ",
            s.frames[a + b + 1], ": the pose network's output is not finite");
      Eigen::Matrix4d m = data::pose_mat(v);  // = pose_vec2mat, in double
      if (opt.derotate) m = rotated_motion(R, b, m);
      motions.push_back(m);
    }
    prev = ref.back();
  }

  const auto gt_in = [&](Index first, Index count) {  // P_first⁻¹·P_i, i in [first, first + count)
    std::vector<Eigen::Matrix4d> g;
    for (Index i = first; i < first + count; ++i)
      g.push_back(data::relative_pose(s.poses[static_cast<std::size_t>(i)],
                                      s.poses[static_cast<std::size_t>(first)]));
    return g;
  };
  PoseAccumulator acc;
  for (Index a = 0; a + kSnippetLength <= span; a += opt.frame_step) {
    const std::vector<Eigen::Matrix4d> m(motions.begin() + a,
                                         motions.begin() + a + kSnippetLength - 1);
    acc.add(snippet_errors(gt_in(a, kSnippetLength), chain_poses(m)));
  }
  out.pose = acc.mean();
  out.pose.trajectory_ate = trajectory_ate(centres(gt_in(0, span)), centres(chain_poses(motions)));
  out.has_pose = true;
}

}  // namespace detail

// Runs the disp net (and the pose net when non-null, on sequences with poses_T.txt) over every
// sequence of opt.data.split under root. Sequences without Depth_T get no depth metrics
// (has_depth false); throws when depth is asked for and no evaluated frame has GT at all.
namespace detail {
// A SequenceResult's figures as doubles (the name aside), and back.
constexpr Index kSequenceFigures = 23;
inline void pack(const SequenceResult& r, double* v) {
  const DepthMetrics* ds[2] = {&r.depth, &r.constant};
  *v++ = r.has_depth, *v++ = double(r.skipped);
  for (const DepthMetrics* d : ds)
    for (double x :
         {d->abs_rel, d->sq_rel, d->rms, d->rms_log, d->a1, d->a2, d->a3, double(d->images)})
      *v++ = x;
  *v++ = r.has_pose;
  for (double x : {r.pose.ate, r.pose.re, double(r.pose.snippets), r.pose.trajectory_ate}) *v++ = x;
}
inline void unpack(const double* v, SequenceResult& r) {
  DepthMetrics* ds[2] = {&r.depth, &r.constant};
  r.has_depth = *v++ != 0, r.skipped = Index(*v++);
  for (DepthMetrics* d : ds) {
    for (double* x : {&d->abs_rel, &d->sq_rel, &d->rms, &d->rms_log, &d->a1, &d->a2, &d->a3})
      *x = *v++;
    d->images = Index(*v++);
  }
  r.has_pose = *v++ != 0;
  r.pose.ate = *v++, r.pose.re = *v++, r.pose.snippets = Index(*v++), r.pose.trajectory_ate = *v++;
}
}  // namespace detail

// group (data-parallel training): sequence i is evaluated on rank i mod size, and the results
// are shared before they are combined in sequence order, so every process gets the one-process
// result, bit for bit.
inline EvalResult evaluate(nn::DispResNet<float>& disp, nn::PoseResNet<float>* pose,
                           const std::string& root, const EvalOptions& opt,
                           Group* group = nullptr) {
  const data::DatasetOptions& d = opt.data;
  check(d.height > 0 && d.width > 0 && d.height % 32 == 0 && d.width % 32 == 0,
        "evaluate: height and width must be positive multiples of 32, got ", d.height, " x ",
        d.width);
  check(std::isfinite(opt.depth_cap) && opt.depth_cap > kMinDepth,
        "evaluate: depth_cap must be finite and above ", kMinDepth, " m, got ", opt.depth_cap);
  check(opt.frame_step >= 1, "evaluate: frame_step must be at least 1, got ", opt.frame_step);
  check(opt.max_frames >= 0, "evaluate: max_frames must be 0 (all) or positive, got ",
        opt.max_frames);
  check(opt.batch >= 1, "evaluate: batch must be at least 1, got ", opt.batch);
  const Index ch = opt.rgb_input ? 3 : 1;
  const char* input = opt.rgb_input ? "RGB" : "thermal";
  if (!opt.rgb_input)
    check(thermal::representation_channels(d.input) == 1,
          "evaluate: the network input must be a one-channel representation, got ",
          thermal::representation_name(d.input));
  if (opt.depth)
    check(disp.encoder.in_channels == ch, "evaluate: the DispResNet takes ",
          disp.encoder.in_channels, "-channel images, but ", input, " input has ", ch);
  if (pose)
    check(pose->image_channels == ch, "evaluate: the PoseResNet takes ", pose->image_channels,
          "-channel images, but ", input, " input has ", ch);

  std::vector<data::Sequence> seqs;
  for (const std::string& name : data::read_split(root, d.split))
    seqs.push_back(data::open_sequence(root + "/" + name, name, data::eight_bit_ok(d)));
  std::vector<std::vector<Index>> frames;
  bool any_gt = false;
  for (const data::Sequence& s : seqs) {
    frames.push_back(opt.depth ? detail::depth_frames(s, opt) : std::vector<Index>{});
    any_gt = any_gt || !frames.back().empty();
  }
  check(!opt.depth || any_gt, "evaluate: no evaluated frame of ", root, "/", d.split,
        " has Depth_T ground truth (evaluate pose only with depth = false)");
  const thermal::ThermalRange range = data::thermal_range(d);

  const nn::ModeGuard modes(Mode::Eval, &disp, pose);
  const NoGradGuard no_grad;
  const FixedConvWeights<float> fixed(pose ? nn::parameter_data<float>(disp, *pose)
                                           : nn::parameter_data<float>(disp));
  EvalResult r;
  r.depth_cap = opt.depth_cap;
  DepthAccumulator depth, constant;
  PoseAccumulator snippets;
  double trajectory = 0;
  Index trajectories = 0;
  const int ranks = group ? group->size() : 1, rank = group ? group->rank() : 0;
  std::vector<SequenceResult> results(seqs.size());
  for (std::size_t i = 0; i < seqs.size(); ++i) {
    const data::Sequence& s = seqs[i];
    SequenceResult& sr = results[i];
    sr.name = s.name;
    if (int(i % std::size_t(ranks)) != rank) continue;
    sr.has_depth = !frames[i].empty();
    if (sr.has_depth) detail::evaluate_depth(disp, s, frames[i], opt, range, sr);
    if (pose && s.has_poses() && detail::frames_in_span(s, opt) >= 2)
      detail::evaluate_pose(*pose, s, opt, range, sr);
  }
  if (ranks > 1) {  // the others' entries are zeros: the sum is each sequence's own figures
    const Index F = detail::kSequenceFigures;
    std::vector<double> v(seqs.size() * std::size_t(F), 0.0);
    for (std::size_t i = 0; i < seqs.size(); ++i)
      if (int(i % std::size_t(ranks)) == rank) detail::pack(results[i], v.data() + i * F);
    group->sum(v.data(), Index(v.size()));
    for (std::size_t i = 0; i < seqs.size(); ++i) detail::unpack(v.data() + i * F, results[i]);
  }
  for (SequenceResult& sr : results) {
    depth.add(sr.depth);
    constant.add(sr.constant);
    if (sr.has_pose) {
      snippets.add(sr.pose);
      trajectory += sr.pose.trajectory_ate;
      ++trajectories;
    }
    r.sequences.push_back(std::move(sr));
  }
  check(!opt.depth || depth.images() > 0, "evaluate: no evaluated frame has a GT pixel in (",
        kMinDepth, ", ", opt.depth_cap, "] m");
  r.depth = depth.mean();
  r.constant = constant.mean();
  r.has_pose = trajectories > 0;
  r.pose = snippets.mean();
  if (r.has_pose) r.pose.trajectory_ate = trajectory / static_cast<double>(trajectories);
  return r;
}

namespace detail {
inline std::string fixed(double v, int digits) {
  char b[64];
  std::snprintf(b, sizeof b, "%.*f", digits, v);
  return b;
}

inline std::string depth_row(const std::string& label, const DepthMetrics& m) {
  std::string row = "| " + label;
  for (double v : {m.abs_rel, m.sq_rel, m.rms, m.rms_log, m.a1, m.a2, m.a3})
    row += " | " + fixed(v, 3);
  return row + " |\n";
}

inline nlohmann::json depth_json(const DepthMetrics& m) {
  return {{"abs_rel", m.abs_rel}, {"sq_rel", m.sq_rel}, {"rms", m.rms}, {"rms_log", m.rms_log},
          {"a1", m.a1},           {"a2", m.a2},         {"a3", m.a3},   {"images", m.images}};
}

inline nlohmann::json pose_json(const PoseMetrics& m) {
  return {
      {"ate", m.ate}, {"re", m.re}, {"snippets", m.snippets}, {"trajectory_ate", m.trajectory_ate}};
}
}  // namespace detail

// Markdown: the depth table (one row per sequence, the mean, then the constant-depth floor), then
// the pose table, each when it was evaluated.
inline std::string format_table(const EvalResult& r, const std::string& method) {
  std::string t;
  if (r.depth.images > 0) {
    t += "**" + method + "**: depth, " + std::to_string(r.depth.images) +
         " images, GT in (0.001, " + detail::fixed(r.depth_cap, 0) +
         "] m, median-scaled\n\n"
         "| sequence | AbsRel | SqRel | RMS | RMSlog | δ<1.25 | δ<1.25² | δ<1.25³ |\n"
         "| --- | --- | --- | --- | --- | --- | --- | --- |\n";
    std::string floor;
    for (const SequenceResult& s : r.sequences) {
      if (s.depth.images == 0) {
        t += "| " + s.name + " (no GT depth) | – | – | – | – | – | – | – |\n";
        continue;
      }
      const std::string skipped =
          s.skipped > 0 ? " (" + std::to_string(s.skipped) + " frames without GT skipped)" : "";
      t += detail::depth_row(s.name + skipped, s.depth);
      floor += detail::depth_row("constant depth: " + s.name, s.constant);
    }
    t += detail::depth_row("mean", r.depth) + floor +
         detail::depth_row("constant depth: mean", r.constant);
  }
  if (!r.has_pose) return t;
  if (!t.empty()) t += "\n";
  t += "**" + method + "**: pose, " + std::to_string(kSnippetLength) +
       "-frame snippets (ATE m, RE rad), trajectory ATE after sim(3) alignment (m)\n\n"
       "| sequence | ATE | RE | snippets | trajectory ATE |\n"
       "| --- | --- | --- | --- | --- |\n";
  const auto row = [](const std::string& label, const PoseMetrics& m) {
    return "| " + label + " | " + detail::fixed(m.ate, 4) + " | " + detail::fixed(m.re, 4) + " | " +
           std::to_string(m.snippets) + " | " + detail::fixed(m.trajectory_ate, 4) + " |\n";
  };
  for (const SequenceResult& s : r.sequences)
    if (s.has_pose) t += row(s.name, s.pose);
  return t + row("mean", r.pose);
}

// The mean and the sample standard deviation (n - 1) of values; sd 0 for one value.
struct MeanSd {
  double mean = 0, sd = 0;
};

inline MeanSd mean_sd(const std::vector<double>& v) {
  check(!v.empty(), "mean_sd: no values");
  MeanSd m;
  for (double x : v) m.mean += x / static_cast<double>(v.size());
  if (v.size() > 1) {
    double ss = 0;
    for (double x : v) ss += (x - m.mean) * (x - m.mean);
    m.sd = std::sqrt(ss / static_cast<double>(v.size() - 1));
  }
  return m;
}

// The spread of several models' results on one split (a model trained with several seeds):
// each figure's mean and standard deviation over the models.
struct Spread {
  std::size_t models = 0;
  std::array<MeanSd, 7> depth, constant;  // AbsRel, SqRel, RMS, RMSlog, δ1, δ2, δ3
  bool has_pose = false;
  MeanSd ate, re;
};

inline Spread spread(const std::vector<EvalResult>& rs) {
  check(!rs.empty(), "spread: no results");
  Spread s;
  s.models = rs.size();
  s.has_pose = std::all_of(rs.begin(), rs.end(), [](const EvalResult& r) { return r.has_pose; });
  const auto figures = [](const DepthMetrics& m) {
    return std::array<double, 7>{m.abs_rel, m.sq_rel, m.rms, m.rms_log, m.a1, m.a2, m.a3};
  };
  for (std::size_t k = 0; k < 7; ++k) {
    std::vector<double> d, c;
    for (const EvalResult& r : rs)
      d.push_back(figures(r.depth)[k]), c.push_back(figures(r.constant)[k]);
    s.depth[k] = mean_sd(d);
    s.constant[k] = mean_sd(c);
  }
  if (s.has_pose) {
    std::vector<double> a, r;
    for (const EvalResult& x : rs) a.push_back(x.pose.ate), r.push_back(x.pose.re);
    s.ate = mean_sd(a);
    s.re = mean_sd(r);
  }
  return s;
}

// "0.147 ± 0.004".
inline std::string mean_sd_cell(const MeanSd& m, int digits) {
  return detail::fixed(m.mean, digits) + " ± " + detail::fixed(m.sd, digits);
}

// A Markdown row of a spread: the label, the 7 depth figures, ATE and RE, each mean ± sd (the
// constant depth's figures with `constant`, no pose then).
inline std::string spread_row(const std::string& label, const Spread& s, bool constant = false) {
  std::string t = "| " + label;
  for (const MeanSd& m : constant ? s.constant : s.depth) t += " | " + mean_sd_cell(m, 3);
  if (s.has_pose && !constant)
    t += " | " + mean_sd_cell(s.ate, 4) + " | " + mean_sd_cell(s.re, 4) + " |";
  else
    t += " | – | – |";
  return t;
}

inline nlohmann::json to_json(const Spread& s) {
  static const char* names[7] = {"abs_rel", "sq_rel", "rms", "rms_log", "a1", "a2", "a3"};
  nlohmann::json mean, sd, cmean, csd;
  for (std::size_t k = 0; k < 7; ++k) {
    mean[names[k]] = s.depth[k].mean, sd[names[k]] = s.depth[k].sd;
    cmean[names[k]] = s.constant[k].mean, csd[names[k]] = s.constant[k].sd;
  }
  nlohmann::json j = {{"models", s.models},
                      {"depth", {{"mean", mean}, {"sd", sd}}},
                      {"constant", {{"mean", cmean}, {"sd", csd}}},
                      {"has_pose", s.has_pose}};
  if (s.has_pose)
    j["pose"] = {{"ate", {{"mean", s.ate.mean}, {"sd", s.ate.sd}}},
                 {"re", {{"mean", s.re.mean}, {"sd", s.re.sd}}}};
  return j;
}

inline nlohmann::json to_json(const EvalResult& r) {
  nlohmann::json seqs = nlohmann::json::array();
  for (const SequenceResult& s : r.sequences) {
    nlohmann::json j = {{"name", s.name}, {"has_depth", s.has_depth}, {"has_pose", s.has_pose}};
    if (s.has_depth) {
      j["depth"] = detail::depth_json(s.depth);
      j["constant"] = detail::depth_json(s.constant);
      j["skipped"] = s.skipped;
    }
    if (s.has_pose) j["pose"] = detail::pose_json(s.pose);
    seqs.push_back(std::move(j));
  }
  nlohmann::json j = {{"depth_cap", r.depth_cap},
                      {"depth", detail::depth_json(r.depth)},
                      {"constant", detail::depth_json(r.constant)},
                      {"has_pose", r.has_pose},
                      {"sequences", std::move(seqs)}};
  if (r.has_pose) j["pose"] = detail::pose_json(r.pose);
  return j;
}

}  // namespace tsfm::eval
