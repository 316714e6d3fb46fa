// Data-parallel training over MPI, run as `mpirun -np 2 tsfm_test_mpi` (ctest does): every test
// case runs on both ranks. Only CHECKs (no REQUIRE): a rank that left a test case early would
// leave the other waiting in a sum.
//   - the weights are the same bits on both ranks after 10 steps;
//   - validation split between the ranks gives one process's figures, bit for bit;
//   - with synchronised batch norm a step gives the loss, gradients, statistics and weights of
//     one process with the whole batch, to rounding;
//   - resume: with the same rank count the numbers repeat exactly; with another (one process)
//     and synchronised batch norm they agree to rounding;
//   - a NaN in one rank's shard skips the step on both;
//   - a failed write or a refused resume on rank 0 stops both ranks at that point, rank 0 with
//     its error and rank 1 with GroupStopped naming it, and the next sums still pair up.
#define DOCTEST_CONFIG_IMPLEMENT
#include <doctest/doctest.h>
#include <unistd.h>

#include <cstring>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <tsfm/train/mpi.hpp>
#include <tsfm/train/trainer.hpp>

#include "test_util.hpp"

using namespace tsfm;
namespace fs = std::filesystem;

namespace {
train::MpiGroup& world() {
  static train::MpiGroup g;
  return g;
}

// A folder both ranks name alike (rank 0's pid), emptied by rank 0, under the temporary folder.
std::string shared_dir(const std::string& tag) {
  long pid = long(::getpid());
  world().broadcast(&pid, sizeof pid, 0);
  const fs::path d = fs::temp_directory_path() / ("tsfm_test_mpi_" + std::to_string(pid)) / tag;
  if (world().rank() == 0) {
    fs::remove_all(d);
    fs::create_directories(d);
  }
  world().any(false);  // a barrier: the folder is there before anyone goes on
  return d.string();
}

train::TrainConfig config(const std::string& dir, const std::string& name, bool sync_bn) {
  train::TrainConfig c;
  c.data = test::data_path("sample");
  c.save_dir = dir, c.name = name;
  c.height = 64, c.width = 96;
  c.batch = 2;
  c.epochs = 2, c.epoch_size = 2;
  c.val_batches = 2;
  c.sync_bn = sync_bn;
  c.loss = loss::LossConfig::preset(Scene::Indoor, loss::LossMode::MS);
  return c;
}

std::vector<Tensor<float>> state_of(train::TrainModel& m) {
  std::vector<Tensor<float>> out;
  m.visit("", [&](const std::string&, nn::StateRef<float> s) { out.push_back(*s.tensor); });
  return out;
}

// Rank 0's tensors, on every rank.
std::vector<Tensor<float>> rank0(std::vector<Tensor<float>> ts) {
  for (Tensor<float>& t : ts)
    world().broadcast(t.data(), std::size_t(t.numel()) * sizeof(float), 0);
  return ts;
}

bool same_bits(const std::vector<Tensor<float>>& a, const std::vector<Tensor<float>>& b) {
  if (a.size() != b.size()) return false;
  for (std::size_t i = 0; i < a.size(); ++i)
    if (a[i].shape() != b[i].shape() ||
        std::memcmp(a[i].data(), b[i].data(), std::size_t(a[i].numel()) * sizeof(float)) != 0)
      return false;
  return true;
}

// The largest |a - b| over every element, relative to its tensor's largest |b| (plus tiny), or
// absolute.
double worst(const std::vector<Tensor<float>>& a, const std::vector<Tensor<float>>& b,
             bool relative = true) {
  double w = 0;
  for (std::size_t i = 0; i < a.size() && i < b.size(); ++i) {
    const double scale = relative ? b[i].vec().abs().maxCoeff() + 1e-12 : 1.0;
    w = std::max(w, double((a[i].vec() - b[i].vec()).abs().maxCoeff()) / scale);
  }
  return w;
}

data::Batch batch_of(int shard, int shards, std::uint64_t j) {
  data::DatasetOptions o;
  o.split = "train_indoor.txt";
  o.height = 64, o.width = 96;
  o.load_depth = o.load_poses = false;
  static const data::Dataset ds = data::Dataset::open(test::data_path("sample"), o);
  data::LoaderOptions lo;
  lo.batch_size = 2, lo.shard = shard, lo.shards = shards, lo.background = false;
  return data::BatchLoader(ds, lo).batch(j);
}
}  // namespace

TEST_CASE("data parallel: the weights are the same bits on every rank after 10 steps") {
  CHECK(world().size() == 2);
  const std::string dir = shared_dir("same");
  train::TrainConfig c = config(dir, "run", false);
  c.epochs = 2, c.epoch_size = 5;
  train::Trainer t(c, {}, &world());
  CHECK(t.run() == 10);  // the trainer itself compares them at each checkpoint, and would throw
  const std::vector<Tensor<float>> mine = state_of(t.model());
  CHECK(same_bits(mine, rank0(mine)));
  if (world().rank() == 0) {
    CHECK(fs::exists(dir + "/run/checkpoint.safetensors"));
    // The log has one row a step of the whole batch.
    std::ifstream f(dir + "/run/progress_log_full.csv");
    int rows = 0;
    for (std::string line; std::getline(f, line);) ++rows;
    CHECK(rows == 11);
  }
}

TEST_CASE("data parallel: validation split between the ranks gives one process's figures") {
  // The sample with two validation sequences, so that each rank has one.
  const std::string dir = shared_dir("validation"), data = dir + "/data";
  if (world().rank() == 0) {
    fs::copy(test::data_path("sample"), data, fs::copy_options::recursive);
    std::ofstream(data + "/val_indoor.txt") << "indoor_dark_slow_00\nindoor_welllit_slow_00\n";
  }
  world().any(false);
  train::TrainConfig c = config(dir, "run", false);
  c.data = data;
  c.val_batches = 3;
  train::Trainer t(c, {}, &world());
  train::Trainer one(c);  // this process alone, with the same weights
  train::TrainModel& m = one.model();
  const std::vector<Tensor<float>> w = state_of(t.model());
  std::size_t k = 0;
  m.visit("", [&](const std::string&, nn::StateRef<float> s) { *s.tensor = w[k++]; });
  const auto v = t.validation_loss(), v1 = one.validation_loss();
  CHECK(v == v1);
  const eval::EvalResult e = t.validate_with_gt(), e1 = one.validate_with_gt();
  CHECK(e.sequences.size() == 2);
  CHECK(e.depth.abs_rel == e1.depth.abs_rel);
  CHECK(e.depth.a1 == e1.depth.a1);
  CHECK(e.depth.images == e1.depth.images);
  CHECK(e.constant.abs_rel == e1.constant.abs_rel);
  CHECK(e.pose.ate == e1.pose.ate);
  CHECK(e.pose.trajectory_ate == e1.pose.trajectory_ate);
  CHECK(e.depth.abs_rel > 0);
}

TEST_CASE("data parallel: --sync-bn gives one process's step on the whole batch, to rounding") {
  const loss::LossConfig cfg = loss::LossConfig::preset(Scene::Indoor, loss::LossMode::MS);
  train::TrainModel one(1, 3), dp(1, 3);
  one.keep_gradients = dp.keep_gradients = true;
  Adam<float> opt_one(named_parameters<float>(one), AdamOptions{});
  Adam<float> opt_dp(named_parameters<float>(dp), AdamOptions{});
  const train::StepResult a = train::train_step(one, opt_one, batch_of(0, 1, 0), cfg);
  const train::StepResult b =
      train::train_step(dp, opt_dp, batch_of(world().rank(), 2, 0), cfg, &world(), true);
  CHECK(a.applied);
  CHECK(b.applied);
  CHECK(b.loss == doctest::Approx(a.loss).epsilon(1e-6));
  CHECK(b.rec_V == doctest::Approx(a.rec_V).epsilon(1e-6));
  CHECK(b.valid_T == doctest::Approx(a.valid_T).epsilon(1e-6));
  std::vector<Tensor<float>> ga, gb;
  for (auto& [name, p] : named_parameters<float>(one)) ga.push_back(p->grad());
  for (auto& [name, p] : named_parameters<float>(dp)) gb.push_back(p->grad());
  const double grad_err = worst(gb, ga), state_err = worst(state_of(dp), state_of(one), false);
  const double lr = AdamOptions{}.lr;
  MESSAGE("summed gradients against one process's: ", grad_err,
          " of each tensor's scale; weights and statistics: ", state_err / lr, " lr at most");
  CHECK(grad_err < 1e-5);
  // Adam's first step moves a weight by lr·g/(|g| + eps): rounding δg in g moves that by at most
  // lr·δg/eps, which for the smallest gradients is a fraction of lr.
  CHECK(state_err < 0.25 * lr);  // a weight whose step flipped would be 2 lr off
  CHECK(same_bits(state_of(dp), rank0(state_of(dp))));
}

TEST_CASE("data parallel: resume repeats the numbers, and another rank count agrees with sync-bn") {
  const std::string dir = shared_dir("resume");
  for (bool sync : {false, true}) {
    CAPTURE(sync);
    const std::string whole = sync ? "whole_sync" : "whole", cut = sync ? "cut_sync" : "cut";
    // One step an epoch: with another rank count, Adam's steps would amplify the rounding
    // difference of each step after the first (as a change of thread count does in one process).
    train::TrainConfig c = config(dir, whole, sync);
    c.epoch_size = 1;
    train::Trainer(c, {}, &world()).run();  // 2 epochs of 1 step
    c.name = cut, c.epochs = 1;
    train::Trainer(c, {}, &world()).run();  // the first epoch
    c.epochs = 2, c.resume = true;
    if (!sync) {  // the same rank count: the same bits
      train::Trainer t(c, {}, &world());
      CHECK(t.run() == 1);
      if (world().rank() == 0)
        for (const char* f : {"checkpoint.safetensors", "progress_log_full.csv"})
          CHECK_MESSAGE(
              test::slurp(dir + "/" + cut + "/" + f) == test::slurp(dir + "/" + whole + "/" + f),
              f);
    } else if (world().rank() == 0) {  // one process takes it from there
      train::Trainer t(c);
      CHECK(t.run() == 1);
      const io::SafeTensors x = io::SafeTensors::read(dir + "/" + cut + "/checkpoint.safetensors");
      const io::SafeTensors y =
          io::SafeTensors::read(dir + "/" + whole + "/checkpoint.safetensors");
      double w = 0;
      for (const std::string& k : y.keys()) {
        if (k.rfind("adam.", 0) == 0) continue;
        const Tensor<float> a = x.tensor<float>(k), b = y.tensor<float>(k);
        w = std::max(w, double((a.vec() - b.vec()).abs().maxCoeff()));
      }
      const double lr = AdamOptions{}.lr;
      MESSAGE("2 ranks then 1 against 2 ranks throughout, after 2 steps: ", w / lr, " lr at most");
      CHECK(w < 0.25 * lr);  // as in the sync-bn test above
    }
    world().any(false);
    if (world().rank() == 0)  // 0.8 GB a run folder: two at most on the disk at once
      for (const std::string& f : {whole, cut}) fs::remove_all(dir + "/" + f);
  }
}

TEST_CASE("data parallel: a NaN in one rank's shard skips the step on every rank") {
  const loss::LossConfig cfg = loss::LossConfig::preset(Scene::Indoor, loss::LossMode::MS);
  train::TrainModel m(1, 4);
  Adam<float> opt(named_parameters<float>(m), AdamOptions{});
  data::Batch b = batch_of(world().rank(), 2, 1);
  if (world().rank() == 1) b.thermal[0][17] = std::numeric_limits<float>::quiet_NaN();
  const std::vector<Tensor<float>> before = state_of(m);
  const train::StepResult r = train::train_step(m, opt, b, cfg, &world(), false);
  CHECK_FALSE(r.applied);
  CHECK(!r.problem.empty());
  CHECK(same_bits(state_of(m), before));
  CHECK(opt.steps() == 0);
  // The next good step is taken on both, and keeps them equal.
  const train::StepResult ok =
      train::train_step(m, opt, batch_of(world().rank(), 2, 2), cfg, &world(), false);
  CHECK(ok.applied);
  CHECK(same_bits(state_of(m), rank0(state_of(m))));
}

// What run() threw on this rank: (its text, whether it was GroupStopped); ("", false) if nothing.
std::pair<std::string, bool> stopped(const train::TrainConfig& c) {
  try {
    train::Trainer(c, {}, &world()).run();
  } catch (const train::GroupStopped& e) {
    return {e.what(), true};
  } catch (const std::exception& e) { return {e.what(), false}; }
  return {"", false};
}

TEST_CASE("data parallel: a failed write or a refused resume on rank 0 stops every rank there") {
  const std::string dir = shared_dir("stop");
  const bool r0 = world().rank() == 0;
  train::TrainConfig c = config(dir, "blocked", false);
  c.epochs = 1, c.epoch_size = 1;
  // A folder where the epoch's first weights file goes: its write (a rename onto it) fails.
  if (r0) fs::create_directories(dir + "/blocked/dispnet_checkpoint.safetensors/in_the_way");
  world().any(false);
  const auto w = stopped(c);
  const std::string write = w.first;
  const bool write_group = w.second;
  CAPTURE(write);
  CHECK(write.find("dispnet_checkpoint.safetensors") != std::string::npos);
  CHECK(write_group == !r0);  // rank 0 its own error, rank 1 GroupStopped
  CHECK(world().any(write.empty()) == false);

  c.name = "refused";
  CHECK(stopped(c).first.empty());  // one epoch, on both
  c.resume = true, c.epochs = 2, c.seed = c.seed + 1;
  bool refused_type = false;
  if (r0) try {
      train::Trainer(c, {}, &world()).run();
    } catch (const train::ResumeRefused& e) {
      refused_type = std::string(e.what()).find("seed") != std::string::npos;
    } catch (...) {}
  const auto rf = r0 ? std::pair<std::string, bool>{} : stopped(c);
  const std::string refused = rf.first;
  const bool refused_group = rf.second;
  if (r0)
    CHECK(refused_type);
  else {
    CAPTURE(refused);
    CHECK(refused_group);
    CHECK(refused.find("seed") != std::string::npos);
  }
  // The sums still pair up: the next test case's steps run on both.
  double one = 1;
  world().sum(&one, 1);
  CHECK(one == world().size());
}

int main(int argc, char** argv) {
  train::MpiSession mpi(argc, argv);
  doctest::Context ctx(argc, argv);
  if (world().rank() != 0) ctx.setOption("out", "/dev/null");  // one report
  const int rc = ctx.run();
  const bool failed = world().any(rc != 0);
  if (world().rank() == 0) {
    long pid = long(::getpid());
    fs::remove_all(fs::temp_directory_path() / ("tsfm_test_mpi_" + std::to_string(pid)));
  }
  return failed ? 1 : 0;
}
