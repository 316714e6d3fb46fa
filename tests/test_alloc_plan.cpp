// The planned memory of a repeating region (core/alloc_plan.hpp): recorded once, then served from
// its arena with no two live blocks overlapping; a run that does not match falls back, is recorded
// again, and planning stops after repeated failures; threads, blocks that outlive a run, errors.
#include <doctest/doctest.h>

#include <memory>
#include <tsfm/core/parallel.hpp>
#include <tsfm/core/tensor.hpp>

// Its own namespace: the tests of a layer compile as one translation unit.
namespace test_alloc_plan {

using namespace tsfm;

namespace {
constexpr Index kK = 1 << 14;  // floats in 64 KiB

// A tensor of `floats` filled with `v`, and a check that it still holds it.
Tensor<float> filled(Index floats, float v) {
  Tensor<float> t({floats});
  for (Index i = 0; i < t.numel(); ++i) t[i] = v;
  return t;
}
bool holds(const Tensor<float>& t, float v) {
  for (Index i = 0; i < t.numel(); ++i)
    if (t[i] != v) return false;
  return true;
}

// One run: A (256 KiB) lives throughout; B (b_floats) the first half; a 64 KiB temporary while B
// lives; C (128 KiB) the second half; E is made inside and handed out, so it outlives the run.
// Every block is filled with its own value and checked once the others have been written.
bool run(Index b_floats, std::unique_ptr<Tensor<float>>* e = nullptr) {
  const PlannedAllocations region;
  bool ok = true;
  Tensor<float> a = filled(4 * kK, 1);
  {
    Tensor<float> b = filled(b_floats, 2);
    {
      const Tensor<float> tmp = filled(kK, 3);
      ok = ok && holds(a, 1) && holds(b, 2) && holds(tmp, 3);
    }
    ok = ok && holds(a, 1) && holds(b, 2);
  }
  const Tensor<float> c = filled(2 * kK, 4);
  if (e) *e = std::make_unique<Tensor<float>>(filled(kK, 5));
  return ok && holds(a, 1) && holds(c, 4) && (!e || holds(**e, 5));
}
}  // namespace

TEST_CASE("planned memory: the first run is recorded, later runs take the plan's blocks") {
  if (!TSFM_ALLOC_PLAN) return;  // not on this platform or under the sanitizers
  reset_allocation_plan();
  std::unique_ptr<Tensor<float>> e;
  for (int i = 0; i < 3; ++i) {
    CAPTURE(i);
    CHECK(run(2 * kK, &e));
    CHECK(holds(*e, 5));
  }
  const AllocationPlanStats s = allocation_plan_stats();
  CHECK(s.recordings == 1);
  CHECK(s.replays == 2);
  CHECK(s.failed_replays == 0);
  CHECK(s.planned_blocks == 4);  // A, B, the temporary and C; not E
  CHECK(s.hits == 2 * 4);
  CHECK(s.misses == 0);
  // A, B and the temporary live at once: 256 + 128 + 64 KiB, and the plan needs no more.
  CHECK(s.live_peak_bytes == 7 * 4 * kK);
  CHECK(s.arena_bytes == 7 * 4 * kK);
  e.reset();
  reset_allocation_plan();
}

TEST_CASE("planned memory: a run that does not match its record falls back and is recorded again") {
  if (!TSFM_ALLOC_PLAN) return;
  reset_allocation_plan();
  CHECK(run(2 * kK));
  CHECK(run(2 * kK));
  CHECK(run(3 * kK));  // B another size: it and the blocks after it take the ordinary path
  AllocationPlanStats s = allocation_plan_stats();
  CHECK(s.replays == 1);
  CHECK(s.failed_replays == 1);
  CHECK(s.misses == 3);  // B, the temporary, C
  CHECK(s.hits == 4 + 1);
  CHECK(s.planned_blocks == 0);  // dropped: the next run records
  CHECK(run(3 * kK));
  CHECK(run(3 * kK));
  s = allocation_plan_stats();
  CHECK(s.recordings == 2);
  CHECK(s.replays == 2);
  CHECK(s.arena_bytes == (4 + 3 + 1) * 4 * kK);
  reset_allocation_plan();
}

TEST_CASE("planned memory: planning stops after repeated failed runs, and can be switched off") {
  if (!TSFM_ALLOC_PLAN) return;
  reset_allocation_plan();
  // Recorded, failed, recorded, failed, ...: the third failure in a row stops planning.
  for (int i = 0; i < 6; ++i) CHECK(run(i % 2 ? 3 * kK : 2 * kK));
  AllocationPlanStats s = allocation_plan_stats();
  CHECK(s.recordings == 3);
  CHECK(s.failed_replays == 3);
  CHECK(s.stopped);
  CHECK(run(2 * kK));
  CHECK(allocation_plan_stats().recordings == 3);
  reset_allocation_plan();
  CHECK_FALSE(allocation_plan_stats().stopped);

  set_allocation_planning(false);
  for (int i = 0; i < 3; ++i) CHECK(run(2 * kK));
  s = allocation_plan_stats();
  CHECK(s.recordings == 0);
  CHECK(s.hits == 0);
  set_allocation_planning(true);
  reset_allocation_plan();
}

TEST_CASE("planned memory: a planned block kept past its run is never handed out twice") {
  if (!TSFM_ALLOC_PLAN) return;
  reset_allocation_plan();
  CHECK(run(2 * kK));
  // A replay whose C outlives the run: the run fails, its arena stays while C lives.
  std::unique_ptr<Tensor<float>> kept;
  {
    const PlannedAllocations region;
    const Tensor<float> a = filled(4 * kK, 1);
    { const Tensor<float> b = filled(2 * kK, 2), tmp = filled(kK, 3); }
    kept = std::make_unique<Tensor<float>>(filled(2 * kK, 4));
  }
  CHECK(allocation_plan_stats().failed_replays == 1);
  for (int i = 0; i < 3; ++i) {
    CHECK(run(2 * kK));
    CHECK(holds(*kept, 4));
  }
  kept.reset();  // the old arena goes back
  CHECK(run(2 * kK));
  const AllocationPlanStats s = allocation_plan_stats();
  CHECK(s.recordings == 2);
  CHECK(s.replays == 3);
  reset_allocation_plan();
}

TEST_CASE("planned memory: the blocks of an OpenMP team are planned by thread") {
  if (!TSFM_ALLOC_PLAN) return;
  const int before = max_threads();
  set_threads(2);
  // inner: each thread also makes and frees blocks inside the parallel region, whose lifetimes
  // then depend on how the threads run; else, as the kernels do, each thread's buffers are made in
  // the region and freed after it.
  const auto once = [](bool inner) {
    const PlannedAllocations region;
    const Tensor<float> a = filled(4 * kK, -1);
    std::vector<Tensor<float>> kept(2);
    int bad = 0;
#pragma omp parallel num_threads(2) reduction(+ : bad)
    {
      const float v = float(thread_id());
      kept[std::size_t(thread_id())] = filled(2 * kK, v);
      for (int k = 0; inner && k < 3; ++k) {
        const Tensor<float> mine = filled((k + 1) * kK, v), more = filled(kK, v + 10);
        bad += !holds(mine, v) || !holds(more, v + 10);
      }
      bad += !holds(kept[std::size_t(thread_id())], v);
    }
    for (std::size_t t = 0; t < kept.size(); ++t)
      bad += kept[t].numel() > 0 && !holds(kept[t], float(t));
    return bad == 0 && holds(a, -1);
  };
  for (const bool inner : {false, true}) {
    CAPTURE(inner);
    reset_allocation_plan();
    for (int i = 0; i < 4; ++i) CHECK(once(inner));
    const AllocationPlanStats s = allocation_plan_stats();
    CHECK(s.recordings == 1);
    CHECK(s.replays == 3);
    const int threads = s.planned_blocks > (inner ? 8 : 2) ? 2 : 1;  // a runtime may give one
    CHECK(s.planned_blocks == 1 + threads * (inner ? 7 : 1));
    // Blocks whose lifetimes overlap otherwise than in the record take the ordinary path rather
    // than share memory; the kernels' pattern has none.
    CHECK(s.hits + s.misses == 3 * s.planned_blocks);
    if (!inner) CHECK(s.misses == 0);
  }
  set_threads(before);
  reset_allocation_plan();
}

TEST_CASE("planned memory: regions do not nest; no switching or reset inside one") {
  const PlannedAllocations outer;
  CHECK_THROWS_WITH_AS(PlannedAllocations(),
                       "allocation planning: a region began inside another one", Error);
  CHECK_THROWS_WITH_AS(set_allocation_planning(false),
                       "allocation planning: cannot be switched while a region runs", Error);
  CHECK_THROWS_WITH_AS(reset_allocation_plan(),
                       "allocation planning: cannot be reset while a region runs", Error);
}

}  // namespace test_alloc_plan
