// BatchLoader: batches of a Dataset, prepared ahead on a background thread so that training does
// not wait on PNG decoding. Batch j is a pure function of (seed, j): epoch e = j / per_epoch takes
// the permutation drawn from Rng(mix(seed, e)) (or the identity without shuffling), batch j takes
// its slice of it, and item i of the batch is augmented with Rng(mix(seed, e, slot)). So the
// content never depends on timing or thread count, and seek(j) resumes a run exactly. The thread
// decodes one batch at a time (no OpenMP inside, so it does not compete with training's threads).
// A failure while preparing a batch is rethrown by the next() that would have returned it.
// Sharded (data-parallel training, one loader a process): shard s of k takes only its items
// [s·B/k, (s+1)·B/k) of each batch of batch_size B, the same items, augmented the same way, as
// the unsharded batch holds there.
#pragma once
#include <condition_variable>
#include <cstdint>
#include <deque>
#include <exception>
#include <mutex>
#include <numeric>
#include <thread>
#include <utility>
#include <vector>

#include "../core/error.hpp"
#include "../core/rng.hpp"
#include "dataset.hpp"

namespace tsfm::data {

struct LoaderOptions {
  Index batch_size = 4;
  std::uint64_t seed = 0;
  bool shuffle = true;
  bool drop_last = true;      // an epoch's last partial batch is dropped (else it is shorter)
  int prefetch = 2;           // batches prepared ahead
  bool background = true;     // false: next() prepares the batch itself
  int shard = 0, shards = 1;  // this loader's part of every batch (batch_size % shards == 0)
};

namespace detail {
inline std::uint64_t mix(std::uint64_t a, std::uint64_t b) {
  Rng r(a ^ (b * 0x9E3779B97F4A7C15ull + 0x632BE59BD9B4E019ull));
  return r.next_u64();
}
}  // namespace detail

class BatchLoader {
 public:
  BatchLoader(const Dataset& ds, const LoaderOptions& opt) : ds_(ds), opt_(opt) {
    check(opt.batch_size >= 1, "BatchLoader: batch_size must be at least 1, got ", opt.batch_size);
    check(ds.size() > 0, "BatchLoader: the dataset holds no samples");
    check(!opt.drop_last || ds.size() >= opt.batch_size, "BatchLoader: ", ds.size(),
          " samples cannot fill one batch of ", opt.batch_size, " with drop_last");
    check(opt.prefetch >= 1, "BatchLoader: prefetch must be at least 1, got ", opt.prefetch);
    check(opt.shards >= 1 && opt.shard >= 0 && opt.shard < opt.shards, "BatchLoader: shard ",
          opt.shard, " of ", opt.shards, " does not exist");
    check(opt.batch_size % opt.shards == 0, "BatchLoader: a batch of ", opt.batch_size,
          " does not split into ", opt.shards, " equal shards");
    check(opt.shards == 1 || opt.drop_last, "BatchLoader: shards need drop_last");
    start(0);
  }
  ~BatchLoader() { stop(); }
  BatchLoader(const BatchLoader&) = delete;
  BatchLoader& operator=(const BatchLoader&) = delete;

  Index batches_per_epoch() const {
    return opt_.drop_last ? ds_.size() / opt_.batch_size
                          : (ds_.size() + opt_.batch_size - 1) / opt_.batch_size;
  }
  // The index of the batch the next call to next() returns.
  std::uint64_t position() const { return pos_; }

  // Batch j (this loader's shard of it), prepared on the calling thread (the same content next()
  // gives).
  Batch batch(std::uint64_t j) const {
    const Index per = batches_per_epoch();
    const std::uint64_t epoch = j / static_cast<std::uint64_t>(per);
    const Index first = static_cast<Index>(j % static_cast<std::uint64_t>(per)) * opt_.batch_size;
    const Index last = std::min(first + opt_.batch_size, ds_.size());
    const Index part = opt_.batch_size / opt_.shards;
    const Index lo = opt_.shards == 1 ? first : first + opt_.shard * part;
    const Index hi = opt_.shards == 1 ? last : lo + part;
    const std::vector<Index> order = permutation(epoch);
    std::vector<Batch> items;
    for (Index slot = lo; slot < hi; ++slot) {
      Rng rng(detail::mix(detail::mix(opt_.seed, epoch), static_cast<std::uint64_t>(slot) + 1));
      items.push_back(ds_.get(order[static_cast<std::size_t>(slot)], rng));
    }
    return collate(items);
  }

  // The next batch; waits only if the background thread has not finished it yet.
  Batch next() {
    if (!opt_.background) return batch(pos_++);
    std::unique_lock<std::mutex> lock(mu_);
    ready_cv_.wait(lock, [&] { return !queue_.empty(); });
    Slot s = std::move(queue_.front());
    queue_.pop_front();
    ++pos_;
    space_cv_.notify_one();
    lock.unlock();
    if (s.error) std::rethrow_exception(s.error);
    return std::move(s.batch);
  }

  // Continues from batch j (e.g. when resuming from a checkpoint).
  void seek(std::uint64_t j) {
    stop();
    start(j);
  }

 private:
  struct Slot {
    Batch batch;
    std::exception_ptr error;
  };

  std::vector<Index> permutation(std::uint64_t epoch) const {
    std::vector<Index> p(static_cast<std::size_t>(ds_.size()));
    std::iota(p.begin(), p.end(), Index(0));
    if (!opt_.shuffle) return p;
    Rng rng(detail::mix(opt_.seed ^ 0x5DEECE66Dull, epoch));
    for (std::size_t i = p.size(); i > 1; --i) std::swap(p[i - 1], p[rng.below(i)]);
    return p;
  }

  void start(std::uint64_t j) {
    pos_ = j;
    stopping_ = false;
    queue_.clear();
    if (!opt_.background) return;
    worker_ = std::thread([this, j] {
      for (std::uint64_t k = j;; ++k) {
        {
          std::unique_lock<std::mutex> lock(mu_);
          space_cv_.wait(lock, [&] {
            return stopping_ || queue_.size() < static_cast<std::size_t>(opt_.prefetch);
          });
          if (stopping_) return;
        }
        Slot s;
        try {
          s.batch = batch(k);
        } catch (...) { s.error = std::current_exception(); }
        std::lock_guard<std::mutex> lock(mu_);
        if (stopping_) return;
        queue_.push_back(std::move(s));
        ready_cv_.notify_one();
      }
    });
  }

  void stop() {
    {
      std::lock_guard<std::mutex> lock(mu_);
      stopping_ = true;
    }
    space_cv_.notify_all();
    if (worker_.joinable()) worker_.join();
  }

  const Dataset& ds_;
  LoaderOptions opt_;
  std::uint64_t pos_ = 0;
  std::thread worker_;
  std::mutex mu_;
  std::condition_variable ready_cv_, space_cv_;
  std::deque<Slot> queue_;
  bool stopping_ = false;
};

}  // namespace tsfm::data
