// The training layer: the loss is lowest at the truth on real (synthetic) data, the step's
// NaN/Inf guard, and the trainer's files, logs and exact resume on data/sample.
#include <doctest/doctest.h>

#include <filesystem>
#include <fstream>
#include <sstream>
#include <tsfm/io/safetensors.hpp>
#include <tsfm/nn/net_files.hpp>
#include <tsfm/synth/world.hpp>
#include <tsfm/train/trainer.hpp>

#include "test_util.hpp"

// Its own namespace: the tests of a layer compile as one translation unit.
namespace test_train {

using namespace tsfm;

namespace {
// Two MS steps on the sample data at 96 x 128, batch 1, validated with GT, saved under dir.
train::TrainConfig two_step_ms(const std::string& dir) {
  train::TrainConfig c;
  c.data = test::data_path("sample");
  c.save_dir = dir;
  c.height = 96, c.width = 128;
  c.batch = 1;
  c.epochs = 1, c.epoch_size = 2;
  c.with_gt = true;
  c.val_frame_step = 10;
  c.loss = loss::LossConfig::preset(Scene::Indoor, loss::LossMode::MS);
  return c;
}

data::Batch sample_batch(const std::string& split, bool gt, const std::string& root = "",
                         int interval = 1) {
  data::DatasetOptions o;
  o.split = split;
  o.height = 96, o.width = 128;
  o.interval = interval;
  o.load_depth = o.load_poses = gt;
  const data::Dataset ds = data::Dataset::open(root.empty() ? test::data_path("sample") : root, o);
  std::vector<data::Batch> items;
  for (Index i = 0; i < ds.size(); ++i) items.push_back(ds.get(i));
  return data::collate(items);
}

// Predictions from the ground truth (disp = 1 / depth; GT poses both ways), or a constant depth,
// or the poses perturbed (5 cm sideways and 0.01 rad about y, each way).
loss::Predictions<float> truth(const data::Batch& b, bool constant_depth, bool perturb = false) {
  loss::Predictions<float> p;
  for (int v = 0; v < b.views(); ++v) {
    Tensor<float> d = b.depth[std::size_t(v)];
    double mean = 0;
    for (Index i = 0; i < d.numel(); ++i) mean += d[i] / double(d.numel());
    for (Index i = 0; i < d.numel(); ++i) d[i] = constant_depth ? float(1 / mean) : 1 / d[i];
    p.disp.push_back({Var<float>(d)});
  }
  for (int r = 1; r < b.views(); ++r) {
    p.pose.emplace_back(gt_relative_pose(b, r));
    Tensor<float> inv({b.size(), 6});
    for (Index n = 0; n < b.size(); ++n) {
      data::Mat34 P[2];
      for (int v = 0; v < 2; ++v)
        for (int i = 0; i < 12; ++i)
          P[v](i / 4, i % 4) = b.pose[std::size_t(v ? r : 0)][n * 12 + i];
      const data::Vec6 q = data::relative_pose_vec(P[1], P[0]);
      for (int i = 0; i < 6; ++i) inv[n * 6 + i] = float(q(i));
    }
    p.pose_inv.emplace_back(inv);
  }
  if (perturb)
    for (auto* ps : {&p.pose, &p.pose_inv})
      for (Var<float>& v : *ps)
        for (Index n = 0; n < b.size(); ++n) {
          v.mutable_value()[n * 6 + 0] += 0.05f;
          v.mutable_value()[n * 6 + 4] += 0.01f;
        }
  return p;
}
}  // namespace

// A group of `n` that sends nothing: enough for the checks that come before any sum.
struct NoSends : Group {
  explicit NoSends(int n) : n_(n) {}
  int rank() const override { return 0; }
  int size() const override { return n_; }
  void sum(double*, Index) override {}
  void sum(float*, Index) override {}
  void broadcast(void*, std::size_t, int) override {}
  bool any(bool mine) override { return mine; }
  int n_;
};

TEST_CASE("loss: ground-truth depth and poses cost less than a constant depth or wrong poses") {
  // A well-lit room (RGB is informative) and aggressive motion, references t ± 2: pixels move
  // several pixels, so depth matters.
  namespace fs = std::filesystem;
  const std::string root = test::fresh_dir("loss_truth");
  fs::remove_all(root);
  synth::SynthOptions so;
  so.width = 128, so.height = 96, so.frames = 7;
  so.indoor_train = 2, so.indoor_test = 0, so.outdoor_train = 0, so.outdoor_test = 0;
  synth::write_dataset(root, so);
  io::detail::write_file_atomic(root + "/aggressive.txt", "indoor_varying_aggressive_01\n");
  const data::Batch b = sample_batch("aggressive.txt", true, root, 2);
  fs::remove_all(root);
  REQUIRE(b.has_depth());
  NoGradGuard ng;
  loss::LossConfig cfg = loss::LossConfig::preset(Scene::Indoor, loss::LossMode::MS);
  for (const bool paper_warp : {true, false}) {
    CAPTURE(paper_warp);
    if (!paper_warp) {
      cfg.forward_warp.mask_holes = cfg.forward_warp.depth_order = true;
      cfg.forward_warp.carried = CarriedDepth::Visible;
    }
    const auto gt = loss::multispectral_loss(truth(b, false), train::loss_inputs(b), cfg);
    const auto flat = loss::multispectral_loss(truth(b, true), train::loss_inputs(b), cfg);
    const auto off = loss::multispectral_loss(truth(b, false, true), train::loss_inputs(b), cfg);
    MESSAGE("GT rec_T ", gt.rec_T, " gc_T ", gt.gc_T, " rec_V ", gt.rec_V, " gc_V ", gt.gc_V,
            " | constant rec_T ", flat.rec_T, " rec_V ", flat.rec_V, " | perturbed rec_T ",
            off.rec_T, " gc_T ", off.gc_T, " rec_V ", off.rec_V, " gc_V ", off.gc_V);
    CHECK(gt.rec_T < flat.rec_T);
    CHECK(gt.rec_V < flat.rec_V);
    CHECK(gt.rec_T < 0.9 * off.rec_T);
    CHECK(gt.rec_V < 0.9 * off.rec_V);
    CHECK(gt.gc_T < 0.5 * off.gc_T);
    CHECK(gt.valid_V > 0.2);
  }
}

TEST_CASE("train_step: a non-finite loss skips the step and changes nothing; the guard stops") {
  data::Batch b = sample_batch("train_indoor.txt", false);
  train::TrainModel m(1, 3);
  Adam<float> opt(named_parameters<float>(m), AdamOptions{});
  const loss::LossConfig cfg = loss::LossConfig::preset(Scene::Indoor, loss::LossMode::MS);
  const Tensor<float> w0 = m.disp.encoder.conv1.weight.value();
  const Tensor<float> rm0 = m.disp.encoder.bn1.running_mean;
  data::Batch bad = b;
  bad.thermal[1][17] = std::numeric_limits<float>::quiet_NaN();
  const train::StepResult r = train::train_step(m, opt, bad, cfg);
  CHECK_FALSE(r.applied);
  CHECK(r.problem.find("non-finite") != std::string::npos);
  CHECK(opt.steps() == 0);
  CHECK(test::mismatch(m.disp.encoder.conv1.weight.value(), w0, 0).empty());
  CHECK(test::mismatch(m.disp.encoder.bn1.running_mean, rm0, 0).empty());
  const train::StepResult ok = train::train_step(m, opt, b, cfg);
  CHECK(ok.applied);
  CHECK(std::isfinite(ok.loss));
  CHECK(ok.loss > 0);
  CHECK(opt.steps() == 1);
  CHECK_FALSE(test::mismatch(m.disp.encoder.conv1.weight.value(), w0, 0).empty());

  train::NanGuard g{3};
  CHECK_FALSE(g.record(false));
  CHECK_FALSE(g.record(false));
  CHECK_FALSE(g.record(true));  // a good step resets the count
  CHECK_FALSE(g.record(false));
  CHECK_FALSE(g.record(false));
  CHECK(g.record(false));
  CHECK(g.total == 5);
}

TEST_CASE("train_step: recomputing the networks' activations gives the same step, bit for bit") {
  const data::Batch b = sample_batch("train_indoor.txt", false);
  const loss::LossConfig cfg = loss::LossConfig::preset(Scene::Indoor, loss::LossMode::MS);
  // The parameters and running statistics after two steps, in visiting order.
  const auto run = [&](train::Recompute rc, double* loss) {
    train::TrainModel m(1, 5);
    m.recompute = rc;
    Adam<float> opt(named_parameters<float>(m), AdamOptions{});
    for (int i = 0; i < 2; ++i) *loss = train::train_step(m, opt, b, cfg).loss;
    std::vector<Tensor<float>> state;
    m.visit("", [&](const std::string&, nn::StateRef<float> s) {
      state.push_back(s.is_param() ? s.param->value() : *s.tensor);
    });
    return state;
  };
  double l0 = 0, l1 = 0, l2 = 0;
  const std::vector<Tensor<float>> none = run(train::Recompute::None, &l0);
  const std::vector<Tensor<float>> pose = run(train::Recompute::Pose, &l1);
  const std::vector<Tensor<float>> all = run(train::Recompute::All, &l2);
  CHECK(l0 == l1);
  CHECK(l0 == l2);
  REQUIRE(none.size() == all.size());
  std::size_t differ_pose = 0, differ_all = 0;
  for (std::size_t i = 0; i < none.size(); ++i) {
    differ_pose += !test::mismatch(none[i], pose[i], 0).empty();
    differ_all += !test::mismatch(none[i], all[i], 0).empty();
  }
  CHECK(differ_pose == 0);
  CHECK(differ_all == 0);
  CHECK(train::parse_recompute("pose") == train::Recompute::Pose);
  CHECK_THROWS_WITH_AS(train::parse_recompute("some"), doctest::Contains("none, pose or all"),
                       Error);
}

// predict hands the depth net's weight transforms back after its forward calls; its backward,
// the tape's last, makes them again. The gradients are those of a forward that keeps them, bit
// for bit, and the tensors live as backward starts (and through the pose net's backward, where a
// full-size step peaks) are fewer by about those transforms.
TEST_CASE("train_step: the depth net's weight transforms handed back after its forward") {
  const data::Batch b = sample_batch("train_indoor.txt", false);
  const loss::LossConfig cfg = loss::LossConfig::preset(Scene::Indoor, loss::LossMode::MS);
  const auto grads = [&](bool hand_back, std::int64_t* at_backward) {
    train::TrainModel m(1, 5);
    m.recompute = train::Recompute::Pose;
    m.set_mode(Mode::Train);
    const std::int64_t before = live_tensor_bytes();
    {
      FixedConvWeights<float> fixed(nn::parameter_data<float>(m.disp, m.pose));
      const loss::LossTerms<float> t = loss::multispectral_loss(
          train::predict(m, b, cfg.mode, cfg.num_scales, hand_back ? &fixed : nullptr),
          train::loss_inputs(b), cfg);
      *at_backward = live_tensor_bytes() - before;
      t.total.backward();
    }
    std::vector<Tensor<float>> g;
    for (const auto& [name, p] : named_parameters<float>(m)) g.push_back(p->grad());
    return g;
  };
  std::int64_t kept = 0, handed = 0;
  const std::vector<Tensor<float>> a = grads(false, &kept), c = grads(true, &handed);
  REQUIRE(a.size() == c.size());
  std::size_t differ = 0;
  for (std::size_t i = 0; i < a.size(); ++i) differ += !test::mismatch(a[i], c[i], 0).empty();
  CHECK(differ == 0);
  // The scale of the transforms: 16/9 of the depth net's 3 × 3 weights (F(2×2, 3×3)).
  train::TrainModel m(1, 5);
  double wino = 0;
  for (const auto& [name, p] : named_parameters<float>(m.disp)) {
    const Shape& s = p->value().shape();
    if (s.rank() == 4 && s[2] == 3 && s[3] == 3 && s[0] >= 8 && s[1] >= 8)
      wino += 16.0 / 9.0 * double(p->value().numel()) * sizeof(float);
  }
  MESSAGE("live as backward starts: ", kept / 1e6, " MB keeping them, ", handed / 1e6,
          " MB handing them back; 16/9 of the depth net's 3 x 3 weights: ", wino / 1e6, " MB");
  CHECK(double(kept - handed) > 0.5 * wino);
  CHECK(double(kept - handed) < 1.5 * wino);
}

TEST_CASE("train_step: steps on planned memory give the same numbers as on the ordinary path") {
  const data::Batch b = sample_batch("train_indoor.txt", false);
  const loss::LossConfig cfg = loss::LossConfig::preset(Scene::Indoor, loss::LossMode::MS);
  // Three steps (recorded, then two from the plan), the losses and the state after them.
  const auto run = [&](bool planned, std::vector<double>* losses) {
    reset_allocation_plan();
    set_allocation_planning(planned);
    train::TrainModel m(1, 5);
    Adam<float> opt(named_parameters<float>(m), AdamOptions{});
    for (int i = 0; i < 3; ++i) losses->push_back(train::train_step(m, opt, b, cfg).loss);
    set_allocation_planning(true);
    std::vector<Tensor<float>> state;
    m.visit("", [&](const std::string&, nn::StateRef<float> s) {
      state.push_back(s.is_param() ? s.param->value() : *s.tensor);
      const bool kept = s.is_param() && s.param->has_grad();
      CHECK_FALSE(kept);  // freed after Adam's step
    });
    return state;
  };
  std::vector<double> lp, lo;
  const std::vector<Tensor<float>> planned = run(true, &lp);
  const AllocationPlanStats s = allocation_plan_stats();
  const std::vector<Tensor<float>> ordinary = run(false, &lo);
  if (TSFM_ALLOC_PLAN) {
    CHECK(s.recordings == 1);
    CHECK(s.replays == 2);
    CHECK(s.misses == 0);
    CHECK(s.hits == 2 * s.planned_blocks);
    CHECK(s.planned_blocks > 100);
    CHECK(s.arena_bytes >= s.live_peak_bytes);
    CHECK(double(s.arena_bytes) <= 1.05 * double(s.live_peak_bytes));
  }
  CHECK(lp == lo);
  REQUIRE(planned.size() == ordinary.size());
  std::size_t differ = 0;
  for (std::size_t i = 0; i < planned.size(); ++i)
    differ += !test::mismatch(planned[i], ordinary[i], 0).empty();
  CHECK(differ == 0);
  reset_allocation_plan();
}

TEST_CASE("train_step in bfloat16: the same numbers run after run, near float's; its names") {
  CHECK(parse_precision("bf16") == MatmulPrecision::BFloat16);
  CHECK(std::string(precision_name(MatmulPrecision::Float32)) == "f32");
  CHECK_THROWS_WITH_AS(parse_precision("fp16"), "precision: expected f32 or bf16, got 'fp16'",
                       Error);
  train::TrainConfig c;
  CHECK(c.settings()["precision"] == "f32");  // run.json keeps it: it changes the numbers
  c.precision = MatmulPrecision::BFloat16;
  CHECK(c.settings()["precision"] == "bf16");
  if (!bf16_matmul_supported()) {
    MESSAGE("no AVX512_BF16 on this CPU or in this build: bfloat16 steps are not tested here");
    return;
  }
  const data::Batch b = sample_batch("train_indoor.txt", false);
  const loss::LossConfig cfg = loss::LossConfig::preset(Scene::Indoor, loss::LossMode::MS);
  const auto run = [&](MatmulPrecision p, std::vector<double>& losses) {
    const MatmulPrecisionGuard guard(p);
    train::TrainModel m(1, 5);
    Adam<float> opt(named_parameters<float>(m), AdamOptions{});
    for (int i = 0; i < 3; ++i) {
      const train::StepResult r = train::train_step(m, opt, b, cfg);
      CHECK(r.applied);
      losses.push_back(r.loss);
    }
  };
  std::vector<double> f32, b16, again;
  run(MatmulPrecision::Float32, f32);
  run(MatmulPrecision::BFloat16, b16);
  run(MatmulPrecision::BFloat16, again);
  CHECK(b16 == again);
  for (std::size_t i = 0; i < f32.size(); ++i) {
    CAPTURE(i);
    CHECK(std::isfinite(b16[i]));
    CHECK(b16[i] != f32[i]);                                      // bfloat16 did run
    CHECK(std::abs(b16[i] - f32[i]) <= 2e-2 * std::abs(f32[i]));  // and stays near
  }
}

TEST_CASE("trainer: --profile times the steps after its warm-up ones and writes nothing") {
  namespace fs = std::filesystem;
  const std::string dir = test::fresh_dir("profile");
  fs::remove_all(dir);
  train::TrainConfig c;
  c.data = test::data_path("sample");
  c.save_dir = dir;
  c.height = 64, c.width = 96;
  c.batch = 1;
  c.loss = loss::LossConfig::preset(Scene::Indoor, loss::LossMode::T);
  train::Trainer t(c);
  const profile::Profiler p = t.profile(2, 1);
  CHECK(p.sessions() == 2);
  CHECK(p.seconds() > 0);
  CHECK_FALSE(fs::exists(dir + "/" + c.name));
  CHECK_THROWS_WITH_AS(t.profile(1, -1),
                       "Trainer::profile: warm-up steps must be at least 0, got -1", Error);
  CHECK_THROWS_WITH_AS(t.profile(0), "Trainer::profile: needs at least 1 step, got 0", Error);
}

TEST_CASE("trainer: files, logs with matching headers, and a resume that repeats the run exactly") {
  namespace fs = std::filesystem;
  const std::string dir = test::fresh_dir("train");
  fs::remove_all(dir);
  train::TrainConfig c;
  c.data = test::data_path("sample");
  c.save_dir = dir;
  c.height = 96, c.width = 128;
  c.batch = 1;
  c.epochs = 2, c.epoch_size = 2;
  c.val_batches = 1;
  c.loss = loss::LossConfig::preset(Scene::Indoor, loss::LossMode::MS);
  c.name = "whole";
  CHECK(train::Trainer(c).run() == 4);
  for (const char* f :
       {"checkpoint.safetensors", "dispnet_checkpoint.safetensors",
        "exp_pose_checkpoint.safetensors", "dispnet_model_best.safetensors",
        "exp_pose_model_best.safetensors", "best.json", "validation.json", "curves.png"})
    CHECK_MESSAGE(fs::exists(dir + "/whole/" + f), f);
  // Headers match rows.
  for (const char* f : {"progress_log_full.csv", "progress_log_summary.csv"}) {
    CAPTURE(f);
    std::istringstream s(test::slurp(dir + "/whole/" + f));
    std::string line;
    std::getline(s, line);
    const auto cols = std::count(line.begin(), line.end(), ',');
    int rows = 0;
    while (std::getline(s, line)) {
      CHECK(std::count(line.begin(), line.end(), ',') == cols);
      ++rows;
    }
    CHECK(rows == (std::string(f).find("full") != std::string::npos ? 4 : 2));
  }
  // The networks' files load into PyTorch-named networks.
  nn::DispResNet<float> d = nn::open_disp_net<float>(dir + "/whole/dispnet_checkpoint.safetensors");
  CHECK(d.encoder.in_channels == 1);

  // One epoch, then a resume: every file as in the whole run, byte for byte.
  c.name = "resumed";
  c.max_steps = 2;
  CHECK(train::Trainer(c).run() == 2);
  {  // what a kill after step 3 leaves behind: a row past the checkpoint and a torn line
    std::ofstream f(dir + "/resumed/progress_log_full.csv", std::ios::app);
    f << "3,1,1,9,9,9,9,9,0,1,1,1,0\n4,1,2,9";
  }
  c.max_steps = 0;
  c.resume = true;
  CHECK(train::Trainer(c).run() == 2);
  for (const char* f : {"dispnet_checkpoint.safetensors", "exp_pose_checkpoint.safetensors",
                        "checkpoint.safetensors", "progress_log_full.csv",
                        "progress_log_summary.csv", "validation.json", "curves.png"}) {
    CAPTURE(f);
    CHECK(test::slurp(dir + "/whole/" + f) == test::slurp(dir + "/resumed/" + f));
  }
  // A depth warm-up: in its steps the depth net's parameters stay at their start; the pose learns.
  {
    train::TrainConfig w = c;
    w.name = "warmup", w.resume = false, w.max_steps = 1, w.depth_warmup = 1;
    train::Trainer t(w);
    std::vector<std::pair<std::string, Tensor<float>>> before;
    for (auto& [name, p] : named_parameters<float>(t.model()))
      before.emplace_back(name, p->value());
    CHECK(t.run() == 1);
    int disp = 0, pose_moved = 0;
    const auto after = named_parameters<float>(t.model());
    REQUIRE(after.size() == before.size());
    for (std::size_t k = 0; k < after.size(); ++k) {
      const bool same = (after[k].second->value().vec() == before[k].second.vec()).all();
      if (before[k].first.rfind("disp.", 0) == 0) {
        CHECK_MESSAGE(same, before[k].first);
        ++disp;
      } else if (!same) {
        ++pose_moved;
      }
    }
    CHECK(disp > 80);
    CHECK(pose_moved > 50);
  }
  // Bad configuration is named.
  train::TrainConfig bad = c;
  bad.height = 100;
  CHECK_THROWS_WITH(train::Trainer{bad},
                    "TrainConfig.height and TrainConfig.width must be positive multiples of 32, "
                    "got 100 x 128");
  bad = c;
  bad.name = "nothing_here";
  CHECK_THROWS_WITH(train::Trainer(bad).run(),
                    doctest::Contains("TrainConfig.resume: no checkpoint at"));
  // A resume with other settings than the run's is refused, each field named with both values,
  // before anything is read or written; the run then resumes with its own. (tsfm-train names
  // the flags: tests/resume_kill.sh.)
  {
    const nlohmann::json saved = nlohmann::json::parse(test::slurp(dir + "/resumed/run.json"));
    CHECK(saved["settings"]["loss.mode"] == "MS");
    CHECK(saved["settings"]["epoch_size"] == 2);
    CHECK(saved["settings"]["loss.lambda_V"] == 1.0);
    CHECK(saved["threads"] == max_threads());
    CHECK_FALSE(saved["settings"].contains("epochs"));  // a run may be extended
    const std::string ck = test::slurp(dir + "/resumed/checkpoint.safetensors");
    train::TrainConfig other = c;
    other.loss.mode = loss::LossMode::T;
    other.epoch_size = 3;
    other.loss.lambda_V = 0.5;
    other.loss.forward_warp.detach_flow = true;
    other.epochs = 5;
    CHECK_THROWS_WITH_AS(
        train::Trainer(other).run(),
        ("TrainConfig.resume: the run in " + dir +
         "/resumed/run.json was started with TrainConfig.loss.mode MS (now T), "
         "TrainConfig.epoch_size 2 (now 3), TrainConfig.loss.lambda_V 1.0 (now 0.5), "
         "TrainConfig.loss.forward_warp.detach_flow false (now true). Resume it with its own "
         "settings, or give a new TrainConfig.name to start another run.")
            .c_str(),
        train::ResumeRefused);
    CHECK(test::slurp(dir + "/resumed/checkpoint.safetensors") == ck);
    {  // a damaged file is named
      std::ofstream f(dir + "/resumed/run.json");
      f << "{\"settings\": 3}";
    }
    CHECK_THROWS_WITH(train::Trainer(c).run(), doctest::Contains("resumed/run.json: expected"));
    std::ofstream(dir + "/resumed/run.json") << saved.dump();
    c.epochs = 3;  // more epochs: allowed
    CHECK(train::Trainer(c).run() == 2);
  }
  fs::remove_all(dir);
}

TEST_CASE("trainer: the successor's loss images train, and run.json holds them") {
  namespace fs = std::filesystem;
  const std::string dir = test::fresh_dir("train_loss_image");
  train::TrainConfig c;
  c.data = test::data_path("sample");
  c.save_dir = dir;
  c.height = 96, c.width = 128;
  c.batch = 1;
  c.epochs = 1, c.epoch_size = 1;
  c.val_batches = 1;
  c.loss = loss::LossConfig::preset(Scene::Indoor, loss::LossMode::MS);
  c.thermal_loss_image = thermal::LossImage::Clahe;
  c.name = "clahe";
  train::TrainEvents ev;
  ev.on_batch = [](Index, data::Batch& b) {
    REQUIRE(b.thermal_loss.size() == 3);
    CHECK(b.thermal_loss[0].dim(1) == 1);  // one channel, not N_CC's three
  };
  CHECK(train::Trainer(c, ev).run() == 1);
  const nlohmann::json saved = nlohmann::json::parse(test::slurp(dir + "/clahe/run.json"));
  CHECK(saved["settings"]["thermal_loss_image"] == "clahe");
  CHECK(saved["settings"]["clahe_clip"] == 3.0);  // indoors, as published
  CHECK(saved["settings"]["rearrange_bins"] == 30);
  const std::string summary = test::slurp(dir + "/clahe/progress_log_summary.csv");
  CHECK(summary.find("nan") == std::string::npos);
  train::TrainConfig other = c;
  other.resume = true;
  other.thermal_loss_image = thermal::LossImage::Rearranged;
  CHECK_THROWS_WITH_AS(train::Trainer(other).run(),
                       doctest::Contains("TrainConfig.thermal_loss_image clahe (now rearranged)"),
                       train::ResumeRefused);
  train::TrainConfig bad = c;
  bad.name = "bins";
  bad.rearrange_bins = 1;
  CHECK_THROWS_WITH(train::Trainer{bad}, "TrainConfig.rearrange_bins: 2 to 4096 bins, got 1");
  fs::remove_all(dir);
}

TEST_CASE("trainer: a learned unit trains, is logged, checkpointed and resumed exactly") {
  namespace fs = std::filesystem;
  const std::string dir = test::fresh_dir("train_unit");
  train::TrainConfig c;
  c.data = test::data_path("sample");
  c.save_dir = dir;
  c.height = 96, c.width = 128;
  c.batch = 1;
  c.epochs = 2, c.epoch_size = 1;
  c.val_batches = 1;
  c.loss = loss::LossConfig::preset(Scene::Indoor, loss::LossMode::MS);
  c.loss.depth_unit = 20;  // where the learned unit starts
  c.learn_unit = true;
  c.unit_lr = 0.05;
  c.name = "whole";
  CHECK(train::Trainer(c).run() == 2);
  // The log's last column: the unit after each step, moved from 20 m by at most 0.05 in its log.
  std::istringstream log(test::slurp(dir + "/whole/progress_log_full.csv"));
  std::string header, row;
  std::getline(log, header);
  CHECK(header.size() > 5);
  CHECK(header.substr(header.size() - 5) == ",unit");
  std::getline(log, row);
  const double unit = std::stod(row.substr(row.rfind(',') + 1));
  CHECK(unit != 20);
  CHECK(std::abs(std::log(unit / 20)) <= 0.05 * 1.001);
  const io::SafeTensors ck = io::SafeTensors::read(dir + "/whole/checkpoint.safetensors");
  CHECK(ck.has("unit.log_scale"));
  CHECK(ck.has("adam.exp_avg.unit.log_scale"));
  const nlohmann::json saved = nlohmann::json::parse(test::slurp(dir + "/whole/run.json"));
  CHECK(saved["settings"]["learn_unit"] == true);
  // One epoch, then a resume: the same files as the whole run, byte for byte.
  c.name = "resumed";
  c.max_steps = 1;
  CHECK(train::Trainer(c).run() == 1);
  c.max_steps = 0;
  c.resume = true;
  CHECK(train::Trainer(c).run() == 1);
  for (const char* f : {"checkpoint.safetensors", "progress_log_full.csv", "validation.json"}) {
    CAPTURE(f);
    CHECK(test::slurp(dir + "/whole/" + f) == test::slurp(dir + "/resumed/" + f));
  }
  // Only MS has a unit to learn.
  train::TrainConfig t = c;
  t.name = "thermal", t.resume = false;
  t.loss.mode = loss::LossMode::T;
  CHECK_THROWS_WITH(train::Trainer{t},
                    "TrainConfig.learn_unit: the unit is that of the visible terms of --mode MS, "
                    "not T");
  fs::remove_all(dir);
}

TEST_CASE("loss: derotated poses are composed with their rotations; the identity changes nothing") {
  const data::Batch b = sample_batch("val_indoor.txt", true);
  const loss::LossConfig cfg = loss::LossConfig::preset(Scene::Indoor, loss::LossMode::MS);
  const loss::LossInputs<float> in = train::loss_inputs(b);
  const loss::Predictions<float> whole = truth(b, false);
  const double at_truth = double(loss::multispectral_loss(whole, in, cfg).total.value()[0]);
  // Identity rotations: the same loss, bit for bit (R·P with R = I is P exactly).
  Tensor<float> I({b.size(), 3, 3});
  for (Index n = 0; n < b.size(); ++n)
    for (int i = 0; i < 3; ++i) I[n * 9 + i * 4] = 1;
  loss::Predictions<float> id = whole;
  id.pose_rot.assign(whole.pose.size(), I);
  id.pose_inv_rot.assign(whole.pose.size(), I);
  CHECK(double(loss::multispectral_loss(id, in, cfg).total.value()[0]) == at_truth);
  // The true motions split into a rotation R and the residual R⁻¹·P: the loss of the truth again,
  // to float rounding; the residual alone (no R) costs more.
  loss::Predictions<float> split = whole, residual_only = whole;
  for (std::size_t r = 0; r < whole.pose.size(); ++r)
    for (int dir = 0; dir < 2; ++dir) {
      const Tensor<float>& full = (dir ? whole.pose_inv : whole.pose)[r].value();
      Tensor<float> R({b.size(), 3, 3}), res({b.size(), 6});
      for (Index n = 0; n < b.size(); ++n) {
        data::Vec6 v;
        for (int i = 0; i < 6; ++i) v(i) = full[n * 6 + i];
        const Eigen::Matrix4d P = data::pose_mat(v);
        Eigen::Matrix4d Rn = Eigen::Matrix4d::Identity();
        Rn.topLeftCorner<3, 3>() = P.topLeftCorner<3, 3>();
        const data::Vec6 q = data::pose_vec(Rn.transpose() * P);
        for (int i = 0; i < 9; ++i) R[n * 9 + i] = float(Rn(i / 3, i % 3));
        for (int i = 0; i < 6; ++i) res[n * 6 + i] = float(q(i));
      }
      (dir ? split.pose_inv : split.pose)[r] = Var<float>(res);
      (dir ? residual_only.pose_inv : residual_only.pose)[r] = Var<float>(res);
      (dir ? split.pose_inv_rot : split.pose_rot).push_back(R);
    }
  const double composed = double(loss::multispectral_loss(split, in, cfg).total.value()[0]);
  CHECK(composed == doctest::Approx(at_truth).epsilon(1e-4));
  CHECK(double(loss::multispectral_loss(residual_only, in, cfg).total.value()[0]) > at_truth);
  loss::Predictions<float> bad = whole;
  bad.pose_rot.assign(1, I);
  CHECK_THROWS_WITH(loss::multispectral_loss(bad, in, cfg),
                    doctest::Contains("derotated poses need a rotation for each pose"));
}

TEST_CASE("trainer: derotated pairs train; the pose files say so and the tools follow them") {
  namespace fs = std::filesystem;
  const std::string dir = test::fresh_dir("train_derotate");
  train::TrainConfig c = two_step_ms(dir);
  c.derotate = true;
  c.name = "derotated";
  CHECK(train::Trainer(c).run() == 2);
  const nlohmann::json saved = nlohmann::json::parse(test::slurp(dir + "/derotated/run.json"));
  CHECK(saved["settings"]["derotate"] == true);
  const std::string summary = test::slurp(dir + "/derotated/progress_log_summary.csv");
  CHECK(summary.find("nan") == std::string::npos);
  const std::string pose_file = dir + "/derotated/exp_pose_checkpoint.safetensors";
  bool derotated = false;
  nn::open_pose_net<float>(pose_file, &derotated);
  CHECK(derotated);
  CHECK_FALSE(nn::derotated_pose_file(
      io::SafeTensors::read(dir + "/derotated/dispnet_checkpoint.safetensors")));
  CHECK(nn::input_norm_file(io::SafeTensors::read(pose_file), pose_file) ==
        thermal::InputNorm::Fixed);
  // Its validation figures are the evaluation's with the file's setting.
  nn::DispResNet<float> disp =
      nn::open_disp_net<float>(dir + "/derotated/dispnet_checkpoint.safetensors");
  nn::PoseResNet<float> pose = nn::open_pose_net<float>(pose_file);
  eval::EvalOptions eo;
  eo.data.split = c.split(Split::Val);
  eo.data.height = c.height, eo.data.width = c.width;
  eo.frame_step = c.val_frame_step;
  eo.derotate = true;
  const eval::EvalResult r = eval::evaluate(disp, &pose, c.data, eo);
  CHECK(r.has_pose);
  CHECK(std::isfinite(r.pose.ate));
  eo.derotate = false;
  const eval::EvalResult whole = eval::evaluate(disp, &pose, c.data, eo);
  CHECK(whole.pose.ate != r.pose.ate);  // the path differs
  CHECK(whole.depth.abs_rel == r.depth.abs_rel);
  // A resume must keep the setting; pretrained weights must match it.
  train::TrainConfig other = c;
  other.resume = true;
  other.derotate = false;
  CHECK_THROWS_WITH_AS(train::Trainer(other).run(),
                       doctest::Contains("TrainConfig.derotate true (now false)"),
                       train::ResumeRefused);
  train::TrainConfig fresh = c;
  fresh.name = "from_derotated";
  fresh.derotate = false;
  fresh.pretrained_pose = pose_file;
  CHECK_THROWS_WITH(train::Trainer{fresh},
                    doctest::Contains("a pose net trained on derotated pairs, but "
                                      "TrainConfig.derotate is off (they must match)"));
  fs::remove_all(dir);
}

TEST_CASE("trainer: input normalised per image trains; the weight files say so, the tools follow") {
  namespace fs = std::filesystem;
  const std::string dir = test::fresh_dir("train_input_norm");
  train::TrainConfig c = two_step_ms(dir);
  c.input_norm = thermal::InputNorm::Image;
  c.name = "image";
  // What the networks see: each view's thermal image at mean 0 and deviation 1; the loss images
  // and RGB as before.
  data::DatasetOptions d;
  d.split = c.split(Split::Train);
  d.height = c.height, d.width = c.width;
  d.augment = false;
  const data::Dataset fixed_ds = data::Dataset::open(c.data, d);
  d.input_norm = thermal::InputNorm::Image;
  const data::Dataset image_ds = data::Dataset::open(c.data, d);
  const data::Batch fb = fixed_ds.get(0), ib = image_ds.get(0);
  for (std::size_t v = 0; v < ib.thermal.size(); ++v) {
    const Tensor<float>& x = ib.thermal[v];
    double s = 0, ss = 0;
    for (Index i = 0; i < x.numel(); ++i) s += x[i];
    const double mean = s / double(x.numel());
    for (Index i = 0; i < x.numel(); ++i) ss += (x[i] - mean) * (x[i] - mean);
    CHECK(std::abs(mean) < 1e-5);
    CHECK(std::sqrt(ss / double(x.numel())) == doctest::Approx(1.0).epsilon(1e-4));
    CHECK(test::differ(ib.thermal_loss[v], fb.thermal_loss[v]) == "");
    CHECK(test::differ(ib.rgb[v], fb.rgb[v]) == "");
    CHECK(test::differ(ib.thermal[v], fb.thermal[v]) != "");
  }

  CHECK(train::Trainer(c).run() == 2);
  const nlohmann::json saved = nlohmann::json::parse(test::slurp(dir + "/image/run.json"));
  CHECK(saved["settings"]["input_norm"] == "image");
  const std::string disp_file = dir + "/image/dispnet_checkpoint.safetensors",
                    pose_file = dir + "/image/exp_pose_checkpoint.safetensors";
  thermal::InputNorm dn = thermal::InputNorm::Fixed, pn = thermal::InputNorm::Fixed;
  nn::DispResNet<float> disp = nn::open_disp_net<float>(disp_file, &dn);
  nn::PoseResNet<float> pose = nn::open_pose_net<float>(pose_file, nullptr, &pn);
  CHECK(dn == thermal::InputNorm::Image);
  CHECK(pn == thermal::InputNorm::Image);
  CHECK(nn::input_norm_file(io::SafeTensors::read(dir + "/image/dispnet_model_best.safetensors"),
                            "best") == thermal::InputNorm::Image);
  // The last validation's AbsRel is the evaluation's with the file's setting, not the fixed one.
  eval::EvalOptions eo;
  eo.data.split = c.split(Split::Val);
  eo.data.height = c.height, eo.data.width = c.width;
  eo.frame_step = c.val_frame_step;
  eo.data.input_norm = thermal::InputNorm::Image;
  const eval::EvalResult r = eval::evaluate(disp, &pose, c.data, eo);
  const nlohmann::json best = nlohmann::json::parse(test::slurp(dir + "/image/best.json"));
  CHECK(best["value"].get<double>() == doctest::Approx(r.depth.abs_rel).epsilon(1e-12));
  eo.data.input_norm = thermal::InputNorm::Fixed;
  CHECK(eval::evaluate(disp, &pose, c.data, eo).depth.abs_rel != r.depth.abs_rel);

  // Pretrained weights must match the setting; the RGB baseline takes no thermal input.
  train::TrainConfig fresh = c;
  fresh.name = "from_image";
  fresh.input_norm = thermal::InputNorm::Fixed;
  fresh.pretrained_disp = disp_file;
  CHECK_THROWS_WITH(train::Trainer{fresh},
                    doctest::Contains("a net trained on input normalised 'image', but "
                                      "TrainConfig.input_norm is 'fixed' (they must match)"));
  fresh.pretrained_disp.clear();
  fresh.input_norm = thermal::InputNorm::Image;
  fresh.loss.mode = loss::LossMode::RGB;
  CHECK_THROWS_WITH(train::Trainer{fresh},
                    doctest::Contains("TrainConfig.input_norm image normalises the thermal input"));
  fs::remove_all(dir);
}

TEST_CASE("trainer: an error in validation leaves each net in the mode it had") {
  namespace fs = std::filesystem;
  const std::string root = test::fresh_dir("val_error");
  fs::remove_all(root);
  fs::copy(test::data_path("sample"), root, fs::copy_options::recursive);
  // The first validation frame cut after its header: opening the split reads only the headers,
  // the first validation batch decodes it.
  const std::string frame = root + "/indoor_dark_slow_00/Thermal/000000.png";
  const std::string head = test::slurp(frame).substr(0, 40);
  std::ofstream(frame, std::ios::binary | std::ios::trunc) << head;
  train::TrainConfig c;
  c.data = root;
  c.save_dir = root + "/runs";
  c.height = 96, c.width = 128;
  c.batch = 1, c.val_batches = 1;
  train::Trainer t(c);
  t.model().pose.mode = Mode::Eval;
  CHECK(t.model().disp.mode == Mode::Train);
  CHECK_THROWS_WITH_AS(t.validation_loss(), doctest::Contains("truncated PNG"), Error);
  CHECK(t.model().disp.mode == Mode::Train);
  CHECK(t.model().pose.mode == Mode::Eval);
  fs::remove_all(root);
}

TEST_CASE("trainer: the batch must split evenly between the ranks") {
  train::TrainConfig c;
  c.data = test::data_path("sample");
  c.save_dir = test::fresh_dir("ranks");
  c.height = 64, c.width = 96;
  c.batch = 3;
  c.loss = loss::LossConfig::preset(Scene::Indoor, loss::LossMode::MS);
  NoSends two(2);
  CHECK_THROWS_WITH(train::Trainer(c, {}, &two),
                    "TrainConfig.batch 3 does not split into 2 equal shards, one a rank: give a "
                    "multiple of 2");
  c.batch = 2;
  CHECK(train::Trainer(c, {}, &two).ranks() == 2);
  NoSends one(1);  // a group of one is no group
  CHECK(train::Trainer(c, {}, &one).ranks() == 1);
  CHECK(c.settings()["sync_bn"] == false);
}

}  // namespace test_train
