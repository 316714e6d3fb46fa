#include <filesystem>
#include <tsfm/nn/resnet.hpp>
#include <tsfm/train/checkpoint.hpp>

#include "test_util.hpp"

// Its own namespace: the tests of a layer compile as one translation unit.
namespace test_adam_checkpoint {

using namespace tsfm;
namespace fs = std::filesystem;

TEST_CASE("Adam makes torch.optim.Adam's update") {
  // f(p) = ½ Σ a·p², lr 0.1, betas (0.9, 0.999), eps 1e-8, weight decay 0.01. Step 1 by hand:
  // g = a·p + 0.01·p = (1.01, -4.02, 1.505); m̂ = g, v̂ = g², so p -= 0.1·g / (|g| + 1e-8) ≈ 0.1·sign(g).
  // Later steps: torch.optim.Adam in double (PyTorch 1.13).
  auto p = parameter(Tensor<double>({3}, std::vector<double>{1.0, -2.0, 0.5}));
  const Tensor<double> a({3}, std::vector<double>{1, 2, 3});
  Adam<double> opt({{"p", &p}}, {0.1, 0.9, 0.999, 1e-8, 0.01});
  const double want[4][3] = {{0.900000000990099, -1.9000000002487563, 0.40000000066445185},
                             {0.8004122296921293, -1.8001664861131867, 0.3011874209640877},
                             {0.7015862744735559, -1.700623392042656, 0.20487125149354113},
                             {0.6039390626403581, -1.6015048952842958, 0.11291539676401371}};
  for (int step = 0; step < 4; ++step) {
    CAPTURE(step);
    opt.zero_grad();
    sum(Var<double>(a) * square(p) * 0.5).backward();
    opt.step();
    for (int i = 0; i < 3; ++i)
      CHECK(p.value()[i] == doctest::Approx(want[step][i]).epsilon(1e-12));
  }
  CHECK(opt.steps() == 4);
}

TEST_CASE("Adam: the vector update is the one-value update bit for bit, at any length") {
  // adam_update runs 16 or 8 floats at a time where the CPU has the vectors, the rest one by one;
  // each value must be adam_update_one's. Lengths around the vector widths, values of every sign
  // and size, second moments from zero up.
  Rng rng(11);
  const AdamConsts<float> c{
      0.9f, 0.999f, 0.01f, 1e-8f, 1.0f / std::sqrt(1 - 0.999f * 0.999f), 0.1f / (1 - 0.9f * 0.9f)};
  for (Index n : {1, 7, 8, 15, 16, 17, 31, 33, 100}) {
    CAPTURE(n);
    std::vector<float> p(n), g(n), m(n), v(n);
    for (Index i = 0; i < n; ++i) {
      p[i] = float(rng.normal()) * std::pow(10.f, float(i % 7) - 3);
      g[i] = float(rng.normal()) * std::pow(10.f, float(i % 5) - 4);
      m[i] = float(rng.normal()) * 1e-3f;
      v[i] = i % 4 == 0 ? 0.f : float(rng.uniform()) * 1e-5f;
    }
    std::vector<float> p1 = p, m1 = m, v1 = v;
    adam_update(p.data(), g.data(), m.data(), v.data(), n, c);
    for (Index i = 0; i < n; ++i) adam_update_one(p1[i], g[i], m1[i], v1[i], c);
    for (Index i = 0; i < n; ++i) {
      CAPTURE(i);
      CHECK(p[i] == p1[i]);
      CHECK(m[i] == m1[i]);
      CHECK(v[i] == v1[i]);
    }
  }
}

TEST_CASE("Adam in float follows Adam in double over many blocks of a large tensor") {
  // 70 000 values: more than one of the update's blocks, split between threads. Float and double
  // from the same start and gradients agree to float precision after 3 steps.
  const Index n = 70000;
  Rng rng(3);
  std::vector<double> start(n), grad(n);
  for (Index i = 0; i < n; ++i) start[i] = rng.normal(), grad[i] = rng.normal() * 0.1;
  auto pf = parameter(Tensor<float>({n}, std::vector<float>(start.begin(), start.end())));
  auto pd = parameter(Tensor<double>({n}, start));
  Adam<float> of({{"p", &pf}}, {0.01, 0.9, 0.999, 1e-8, 0.01});
  Adam<double> od({{"p", &pd}}, {0.01, 0.9, 0.999, 1e-8, 0.01});
  const Tensor<double> gd({n}, grad);
  const Tensor<float> gf({n}, std::vector<float>(grad.begin(), grad.end()));
  for (int step = 0; step < 3; ++step) {
    of.zero_grad();
    od.zero_grad();
    sum(Var<float>(gf) * pf).backward();
    sum(Var<double>(gd) * pd).backward();
    of.step();
    od.step();
  }
  double worst = 0;
  for (Index i = 0; i < n; ++i)
    worst = std::max(worst, std::abs(double(pf.value()[i]) - pd.value()[i]));
  CHECK(worst < 1e-5);
  CHECK(std::abs(pd.value()[0] - start[0]) > 0.02);  // the steps did move it
}

TEST_CASE("Adam: a parameter group's lr scale is an lr of its own") {
  // Two parameters under one Adam, one at 3·lr, step like two Adams with lr and 3·lr: the update
  // of PyTorch's param_groups with lrs 0.1 and 0.3.
  const Tensor<double> a({3}, std::vector<double>{1, 2, 3});
  const auto start = [] {
    return parameter(Tensor<double>({3}, std::vector<double>{1.0, -2.0, 0.5}));
  };
  auto d = start(), q = start(), d1 = start(), q1 = start();
  Adam<double> both({{"disp.w", &d}, {"pose.w", &q}}, {0.1, 0.9, 0.999, 1e-8, 0.01});
  CHECK(both.scale_lr("pose.", 3) == 1);
  Adam<double> slow({{"w", &d1}}, {0.1, 0.9, 0.999, 1e-8, 0.01});
  Adam<double> fast({{"w", &q1}}, {0.3, 0.9, 0.999, 1e-8, 0.01});
  for (int step = 0; step < 4; ++step) {
    for (Adam<double>* o : {&both, &slow, &fast}) o->zero_grad();
    sum(Var<double>(a) * (square(d) + square(q) + square(d1) + square(q1)) * 0.5).backward();
    for (Adam<double>* o : {&both, &slow, &fast}) o->step();
    for (int i = 0; i < 3; ++i) {
      CHECK(d.value()[i] == doctest::Approx(d1.value()[i]).epsilon(1e-14));
      CHECK(q.value()[i] == doctest::Approx(q1.value()[i]).epsilon(1e-14));
    }
  }
  CHECK(std::abs(q.value()[0] - d.value()[0]) > 0.1);  // the scale did act
  CHECK_THROWS_WITH_AS(both.scale_lr("pose.", 0), doctest::Contains("lr scale must be positive"),
                       Error);
}

TEST_CASE("Adam: a frozen parameter and its moments stay as they are, and thaw where they were") {
  // Frozen for steps 1-2, then thawed: d steps like a fresh Adam started at step 3 would, except
  // that the bias corrections count all steps (as PyTorch's would with requires_grad off).
  const Tensor<double> a({3}, std::vector<double>{1, 2, 3});
  const auto start = [] {
    return parameter(Tensor<double>({3}, std::vector<double>{1.0, -2.0, 0.5}));
  };
  auto d = start(), q = start(), q1 = start();
  Adam<double> both({{"disp.w", &d}, {"pose.w", &q}}, {0.1, 0.9, 0.999, 1e-8, 0.01});
  Adam<double> alone({{"w", &q1}}, {0.1, 0.9, 0.999, 1e-8, 0.01});
  for (int step = 0; step < 4; ++step) {
    CAPTURE(step);
    CHECK(both.freeze("disp.", step < 2) == 1);
    for (Adam<double>* o : {&both, &alone}) o->zero_grad();
    sum(Var<double>(a) * (square(d) + square(q) + square(q1)) * 0.5).backward();
    for (Adam<double>* o : {&both, &alone}) o->step();
    for (int i = 0; i < 3; ++i) CHECK(q.value()[i] == q1.value()[i]);  // the other one: unchanged
    if (step < 2) {
      CHECK(d.value()[0] == 1.0);
      CHECK(d.value()[1] == -2.0);
      CHECK(both.slots()[0].exp_avg.vec().isZero(0));
      CHECK(both.slots()[0].exp_avg_sq.vec().isZero(0));
    }
  }
  // After steps 3 and 4 (thawed): by hand, m and v start from 0 at step 3.
  for (int i = 0; i < 3; ++i) {
    const double p0 = std::vector<double>{1.0, -2.0, 0.5}[std::size_t(i)];
    double p = p0, m = 0, v = 0;
    for (int t = 3; t <= 4; ++t) {
      const double g = a[i] * p + 0.01 * p;
      m = 0.9 * m + 0.1 * g, v = 0.999 * v + 0.001 * g * g;
      p -= 0.1 / (1 - std::pow(0.9, t)) * m /
           (std::sqrt(v) / std::sqrt(1 - std::pow(0.999, t)) + 1e-8);
    }
    CHECK(d.value()[i] == doctest::Approx(p).epsilon(1e-12));
    CHECK(std::abs(d.value()[i] - p0) > 0.05);
  }
  CHECK(both.freeze("nothing.", true) == 0);
}

namespace {
struct Model {
  nn::BasicBlock<float> block;
  template <class F>
  void visit(const std::string& p, F&& f) {
    block.visit(p + "block.", f);
  }
};

// One training step on data drawn from the trainer's Rng; returns the loss.
float train_step(Model& m, Adam<float>& opt, Rng& rng) {
  const Tensor<float> x = Tensor<float>::normal({2, 4, 8, 8}, rng);
  opt.zero_grad();
  Var<float> loss = mean(square(m.block(Var<float>(x), Mode::Train) - 0.5f));
  loss.backward();
  opt.step();
  return loss.value()[0];
}
}  // namespace

TEST_CASE("checkpoint: resume reproduces the next steps bit for bit") {
  const std::string path =
      (fs::temp_directory_path() / ("tsfm_ckpt_" + std::to_string(::getpid()) + ".safetensors"))
          .string();
  Rng init(9);
  Model a{nn::BasicBlock<float>(4, 8, 2, init)};
  Adam<float> opt_a(named_parameters<float>(a), {1e-2, 0.9, 0.999, 1e-8, 1e-4});
  Rng rng(123);
  for (int i = 0; i < 3; ++i) train_step(a, opt_a, rng);
  save_checkpoint(path, a, opt_a, TrainState{3, 1, rng.state()});
  CHECK(fs::exists(path));
  for (const auto& e : fs::directory_iterator(fs::temp_directory_path()))
    CHECK(e.path().string().find(path + ".tmp") == std::string::npos);

  std::vector<float> losses;
  for (int i = 0; i < 4; ++i) losses.push_back(train_step(a, opt_a, rng));

  Rng other(77);
  Model b{nn::BasicBlock<float>(4, 8, 2, other)};
  Adam<float> opt_b(named_parameters<float>(b), {1e-2, 0.9, 0.999, 1e-8, 1e-4});
  const TrainState s = load_checkpoint(path, b, opt_b);
  CHECK(s.step == 3);
  CHECK(s.epoch == 1);
  CHECK(opt_b.steps() == 3);
  Rng resumed(0);
  resumed.set_state(s.rng);
  for (int i = 0; i < 4; ++i)
    CHECK(train_step(b, opt_b, resumed) == losses[static_cast<std::size_t>(i)]);
  CHECK((a.block.conv2.weight.value().vec() == b.block.conv2.weight.value().vec()).all());
  CHECK((a.block.bn2.running_mean.vec() == b.block.bn2.running_mean.vec()).all());
  CHECK((opt_a.slots()[3].exp_avg_sq.vec() == opt_b.slots()[3].exp_avg_sq.vec()).all());

  // A network's weights alone are not a checkpoint; one without the optimiser state is refused,
  // naming what is missing.
  io::write_safetensors(path, nn::state_entries<float>(a), {{"format", "pt"}});
  CHECK_THROWS_WITH_AS(
      load_checkpoint(path, b, opt_b),
      (path + ": not a training checkpoint (its metadata has no format 'tsfm-checkpoint')").c_str(),
      Error);
  io::write_safetensors(path, nn::state_entries<float>(a),
                        {{"format", "tsfm-checkpoint"},
                         {"step", "1"},
                         {"epoch", "0"},
                         {"rng", "5"},
                         {"adam_step", "1"}});
  CHECK_THROWS_WITH_AS(
      load_checkpoint(path, b, opt_b),
      (path + ": checkpoint has no optimiser state 'adam.exp_avg.block.conv1.weight'").c_str(),
      Error);
  io::write_safetensors(path, nn::state_entries<float>(a),
                        {{"format", "tsfm-checkpoint"}, {"step", "x1"}});
  CHECK_THROWS_WITH_AS(
      load_checkpoint(path, b, opt_b),
      (path + ": checkpoint metadata 'step' is 'x1', expected a non-negative integer").c_str(),
      Error);
  fs::remove(path);
}

}  // namespace test_adam_checkpoint
