// A group of processes that train one model together, each on its shard of every batch
// (data parallel; train/mpi.hpp implements it over MPI). The interface is what the engine needs
// and no more: sums, a broadcast, and an agreement.
//
// Batch reductions: while a BatchGroupScope is alive on a thread, the ops that reduce over the
// batch reduce over the group's batch, so that every process sees the value of the whole batch
// and its gradient flows into its own shard:
// - the loss's masked means (ops/reduce.hpp) and smoothness (loss/smoothness.hpp): their sums
//   and counts are summed over the group. The gradients of the processes then add up to the
//   gradient of the whole batch, and are summed, not averaged;
// - batch norm's statistics (ops/batchnorm.hpp), only when the scope asks for it (--sync-bn):
//   otherwise each process normalises with its shard's statistics, as PyTorch's
//   DistributedDataParallel does.
#pragma once
#include <cstddef>
#include <cstdint>

#include "tensor.hpp"

namespace tsfm {

class Group {
 public:
  virtual ~Group() = default;
  virtual int rank() const = 0;
  virtual int size() const = 0;
  // v summed over the group in place; every process gets the same bits.
  virtual void sum(double* v, Index n) = 0;
  virtual void sum(float* v, Index n) = 0;
  // root's n bytes at p into every process's p.
  virtual void broadcast(void* p, std::size_t n, int root) = 0;
  // True on every process when `mine` is true on any.
  virtual bool any(bool mine) = 0;
};

namespace detail {
struct BatchGroups {
  Group* loss = nullptr;        // the loss's batch reductions
  Group* batch_norm = nullptr;  // batch norm's statistics (sync)
};
inline BatchGroups& batch_groups() {
  thread_local BatchGroups g;
  return g;
}
// Sums v over the loss's group, if one is active on this thread.
inline void batch_sum(double* v, Index n) {
  if (Group* g = batch_groups().loss) g->sum(v, n);
}
}  // namespace detail

// While alive on this thread, the batch reductions reduce over `g` (null: this process alone);
// batch norm's statistics too when sync_bn.
class BatchGroupScope {
 public:
  BatchGroupScope(Group* g, bool sync_bn) : prev_(detail::batch_groups()) {
    detail::batch_groups() = {g, sync_bn ? g : nullptr};
  }
  ~BatchGroupScope() { detail::batch_groups() = prev_; }
  BatchGroupScope(const BatchGroupScope&) = delete;
  BatchGroupScope& operator=(const BatchGroupScope&) = delete;

 private:
  detail::BatchGroups prev_;
};

}  // namespace tsfm
