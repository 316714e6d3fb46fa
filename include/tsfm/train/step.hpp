// One training step of the method: both networks on every view of a batch, the multi-spectral
// loss, backward, a finiteness guard, Adam. TrainModel holds the two networks under the
// prefixes "disp." and "pose." (for checkpoints; each network alone saves with PyTorch's names).
// Predictions follow the reference: the disparity net runs once per view (its batch-norm
// statistics are per view, as there), the pose net twice per reference, t → r and r → t.
// Derotated (TrainModel::derotate, geometry/derotate.hpp), each pair's rotation R is first found
// by direct alignment of the network inputs; the pose net then sees t and r resampled by R
// (r and t by Rᵀ) and predicts the residual motion, which the loss composes with R.
// With recomputation on, a network's activations are not kept through the loss: each call runs
// again during backward (core/recompute.hpp), trading a second forward for peak memory. The
// numbers are the same either way.
// Under a profiler (core/profile.hpp), Adam's update is the entry ("adam", step); the guard's
// copies and checks count as time outside ops.
// Data parallel (a Group, core/group.hpp): each process runs the step on its shard of the batch
// with the loss's batch reductions over the group's batch (and batch norm's statistics too with
// sync_bn), so the loss is the whole batch's on every process; the gradients, each the gradient
// of a process's share, are summed over the group in one flat buffer, so every process takes
// the same Adam step. The guard skips a step on every process when any one of them saw a
// non-finite value. Batch norm's running statistics are then rank 0's everywhere (as PyTorch's
// DistributedDataParallel broadcasts them; with sync_bn they are the same already).
#pragma once
#include <cmath>
#include <functional>
#include <string>
#include <vector>

#include "../core/group.hpp"
#include "../core/profile.hpp"
#include "../core/recompute.hpp"
#include "../data/dataset.hpp"
#include "../geometry/derotate.hpp"
#include "../loss/multispectral.hpp"
#include "../nn/disp_resnet.hpp"
#include "../nn/pose_resnet.hpp"
#include "../ops/conv.hpp"
#include "adam.hpp"

namespace tsfm::train {

// Which network calls of a step recompute their activations during backward.
enum class Recompute { None, Pose, All };

// The pose net's activations are recomputed by default: at 256 × 320, B = 4, mode MS, that takes
// the step's peak from 1.5 GB of tensors to 0.95 GB for four more pose forwards.
inline constexpr Recompute kDefaultRecompute = Recompute::Pose;

inline Recompute parse_recompute(const std::string& s) {
  if (s == "none") return Recompute::None;
  if (s == "pose") return Recompute::Pose;
  if (s == "all") return Recompute::All;
  throw Error("recompute: expected none, pose or all, got '" + s + "'");
}

inline const char* recompute_name(Recompute r) {
  return r == Recompute::None ? "none" : r == Recompute::Pose ? "pose" : "all";
}

struct TrainModel {
  nn::DispResNet<float> disp;
  nn::PoseResNet<float> pose;
  Recompute recompute = kDefaultRecompute;
  bool derotate = false;  // TrainConfig::derotate
  // Gradients kept after train_step (for a caller that reads them); by default the step frees
  // them once Adam has used them, so that they share the step's planned memory with the
  // activations instead of sitting beside the next forward pass.
  bool keep_gradients = false;
  // MS with a learned unit (TrainConfig::learn_unit): ln of the metres a network unit is, a
  // parameter of its own ("unit.log_scale"), visited only when learned.
  Var<float> log_unit;

  TrainModel() = default;
  TrainModel(Index image_channels, std::uint64_t seed)
      : disp(image_channels, seed), pose(image_channels, seed + 1) {}

  void set_mode(Mode m) { disp.mode = m, pose.mode = m; }
  template <class F>
  void visit(const std::string& p, F&& f) {
    disp.visit(p + "disp.", f);
    pose.visit(p + "pose.", f);
    if (log_unit.defined())
      f(p + "unit.log_scale", nn::StateRef<float>{&log_unit.mutable_value(), &log_unit});
  }
  // Starts learning the unit at `metres` a network unit.
  void learn_unit(double metres) {
    log_unit = Var<float>(Tensor<float>({1}, std::vector<float>{float(std::log(metres))}), true);
  }
};

// The network input of each view: thermal, or RGB for the RGB baseline.
inline const std::vector<Tensor<float>>& network_input(const data::Batch& b, loss::LossMode m) {
  return m == loss::LossMode::RGB ? b.rgb : b.thermal;
}

inline loss::LossInputs<float> loss_inputs(const data::Batch& b) {
  return {b.thermal_loss, b.rgb, b.K_T, b.K_RGB, b.T_T2RGB};
}

// With `fixed`, the depth net's weight transforms are handed back to it once the depth net's
// forward calls are done: its backward comes last (the tape runs the pose net's first, and with
// Recompute::Pose that is where a step's tensors peak), so they need not be held meanwhile; they
// are made again there, the same numbers, once a step.
inline loss::Predictions<float> predict(TrainModel& m, const data::Batch& b, loss::LossMode mode,
                                        int num_scales, FixedConvWeights<float>* fixed = nullptr) {
  const std::vector<Tensor<float>>& x = network_input(b, mode);
  loss::Predictions<float> p;
  const std::size_t scales = std::size_t(std::max(1, std::min(num_scales, 4)));
  // Run again during backward, after predict has returned: capture nothing local by reference.
  const auto disp = [&m, scales](const std::vector<Var<float>>& in) {
    return m.disp(in[0], static_cast<int>(scales));  // the other scales' heads are not run
  };
  const auto pose = [&m](const std::vector<Var<float>>& in) {
    return std::vector<Var<float>>{m.pose(in[0], in[1])};
  };
  for (const Tensor<float>& v : x) {
    const Var<float> in(v);
    p.disp.push_back(m.recompute == Recompute::All ? recompute<float>("disp_net", {in}, disp)
                                                   : disp({in}));
  }
  if (fixed) fixed->release(nn::parameter_data<float>(m.disp));
  const auto pose_of = [&](const Var<float>& a, const Var<float>& b) {
    return (m.recompute == Recompute::None ? pose({a, b})
                                           : recompute<float>("pose_net", {a, b}, pose))[0];
  };
  const Var<float> tgt(x[0]);
  const Tensor<float>& K = mode == loss::LossMode::RGB ? b.K_RGB : b.K_T;
  for (std::size_t r = 1; r < x.size(); ++r) {
    const Var<float> ref(x[r]);
    if (!m.derotate) {
      p.pose.push_back(pose_of(tgt, ref));
      p.pose_inv.push_back(pose_of(ref, tgt));
      continue;
    }
    Tensor<float> R = align_rotations(x[0], x[r], K, derotation_options()),
                  Ri = transpose_rotations(R);
    p.pose.push_back(pose_of(tgt, Var<float>(rotate_images(x[r], K, R))));
    p.pose_inv.push_back(pose_of(ref, Var<float>(rotate_images(x[0], K, Ri))));
    p.pose_rot.push_back(std::move(R));
    p.pose_inv_rot.push_back(std::move(Ri));
  }
  if (mode == loss::LossMode::MS) p.log_unit = m.log_unit;
  return p;
}

struct StepResult {
  bool applied = false;  // false: skipped by the guard, nothing changed
  std::string problem;   // why it was skipped
  double loss = 0, rec_T = 0, gc_T = 0, rec_V = 0, gc_V = 0, smooth = 0, valid_T = 0, valid_V = 0;
};

namespace detail {
template <class F>
void for_each_buffer(TrainModel& m, F&& f) {
  m.visit("", [&](const std::string& name, nn::StateRef<float> r) {
    if (!r.is_param()) f(name, *r.tensor);
  });
}
}  // namespace detail

// A step that cannot be taken (a non-finite loss or gradient) leaves parameters, batch-norm
// running statistics and Adam's state as they were.
namespace detail {
// The gradients of m's parameters, summed over g in place (one flat buffer, one sum).
inline void sum_gradients(TrainModel& m, Group& g) {
  thread_local std::vector<float> flat;
  std::size_t n = 0;
  m.visit("", [&](const std::string&, nn::StateRef<float> s) {
    if (s.is_param()) n += static_cast<std::size_t>(s.param->grad().numel());
  });
  flat.resize(n);
  std::size_t k = 0;
  m.visit("", [&](const std::string&, nn::StateRef<float> s) {
    if (!s.is_param()) return;
    const Tensor<float>& t = s.param->grad();
    std::copy(t.data(), t.data() + t.numel(), flat.data() + k);
    k += static_cast<std::size_t>(t.numel());
  });
  g.sum(flat.data(), static_cast<Index>(n));
  k = 0;
  m.visit("", [&](const std::string&, nn::StateRef<float> s) {
    if (!s.is_param()) return;
    Tensor<float>& t = s.param->mutable_grad();
    std::copy(flat.data() + k, flat.data() + k + t.numel(), t.data());
    k += static_cast<std::size_t>(t.numel());
  });
}

// Every tensor of m (parameters and buffers, by visit order) made root's on every process.
inline void broadcast_state(TrainModel& m, Group& g, int root, bool buffers_only) {
  m.visit("", [&](const std::string&, nn::StateRef<float> s) {
    if (buffers_only && s.is_param()) return;
    Tensor<float>& t = *s.tensor;
    g.broadcast(t.data(), static_cast<std::size_t>(t.numel()) * sizeof(float), root);
  });
}
}  // namespace detail

// after_backward, if given, sees the gradients before the guard does (a test's injected fault).
inline StepResult train_step(TrainModel& m, Adam<float>& opt, const data::Batch& b,
                             const loss::LossConfig& cfg, Group* group = nullptr,
                             bool sync_bn = false,
                             const std::function<void(TrainModel&)>& after_backward = {}) {
  // Every step makes the same tensors: from the second on, they lie where the first one's record
  // planned them (core/alloc_plan.hpp).
  const PlannedAllocations planned;
  std::vector<Tensor<float>> stats;
  detail::for_each_buffer(m, [&](const std::string&, Tensor<float>& t) { stats.push_back(t); });
  const auto restore = [&] {
    std::size_t k = 0;
    detail::for_each_buffer(m, [&](const std::string&, Tensor<float>& t) { t = stats[k++]; });
  };
  m.set_mode(Mode::Train);
  opt.zero_grad();
  profile::mark();  // the copies above are not the first op's forward
  StepResult r;
  {
    // The weights are fixed until opt.step(): each conv layer's transform is made once a step.
    FixedConvWeights<float> fixed(nn::parameter_data<float>(m.disp, m.pose));
    const BatchGroupScope batch_group(group, sync_bn);
    const loss::LossTerms<float> t = loss::multispectral_loss(
        predict(m, b, cfg.mode, cfg.num_scales, &fixed), loss_inputs(b), cfg);
    r.loss = double(t.total.value()[0]);
    r.rec_T = t.rec_T, r.gc_T = t.gc_T, r.rec_V = t.rec_V, r.gc_V = t.gc_V, r.smooth = t.smooth;
    r.valid_T = t.valid_T, r.valid_V = t.valid_V;
    if (group) {  // the shards are equal: the batch's fraction is the mean of theirs
      double v[2] = {r.valid_T, r.valid_V};
      group->sum(v, 2);
      r.valid_T = v[0] / group->size(), r.valid_V = v[1] / group->size();
    }
    // The loss is the whole batch's on every process: all skip here together.
    if (!std::isfinite(r.loss)) {
      restore();
      r.problem = "the loss is " + std::to_string(r.loss);
      return r;
    }
    t.total.backward();
  }
  if (group && group->size() > 1) detail::sum_gradients(m, *group);
  if (after_backward) after_backward(m);
  std::string bad;
  m.visit("", [&](const std::string& name, nn::StateRef<float> s) {
    if (bad.empty() && s.is_param() && !s.param->grad().vec().allFinite()) bad = name;
  });
  m.visit("", [&](const std::string& name, nn::StateRef<float> s) {
    if (bad.empty() && !s.is_param() && !s.tensor->vec().allFinite())
      bad = name + " (running statistics)";
  });
  const bool skip = group ? group->any(!bad.empty()) : !bad.empty();
  if (skip) {
    restore();
    opt.zero_grad();
    r.problem = bad.empty() ? "a non-finite running statistic on another rank"
                            : "a non-finite gradient in " + bad;
    return r;
  }
  {
    const profile::Scope timed("adam");
    opt.step();
  }
  if (!m.keep_gradients) opt.zero_grad();
  if (group && group->size() > 1) detail::broadcast_state(m, *group, 0, true);
  r.applied = true;
  return r;
}

// Stops a run after `limit` skipped steps in a row.
struct NanGuard {
  int limit = 5;
  int in_a_row = 0, total = 0;
  // True when the run must stop.
  bool record(bool applied) {
    if (applied) return in_a_row = 0, false;
    ++total;
    return ++in_a_row >= limit;
  }
};

}  // namespace tsfm::train
