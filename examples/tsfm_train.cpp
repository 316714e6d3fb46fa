// tsfm-train: trains DispResNet and PoseResNet on thermal video, self-supervised, with the
// multi-spectral consistency loss (modes T, MS; RGB for the RGB baseline). The flags follow the
// reference train.py, one table of them in train_flags.hpp; the scene type's preset
// [γT, γV, λT, λV] applies unless a flag overrides it.
//   tsfm-train DATA --name ours_ms --mode MS --scene-type indoor --epochs 10 --with-gt
//   tsfm-train DATA --name ours_ms --resume           continue after an interruption
//   tsfm-train DATA --mode MS --profile 3             where a step's time goes, then exit
//   mpirun -np 4 tsfm-train DATA --name ours_ms -b 8  data parallel: 4 ranks of 2 samples
// Built with MPI (TSFM_MPI) and started by a launcher (mpirun, srun), it trains one model on all
// ranks (train/trainer.hpp); rank 0 prints and writes, and an error on any rank ends the job.
#include <unistd.h>

#include <CLI/CLI.hpp>
#include <cstdio>
#include <tsfm/core/parallel.hpp>
#include <tsfm/core/profile.hpp>
#include <tsfm/train/trainer.hpp>
#ifdef TSFM_HAVE_MPI
#include <memory>
#include <tsfm/train/mpi.hpp>
#endif

#include "train_flags.hpp"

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
  const std::vector<tool::Flag> flags = tool::train_flags();
  tool::Command cmd;
  const std::vector<CLI::Option*> opts = tool::declare(app, cmd, flags);
  CLI11_PARSE(app, argc, argv);
  tool::apply_paper(cmd, flags, opts);
  tool::apply_preset(cmd, flags, opts);
  train::TrainConfig& cfg = cmd.train;
  const bool quiet = cmd.quiet;
  if (cmd.profile > 0 && cfg.resume) {
    std::fprintf(stderr,
                 "tsfm-train: --profile times the steps of a new run (or of --pretrained-* "
                 "weights) and reads no checkpoint; give it without --resume\n");
    return 1;
  }

#ifdef TSFM_HAVE_MPI
  std::unique_ptr<train::MpiSession> mpi;
  std::unique_ptr<train::MpiGroup> group;
  if (train::launched_by_mpi()) {
    mpi = std::make_unique<train::MpiSession>(argc, argv);
    group = std::make_unique<train::MpiGroup>();
  }
  Group* const ranks = group.get();
  // An error on one rank ends them all: the others would wait for it in the next sum.
  const auto fail = [&](int code) {
    if (ranks && ranks->size() > 1) train::MpiSession::abort(code);
    return code;
  };
#else
  Group* const ranks = nullptr;
  const auto fail = [](int code) { return code; };
#endif
  const int rank = ranks ? ranks->rank() : 0, size = ranks ? ranks->size() : 1;
  const std::string who = size > 1 ? " (rank " + std::to_string(rank) + ")" : "";

  try {
    tool::check_table(flags);
    set_threads(cmd.threads);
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
      std::printf(
          "%sepoch %lld/%d [%s] %lld/%lld  %.2f s/step  ETA %s  loss %.4f  T %.4f/%.4f  "
          "V %.4f/%.4f%s",
          tty ? "\r\033[K" : "", (long long)epoch + 1, cfg.epochs, bar.c_str(), (long long)iter,
          (long long)epoch_size, per, clock_text(per * double(total - step)).c_str(), r.loss,
          r.rec_T, r.gc_T, r.rec_V, r.gc_V, tty ? "" : "\n");
      std::fflush(stdout);
    };
    ev.on_epoch = [&](Index epoch, const std::string& s) {
      std::printf("%sepoch %lld: %s\n", tty ? "\r\033[K" : "", (long long)epoch, s.c_str());
      std::fflush(stdout);
    };
    train::Trainer t(cfg, ev, ranks);
    const auto& c = t.config();
    if (const char* w = thermal::camera_warning(c.thermal_camera()); w && rank == 0)
      std::fprintf(stderr, "tsfm-train: warning: %s\n", w);
    if (!quiet && rank == 0)
      std::printf(
          "tsfm-train: %s, mode %s, %s scene [γT %.2f, γV %.2f, λT %.2f, λV %.2f]%s%s, "
          "%d x %d, batch %lld, %d epoch%s x %lld steps, %s%d thread%s -> %s\n",
          cfg.data.c_str(), loss::mode_name(c.loss.mode), scene_name(c.scene), c.loss.gamma_T,
          c.loss.gamma_V, c.loss.lambda_T, c.loss.lambda_V,
          c.loss.mode == loss::LossMode::MS && !c.loss.visible_baseline ? ", no visible baseline"
                                                                        : "",
          c.derotate ? ", derotated pairs" : "", c.height, c.width, (long long)c.batch, c.epochs,
          c.epochs == 1 ? "" : "s", (long long)c.epoch_size,
          size > 1 ? (std::to_string(size) + " ranks (" +
                      (c.sync_bn ? "synchronised" : "per-rank") + " batch norm) x ")
                         .c_str()
                   : "",
          max_threads(), max_threads() == 1 ? "" : "s",
          cmd.profile > 0 ? "a profile, nothing written" : c.run_dir().c_str());
    if (!quiet && rank == 0 &&
        (c.pose_scale != nn::PoseResNet<float>::kReferenceScale || c.pose_lr_scale != 1))
      std::printf(
          "tsfm-train: beyond the paper: pose output scale %g (paper 0.01), pose lr %g x "
          "--lr (paper 1)\n",
          c.pose_scale, c.pose_lr_scale);
    std::fflush(stdout);  // the header shows in a log before the first step's line
    if (cmd.profile > 0) {
      check(size == 1, "--profile times one process; run it without mpirun");
      const profile::Profiler p = t.profile(cmd.profile);
      std::printf(
          "%sprofile: %lld step%s after 2 untimed, %.3f s a step, %d thread%s; self time by op "
          "and pass (core/profile.hpp)\n\n%s",
          tty ? "\r\033[K" : "", (long long)p.sessions(), p.sessions() == 1 ? "" : "s",
          p.seconds() / double(p.sessions()), max_threads(), max_threads() == 1 ? "" : "s",
          p.table(15).c_str());
      return 0;
    }
    t.run();
    if (rank == 0) std::printf("%sdone: %s\n", tty ? "\r\033[K" : "", c.run_dir().c_str());
    return 0;
  } catch (const train::GroupStopped&) {  // rank 0 reports it
    return fail(1);
  } catch (const train::ResumeRefused& e) {
    std::fflush(stdout);
    std::fprintf(stderr, "\ntsfm-train%s: %s\n", who.c_str(), tool::with_flags(e, flags).c_str());
    std::fflush(stderr);
    return fail(1);
  } catch (const std::exception& e) {  // the library names fields; the user gave flags
    std::fflush(stdout);
    std::fprintf(stderr, "\ntsfm-train%s: %s\n", who.c_str(),
                 tool::with_flags(e.what(), flags).c_str());
    std::fflush(stderr);
    return fail(1);
  }
}
