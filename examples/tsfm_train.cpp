// tsfm-train: trains DispResNet and PoseResNet on thermal video, self-supervised, with the
// multi-spectral consistency loss (modes T, MS; RGB for the RGB baseline). The flags follow the
// reference train.py; the scene type's preset [γT, γV, λT, λV] applies unless a flag overrides it.
//   tsfm-train DATA --name ours_ms --mode MS --scene-type indoor --epochs 10 --with-gt
//   tsfm-train DATA --name ours_ms --resume           continue after an interruption
#include <unistd.h>

#include <CLI/CLI.hpp>
#include <cstdio>
#include <tsfm/core/parallel.hpp>
#include <tsfm/train/trainer.hpp>

namespace {

std::string clock_text(double s) {
  if (!std::isfinite(s) || s < 0) s = 0;
  const long t = long(s + 0.5);
  char b[32];
  if (t >= 3600)
    std::snprintf(b, sizeof b, "%ld:%02ld:%02ld", t / 3600, (t / 60) % 60, t % 60);
  else
    std::snprintf(b, sizeof b, "%02ld:%02ld", t / 60, t % 60);
  return b;
}

}  // namespace

int main(int argc, char** argv) {
  using namespace tsfm;
  CLI::App app{"Train depth and pose networks on thermal video (multi-spectral consistency loss)"};
  train::TrainConfig cfg;
  std::string scene = "indoor", mode = "MS";
  int threads = 0;
  std::string recompute = train::recompute_name(cfg.recompute);
  double alpha = 1, beta_w = 0.5, smooth = 0, lambda_T = -1, lambda_V = -1, gamma_T = -1,
         gamma_V = -1, sigma = 0.02, min_frac = 0.01;
  int with_ssim = 1, thr_mask = 1, rgb_mask = 1, auto_mask = 1, num_scales = 1;
  bool mask_holes = false, visible_depth = false, depth_order = false, detach_flow = false;
  bool no_augment = false, quiet = false, detach_weight_mask = false;
  double depth_unit = 1;
  std::string visible_grad = loss::visible_grad_name(cfg.loss.visible_grad);

  app.add_option("data", cfg.data, "Dataset root (prepared ViViD layout)")->required();
  app.add_option("--name", cfg.name, "Run name: checkpoints go to SAVE_DIR/NAME")->capture_default_str();
  app.add_option("--save-dir", cfg.save_dir, "Where runs are saved")->capture_default_str();
  app.add_option("--scene-type", scene, "indoor or outdoor (splits, thermal range, loss preset)")
      ->check(CLI::IsMember({"indoor", "outdoor"}))->capture_default_str();
  app.add_option("--mode", mode, "T (thermal), MS (multi-spectral) or RGB (the RGB baseline)")
      ->check(CLI::IsMember({"T", "MS", "RGB"}))->capture_default_str();
  app.add_option("--epochs", cfg.epochs, "Epochs")->check(CLI::Range(1, 100000))->capture_default_str();
  app.add_option("--epoch-size", cfg.epoch_size, "Steps an epoch (0: one pass over the data)")
      ->check(CLI::Range(Index(0), Index(1) << 40))->capture_default_str();
  app.add_option("-b,--batch-size", cfg.batch, "Batch size")->check(CLI::Range(1, 1024))->capture_default_str();
  app.add_option("--lr", cfg.adam.lr, "Adam learning rate")->capture_default_str();
  app.add_option("--pose-scale", cfg.pose_scale,
                 "Output scale of the pose network while training (the paper: 0.01); saved "
                 "weights are always at 0.01")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  app.add_option("--pose-lr-scale", cfg.pose_lr_scale,
                 "The pose network learns at this times --lr (the paper: 1)")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  app.add_option("--momentum", cfg.adam.beta1, "Adam beta1")->check(CLI::Range(0.0, 0.999999))->capture_default_str();
  app.add_option("--beta", cfg.adam.beta2, "Adam beta2")->check(CLI::Range(0.0, 0.999999999))->capture_default_str();
  app.add_option("--weight-decay", cfg.adam.weight_decay, "Weight decay")->check(CLI::NonNegativeNumber)->capture_default_str();
  app.add_option("--seed", cfg.seed, "Seed of initialisation, batch order and augmentation")->capture_default_str();
  app.add_option("--sequence-length", cfg.sequence_length, "Frames a sample (odd, >= 3)")->capture_default_str();
  app.add_option("--interval", cfg.interval, "Frame interval k of the references t±k")->check(CLI::Range(1, 1000))->capture_default_str();
  app.add_option("--num-scales", num_scales, "Disparity scales in the loss")->check(CLI::Range(1, 4))->capture_default_str();
  app.add_option("-p,--photo-loss-weight", alpha, "α, weight of L_rec")->check(CLI::NonNegativeNumber)->capture_default_str();
  app.add_option("-s,--smooth-loss-weight", smooth, "Weight of the smoothness loss")->check(CLI::NonNegativeNumber)->capture_default_str();
  app.add_option("-c,--geometry-consistency-weight", beta_w, "β, weight of L_gc")->check(CLI::NonNegativeNumber)->capture_default_str();
  app.add_option("-t,--thr-loss-weight", lambda_T, "λT, weight of the thermal terms (default: preset)")->check(CLI::NonNegativeNumber);
  app.add_option("-r,--rgb-loss-weight", lambda_V, "λV, weight of the visible terms (default: preset)")->check(CLI::NonNegativeNumber);
  app.add_option("--thr-ssim", gamma_T, "γT, SSIM weight of the thermal terms (default: preset)")->check(CLI::Range(0.0, 1.0));
  app.add_option("--rgb-ssim", gamma_V, "γV, SSIM weight of the visible terms (default: preset)")->check(CLI::Range(0.0, 1.0));
  app.add_option("--with-ssim", with_ssim, "Use SSIM in the photometric terms (0/1)")->check(CLI::Range(0, 1))->capture_default_str();
  app.add_option("--with-thr-mask", thr_mask, "Weight mask 1 - D_diff in the thermal terms (0/1)")->check(CLI::Range(0, 1))->capture_default_str();
  app.add_option("--with-rgb-mask", rgb_mask, "Weight mask 1 - D_diff in the visible terms (0/1)")->check(CLI::Range(0, 1))->capture_default_str();
  app.add_option("--with-auto-mask", auto_mask, "Auto-mask of static pixels (0/1)")->check(CLI::Range(0, 1))->capture_default_str();
  app.add_flag("--with-gt", cfg.with_gt, "Validate with GT depth and poses (else: validation loss)");
  app.add_option("--pretrained-disp", cfg.pretrained_disp, "DispResNet weights to start from (safetensors)");
  app.add_option("--pretrained-pose", cfg.pretrained_pose, "PoseResNet weights to start from (safetensors)");
  app.add_option("--pretrained-encoder", cfg.pretrained_encoder, "torchvision ImageNet resnet18 weights (safetensors) for both encoders");
  app.add_flag("--resume", cfg.resume, "Continue from SAVE_DIR/NAME/checkpoint.safetensors");
  app.add_option("--height", cfg.height, "Training height (a multiple of 32)")->capture_default_str();
  app.add_option("--width", cfg.width, "Training width (a multiple of 32)")->capture_default_str();
  app.add_option("--threads", threads, "OpenMP threads (0: all)")->check(CLI::Range(0, 1024));
  app.add_option("--print-freq", cfg.print_freq, "Steps between progress lines when not on a terminal")->check(CLI::Range(1, 1000000))->capture_default_str();
  // Beyond the paper (off by default).
  app.add_flag("--mask-holes", mask_holes, "Forward warp: holes of the visible depth are invalid");
  app.add_flag("--visible-depth", visible_depth, "Forward warp: carry the visible camera's Z");
  app.add_flag("--depth-order", depth_order, "Forward warp: the nearest surface wins in the splat");
  app.add_option("--depth-order-sigma", sigma, "σ of the log-depth ordering")->check(CLI::PositiveNumber)->capture_default_str();
  app.add_flag("--detach-flow", detach_flow, "Forward warp: no gradient through the reversed flow");
  app.add_option("--visible-grad", visible_grad,
                 "MS: what the visible terms teach: both (depth and poses; the paper), depth or pose")
      ->check(CLI::IsMember({"both", "depth", "pose"}))->capture_default_str();
  app.add_flag("--detach-weight-mask", detach_weight_mask,
               "The weight mask M_gc = 1 - D_diff passes no gradient (the paper's does)");
  app.add_option("--depth-unit", depth_unit,
                 "MS: metres a unit of predicted depth stands for (the paper: 1); the extrinsic's baseline is divided by it")
      ->check(CLI::PositiveNumber)->capture_default_str();
  app.add_option("--init-depth", cfg.init_depth,
                 "Start the depth network at this depth in m (disparity bias; 0: the paper's init, about 0.2 m)")
      ->check(CLI::NonNegativeNumber);
  app.add_option("--depth-warmup", cfg.depth_warmup,
                 "Steps in which the depth network is frozen at its start, so that the pose learns first")
      ->check(CLI::NonNegativeNumber);
  app.add_option("--visible-warmup", cfg.visible_warmup, "MS: steps trained as T before the visible terms")->check(CLI::NonNegativeNumber);
  app.add_option("--visible-ramp", cfg.visible_ramp, "MS: steps over which λV then rises to its value")->check(CLI::NonNegativeNumber);
  app.add_option("--min-valid-fraction", min_frac, "A masked mean is 0 below this fraction of valid elements")->check(CLI::Range(0.0, 0.999))->capture_default_str();
  app.add_option("--max-steps", cfg.max_steps, "Stop after this many steps in all (0: epochs × epoch size)")->check(CLI::NonNegativeNumber);
  app.add_option("--val-batches", cfg.val_batches, "Without GT: validation batches")->check(CLI::Range(1, 100000))->capture_default_str();
  app.add_option("--val-frame-step", cfg.val_frame_step, "With GT: every k-th validation frame")->check(CLI::Range(1, 100000))->capture_default_str();
  app.add_option("--max-bad-steps", cfg.max_bad_steps, "Stop after this many non-finite steps in a row")->check(CLI::Range(1, 100000))->capture_default_str();
  app.add_option("--recompute", recompute, "Recompute activations in backward for less memory: none, pose or all (same numbers, slower)")->check(CLI::IsMember({"none", "pose", "all"}))->capture_default_str();
  app.add_flag("--no-augment", no_augment, "No flip or zoom-crop augmentation");
  app.add_flag("--quiet", quiet, "Print only epoch summaries and errors");
  CLI11_PARSE(app, argc, argv);

  try {
    set_threads(threads);
    cfg.outdoor = scene == "outdoor";
    cfg.augment = !no_augment;
    cfg.recompute = train::parse_recompute(recompute);
    loss::LossConfig& L = cfg.loss;
    L = loss::LossConfig::preset(cfg.outdoor, loss::parse_mode(mode));
    L.alpha = alpha, L.beta = beta_w, L.smooth = smooth;
    if (lambda_T >= 0) L.lambda_T = lambda_T;
    if (lambda_V >= 0) L.lambda_V = lambda_V;
    if (gamma_T >= 0) L.gamma_T = gamma_T;
    if (gamma_V >= 0) L.gamma_V = gamma_V;
    L.with_ssim = with_ssim, L.thr_mask = thr_mask, L.rgb_mask = rgb_mask, L.auto_mask = auto_mask;
    L.num_scales = num_scales;
    L.detach_weight_mask = detach_weight_mask;
    L.depth_unit = depth_unit;
    L.min_valid_fraction = min_frac;
    L.forward_warp.mask_holes = mask_holes;
    L.forward_warp.carried = visible_depth ? CarriedDepth::Visible : CarriedDepth::Thermal;
    L.forward_warp.depth_order = depth_order;
    L.forward_warp.depth_order_sigma = sigma;
    L.forward_warp.detach_flow = detach_flow;
    L.visible_grad = loss::parse_visible_grad(visible_grad);

    const bool tty = isatty(fileno(stdout));
    Index first_step = -1;
    train::TrainEvents ev;
    ev.on_message = [&](const std::string& s) {
      std::printf("%s%s\n", tty ? "\r\033[K" : "", s.c_str());
      std::fflush(stdout);
    };
    ev.on_step = [&](Index step, Index epoch, Index iter, Index epoch_size,
                     const train::StepResult& r, double sec) {
      if (quiet) return;
      if (first_step < 0) first_step = step - 1;
      if (!tty && step % cfg.print_freq != 0 && iter != epoch_size) return;
      const Index total = cfg.max_steps > 0 ? cfg.max_steps : Index(cfg.epochs) * cfg.epoch_size;
      const double per = sec / double(step - first_step);
      const int width = 24, fill = int(width * iter / std::max<Index>(1, epoch_size));
      std::string bar(std::size_t(fill), '=');
      bar.resize(std::size_t(width), ' ');
      std::printf("%sepoch %lld/%d [%s] %lld/%lld  %.2f s/step  ETA %s  loss %.4f  T %.4f/%.4f  "
                  "V %.4f/%.4f%s",
                  tty ? "\r\033[K" : "", (long long)epoch + 1, cfg.epochs, bar.c_str(),
                  (long long)iter, (long long)epoch_size, per,
                  clock_text(per * double(total - step)).c_str(), r.loss, r.rec_T, r.gc_T, r.rec_V,
                  r.gc_V, tty ? "" : "\n");
      std::fflush(stdout);
    };
    ev.on_epoch = [&](Index epoch, const std::string& s) {
      std::printf("%sepoch %lld: %s\n", tty ? "\r\033[K" : "", (long long)epoch, s.c_str());
      std::fflush(stdout);
    };
    train::Trainer t(cfg, ev);
    const auto& c = t.config();
    if (!quiet)
      std::printf("tsfm-train: %s, mode %s, %s preset [γT %.2f, γV %.2f, λT %.2f, λV %.2f], "
                  "%d x %d, batch %lld, %d epoch%s x %lld steps, %d thread%s -> %s\n",
                  cfg.data.c_str(), mode.c_str(), scene.c_str(), c.loss.gamma_T, c.loss.gamma_V,
                  c.loss.lambda_T, c.loss.lambda_V, c.height, c.width, (long long)c.batch,
                  c.epochs, c.epochs == 1 ? "" : "s", (long long)c.epoch_size, max_threads(),
                  max_threads() == 1 ? "" : "s", c.run_dir().c_str());
    if (!quiet && (c.pose_scale != nn::PoseResNet<float>::kReferenceScale || c.pose_lr_scale != 1))
      std::printf("tsfm-train: beyond the paper: pose output scale %g (paper 0.01), pose lr %g x "
                  "--lr (paper 1)\n",
                  c.pose_scale, c.pose_lr_scale);
    std::fflush(stdout);  // the header shows in a log before the first step's line
    t.run();
    std::printf("%sdone: %s\n", tty ? "\r\033[K" : "", c.run_dir().c_str());
    return 0;
  } catch (const std::exception& e) {
    std::fflush(stdout);
    const std::string what = e.what();  // the trainer's own errors already name the tool
    std::fprintf(stderr, "\n%s%s\n", what.rfind("tsfm-train: ", 0) == 0 ? "" : "tsfm-train: ",
                 what.c_str());
    return 1;
  }
}
