// Faults in a training run (docs/reliability.md): a full disk at a checkpoint, a damaged or
// truncated checkpoint with the fall-back to the generation before, a second trainer on one run
// folder, a read-only run folder, NaN and Inf injected into a batch and a gradient.
#include <doctest/doctest.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <tsfm/train/trainer.hpp>

#include "test_util.hpp"

namespace test_faults {

using namespace tsfm;
namespace fs = std::filesystem;

namespace {
train::TrainConfig small_run(const std::string& dir, const std::string& name) {
  train::TrainConfig c;
  c.data = test::data_path("sample");
  c.save_dir = dir;
  c.name = name;
  c.height = 96, c.width = 128;
  c.batch = 1;
  c.epochs = 2, c.epoch_size = 2;
  c.val_batches = 1;
  c.loss = loss::LossConfig::preset(Scene::Indoor, loss::LossMode::T);
  return c;
}

struct WriteBudget {
  explicit WriteBudget(std::int64_t n) { io::detail::write_faults().budget = n; }
  ~WriteBudget() { io::detail::write_faults().budget = -1; }
};

std::vector<std::string> temporaries(const std::string& dir) {
  std::vector<std::string> t;
  for (const auto& e : fs::directory_iterator(dir))
    if (e.path().filename().string().find(".tmp.") != std::string::npos)
      t.push_back(e.path().string());
  return t;
}

// Every tensor of every safetensors file under dir is finite.
bool all_finite(const std::string& dir) {
  for (const auto& e : fs::directory_iterator(dir)) {
    if (e.path().extension() != ".safetensors") continue;
    const io::SafeTensors st = io::SafeTensors::read(e.path().string());
    for (const std::string& k : st.keys())
      if (st.info(k).dtype != io::DType::I64 && !st.tensor<float>(k).vec().allFinite())
        return false;
  }
  return true;
}

std::int64_t checkpoint_step(const std::string& path) {
  return std::stoll(io::SafeTensors::read(path).metadata().at("step"));
}

void flip_byte(const std::string& path, std::size_t at) {
  std::fstream f(path, std::ios::in | std::ios::out | std::ios::binary);
  f.seekg(std::streamoff(at));
  const char c = char(f.get() ^ 0x40);
  f.seekp(std::streamoff(at));
  f.put(c);
}
}  // namespace

TEST_CASE("faults: a full disk at a checkpoint stops the run; the one before stays and resumes") {
  const std::string dir = test::fresh_dir("fault_disk");
  train::TrainConfig c = small_run(dir, "r");
  c.epochs = 3;
  std::string error;
  {
    train::TrainEvents ev;
    std::unique_ptr<WriteBudget> budget;
    // After the first epoch's files, 100 kB more: the logs and validation.json fit, the
    // networks' files do not.
    ev.on_epoch = [&](Index epoch, const std::string&) {
      if (epoch == 1) budget = std::make_unique<WriteBudget>(100000);
    };
    try {
      train::Trainer(c, ev).run();
    } catch (const Error& e) { error = e.what(); }
  }
  CHECK_MESSAGE(error.find("write failed (No space left on device); the file is unchanged") !=
                    std::string::npos,
                error);
  CHECK(temporaries(dir + "/r").empty());
  CHECK(checkpoint_step(dir + "/r/checkpoint.safetensors") == 2);
  // The disk has room again: the run resumes from the first epoch's checkpoint and ends.
  c.resume = true;
  CHECK(train::Trainer(c).run() == 4);
  CHECK(checkpoint_step(dir + "/r/checkpoint.safetensors") == 6);
  CHECK(checkpoint_step(dir + "/r/checkpoint.prev.safetensors") == 4);
}

TEST_CASE("faults: a damaged checkpoint is named, and resume falls back to the generation before") {
  // One run of two epochs, copied afresh for each case.
  const std::string pristine = test::scratch_dir().string() + "/fault_ck_pristine";
  train::TrainConfig c = small_run(pristine, "r");
  static bool made = false;
  if (!made) {
    fs::remove_all(pristine);
    CHECK(train::Trainer(c).run() == 4);
    made = true;
  }
  const std::string dir = test::fresh_dir("fault_ck");
  fs::copy(pristine + "/r", dir + "/r");
  c.save_dir = dir;
  const std::string ck = dir + "/r/checkpoint.safetensors",
                    prev = dir + "/r/checkpoint.prev.safetensors";
  CHECK(checkpoint_step(ck) == 4);
  CHECK(checkpoint_step(prev) == 2);
  const std::string good_ck = test::slurp(ck), good_prev = test::slurp(prev);
  const std::string good_log = test::slurp(dir + "/r/progress_log_full.csv");
  c.resume = true;
  std::vector<std::string> said;
  train::TrainEvents ev;
  ev.on_message = [&](const std::string& s) { said.push_back(s); };

  SUBCASE("a flipped bit") {
    flip_byte(ck, good_ck.size() / 2);
    CHECK_THROWS_WITH(io::SafeTensors::read(ck),
                      doctest::Contains((ck + ": corrupted: its content hash").c_str()));
    // The second epoch again, from the generation before: the same checkpoint, byte for byte.
    CHECK(train::Trainer(c, ev).run() == 2);
    REQUIRE(!said.empty());
    CHECK_MESSAGE(said[0].find(ck + ": corrupted") == 0, said[0]);
    CHECK_MESSAGE(said[0].find("falling back to the previous generation " + prev + " (step 2)") !=
                      std::string::npos,
                  said[0]);
    CHECK(said[0].find("; the damaged one is kept as " + dir +
                       "/r/checkpoint.damaged.safetensors") != std::string::npos);
    CHECK(test::slurp(ck) == good_ck);
    CHECK(test::slurp(prev) == good_prev);
    CHECK(test::slurp(dir + "/r/progress_log_full.csv") == good_log);
  }
  SUBCASE("truncated, then the generation before too") {
    fs::resize_file(ck, good_ck.size() / 3);
    fs::resize_file(prev, 100);
    std::string e;
    try {
      train::Trainer(c, ev).run();
    } catch (const Error& x) { e = x.what(); }
    const bool named = e.find("TrainConfig.resume: " + ck + ": header length") == 0 ||
                       e.find("TrainConfig.resume: " + ck + ": tensor") == 0;
    CHECK_MESSAGE(named, e);
    CHECK_MESSAGE(e.find("; the previous generation too: " + prev + ": ") != std::string::npos, e);
    CHECK(fs::file_size(ck) == good_ck.size() / 3);  // nothing was written
  }
  SUBCASE("missing, with the generation before") {
    fs::remove(ck);
    CHECK(train::Trainer(c, ev).run() == 2);
    REQUIRE(!said.empty());
    CHECK(said[0].find(ck + ": missing; falling back to the previous generation") == 0);
  }
}

TEST_CASE("faults: a second trainer on one run folder is refused, naming the first's pid") {
  const std::string dir = test::fresh_dir("fault_lock");
  fs::create_directories(dir + "/r");
  io::detail::LockFile first;  // what a running trainer holds
  std::string holder;
  REQUIRE(first.lock(dir + "/r/run.lock", holder));
  train::TrainConfig c = small_run(dir, "r");
  CHECK_THROWS_WITH(train::Trainer(c).run(),
                    (dir + "/r: another trainer (pid " + std::to_string(::getpid()) +
                     ") is running in this run folder (its lock: " + dir +
                     "/r/run.lock). Wait for it to end, or give another TrainConfig.name")
                        .c_str());
  CHECK_FALSE(fs::exists(dir + "/r/progress_log_full.csv"));  // refused before the first step
  first.release();
  // A killed trainer's unfinished write is removed by the next one, which says so.
  io::detail::write_file_atomic(dir + "/r/checkpoint.safetensors.tmp.99999.0", std::string("torn"));
  c.epochs = 1, c.epoch_size = 1;
  std::vector<std::string> said;
  train::TrainEvents ev;
  ev.on_message = [&](const std::string& s) { said.push_back(s); };
  CHECK(train::Trainer(c, ev).run() == 1);
  CHECK(temporaries(dir + "/r").empty());
  REQUIRE(!said.empty());
  CHECK(said[0] == "removed 1 temporary file of an interrupted write in " + dir + "/r");
}

TEST_CASE("faults: a read-only run folder is refused before the first step") {
  if (::geteuid() == 0) {
    MESSAGE("root writes through permissions: tests/faults.sh checks a read-only mount");
    return;
  }
  const std::string dir = test::fresh_dir("fault_ro");
  fs::permissions(dir, fs::perms::owner_read | fs::perms::owner_exec);
  train::TrainConfig c = small_run(dir, "r");
  CHECK_THROWS_WITH(train::Trainer(c).run(),
                    doctest::Contains(("TrainConfig.save_dir: cannot create the run folder " + dir +
                                       "/r (Permission denied)")
                                          .c_str()));
  fs::permissions(dir, fs::perms::owner_all);
}

TEST_CASE(
    "faults: NaN and Inf injected are skipped and said; repeated, the run stops, all finite") {
  const std::string dir = test::fresh_dir("fault_nan");
  std::vector<std::string> said;
  train::TrainEvents ev;
  ev.on_message = [&](const std::string& s) { said.push_back(s); };

  SUBCASE("one NaN pixel in a batch, one Inf in a gradient: those steps are skipped") {
    train::TrainConfig c = small_run(dir, "once");
    c.epochs = 1, c.epoch_size = 4;
    ev.on_batch = [](Index step, data::Batch& b) {
      if (step == 1) b.thermal[0][7] = std::numeric_limits<float>::quiet_NaN();
    };
    ev.on_gradients = [](Index step, train::TrainModel& m) {
      if (step == 2)
        m.pose.net[3].weight.mutable_grad()[0] = std::numeric_limits<float>::infinity();
    };
    CHECK(train::Trainer(c, ev).run() == 4);
    REQUIRE(said.size() >= 2);
    // The NaN reaches the loss or, where a clamp hides it there, the gradients.
    CHECK_MESSAGE(said[0].find("step 2 skipped: ") == 0, said[0]);
    CHECK(said[1].find("step 3 skipped: a non-finite gradient in pose.") == 0);
    const std::string log = test::slurp(dir + "/once/progress_log_full.csv");
    CHECK(log.find("\n2,") != std::string::npos);
    CHECK(std::count(log.begin(), log.end(), '\n') == 5);
    CHECK(log.find(",1\n3,") != std::string::npos);  // step 2's row ends in skipped = 1
    CHECK(all_finite(dir + "/once"));
  }
  SUBCASE("Inf in every gradient from step 3: the guard stops the run") {
    train::TrainConfig c = small_run(dir, "stop");
    c.epochs = 3;
    c.max_bad_steps = 2;
    ev.on_gradients = [](Index step, train::TrainModel& m) {
      if (step >= 2)
        m.disp.encoder.conv1.weight.mutable_grad()[3] = -std::numeric_limits<float>::infinity();
    };
    CHECK_THROWS_WITH(train::Trainer(c, ev).run(),
                      doctest::Contains("training stopped: 2 steps in a row had a non-finite loss "
                                        "or gradient"));
    CHECK(checkpoint_step(dir + "/stop/checkpoint.safetensors") == 2);
    CHECK(all_finite(dir + "/stop"));
  }
  SUBCASE("a checkpoint of non-finite weights is refused, the file left as it was") {
    train::TrainModel m(1, 0);
    Adam<float> opt(named_parameters<float>(m), AdamOptions{});
    const std::string p = dir + "/ck.safetensors";
    save_checkpoint(p, m, opt, TrainState{1, 0, 0});
    const std::string before = test::slurp(p);
    m.pose.net[3].bias.mutable_value()[1] = std::numeric_limits<float>::quiet_NaN();
    CHECK_THROWS_WITH(save_checkpoint(p, m, opt, TrainState{2, 0, 0}),
                      (p + ": refusing to write a checkpoint whose 'pose.decoder.net.3.bias' "
                           "holds a non-finite value")
                          .c_str());
    CHECK(test::slurp(p) == before);
  }
}

}  // namespace test_faults
