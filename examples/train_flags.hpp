// tsfm-train's command line as one table: each row is a flag, the field of train::TrainConfig it
// sets (TSFM_FIELD(loss.lambda_V) names the field once, as the library does, and binds to it),
// its help and its check. The rows declare the CLI11 options on the fields themselves, apply the
// scene type's preset where a preset flag is not given, and turn the library's messages, which
// name fields ("TrainConfig.batch"), into ones that name flags ("-b/--batch-size"). Which fields
// a run's numbers depend on is the library's list (TrainConfig::settings, run.json); every field
// on it must have a row here (check_table).
#pragma once
#include <CLI/CLI.hpp>
#include <algorithm>
#include <cctype>
#include <functional>
#include <string>
#include <tsfm/train/trainer.hpp>
#include <type_traits>
#include <utility>
#include <vector>

namespace tsfm::tool {

// The tool's defaults, where they differ from the library's (train::TrainConfig{}, the paper's
// setting): visible terms without the metric baseline, so that --mode MS needs no unit tuned to
// the world, and λV 0.1 for MS (apply_preset); pairs derotated for the pose net, so that poses
// learn where the camera turns; and outdoors the thermal input normalised per image, so that a
// street by night gives the input it gave by day (apply_preset). docs/experiments.md has the
// runs. --paper undoes them all.
inline train::TrainConfig tool_defaults() {
  train::TrainConfig c;
  c.loss.visible_baseline = false;
  c.derotate = true;
  return c;
}

// What the command line sets: the training config and the tool's own settings.
struct Command {
  train::TrainConfig train = tool_defaults();
  bool paper = false;  // the library's defaults (the paper's setting) for every flag not given
  int threads = 0;
  bool quiet = false;
  Index profile = 0;  // > 0: time this many steps, print where the time goes, and exit
};

struct Flag;
using Bind = std::function<CLI::Option*(CLI::App&, Command&, const Flag&)>;

struct Flag {
  std::string names;  // CLI11's spelling ("-b,--batch-size"), or a positional's name
  std::string field;  // the TrainConfig field as the library names it; empty: the tool's own
  std::string help;
  Bind bind;  // declares the option, bound to the field
  std::vector<CLI::Validator> checks;
  bool show_default = true;
  bool is_required = false;
  bool preset = false;  // not given: the scene type's preset value (loss::LossConfig::preset)
  std::function<void(Command& to, Command& from)> copy;  // the field's value from another command
  // A run.json value of the field as this flag says it (a switch: whether it was given).
  std::function<nlohmann::ordered_json(const nlohmann::ordered_json&)> as_flag;

  Flag& check(CLI::Validator v) {
    checks.push_back(std::move(v));
    return *this;
  }
  Flag& no_default() {
    show_default = false;
    return *this;
  }
  Flag& required() {
    is_required = true;
    return no_default();
  }
  Flag& from_preset() {
    preset = true;
    return no_default();
  }
  // How messages name it: "-b/--batch-size".
  std::string display() const {
    std::string s = names;
    for (char& c : s)
      if (c == ',') c = '/';
    return s;
  }
};

inline Flag named(const char* names, const char* field, const char* help) {
  Flag f;
  f.names = names, f.field = field, f.help = help;
  return f;
}

// A field, named as the library names it and bound by the same spelling.
#define TSFM_FIELD(path) \
#path, [](Command & c) -> auto& { return c.train.path; }
#define TSFM_TOOL(member) \
  "", [](Command & c) -> auto& { return c.member; }

// An option whose value CLI11 parses as P (by default the field's own type) into the field.
template <class P = void, class Get>
Flag option(const char* names, const char* field, Get get, const char* help) {
  using Field = std::remove_reference_t<decltype(get(std::declval<Command&>()))>;
  Flag f = named(names, field, help);
  f.bind = [get](CLI::App& app, Command& c, const Flag& row) -> CLI::Option* {
    if constexpr (std::is_void_v<P>) {
      CLI::Option* o = app.add_option(row.names, get(c), row.help);
      return row.show_default ? o->capture_default_str() : o;
    } else {
      CLI::Option* o = app.add_option_function<P>(
          row.names, [&c, get](const P& v) { get(c) = static_cast<Field>(v); }, row.help);
      return row.show_default ? o->default_str(std::to_string(static_cast<P>(get(c)))) : o;
    }
  };
  f.copy = [get](Command& to, Command& from) { get(to) = get(from); };
  return f;
}

// One of named choices: parse(name) is the field's value, name(value) its name.
template <class Get, class Parse, class Name>
Flag choice(const char* names, const char* field, Get get, const char* help,
            std::vector<std::string> choices, Parse parse, Name name) {
  Flag f = named(names, field, help);
  f.bind = [get, parse, name](CLI::App& app, Command& c, const Flag& row) -> CLI::Option* {
    CLI::Option* o = app.add_option_function<std::string>(
        row.names, [&c, get, parse](const std::string& s) { get(c) = parse(s); }, row.help);
    return row.show_default ? o->default_str(name(get(c))) : o;
  };
  f.checks.push_back(CLI::IsMember(std::move(choices)));
  f.copy = [get](Command& to, Command& from) { get(to) = get(from); };
  return f;
}

// A switch: given, the field becomes `value`.
template <class Get, class V>
Flag flag(const char* names, const char* field, Get get, V value, const char* help) {
  Flag f = named(names, field, help);
  f.bind = [get, value](CLI::App& app, Command& c, const Flag& row) -> CLI::Option* {
    return app.add_flag_callback(
        row.names, [&c, get, value] { get(c) = value; }, row.help);
  };
  f.show_default = false;
  f.copy = [get](Command& to, Command& from) { get(to) = get(from); };
  if (*field) {
    Command given;
    get(given) = value;
    const nlohmann::ordered_json on = given.train.settings().value(field, nlohmann::ordered_json());
    f.as_flag = [on](const nlohmann::ordered_json& v) { return nlohmann::ordered_json(v == on); };
  }
  return f;
}

// Every flag of tsfm-train, in --help's order.
inline std::vector<Flag> train_flags() {
  const auto mode = [](const std::string& s) { return loss::parse_mode(s); };
  const auto mode_name = [](loss::LossMode m) { return std::string(loss::mode_name(m)); };
  const auto grad = [](const std::string& s) { return loss::parse_visible_grad(s); };
  const auto grad_name = [](loss::VisibleGrad g) {
    return std::string(loss::visible_grad_name(g));
  };
  const auto scene = [](const std::string& s) { return parse_scene(s); };
  const auto loss_image = [](const std::string& s) {
    return thermal::parse_loss_image(s, "--thermal-loss-image");
  };
  const auto loss_image_name = [](thermal::LossImage k) {
    return std::string(thermal::loss_image_name(k));
  };
  const auto scene_str = [](Scene s) { return std::string(scene_name(s)); };
  const auto recompute = [](const std::string& s) { return train::parse_recompute(s); };
  const auto recompute_str = [](train::Recompute r) {
    return std::string(train::recompute_name(r));
  };
  const auto input_norm = [](const std::string& s) {
    return thermal::parse_input_norm(s, "--input-norm");
  };
  const auto input_norm_str = [](thermal::InputNorm n) {
    return std::string(thermal::input_norm_name(n));
  };
  const auto precision = [](const std::string& s) { return parse_precision(s); };
  const auto precision_str = [](MatmulPrecision p) { return std::string(precision_name(p)); };
  const Index max_epoch_size = Index(1) << 40;
  return {
      option("data", TSFM_FIELD(data), "Dataset root (prepared ViViD layout)").required(),
      option("--name", TSFM_FIELD(name), "Run name: checkpoints go to SAVE_DIR/NAME"),
      option("--save-dir", TSFM_FIELD(save_dir), "Where runs are saved"),
      choice("--scene-type", TSFM_FIELD(scene),
             "indoor or outdoor (splits, thermal range, loss preset)", {"indoor", "outdoor"}, scene,
             scene_str),
      option("--camera", TSFM_FIELD(camera),
             "Thermal camera: a65 (ViViD's and MS2's FLIR A65), planck:R,B,F,O, tlinear:0.01 or "
             "tlinear:0.1 (Boson, Lepton TLinear), agc8 (8-bit AGC, no radiometry); "
             "docs/cameras.md"),
      choice("--thermal-loss-image", TSFM_FIELD(thermal_loss_image),
             "The image the thermal loss sees: raw (N_CC), rearranged (a shared window and a "
             "joint histogram rearrangement of the sample's frames) or clahe (that, then CLAHE), "
             "as the successor method; docs/loss-images.md",
             {"raw", "rearranged", "clahe"}, loss_image, loss_image_name),
      choice("--input-norm", TSFM_FIELD(input_norm),
             "The thermal network input's normalisation: fixed ((x - 0.45) / 0.225, the paper's) "
             "or image (each image to mean 0, standard deviation 1: the same input at another "
             "ambient temperature, as by day and by night); default: image outdoors, fixed "
             "indoors and for RGB input; the weight files say which",
             {"fixed", "image"}, input_norm, input_norm_str),
      option("--rearrange-bins", TSFM_FIELD(rearrange_bins),
             "Bins of the joint histogram of rearranged and clahe")
          .check(CLI::Range(2, 4096)),
      option("--clahe-clip", TSFM_FIELD(clahe_clip),
             "CLAHE's clip limit (OpenCV's; 0: none; -1: 3 indoors, 2 outdoors, as published)")
          .check(CLI::Range(-1.0, 1000.0)),
      choice("--mode", TSFM_FIELD(loss.mode),
             "T (thermal), MS (multi-spectral) or RGB (the RGB baseline)", {"T", "MS", "RGB"}, mode,
             mode_name),
      flag("--paper", TSFM_TOOL(paper), true,
           "The paper's exact setting for every flag not given: the scene's λ preset, the "
           "metric baseline at a unit of 1 m (--visible-baseline 1 and the preset's λV), whole "
           "pairs for the pose net (--derotate 0) and the fixed input normalisation "
           "(--input-norm fixed)"),
      option("--epochs", TSFM_FIELD(epochs), "Epochs").check(CLI::Range(1, 100000)),
      option("--epoch-size", TSFM_FIELD(epoch_size), "Steps an epoch (0: one pass over the data)")
          .check(CLI::Range(Index(0), max_epoch_size)),
      option("-b,--batch-size", TSFM_FIELD(batch), "Batch size").check(CLI::Range(1, 1024)),
      option("--lr", TSFM_FIELD(adam.lr), "Adam learning rate"),
      flag("--learn-unit", TSFM_FIELD(learn_unit), true,
           "MS: learn the metres a network unit is in the visible terms (from --depth-unit), so "
           "that they learn the unit instead of pulling the depth's scale"),
      option<int>("--derotate", TSFM_FIELD(derotate),
                  "The pose net sees each pair with its rotation removed (an epipolar estimate "
                  "from the pair's patch flow) and predicts the motion left (0/1): poses then "
                  "learn where the camera turns as much as it moves (docs/experiments.md)")
          .check(CLI::Range(0, 1)),
      option("--unit-lr", TSFM_FIELD(unit_lr), "Adam's learning rate of the learned unit's log")
          .check(CLI::PositiveNumber),
      option("--pose-scale", TSFM_FIELD(pose_scale),
             "Output scale of the pose network while training (the paper: 0.01); saved weights "
             "are always at 0.01")
          .check(CLI::PositiveNumber),
      option("--pose-lr-scale", TSFM_FIELD(pose_lr_scale),
             "The pose network learns at this times --lr (the paper: 1)")
          .check(CLI::PositiveNumber),
      option("--momentum", TSFM_FIELD(adam.beta1), "Adam beta1").check(CLI::Range(0.0, 0.999999)),
      option("--beta", TSFM_FIELD(adam.beta2), "Adam beta2").check(CLI::Range(0.0, 0.999999999)),
      option("--weight-decay", TSFM_FIELD(adam.weight_decay), "Weight decay")
          .check(CLI::NonNegativeNumber),
      option("--seed", TSFM_FIELD(seed), "Seed of initialisation, batch order and augmentation"),
      option("--sequence-length", TSFM_FIELD(sequence_length), "Frames a sample (odd, >= 3)"),
      option("--interval", TSFM_FIELD(interval), "Frame interval k of the references t±k")
          .check(CLI::Range(1, 1000)),
      option("--num-scales", TSFM_FIELD(loss.num_scales), "Disparity scales in the loss")
          .check(CLI::Range(1, 4)),
      option("-p,--photo-loss-weight", TSFM_FIELD(loss.alpha), "α, weight of L_rec")
          .check(CLI::NonNegativeNumber),
      option("-s,--smooth-loss-weight", TSFM_FIELD(loss.smooth), "Weight of the smoothness loss")
          .check(CLI::NonNegativeNumber),
      option("-c,--geometry-consistency-weight", TSFM_FIELD(loss.beta), "β, weight of L_gc")
          .check(CLI::NonNegativeNumber),
      option("-t,--thr-loss-weight", TSFM_FIELD(loss.lambda_T),
             "λT, weight of the thermal terms (default: preset)")
          .check(CLI::NonNegativeNumber)
          .from_preset(),
      option("-r,--rgb-loss-weight", TSFM_FIELD(loss.lambda_V),
             "λV, weight of the visible terms (default: preset)")
          .check(CLI::NonNegativeNumber)
          .from_preset(),
      option("--thr-ssim", TSFM_FIELD(loss.gamma_T),
             "γT, SSIM weight of the thermal terms (default: preset)")
          .check(CLI::Range(0.0, 1.0))
          .from_preset(),
      option("--rgb-ssim", TSFM_FIELD(loss.gamma_V),
             "γV, SSIM weight of the visible terms (default: preset)")
          .check(CLI::Range(0.0, 1.0))
          .from_preset(),
      option<int>("--with-ssim", TSFM_FIELD(loss.with_ssim),
                  "Use SSIM in the photometric terms (0/1)")
          .check(CLI::Range(0, 1)),
      option<int>("--with-thr-mask", TSFM_FIELD(loss.thr_mask),
                  "Weight mask 1 - D_diff in the thermal terms (0/1)")
          .check(CLI::Range(0, 1)),
      option<int>("--with-rgb-mask", TSFM_FIELD(loss.rgb_mask),
                  "Weight mask 1 - D_diff in the visible terms (0/1)")
          .check(CLI::Range(0, 1)),
      option<int>("--with-auto-mask", TSFM_FIELD(loss.auto_mask),
                  "Auto-mask of static pixels (0/1)")
          .check(CLI::Range(0, 1)),
      flag("--with-gt", TSFM_FIELD(with_gt), true,
           "Validate with GT depth and poses (else: validation loss)"),
      option("--pretrained-disp", TSFM_FIELD(pretrained_disp),
             "DispResNet weights to start from (safetensors)")
          .no_default(),
      option("--pretrained-pose", TSFM_FIELD(pretrained_pose),
             "PoseResNet weights to start from (safetensors)")
          .no_default(),
      option("--pretrained-encoder", TSFM_FIELD(pretrained_encoder),
             "torchvision ImageNet resnet18 weights (safetensors) for both encoders")
          .no_default(),
      flag("--resume", TSFM_FIELD(resume), true,
           "Continue from SAVE_DIR/NAME/checkpoint.safetensors"),
      option("--height", TSFM_FIELD(height), "Training height (a multiple of 32)"),
      option("--width", TSFM_FIELD(width), "Training width (a multiple of 32)"),
      option("--threads", TSFM_TOOL(threads), "OpenMP threads (0: all)")
          .check(CLI::Range(0, 1024))
          .no_default(),
      option("--print-freq", TSFM_FIELD(print_freq),
             "Steps between progress lines when not on a terminal")
          .check(CLI::Range(1, 1000000)),
      // Beyond the paper (off by default).
      flag("--mask-holes", TSFM_FIELD(loss.forward_warp.mask_holes), true,
           "Forward warp: holes of the visible depth are invalid"),
      flag("--visible-depth", TSFM_FIELD(loss.forward_warp.carried), CarriedDepth::Visible,
           "Forward warp: carry the visible camera's Z"),
      flag("--depth-order", TSFM_FIELD(loss.forward_warp.depth_order), true,
           "Forward warp: the nearest surface wins in the splat"),
      option("--depth-order-sigma", TSFM_FIELD(loss.forward_warp.depth_order_sigma),
             "σ of the log-depth ordering")
          .check(CLI::PositiveNumber),
      flag("--detach-flow", TSFM_FIELD(loss.forward_warp.detach_flow), true,
           "Forward warp: no gradient through the reversed flow"),
      choice("--visible-grad", TSFM_FIELD(loss.visible_grad),
             "MS: what the visible terms teach: both (depth and poses; the paper), depth or pose",
             {"both", "depth", "pose"}, grad, grad_name),
      flag("--detach-weight-mask", TSFM_FIELD(loss.detach_weight_mask), true,
           "The weight mask M_gc = 1 - D_diff passes no gradient (the paper's does)"),
      option("--depth-unit", TSFM_FIELD(loss.depth_unit),
             "MS: metres a unit of predicted depth stands for (the paper: 1); the extrinsic's "
             "baseline is divided by it")
          .check(CLI::PositiveNumber),
      option<int>("--visible-baseline", TSFM_FIELD(loss.visible_baseline),
                  "MS: the visible terms use the extrinsic's metric translation (1: the paper, "
                  "then --depth-unit matters) or its rotation alone (0), blind to scale as the "
                  "thermal terms are")
          .check(CLI::Range(0, 1)),
      flag("--detach-visible-scale", TSFM_FIELD(loss.detach_visible_scale), true,
           "MS: the visible terms pass no gradient along the scale that depths and translations "
           "share (with --learn-unit the unit takes it)"),
      option("--init-depth", TSFM_FIELD(init_depth),
             "Start the depth network at this depth in m (disparity bias; 0: the paper's init, "
             "about 0.2 m)")
          .check(CLI::NonNegativeNumber)
          .no_default(),
      option("--depth-warmup", TSFM_FIELD(depth_warmup),
             "Steps in which the depth network is frozen at its start, so that the pose learns "
             "first")
          .check(CLI::NonNegativeNumber)
          .no_default(),
      option("--visible-warmup", TSFM_FIELD(visible_warmup),
             "MS: steps trained as T before the visible terms")
          .check(CLI::NonNegativeNumber)
          .no_default(),
      option("--visible-ramp", TSFM_FIELD(visible_ramp),
             "MS: steps over which λV then rises to its value")
          .check(CLI::NonNegativeNumber)
          .no_default(),
      option("--min-valid-fraction", TSFM_FIELD(loss.min_valid_fraction),
             "A masked mean is 0 below this fraction of valid elements")
          .check(CLI::Range(0.0, 0.999)),
      option("--max-steps", TSFM_FIELD(max_steps),
             "Stop after this many steps in all (0: epochs × epoch size)")
          .check(CLI::NonNegativeNumber)
          .no_default(),
      option("--val-batches", TSFM_FIELD(val_batches), "Without GT: validation batches")
          .check(CLI::Range(1, 100000)),
      option("--val-frame-step", TSFM_FIELD(val_frame_step), "With GT: every k-th validation frame")
          .check(CLI::Range(1, 100000)),
      option("--max-bad-steps", TSFM_FIELD(max_bad_steps),
             "Stop after this many non-finite steps in a row")
          .check(CLI::Range(1, 100000)),
      choice("--recompute", TSFM_FIELD(recompute),
             "Recompute activations in backward for less memory: none, pose or all (same "
             "numbers, slower)",
             {"none", "pose", "all"}, recompute, recompute_str),
      choice("--precision", TSFM_FIELD(precision),
             "The training steps' conv GEMMs: f32, or bf16 (bfloat16 operands, float sums and "
             "float weights; needs a CPU with AVX512_BF16)",
             {"f32", "bf16"}, precision, precision_str),
      flag("--no-augment", TSFM_FIELD(augment), false, "No flip or zoom-crop augmentation"),
      flag("--sync-bn", TSFM_FIELD(sync_bn), true,
           "Under mpirun: batch norm's statistics over the whole batch, all ranks together "
           "(default: each rank's shard, as PyTorch's DistributedDataParallel)"),
      flag("--quiet", TSFM_TOOL(quiet), true, "Print only epoch summaries and errors"),
      option("--profile", TSFM_TOOL(profile),
             "Time N training steps after two untimed ones (the first plans the step's memory, "
             "the second faults it in), print their self time by op and pass (the top 15, share "
             "of the step, GFLOP/s of the convolutions) and exit; writes nothing")
          .check(CLI::Range(Index(1), Index(1000000)))
          .no_default(),
  };
}

#undef TSFM_FIELD
#undef TSFM_TOOL

inline const Flag* find_flag(const std::vector<Flag>& table, const std::string& field) {
  for (const Flag& f : table)
    if (!field.empty() && f.field == field) return &f;
  return nullptr;
}

// Every run setting of the library's list has a flag; else the tool could not name it.
inline void check_table(const std::vector<Flag>& table) {
  const nlohmann::ordered_json settings = train::TrainConfig{}.settings();
  for (const auto& [field, value] : settings.items())
    check(find_flag(table, field) != nullptr, "internal: the run setting TrainConfig.", field,
          " has no flag");
}

// Declares every row's option on `app`, bound to `cmd`. Returns each row's option.
inline std::vector<CLI::Option*> declare(CLI::App& app, Command& cmd,
                                         const std::vector<Flag>& table) {
  std::vector<CLI::Option*> opts;
  for (const Flag& f : table) {
    CLI::Option* o = f.bind(app, cmd, f);
    for (const CLI::Validator& v : f.checks) o->check(v);
    if (f.is_required) o->required();
    opts.push_back(o);
  }
  return opts;
}

// After parsing, with --paper: each row not given whose tool default differs from the library's
// takes the library's.
inline void apply_paper(Command& cmd, const std::vector<Flag>& table,
                        const std::vector<CLI::Option*>& opts) {
  if (!cmd.paper) return;
  Command paper = cmd;
  paper.train = train::TrainConfig{};
  const nlohmann::ordered_json lib = paper.train.settings(), tool = tool_defaults().settings();
  for (std::size_t i = 0; i < table.size(); ++i)
    if (!table[i].field.empty() && opts[i]->count() == 0 &&
        lib.value(table[i].field, nlohmann::ordered_json()) !=
            tool.value(table[i].field, nlohmann::ordered_json()))
      table[i].copy(cmd, paper);
}

// After parsing: each preset row not given takes the preset of the scene type and mode given (the
// paper's, but for λV of MS without --paper).
inline void apply_preset(Command& cmd, const std::vector<Flag>& table,
                         const std::vector<CLI::Option*>& opts) {
  Command preset = cmd;
  preset.train.loss = loss::LossConfig::preset(cmd.train.scene, cmd.train.loss.mode);
  // MS from scratch: the visible terms at λV 0.1 in both scene types (the paper's indoor 1 makes
  // them outweigh the thermal ones and the depth does not learn; docs/experiments.md).
  if (!cmd.paper && cmd.train.loss.mode == loss::LossMode::MS)
    preset.train.loss.lambda_V = std::min(preset.train.loss.lambda_V, 0.1);
  for (std::size_t i = 0; i < table.size(); ++i)
    if (table[i].preset && opts[i]->count() == 0) table[i].copy(cmd, preset);
  // The thermal input's normalisation, not given: per image outdoors, where the ambient
  // temperature swings between day and night (the fixed one shifts the whole night input), fixed
  // indoors, where per image cost about 0.01 AbsRel in the runs of docs/experiments.md, and for
  // the RGB baseline, whose input is RGB.
  if (!cmd.paper)
    for (std::size_t i = 0; i < table.size(); ++i)
      if (table[i].field == "input_norm" && opts[i]->count() == 0)
        cmd.train.input_norm =
            cmd.train.scene == Scene::Outdoor && cmd.train.loss.mode != loss::LossMode::RGB
                ? thermal::InputNorm::Image
                : thermal::InputNorm::Fixed;
}

// `text` with each "TrainConfig.<field>" that has a flag written as the flag.
inline std::string with_flags(const std::string& text, const std::vector<Flag>& table) {
  static const std::string kPrefix = "TrainConfig.";
  const auto in_name = [](char c) {
    return std::isalnum(static_cast<unsigned char>(c)) || c == '_';
  };
  std::string out;
  std::size_t at = 0;
  for (std::size_t p; (p = text.find(kPrefix, at)) != std::string::npos;) {
    std::size_t e = p + kPrefix.size();
    // The longest dotted name here that is a field with a flag: "loss.lambda_V." at a sentence's
    // end is "loss.lambda_V".
    const Flag* f = nullptr;
    std::size_t end = e;
    for (std::size_t q = e; q <= text.size(); ++q) {
      if (q < text.size() && in_name(text[q])) continue;
      if (const Flag* g = find_flag(table, text.substr(e, q - e))) f = g, end = q;
      if (q == text.size() || text[q] != '.') break;
    }
    out += text.substr(at, p - at);
    if (f) {
      out += f->display();
      at = end;
    } else {
      out += kPrefix;
      at = e;
    }
  }
  return out + text.substr(at);
}

// A refused resume, each change named by its flag with the values as the flag gives them.
inline std::string with_flags(const train::ResumeRefused& e, const std::vector<Flag>& table) {
  return with_flags(e.message([&](const train::SettingChange& c) {
    const Flag* f = find_flag(table, c.field);
    if (!f) return train::ResumeRefused::show_field(c);
    const auto as = [&](const nlohmann::ordered_json& v) {
      return train::ResumeRefused::show_value(f->as_flag ? f->as_flag(v) : v);
    };
    return f->display() + " " + as(c.saved) + " (now " + as(c.now) + ")";
  }),
                    table);
}

}  // namespace tsfm::tool
