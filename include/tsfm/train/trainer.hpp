// The training run behind tsfm-train: epochs of train_step over a ViViD-layout split, validation
// after each epoch (with GT: depth and pose metrics, the best model by AbsRel; without: the loss
// on fixed validation batches, the best by it; training itself never reads GT), a checkpoint
// every epoch and the best model, CSV logs, a NaN/Inf guard, and resume.
//
// Files under save_dir/name:
//   checkpoint.safetensors        everything a resume needs: both nets (disp.*, pose.*), Adam's
//                                 moments, step, epoch (train/checkpoint.hpp), with a content
//                                 hash; checkpoint.prev.safetensors is the epoch before, which a
//                                 resume falls back to when the newest is damaged or missing
//                                 (a damaged one is moved to checkpoint.damaged.safetensors)
//   run.lock                      the pid of the trainer running here: a second one refuses
//   dispnet_checkpoint.safetensors, exp_pose_checkpoint.safetensors
//                                 each net alone, PyTorch's state_dict names (loads there)
//   dispnet_model_best.safetensors, exp_pose_model_best.safetensors
//   validation.json               each epoch's validation figure (the best is taken over those
//                                 up to the resumed epoch), best.json: the best and its epoch
//   progress_log_full.csv         a row per step
//   progress_log_summary.csv      a row per epoch
//   curves.png                    the loss terms per step and the validation per epoch
//                                 (curves.hpp), after each epoch
//   run.json                      the settings the run's numbers depend on, by TrainConfig field
//                                 (TrainConfig::settings), and its thread count; a resume with
//                                 other settings is refused (ResumeRefused)
// All but the logs are written atomically. The logs are appended to and flushed; a resume cuts
// them back to the checkpoint's step, so rows written after it (and a torn last line after a
// kill) are dropped and written again, identically.
//
// Determinism: batch j is a pure function of (seed, j) (data/loader.hpp) and every kernel is
// deterministic for a thread count, so a run resumed from an epoch's checkpoint repeats the
// uninterrupted run's numbers exactly.
//
// Data parallel (a Group of processes, core/group.hpp; tsfm-train under mpirun): every process
// holds both networks, rank 0's weights from the start (broadcast after init, load or resume),
// and trains on its shard of each batch (TrainConfig.batch is the whole batch's size, split
// evenly), train_step summing the gradients. Rank 0 alone reads the checkpoint on resume, writes
// every file and reports events. Validation is split between the processes by batch or by
// sequence and reduced in the one-process order: its figures are the one-process figures. At
// each checkpoint the processes check that their weights are the same bits. When rank 0's
// reading or writing fails (a full disk, a damaged checkpoint, a refused resume), every rank
// stops at the same point: rank 0 throws its error and the others GroupStopped, which names it,
// instead of waiting for rank 0 in the next sum.
#pragma once
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <exception>
#include <filesystem>
#include <fstream>
#include <functional>
#include <nlohmann/json.hpp>
#include <optional>
#include <regex>
#include <sstream>
#include <string>
#include <vector>

#include "../core/scene.hpp"
#include "../data/loader.hpp"
#include "../eval/evaluate.hpp"
#include "../io/detail/file.hpp"
#include "../nn/module.hpp"
#include "../nn/weights.hpp"
#include "../ops/conv.hpp"  // MatmulPrecision
#include "../thermal/loss_image.hpp"
#include "checkpoint.hpp"
#include "curves.hpp"
#include "run_files.hpp"
#include "step.hpp"

namespace tsfm::train {

// Errors name a field as "TrainConfig.<field>" ("TrainConfig.loss.lambda_V"), the names that
// settings() and run.json use.
struct TrainConfig {
  std::string data;           // dataset root (prepared ViViD layout)
  std::string name = "tsfm";  // run name: the folder under save_dir
  std::string save_dir = "checkpoints";
  Scene scene = Scene::Indoor;  // the splits, τ and the GT depth cap (loss: its own preset)
  std::string camera = "a65";   // what the thermal counts mean (thermal::parse_camera)
  // The image the thermal loss sees (thermal/loss_image.hpp): raw (N_CC), rearranged or clahe;
  // the rearrangement's bins, and CLAHE's clip limit (< 0: the published one for the scene, 3
  // indoors and 2 outdoors)
  thermal::LossImage thermal_loss_image = thermal::LossImage::Raw;
  int rearrange_bins = 30;
  double clahe_clip = -1;
  loss::LossConfig loss;
  int epochs = 150;
  Index epoch_size = 400;  // steps an epoch; 0: one pass over the training split
  Index batch = 4;
  AdamOptions adam;
  double pose_lr_scale = 1;  // the pose network's lr is this times adam.lr (paper: 1)
  // MS: learn the unit of the visible terms (loss::Predictions::log_unit), starting at
  // loss.depth_unit metres, with Adam at learning rate unit_lr on its logarithm
  bool learn_unit = false;
  double unit_lr = 0.01;
  double pose_scale = nn::PoseResNet<float>::kReferenceScale;  // its output scale (paper: 0.01)
  // The pose net sees each pair derotated (geometry/derotate.hpp) and predicts the residual
  // motion; its weight files say so (nn::kDerotatedPoseKey)
  bool derotate = false;
  // How the thermal network input is normalised (thermal::InputNorm; RGB input keeps the fixed
  // one); both weight files say so when it is not the fixed one (nn::kInputNormKey)
  thermal::InputNorm input_norm = thermal::InputNorm::Fixed;
  std::uint64_t seed = 0;
  int sequence_length = 3, interval = 1;
  int height = 256, width = 320;
  bool augment = true;
  int print_freq = 10;
  bool with_gt = false;      // validate with GT depth and poses
  Index val_frame_step = 5;  // with GT: every k-th validation frame
  Index val_batches = 8;     // without GT: fixed validation batches
  std::string pretrained_disp, pretrained_pose, pretrained_encoder;
  bool resume = false;       // continue from save_dir/name/checkpoint.safetensors
  Index max_steps = 0;       // stop after this many steps in all (0: epochs × epoch_size)
  Index visible_warmup = 0;  // MS: steps with λV = 0 first
  Index visible_ramp = 0;    // MS: then λV rises linearly over this many steps
  double init_depth = 0;     // > 0: the depth net starts at this depth in m (disp bias)
  Index depth_warmup = 0;    // steps in which the depth net is frozen (the pose learns first)
  int max_bad_steps = 5;     // the NaN guard stops the run after this many in a row
  Recompute recompute = kDefaultRecompute;  // activations recomputed in backward: less memory
  bool sync_bn = false;  // data parallel: batch norm's statistics over the whole batch
  // The training steps' conv GEMMs: float, or bfloat16 operands with float sums and float master
  // weights (needs AVX512_BF16). Validation runs in float.
  MatmulPrecision precision = MatmulPrecision::Float32;

  std::string split(Split kind) const { return split_name(scene, kind); }
  // CLAHE's clip limit: the given one, or the scene's published one.
  double clahe_clip_setting() const {
    return clahe_clip < 0 ? thermal::LossImageOptions::of(thermal_loss_image, scene).clahe_clip
                          : clahe_clip;
  }
  // The loss image's options, CLAHE's clip resolved; an error names the field.
  thermal::LossImageOptions loss_image_options() const {
    thermal::LossImageOptions o = thermal::LossImageOptions::of(thermal_loss_image, scene);
    o.bins = rearrange_bins;
    o.clahe_clip = clahe_clip_setting();
    check(o.bins >= 2 && o.bins <= 4096, "TrainConfig.rearrange_bins: 2 to 4096 bins, got ",
          o.bins);
    check(std::isfinite(o.clahe_clip), "TrainConfig.clahe_clip: must be finite, got ",
          o.clahe_clip);
    return o;
  }
  std::string run_dir() const { return save_dir + "/" + name; }
  // The camera, parsed; an error names the field.
  thermal::Camera thermal_camera() const {
    try {
      return thermal::parse_camera(camera);
    } catch (const Error& e) { throw Error(std::string("TrainConfig.camera: ") + e.what()); }
  }
  // The camera as run.json records it: its canonical spelling ("tlinear:0.01"), or as given when
  // it does not parse (the run then stops at its start, naming it).
  std::string camera_setting() const {
    try {
      return thermal::camera_spec(thermal::parse_camera(camera));
    } catch (const Error&) { return camera; }
  }

  // The settings a run's numbers depend on, by field. Left out: what may change between a run's
  // parts without changing its numbers (epochs, max_steps, recompute, print_freq, max_bad_steps,
  // data, save_dir, name, resume) and what matters only at its start (pretrained_*, init_depth).
  nlohmann::ordered_json settings() const {
    const loss::LossConfig& l = loss;
    const ForwardWarpOptions& w = l.forward_warp;
    return {
        {"loss.mode", loss::mode_name(l.mode)},
        {"scene", scene_name(scene)},
        {"camera", camera_setting()},
        {"thermal_loss_image", thermal::loss_image_name(thermal_loss_image)},
        {"rearrange_bins", rearrange_bins},
        {"clahe_clip", clahe_clip_setting()},
        {"batch", batch},
        {"height", height},
        {"width", width},
        {"epoch_size", epoch_size},
        {"seed", seed},
        {"adam.lr", adam.lr},
        {"adam.beta1", adam.beta1},
        {"adam.beta2", adam.beta2},
        {"adam.weight_decay", adam.weight_decay},
        {"pose_lr_scale", pose_lr_scale},
        {"learn_unit", learn_unit},
        {"unit_lr", unit_lr},
        {"pose_scale", pose_scale},
        {"derotate", derotate},
        {"input_norm", thermal::input_norm_name(input_norm)},
        {"sequence_length", sequence_length},
        {"interval", interval},
        {"augment", augment},
        {"loss.num_scales", l.num_scales},
        {"loss.alpha", l.alpha},
        {"loss.beta", l.beta},
        {"loss.smooth", l.smooth},
        {"loss.lambda_T", l.lambda_T},
        {"loss.lambda_V", l.lambda_V},
        {"loss.gamma_T", l.gamma_T},
        {"loss.gamma_V", l.gamma_V},
        {"loss.with_ssim", l.with_ssim},
        {"loss.thr_mask", l.thr_mask},
        {"loss.rgb_mask", l.rgb_mask},
        {"loss.auto_mask", l.auto_mask},
        {"loss.detach_weight_mask", l.detach_weight_mask},
        {"loss.min_valid_fraction", l.min_valid_fraction},
        {"loss.forward_warp.mask_holes", w.mask_holes},
        {"loss.forward_warp.carried", w.carried == CarriedDepth::Visible ? "visible" : "thermal"},
        {"loss.forward_warp.depth_order", w.depth_order},
        {"loss.forward_warp.depth_order_sigma", w.depth_order_sigma},
        {"loss.forward_warp.detach_flow", w.detach_flow},
        {"loss.visible_grad", loss::visible_grad_name(l.visible_grad)},
        {"loss.depth_unit", l.depth_unit},
        {"loss.detach_visible_scale", l.detach_visible_scale},
        {"loss.visible_baseline", l.visible_baseline},
        {"depth_warmup", depth_warmup},
        {"visible_warmup", visible_warmup},
        {"visible_ramp", visible_ramp},
        {"with_gt", with_gt},
        {"val_frame_step", val_frame_step},
        {"val_batches", val_batches},
        {"precision", precision_name(precision)},
        {"sync_bn", sync_bn}};
  }
};

// One setting whose value in a run's run.json differs from the resuming config's.
struct SettingChange {
  std::string field;  // as TrainConfig::settings() names it
  nlohmann::ordered_json saved, now;
};

// Thrown on the ranks other than 0 when rank 0's reading or writing of the run's files failed;
// what() is rank 0's error.
class GroupStopped : public Error {
 public:
  explicit GroupStopped(const std::string& rank0_error)
      : Error("rank 0 stopped the run: " + rank0_error) {}
};

// A resume refused: the run was started with other settings. what() names each field with both
// values; message(show) writes each change as `show` does (a tool: by its flag).
class ResumeRefused : public Error {
 public:
  using Show = std::function<std::string(const SettingChange&)>;
  ResumeRefused(std::string run_json, std::vector<SettingChange> changed)
      : Error(text(run_json, changed, show_field)),
        path(std::move(run_json)),
        changes(std::move(changed)) {}
  std::string message(const Show& show) const { return text(path, changes, show); }

  static std::string show_value(const nlohmann::ordered_json& v) {
    return v.is_string() ? v.get<std::string>() : v.dump();
  }
  static std::string show_field(const SettingChange& c) {
    return "TrainConfig." + c.field + " " + show_value(c.saved) + " (now " + show_value(c.now) +
           ")";
  }

  std::string path;  // the run's run.json
  std::vector<SettingChange> changes;

 private:
  static std::string text(const std::string& path, const std::vector<SettingChange>& changes,
                          const Show& show) {
    std::string list;
    for (const SettingChange& c : changes) list += (list.empty() ? "" : ", ") + show(c);
    return "TrainConfig.resume: the run in " + path + " was started with " + list +
           ". Resume it with its own settings, or give a new TrainConfig.name to start another "
           "run.";
  }
};

// What the run reports as it goes; the CLI prints, tests listen.
struct TrainEvents {
  std::function<void(Index step, Index epoch, Index iter, Index epoch_size, const StepResult&,
                     double seconds)>
      on_step;
  std::function<void(Index epoch, const std::string& summary)> on_epoch;
  std::function<void(const std::string&)> on_message;
  // Hooks for tests and tools (the faults of docs/reliability.md): a step's batch before the step
  // (it may be changed), and the gradients after backward, before the guard looks at them.
  std::function<void(Index step, data::Batch&)> on_batch;
  std::function<void(Index step, TrainModel&)> on_gradients;
};

namespace detail {
// The changes from `saved` (a run's run.json) to `now`. A field the run's file lacks (written by a
// version without it) is not checked; so is one this version does not know, which `unknown` gets.
inline std::vector<SettingChange> setting_changes(const nlohmann::ordered_json& saved,
                                                  const nlohmann::ordered_json& now,
                                                  std::vector<std::string>& unknown) {
  std::vector<SettingChange> changes;
  for (const auto& [field, value] : saved.items()) {
    if (!now.contains(field)) {
      unknown.push_back(field);
    } else if (now[field] != value) {
      changes.push_back({field, value, now[field]});
    }
  }
  return changes;
}

inline std::string fmt(double v) {
  char b[32];
  std::snprintf(b, sizeof b, "%.6g", v);
  return b;
}

// The lines of a CSV whose first field (an integer step or epoch) is at most `last`, plus the
// header; a malformed line and everything after it are dropped.
inline std::string csv_upto(const std::string& path, const std::string& header, Index last,
                            int key_column) {
  std::string out = header + "\n";
  std::ifstream f(path);
  std::string line;
  bool first = true;
  while (std::getline(f, line)) {
    if (first) {
      first = false;
      if (line != header) return header + "\n";  // another layout: start over
      continue;
    }
    if (f.eof()) break;  // no newline: a torn last line
    std::stringstream ss(line);
    std::string cell;
    for (int c = 0; c <= key_column && std::getline(ss, cell, ','); ++c) {}
    char* end = nullptr;
    const long long k = std::strtoll(cell.c_str(), &end, 10);
    if (cell.empty() || *end != '\0' || k > last) break;
    out += line + "\n";
  }
  return out;
}

class CsvLog {
 public:
  CsvLog() = default;
  CsvLog(const std::string& path, const std::string& header, bool resume, Index last, int key)
      : path_(path) {
    io::detail::write_file_atomic(path, resume ? csv_upto(path, header, last, key) : header + "\n");
    out_.open(path, std::ios::app);
    check(bool(out_), path, ": cannot open for appending");
  }
  void row(const std::vector<std::string>& cells) {
    for (std::size_t i = 0; i < cells.size(); ++i) out_ << (i ? "," : "") << cells[i];
    out_ << "\n";
    out_.flush();
    const int e = errno;  // what the failed write set, if it failed
    check(bool(out_), path_, ": write failed (", io::detail::errno_text(e), ")");
  }

 private:
  std::string path_;
  std::ofstream out_;
};

inline const char* kFullHeader =
    "step,epoch,iter,loss,rec_T,gc_T,rec_V,gc_V,smooth,valid_T,valid_V,lambda_V,skipped";
// With a learned unit, its value in metres after each step as a last column.
inline std::string full_header(bool learn_unit) {
  return std::string(kFullHeader) + (learn_unit ? ",unit" : "");
}
inline std::string summary_header(bool with_gt) {
  return with_gt ? "epoch,step,train_loss,abs_rel,sq_rel,rms,rms_log,a1,a2,a3,ate,re,"
                   "const_abs_rel,skipped_steps,is_best"
                 : "epoch,step,train_loss,val_loss,val_rec_T,val_rec_V,skipped_steps,is_best";
}
}  // namespace detail

class Trainer {
 public:
  // The resume checkpoint under the run folder, and the generation before it.
  static constexpr const char* kCheckpoint = "checkpoint.safetensors";
  static constexpr const char* kPreviousCheckpoint = "checkpoint.prev.safetensors";

  // group: the processes training this model together (null: this one alone).
  Trainer(TrainConfig cfg, TrainEvents ev = {}, Group* group = nullptr)
      : cfg_(std::move(cfg)),
        ev_(std::move(ev)),
        group_(group && group->size() > 1 ? group : nullptr) {
    cfg_.loss.validate();
    check(cfg_.epochs >= 1, "TrainConfig.epochs must be at least 1, got ", cfg_.epochs);
    check(cfg_.batch >= 1, "TrainConfig.batch must be at least 1, got ", cfg_.batch);
    check(cfg_.batch % ranks() == 0, "TrainConfig.batch ", cfg_.batch, " does not split into ",
          ranks(), " equal shards, one a rank: give a multiple of ", ranks());
    check(cfg_.height % 32 == 0 && cfg_.width % 32 == 0 && cfg_.height > 0 && cfg_.width > 0,
          "TrainConfig.height and TrainConfig.width must be positive multiples of 32, got ",
          cfg_.height, " x ", cfg_.width);
    check(std::isfinite(cfg_.adam.lr) && cfg_.adam.lr > 0,
          "TrainConfig.adam.lr must be positive, got ", cfg_.adam.lr);
    check(std::isfinite(cfg_.pose_lr_scale) && cfg_.pose_lr_scale > 0,
          "TrainConfig.pose_lr_scale must be positive, got ", cfg_.pose_lr_scale);
    check(!cfg_.learn_unit || cfg_.loss.mode == loss::LossMode::MS,
          "TrainConfig.learn_unit: the unit is that of the visible terms of --mode MS, not ",
          loss::mode_name(cfg_.loss.mode));
    check(std::isfinite(cfg_.unit_lr) && cfg_.unit_lr > 0,
          "TrainConfig.unit_lr must be positive, got ", cfg_.unit_lr);
    check(std::isfinite(cfg_.pose_scale) && cfg_.pose_scale > 0,
          "TrainConfig.pose_scale must be positive, got ", cfg_.pose_scale);
    check(cfg_.init_depth <= 0 || cfg_.pretrained_disp.empty(),
          "TrainConfig.init_depth and TrainConfig.pretrained_disp both set the depth net; give "
          "one");
    check(cfg_.precision != MatmulPrecision::BFloat16 || bf16_matmul_supported(),
          "TrainConfig.precision bf16 ", bf16_missing(), ". Use f32.");
    check(cfg_.loss.mode != loss::LossMode::RGB || cfg_.input_norm == thermal::InputNorm::Fixed,
          "TrainConfig.input_norm ", thermal::input_norm_name(cfg_.input_norm),
          " normalises the thermal input; the RGB baseline (loss.mode RGB) takes RGB images. Use "
          "fixed.");
    const Index ch = cfg_.loss.mode == loss::LossMode::RGB ? 3 : 1;
    model_ = TrainModel(ch, cfg_.seed);
    model_.recompute = cfg_.recompute;
    model_.derotate = cfg_.derotate;
    if (!cfg_.pretrained_encoder.empty()) {
      nn::init_encoder_from_imagenet(model_.disp.encoder, cfg_.pretrained_encoder, ch);
      nn::init_encoder_from_imagenet(model_.pose.encoder, cfg_.pretrained_encoder, ch);
    }
    const auto same_input = [&](const io::SafeTensors& st, const std::string& path) {
      nn::check_input_norm(nn::input_norm_file(st, path), path, cfg_.input_norm,
                           "TrainConfig.input_norm is");
    };
    if (!cfg_.pretrained_disp.empty()) {
      const io::SafeTensors st = io::SafeTensors::read(cfg_.pretrained_disp);
      same_input(st, cfg_.pretrained_disp);
      nn::load_state<float>(model_.disp, st, cfg_.pretrained_disp);
    }
    if (cfg_.init_depth > 0) model_.disp.set_initial_depth(cfg_.init_depth);
    if (!cfg_.pretrained_pose.empty()) {
      const io::SafeTensors st = io::SafeTensors::read(cfg_.pretrained_pose);
      const bool derotated = nn::derotated_pose_file(st);
      check(derotated == cfg_.derotate, cfg_.pretrained_pose, ": a pose net trained ",
            derotated ? "on derotated pairs" : "on whole pairs", ", but TrainConfig.derotate is ",
            cfg_.derotate ? "on" : "off", " (they must match)");
      same_input(st, cfg_.pretrained_pose);
      nn::load_state<float>(model_.pose, st, cfg_.pretrained_pose);
    }
    model_.pose.set_output_scale(cfg_.pose_scale);  // the same function, reparametrised
    if (cfg_.learn_unit) model_.learn_unit(cfg_.loss.depth_unit);
    opt_ = std::make_unique<Adam<float>>(named_parameters<float>(model_), cfg_.adam);
    if (cfg_.pose_lr_scale != 1) opt_->scale_lr("pose.", cfg_.pose_lr_scale);
    if (cfg_.learn_unit) opt_->scale_lr("unit.", cfg_.unit_lr / cfg_.adam.lr);

    data::DatasetOptions d;
    d.split = cfg_.split(Split::Train);
    d.range = thermal::ThermalRange::of(cfg_.scene);
    d.camera = cfg_.thermal_camera();
    d.loss_image = cfg_.loss_image_options();
    d.height = cfg_.height, d.width = cfg_.width;
    d.sequence_length = cfg_.sequence_length, d.interval = cfg_.interval;
    d.augment = cfg_.augment;
    d.input_norm = cfg_.input_norm;
    d.load_depth = d.load_poses = false;  // training never reads GT
    train_ = std::make_unique<data::Dataset>(data::Dataset::open(cfg_.data, d));
    data::LoaderOptions lo;
    lo.batch_size = cfg_.batch;
    lo.seed = cfg_.seed;
    lo.shard = rank(), lo.shards = ranks();
    loader_ = std::make_unique<data::BatchLoader>(*train_, lo);
    if (cfg_.epoch_size <= 0) cfg_.epoch_size = loader_->batches_per_epoch();

    val_opt_ = d;
    val_opt_.split = cfg_.split(Split::Val);
    val_opt_.augment = false;
    val_opt_.load_depth = val_opt_.load_poses = cfg_.with_gt;
    check(std::filesystem::exists(cfg_.data + "/" + val_opt_.split), cfg_.data, "/", val_opt_.split,
          ": no validation split");
    if (group_) detail::broadcast_state(model_, *group_, 0, false);
  }

  int rank() const { return group_ ? group_->rank() : 0; }
  int ranks() const { return group_ ? group_->size() : 1; }

  TrainModel& model() { return model_; }
  const TrainConfig& config() const { return cfg_; }

  // λV at a step (the warm-up and ramp schedule).
  double lambda_V(Index step) const {
    if (cfg_.loss.mode != loss::LossMode::MS) return cfg_.loss.lambda_V;
    if (step < cfg_.visible_warmup) return 0;
    if (cfg_.visible_ramp <= 0) return cfg_.loss.lambda_V;
    const double f = double(step - cfg_.visible_warmup + 1) / double(cfg_.visible_ramp);
    return cfg_.loss.lambda_V * std::min(1.0, f);
  }

  // Runs to the end (or max_steps). Returns the number of steps taken in this call.
  Index run() {
    namespace fs = std::filesystem;
    const bool writer = rank() == 0;
    const std::string dir = cfg_.run_dir();
    io::detail::LockFile lock;  // held to the end of the run
    TrainState st;
    const std::string settings = dir + "/run.json";
    std::optional<detail::CsvLog> full, summary;
    as_writer([&] {
      open_run_dir(dir, lock);
      if (cfg_.resume) {
        check_settings(settings);
        st = resume_state(dir + "/" + kCheckpoint, dir + "/" + kPreviousCheckpoint);
        read_history(dir + "/validation.json", st.epoch);
      } else {
        const nlohmann::ordered_json j{
            {"settings", cfg_.settings()}, {"threads", max_threads()}, {"ranks", ranks()}};
        io::detail::write_file_atomic(settings, j.dump(1) + "\n");
      }
      full.emplace(dir + "/progress_log_full.csv", detail::full_header(cfg_.learn_unit),
                   cfg_.resume, st.step, 0);
      summary.emplace(dir + "/progress_log_summary.csv", detail::summary_header(cfg_.with_gt),
                      cfg_.resume, st.epoch, 0);
    });
    if (cfg_.resume) {
      if (group_) broadcast_training_state(st);
      say("resumed from " + dir + "/" + kCheckpoint + " at step " + std::to_string(st.step) +
          ", epoch " + std::to_string(st.epoch));
    }
    const Index total = cfg_.max_steps > 0 ? cfg_.max_steps : Index(cfg_.epochs) * cfg_.epoch_size;
    loader_->seek(std::uint64_t(st.step));
    NanGuard guard{cfg_.max_bad_steps};
    Index taken = 0;
    double epoch_loss = 0;
    Index epoch_steps = 0;
    int skipped_epoch = 0;
    const auto t0 = std::chrono::steady_clock::now();
    while (st.step < total && st.epoch < cfg_.epochs) {
      data::Batch b = loader_->next();
      if (ev_.on_batch) ev_.on_batch(st.step, b);
      const double lambda = lambda_V(st.step);
      const StepResult r = take_step(st.step, b);
      const Index iter = st.step % cfg_.epoch_size;
      ++st.step, ++taken;
      if (r.applied) {
        epoch_loss += r.loss;
        ++epoch_steps;
      } else {
        ++skipped_epoch;
        say("step " + std::to_string(st.step) + " skipped: " + r.problem);
      }
      as_writer([&] {
        std::vector<std::string> cells{
            std::to_string(st.step), std::to_string(st.epoch), std::to_string(iter + 1),
            detail::fmt(r.loss),     detail::fmt(r.rec_T),     detail::fmt(r.gc_T),
            detail::fmt(r.rec_V),    detail::fmt(r.gc_V),      detail::fmt(r.smooth),
            detail::fmt(r.valid_T),  detail::fmt(r.valid_V),   detail::fmt(lambda),
            r.applied ? "0" : "1"};
        if (cfg_.learn_unit) cells.push_back(detail::fmt(unit_metres()));
        full->row(cells);
      });
      if (ev_.on_step && writer)
        ev_.on_step(st.step, st.epoch, iter + 1, cfg_.epoch_size, r,
                    std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
      check(!guard.record(r.applied), "training stopped: ", guard.in_a_row,
            " steps in a row had a non-finite loss or gradient (last: ", r.problem,
            "). The last good checkpoint is ", dir, "/checkpoint.safetensors");
      if (st.step % cfg_.epoch_size == 0 || st.step == total) {
        ++st.epoch;
        end_epoch(st, summary ? &*summary : nullptr,
                  epoch_steps ? epoch_loss / double(epoch_steps) : 0, skipped_epoch);
        epoch_loss = 0, epoch_steps = 0, skipped_epoch = 0;
      }
    }
    return taken;
  }

  // Times n steps as run() takes them after a run's first `warmup`, each one profile::Session of
  // the profiler returned (the batch's loading, on the loader's thread, is outside them), and
  // writes nothing: no run folder, log or checkpoint. The warm-up steps are not timed: the first
  // step is recorded to plan the step's memory and the second faults that memory in
  // (core/alloc_plan.hpp), and neither is what the run's later steps cost. The model and Adam's
  // state are left warmup + n steps on.
  profile::Profiler profile(Index n, Index warmup = 2) {
    check(n >= 1, "Trainer::profile: needs at least 1 step, got ", n);
    check(warmup >= 0, "Trainer::profile: warm-up steps must be at least 0, got ", warmup);
    profile::Profiler p;
    loader_->seek(0);
    for (Index step = 0; step < warmup + n; ++step) {
      const data::Batch b = loader_->next();
      std::optional<profile::Session> timed;
      if (step >= warmup) timed.emplace(p);
      const StepResult r = take_step(step, b);
      timed.reset();
      if (!r.applied) say("step " + std::to_string(step + 1) + " skipped: " + r.problem);
    }
    return p;
  }

  // Validation without GT: the mean loss over the first val_batches validation batches, nets in
  // eval mode (their modes given back after it, also on an error). Returns {loss, rec_T, rec_V}.
  std::array<double, 3> validation_loss() {
    data::Dataset ds = data::Dataset::open(cfg_.data, val_opt_);
    data::LoaderOptions lo;
    lo.batch_size = std::min<Index>(cfg_.batch, ds.size());
    lo.shuffle = false;
    lo.background = false;
    data::BatchLoader vl(ds, lo);
    const Index n = std::min<Index>(cfg_.val_batches, vl.batches_per_epoch());
    NoGradGuard ng;
    const FixedConvWeights<float> fixed(nn::parameter_data<float>(model_.disp, model_.pose));
    const nn::ModeGuard eval_mode(Mode::Eval, &model_.disp, &model_.pose);
    // Batch j on rank j mod ranks; each batch's figures summed over the group (the others add
    // zeros, exactly), then added up in batch order: the one-process sums, bit for bit.
    std::vector<double> per(static_cast<std::size_t>(3 * n), 0.0);
    for (Index j = rank(); j < n; j += ranks()) {
      const data::Batch b = vl.batch(std::uint64_t(j));
      const loss::LossTerms<float> t = loss::multispectral_loss(
          predict(model_, b, cfg_.loss.mode, cfg_.loss.num_scales), loss_inputs(b), cfg_.loss);
      per[static_cast<std::size_t>(3 * j)] = double(t.total.value()[0]);
      per[static_cast<std::size_t>(3 * j + 1)] = t.rec_T;
      per[static_cast<std::size_t>(3 * j + 2)] = t.rec_V;
    }
    if (group_) group_->sum(per.data(), 3 * n);
    std::array<double, 3> s{0, 0, 0};
    for (Index j = 0; j < n; ++j)
      for (int k = 0; k < 3; ++k) s[k] += per[static_cast<std::size_t>(3 * j + k)] / double(n);
    return s;
  }

  // The visible terms' unit in metres: learned, or loss.depth_unit.
  double unit_metres() const {
    return model_.log_unit.defined() ? std::exp(double(model_.log_unit.value()[0]))
                                     : cfg_.loss.depth_unit;
  }

  eval::EvalResult validate_with_gt() {
    eval::EvalOptions eo;
    eo.data = val_opt_;
    eo.depth_cap = scene_defaults(cfg_.scene).depth_cap;
    eo.frame_step = cfg_.val_frame_step;
    eo.rgb_input = cfg_.loss.mode == loss::LossMode::RGB;
    eo.derotate = cfg_.derotate;
    return eval::evaluate(model_.disp, &model_.pose, cfg_.data, eo, group_);
  }

 private:
  void say(const std::string& s) {
    if (ev_.on_message && rank() == 0) ev_.on_message(s);
  }

  // Rank 0's step, epoch, weights, running statistics and Adam state on every process.
  void broadcast_training_state(TrainState& st) {
    std::int64_t v[3] = {st.step, st.epoch, opt_->steps()};
    group_->broadcast(v, sizeof v, 0);
    st.step = v[0], st.epoch = v[1];
    opt_->set_steps(v[2]);
    detail::broadcast_state(model_, *group_, 0, false);
    for (auto& slot : opt_->slots())
      for (Tensor<float>* t : {&slot.exp_avg, &slot.exp_avg_sq})
        group_->broadcast(t->data(), static_cast<std::size_t>(t->numel()) * sizeof(float), 0);
  }

  // Every process's parameters and running statistics are rank 0's, bit for bit (a hash of them
  // compared), or the run stops: the processes would train different models from here.
  void check_same_weights(const TrainState& st) {
    std::uint64_t h = 1469598103934665603ull;  // FNV-1a over the bytes, in visit order
    model_.visit("", [&](const std::string&, nn::StateRef<float> s) {
      const auto* p = reinterpret_cast<const unsigned char*>(s.tensor->data());
      for (std::size_t i = 0; i < static_cast<std::size_t>(s.tensor->numel()) * sizeof(float); ++i)
        h = (h ^ p[i]) * 1099511628211ull;
    });
    std::uint64_t root = h;
    group_->broadcast(&root, sizeof root, 0);
    const bool differ = group_->any(root != h);
    check(!differ, "data parallel: after step ", st.step, ", ",
          root != h ? "the weights of rank " + std::to_string(rank()) : "another rank's weights",
          " differ from rank 0's (a hash of their bytes); stopping");
  }

  // The step at index `step` of a run on batch b: λV's schedule, the depth net's warm-up.
  StepResult take_step(Index step, const data::Batch& b) {
    loss::LossConfig lc = cfg_.loss;
    lc.lambda_V = lambda_V(step);
    if (lc.mode == loss::LossMode::MS && lc.lambda_V == 0) lc.mode = loss::LossMode::T;
    opt_->freeze("disp.", step < cfg_.depth_warmup);
    const MatmulPrecisionGuard precision(cfg_.precision);
    std::function<void(TrainModel&)> after_backward;
    if (ev_.on_gradients) after_backward = [&](TrainModel& m) { ev_.on_gradients(step, m); };
    return train_step(model_, *opt_, b, lc, group_, cfg_.sync_bn, after_backward);
  }

  // Runs f on rank 0 alone (on the one process without a group) and lets every rank know how it
  // went: when it threw, rank 0 rethrows its error and the others throw GroupStopped with its
  // text, so that a failed read or write of the run's files stops every rank here rather than
  // leaving the others waiting for rank 0 in the next sum. One agreement (and a broadcast of the
  // text when it failed).
  template <class F>
  void as_writer(F&& f) {
    if (!group_) return f();
    std::exception_ptr error;
    std::string what;
    if (rank() == 0) try {
        f();
      } catch (const std::exception& e) {
        error = std::current_exception(), what = e.what();
      } catch (...) {
        error = std::current_exception(), what = "an exception that is not a std::exception";
      }
    if (!group_->any(bool(error))) return;
    std::uint64_t n = what.size();
    group_->broadcast(&n, sizeof n, 0);
    what.resize(std::size_t(n));
    group_->broadcast(what.data(), std::size_t(n), 0);
    if (error) std::rethrow_exception(error);
    throw GroupStopped(what);
  }

  // The run folder, created if missing and locked against a second trainer; a folder that cannot
  // be written is refused here, before the first step.
  void open_run_dir(const std::string& dir, io::detail::LockFile& lock) {
    std::error_code ec;
    std::filesystem::create_directories(dir, ec);
    check(!ec, "TrainConfig.save_dir: cannot create the run folder ", dir, " (", ec.message(), ")");
    std::string holder;
    bool locked;
    try {
      locked = lock.lock(dir + "/run.lock", holder);
    } catch (const Error& e) {
      throw Error(tsfm::detail::cat("TrainConfig.save_dir: the run folder ", dir,
                                    " cannot be written: ", e.what()));
    }
    check(locked, dir, ": another trainer (pid ", holder,
          ") is running in this run folder (its lock: ", dir,
          "/run.lock). Wait for it to end, or give another TrainConfig.name");
    // With the lock held, a temporary file here (<name>.tmp.<pid>.<n>, io/detail/file.hpp) is a
    // killed trainer's unfinished write.
    static const std::regex temporary(R"(.*\.tmp\.[0-9]+\.[0-9]+)");
    int stale = 0;
    for (const auto& e : std::filesystem::directory_iterator(dir, ec))
      if (std::regex_match(e.path().filename().string(), temporary) &&
          std::filesystem::remove(e.path(), ec))
        ++stale;
    if (stale)
      say("removed " + std::to_string(stale) + " temporary file" + (stale == 1 ? "" : "s") +
          " of an interrupted write in " + dir);
    // A new run in a folder that holds another run's checkpoints: they would be resumed under
    // this run's settings after a kill, so they go now.
    if (!cfg_.resume)
      for (const char* f : {kCheckpoint, kPreviousCheckpoint})
        if (std::filesystem::remove(dir + "/" + f, ec))
          say("a new run in " + dir + " (no TrainConfig.resume): removed the earlier run's " + f);
  }

  // The state of the newest readable checkpoint generation: `ck`, or else `prev` (the one
  // before, which the run keeps), saying so.
  TrainState resume_state(const std::string& ck, const std::string& prev) {
    namespace fs = std::filesystem;
    check(fs::exists(ck) || fs::exists(prev), "TrainConfig.resume: no checkpoint at ", ck);
    std::string why = ck + ": missing";
    if (fs::exists(ck)) {
      // A file that cannot be opened is not damaged: that error stands, nothing falls back.
      if (::access(ck.c_str(), R_OK) != 0) {
        const int e = errno;
        throw Error(tsfm::detail::cat("TrainConfig.resume: ", ck, ": cannot open for reading (",
                                      io::detail::errno_text(e), ")"));
      }
      try {
        return load_checkpoint(ck, model_, *opt_);
      } catch (const Error& e) { why = e.what(); }
    }
    check(fs::exists(prev), "TrainConfig.resume: ", why, " (and no previous generation ", prev,
          " to fall back to)");
    TrainState s;
    try {
      s = load_checkpoint(prev, model_, *opt_);
    } catch (const Error& e) {
      throw Error(tsfm::detail::cat("TrainConfig.resume: ", why,
                                    "; the previous generation too: ", e.what()));
    }
    std::string kept;
    if (fs::exists(ck)) {  // out of the way, so that the next save does not make it `prev`
      const std::string damaged = fs::path(ck).replace_extension(".damaged.safetensors").string();
      std::error_code ec;
      fs::rename(ck, damaged, ec);
      check(!ec, damaged, ": cannot move the damaged checkpoint aside (", ec.message(), ")");
      kept = "; the damaged one is kept as " + damaged;
    }
    say(why + "; falling back to the previous generation " + prev + " (step " +
        std::to_string(s.step) + ")" + kept);
    return s;
  }

  // Refuses a resume with settings other than the run's (run.json); says so when the thread count
  // differs, which is allowed: the numbers then differ from an uninterrupted run's by rounding.
  void check_settings(const std::string& path) {
    if (!std::filesystem::exists(path)) {
      say("no " + path + ": the run's settings cannot be checked against this command's");
      return;
    }
    const RunFile j = parse_run_file(io::detail::read_text(path, kMaxRunFile, "run file"), path);
    std::vector<std::string> unknown;
    std::vector<SettingChange> changes =
        detail::setting_changes(j.settings, cfg_.settings(), unknown);
    if (!changes.empty()) throw ResumeRefused(path, std::move(changes));
    if (!unknown.empty())
      say(path + ": " + std::to_string(unknown.size()) + " of the run's settings (" + unknown[0] +
          (unknown.size() > 1 ? ", ..." : "") + ") are unknown to this version and not checked");
    const int was = j.ranks;
    if (was != ranks())
      say("the run used " + std::to_string(was) + " rank" + (was == 1 ? "" : "s") + ", this part " +
          std::to_string(ranks()) +
          (cfg_.sync_bn ? ": with synchronised batch norm its numbers differ from an "
                          "uninterrupted run's by rounding"
                        : ": batch norm's statistics are now taken over shards of another size, "
                          "so its numbers differ from an uninterrupted run's"));
    const int threads = j.threads;
    if (threads != max_threads())
      say("the run used " + std::to_string(threads) + " thread" + (threads == 1 ? "" : "s") +
          ", this part " + std::to_string(max_threads()) +
          ": its numbers differ from an uninterrupted run's by rounding");
  }

  // The validation history up to `epoch` (later entries were written after the checkpoint).
  void read_history(const std::string& path, Index epoch) {
    history_ = nlohmann::json::array();
    if (!std::filesystem::exists(path)) return;
    history_ = parse_history(io::detail::read_text(path, kMaxRunFile, "validation file"), path,
                             std::int64_t(epoch));
    for (const auto& e : history_) best_ = std::min(best_, e["value"].get<double>());
  }

  void end_epoch(const TrainState& st, detail::CsvLog* summary, double train_loss, int skipped) {
    const std::string dir = cfg_.run_dir();
    std::vector<std::string> row{std::to_string(st.epoch), std::to_string(st.step),
                                 detail::fmt(train_loss)};
    double figure;
    std::string text;
    if (cfg_.with_gt) {
      const eval::EvalResult e = validate_with_gt();
      figure = e.depth.abs_rel;
      const auto& d = e.depth;
      for (double v :
           {d.abs_rel, d.sq_rel, d.rms, d.rms_log, d.a1, d.a2, d.a3, e.has_pose ? e.pose.ate : 0.0,
            e.has_pose ? e.pose.re : 0.0, e.constant.abs_rel})
        row.push_back(detail::fmt(v));
      text = "AbsRel " + detail::fmt(d.abs_rel) + " (constant " + detail::fmt(e.constant.abs_rel) +
             ") δ1 " + detail::fmt(d.a1);
      if (e.has_pose) text += " ATE " + detail::fmt(e.pose.ate) + " RE " + detail::fmt(e.pose.re);
    } else {
      const auto v = validation_loss();
      figure = v[0];
      for (double x : v) row.push_back(detail::fmt(x));
      text = "validation loss " + detail::fmt(v[0]);
    }
    if (cfg_.learn_unit) text += " unit " + detail::fmt(unit_metres()) + " m";
    if (group_) check_same_weights(st);
    as_writer([&] {
      const bool best = std::isfinite(figure) && figure < best_;
      if (std::isfinite(figure)) history_.push_back({{"epoch", st.epoch}, {"value", figure}});
      io::detail::write_file_atomic(dir + "/validation.json", history_.dump(1) + "\n");
      row.push_back(std::to_string(skipped));
      row.push_back(best ? "1" : "0");
      // Weights first, the resume checkpoint last: a kill between them resumes from the previous
      // epoch, which rewrites these files identically.
      std::map<std::string, std::string> disp_meta, pose_meta;
      if (cfg_.input_norm != thermal::InputNorm::Fixed)
        disp_meta[nn::kInputNormKey] = pose_meta[nn::kInputNormKey] =
            thermal::input_norm_name(cfg_.input_norm);
      if (cfg_.derotate) pose_meta[nn::kDerotatedPoseKey] = "1";
      nn::save_state<float>(model_.disp, dir + "/dispnet_checkpoint.safetensors", disp_meta);
      nn::save_state<float>(model_.pose, dir + "/exp_pose_checkpoint.safetensors", pose_meta);
      if (best) {
        best_ = figure;
        nn::save_state<float>(model_.disp, dir + "/dispnet_model_best.safetensors", disp_meta);
        nn::save_state<float>(model_.pose, dir + "/exp_pose_model_best.safetensors", pose_meta);
        const nlohmann::json j{{"value", figure},
                               {"metric", cfg_.with_gt ? "abs_rel" : "val_loss"},
                               {"epoch", st.epoch},
                               {"step", st.step}};
        io::detail::write_file_atomic(dir + "/best.json", j.dump(2) + "\n");
      }
      summary->row(row);
      save_checkpoint(dir + "/" + kCheckpoint, model_, *opt_, st, dir + "/" + kPreviousCheckpoint);
      write_curves(dir);
      if (ev_.on_epoch) ev_.on_epoch(st.epoch, text + (best ? " (best)" : ""));
    });
  }

  TrainConfig cfg_;
  TrainEvents ev_;
  Group* group_ = nullptr;  // data parallel over it (null: one process)
  TrainModel model_;
  std::unique_ptr<Adam<float>> opt_;
  std::unique_ptr<data::Dataset> train_;
  std::unique_ptr<data::BatchLoader> loader_;
  data::DatasetOptions val_opt_;
  double best_ = std::numeric_limits<double>::infinity();
  nlohmann::json history_ = nlohmann::json::array();
};

}  // namespace tsfm::train
