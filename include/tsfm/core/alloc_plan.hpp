// Planned memory for a region of code that repeats its allocations: a training step.
//
// A training step makes the same tensors in the same order every time, so where each of its blocks
// should go can be worked out once. The first run of a region is recorded: its large blocks
// (≥ kMinBlock) come straight from mmap and go back with munmap, so the process holds no more than
// the bytes live, and each block's size and lifetime are kept under a key: the thread that asked
// (the region's own thread, or an OpenMP worker of its team, by number) and the block's place in
// that thread's sequence. The blocks that were made and freed inside the region are then laid out
// in one arena, largest first, each at the lowest offset clear of every block whose lifetime
// overlaps its own (greedy by size, as in Pisarchyk & Lee's offset planning). Later runs take their
// blocks at those offsets: no system calls and, once the arena's pages are touched, no page faults,
// in a footprint only a little over the region's live peak, whatever the mix of sizes. That is what
// a cache of freed blocks by size cannot give: it must either hold more than the peak or give
// pages back and fault them in again.
//
// What does not match the record takes the ordinary path (TrackedAllocator's): a block of another
// size (and, on that thread, every block after it in the run), a block planned where one still
// live lies, and anything asked for by a thread outside the region's team (a data loader's). A run
// that did not match is recorded again the next time; after kMaxFailures such runs in a row,
// planning stops for the process. Blocks made inside the region and freed after it (gradients, an
// optimiser's state) are not planned; they stay on mmap until freed.
//
// One region at a time, on one thread; the planner is thread-safe for the blocks themselves.
// Planning only changes where blocks lie, never what is computed in them: the arena's blocks are
// 64-byte aligned like TrackedAllocator's.
#pragma once
#include <algorithm>
#include <cstddef>
#include <cstdint>
#include <map>
#include <mutex>
#include <thread>
#include <unordered_map>
#include <utility>
#include <vector>

#include "error.hpp"
// Off where there is no mmap, and under AddressSanitizer, whose checks of freed and overflowing
// blocks need them to come from its malloc.
#if defined(__has_feature)
#if __has_feature(address_sanitizer)
#define TSFM_ALLOC_PLAN_ASAN 1
#endif
#endif
#if defined(__SANITIZE_ADDRESS__)
#define TSFM_ALLOC_PLAN_ASAN 1
#endif
#if (defined(__unix__) || defined(__APPLE__)) && !defined(TSFM_ALLOC_PLAN_ASAN)
#include <sys/mman.h>
#define TSFM_ALLOC_PLAN 1
#else
#define TSFM_ALLOC_PLAN 0
#endif
#ifdef _OPENMP
#include <omp.h>
#endif

namespace tsfm {

// What the planner has done since the process started (or the last reset_allocation_plan).
struct AllocationPlanStats {
  std::int64_t recordings = 0;       // runs of a region recorded
  std::int64_t replays = 0;          // runs that took planned blocks
  std::int64_t failed_replays = 0;   // runs that did not match their record
  std::int64_t planned_blocks = 0;   // blocks in the current plan
  std::int64_t arena_bytes = 0;      // the current plan's arena
  std::int64_t live_peak_bytes = 0;  // the most bytes of planned blocks live at once in the record
  std::int64_t hits = 0;             // blocks handed out from an arena
  std::int64_t misses = 0;           // blocks a replay asked for that took the ordinary path
  bool stopped = false;              // planning given up after kMaxFailures failed runs in a row
};

namespace detail {

class AllocationPlanner {
 public:
  static constexpr std::size_t kMinBlock = std::size_t(1) << 12;
  static constexpr int kMaxFailures = 3;
  static constexpr std::size_t kNone = ~std::size_t(0);

  // Never destroyed: tensors freed during the process's exit still come back here.
  static AllocationPlanner& instance() {
    static AllocationPlanner* planner = new AllocationPlanner;
    return *planner;
  }

  void set_enabled(bool on) {
    std::lock_guard<std::mutex> lock(mutex_);
    check(!in_region_, "allocation planning: cannot be switched while a region runs");
    enabled_ = on;
    if (!on) drop_plan();
  }

  void begin() {
    std::lock_guard<std::mutex> lock(mutex_);
    check(!in_region_, "allocation planning: a region began inside another one");
    in_region_ = true;
    owner_ = std::this_thread::get_id();
    active_ = enabled_ && TSFM_ALLOC_PLAN && !stats_.stopped;
    if (!active_) return;
    if (recording()) {
      record_.clear();
      clock_ = 0;
    } else {
      next_.assign(plan_.size(), 0);
      diverged_.assign(plan_.size(), false);
      mismatch_ = false;
    }
  }

  void end() {
    std::lock_guard<std::mutex> lock(mutex_);
    in_region_ = false;
    if (!active_) return;
    const bool recorded = recording();
    active_ = false;
    if (recorded) {
      ++stats_.recordings;
      make_plan();
      return;
    }
    bool ok = !mismatch_;
    for (std::size_t s = 0; s < plan_.size() && ok; ++s) ok = next_[s] == plan_[s].size();
    if (ok && !arena_.live.empty()) ok = false;  // a planned block outlived the run
    if (ok) {
      ++stats_.replays;
      failures_ = 0;
      return;
    }
    ++stats_.failed_replays;
    if (++failures_ >= kMaxFailures) stats_.stopped = true;
    drop_plan();  // the next run records again
  }

  // A block of `bytes` for the calling thread, or nullptr for the ordinary path; live_after: the
  // tensor bytes live once it is handed out.
  void* take(std::size_t bytes, std::size_t live_after) {
    std::lock_guard<std::mutex> lock(mutex_);
    if (!active_) return nullptr;
    const int slot = slot_of_caller();
    if (slot < 0) return nullptr;
    const auto s = static_cast<std::size_t>(slot);
    if (recording()) {
      void* p = map_for_record(bytes, live_after);
      if (!p) return nullptr;
      if (record_.size() <= s) record_.resize(s + 1);
      record_[s].push_back(Block{bytes, clock_++, -1, kNone});
      recorded_[p] = {s, record_[s].size() - 1};
      return p;
    }
    if (s >= plan_.size()) {  // a thread the record did not have
      mismatch_ = true;
      ++stats_.misses;
      return nullptr;
    }
    const std::size_t n = next_[s]++;
    if (diverged_[s] || n >= plan_[s].size() || plan_[s][n].bytes != bytes) {
      diverged_[s] = true;
      mismatch_ = true;
      ++stats_.misses;
      return nullptr;
    }
    const std::size_t off = plan_[s][n].offset;
    if (off == kNone) return nullptr;  // outlived the recorded run: not planned
    const std::size_t end = off + round_up(bytes);
    auto it = arena_.live.lower_bound(end);
    if (it != arena_.live.begin() && std::prev(it)->second > off) {
      ++stats_.misses;  // a block planned here is still live
      return nullptr;
    }
    arena_.live.emplace(off, end);
    ++stats_.hits;
    return arena_.base + off;
  }

  // True when p was the planner's (an arena's or a recorded block), which it now takes back.
  bool give(void* p) {
    std::lock_guard<std::mutex> lock(mutex_);
    if (arena_.holds(p)) {
      arena_.live.erase(static_cast<std::size_t>(static_cast<char*>(p) - arena_.base));
      return true;
    }
    for (auto a = retired_.begin(); a != retired_.end(); ++a)
      if (a->holds(p)) {
        a->live.erase(static_cast<std::size_t>(static_cast<char*>(p) - a->base));
        if (a->live.empty()) {
          unmap(a->base, a->bytes);
          retired_.erase(a);
        }
        return true;
      }
    auto m = mapped_.find(p);
    if (m == mapped_.end()) return false;
    const std::size_t bytes = m->second;
    mapped_.erase(m);
    auto r = recorded_.find(p);
    if (r != recorded_.end()) {
      if (recording()) record_[r->second.first][r->second.second].freed = clock_++;
      recorded_.erase(r);
    }
    if (recording()) {
      spare_[bytes].push_back(p);
      spare_bytes_ += bytes;
    } else {
      unmap(p, bytes);
    }
    return true;
  }

  AllocationPlanStats stats() {
    std::lock_guard<std::mutex> lock(mutex_);
    return stats_;
  }
  // Forgets the plan and the counts (tests); planning starts again with the next region.
  void reset() {
    std::lock_guard<std::mutex> lock(mutex_);
    check(!in_region_, "allocation planning: cannot be reset while a region runs");
    drop_plan();
    stats_ = AllocationPlanStats{};
    failures_ = 0;
  }

 private:
  struct Block {
    std::size_t bytes;
    std::int64_t made, freed;  // on the record's clock; freed -1: outlived the run
    std::size_t offset;        // in the arena; kNone: not planned
  };
  struct Arena {
    char* base = nullptr;
    std::size_t bytes = 0;
    std::map<std::size_t, std::size_t> live;  // offset → end of each block handed out
    bool holds(const void* p) const {
      const char* c = static_cast<const char*>(p);
      return base && c >= base && c < base + bytes;
    }
  };

  // A region runs that has no plan yet.
  bool recording() const { return active_ && !plan_made_; }

  static std::size_t round_up(std::size_t bytes) { return (bytes + 63) & ~std::size_t(63); }

  // 0 for the region's thread (inside its parallel regions too), the OpenMP thread number for the
  // other threads of a team, -1 for a thread that is neither.
  int slot_of_caller() const {
    const bool owner = std::this_thread::get_id() == owner_;
#ifdef _OPENMP
    if (omp_in_parallel()) {
      const int t = omp_get_thread_num();
      if (owner) return t == 0 ? 0 : -1;
      return t > 0 ? t : -1;
    }
#endif
    return owner ? 0 : -1;
  }

  // A block for the record: a freed one of the same size, else a fresh mapping, made after handing
  // back spare blocks until the live and spare bytes stay within the most ever live (so the record
  // never holds more than the live peak, and most of its blocks are not faulted in afresh).
  void* map_for_record(std::size_t bytes, std::size_t live_after) {
#if TSFM_ALLOC_PLAN
    high_water_ = std::max(high_water_, live_after);
    void* p = nullptr;
    auto it = spare_.find(bytes);
    if (it != spare_.end() && !it->second.empty()) {
      p = it->second.back();
      it->second.pop_back();
      spare_bytes_ -= bytes;
    } else {
      for (auto f = spare_.begin(); f != spare_.end() && live_after + spare_bytes_ > high_water_;) {
        while (!f->second.empty() && live_after + spare_bytes_ > high_water_) {
          unmap(f->second.back(), f->first);
          f->second.pop_back();
          spare_bytes_ -= f->first;
        }
        f = f->second.empty() ? spare_.erase(f) : std::next(f);
      }
      p = ::mmap(nullptr, bytes, PROT_READ | PROT_WRITE, MAP_PRIVATE | MAP_ANONYMOUS, -1, 0);
      if (p == MAP_FAILED) return nullptr;
    }
    mapped_[p] = bytes;
    return p;
#else
    (void)bytes, (void)live_after;
    return nullptr;
#endif
  }
  void drop_spares() {
    for (auto& [bytes, blocks] : spare_)
      for (void* p : blocks) unmap(p, bytes);
    spare_.clear();
    spare_bytes_ = 0;
  }
  static void unmap(void* p, std::size_t bytes) {
#if TSFM_ALLOC_PLAN
    ::munmap(p, bytes);
#else
    (void)p, (void)bytes;
#endif
  }

  // The record's blocks that ended inside the run get offsets: largest first, each at the lowest
  // offset clear of the blocks already placed whose lifetimes overlap its own.
  void make_plan() {
    drop_spares();
    std::vector<Block*> order;
    for (auto& seq : record_)
      for (Block& b : seq)
        if (b.freed >= 0) order.push_back(&b);
    std::stable_sort(order.begin(), order.end(), [](const Block* a, const Block* b) {
      return a->bytes != b->bytes ? a->bytes > b->bytes : a->made < b->made;
    });
    std::vector<const Block*> placed, overlapping;
    std::size_t total = 0;
    for (Block* b : order) {
      overlapping.clear();
      for (const Block* q : placed)
        if (q->made < b->freed && b->made < q->freed) overlapping.push_back(q);
      std::sort(overlapping.begin(), overlapping.end(),
                [](const Block* x, const Block* y) { return x->offset < y->offset; });
      const std::size_t need = round_up(b->bytes);
      std::size_t at = 0;
      for (const Block* q : overlapping) {
        if (q->offset >= at + need) break;
        at = std::max(at, q->offset + round_up(q->bytes));
      }
      b->offset = at;
      total = std::max(total, at + need);
      placed.push_back(b);
    }
    // The live peak of the planned blocks, for the stats: +bytes at made, -bytes at freed.
    std::vector<std::pair<std::int64_t, std::int64_t>> events;
    for (const Block* b : order) {
      events.emplace_back(b->made, std::int64_t(round_up(b->bytes)));
      events.emplace_back(b->freed, -std::int64_t(round_up(b->bytes)));
    }
    std::sort(events.begin(), events.end());
    std::int64_t live = 0, peak = 0;
    for (const auto& e : events) peak = std::max(peak, live += e.second);

    retire_arena();
    plan_.assign(record_.size(), {});
    for (std::size_t s = 0; s < record_.size(); ++s)
      for (const Block& b : record_[s]) plan_[s].push_back({b.bytes, b.offset});
    record_.clear();
    recorded_.clear();  // blocks still live from the record stay on mmap until freed
    plan_made_ = true;
    stats_.planned_blocks = std::int64_t(order.size());
    stats_.arena_bytes = std::int64_t(total);
    stats_.live_peak_bytes = peak;
#if TSFM_ALLOC_PLAN
    if (total > 0) {
      void* p = ::mmap(nullptr, total, PROT_READ | PROT_WRITE, MAP_PRIVATE | MAP_ANONYMOUS, -1, 0);
      if (p == MAP_FAILED) {
        drop_plan();
        return;
      }
#ifdef MADV_HUGEPAGE
      ::madvise(p, total, MADV_HUGEPAGE);  // a hint: fewer faults and TLB misses where granted
#endif
      arena_.base = static_cast<char*>(p);
      arena_.bytes = total;
    }
#endif
  }

  void retire_arena() {
    if (arena_.base) {
      if (arena_.live.empty())
        unmap(arena_.base, arena_.bytes);
      else
        retired_.push_back(std::move(arena_));
    }
    arena_ = Arena{};
  }
  void drop_plan() {
    retire_arena();
    plan_.clear();
    plan_made_ = false;
    stats_.planned_blocks = stats_.arena_bytes = stats_.live_peak_bytes = 0;
  }

  struct Planned {
    std::size_t bytes, offset;
  };

  std::mutex mutex_;
  bool enabled_ = true, in_region_ = false, active_ = false;
  bool plan_made_ = false, mismatch_ = false;
  int failures_ = 0;
  std::thread::id owner_;
  // The record: each slot's blocks in order, the live ones by address.
  std::vector<std::vector<Block>> record_;
  std::unordered_map<void*, std::pair<std::size_t, std::size_t>> recorded_;
  std::int64_t clock_ = 0;
  // Blocks from mmap still live (recorded ones), by address, with their sizes.
  std::unordered_map<void*, std::size_t> mapped_;
  // The record's freed blocks, by size, for its next blocks of that size.
  std::unordered_map<std::size_t, std::vector<void*>> spare_;
  std::size_t spare_bytes_ = 0, high_water_ = 0;
  // The plan: each slot's blocks in order, and where the replay has got to.
  std::vector<std::vector<Planned>> plan_;
  std::vector<std::size_t> next_;
  std::vector<bool> diverged_;
  Arena arena_;
  std::vector<Arena> retired_;  // earlier arenas with blocks still live
  AllocationPlanStats stats_;
};

}  // namespace detail

// Marks a region whose runs repeat their allocations (one training step): its first run is
// recorded, later ones take their large blocks from a planned arena (see above).
class PlannedAllocations {
 public:
  PlannedAllocations() { detail::AllocationPlanner::instance().begin(); }
  ~PlannedAllocations() { detail::AllocationPlanner::instance().end(); }
  PlannedAllocations(const PlannedAllocations&) = delete;
  PlannedAllocations& operator=(const PlannedAllocations&) = delete;
};

inline AllocationPlanStats allocation_plan_stats() {
  return detail::AllocationPlanner::instance().stats();
}
// Switches planning on (the default) or off for the process; off drops the current plan.
inline void set_allocation_planning(bool on) {
  detail::AllocationPlanner::instance().set_enabled(on);
}
inline void reset_allocation_plan() { detail::AllocationPlanner::instance().reset(); }

}  // namespace tsfm
