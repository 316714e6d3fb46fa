// Tensor<T>: an owned, contiguous, row-major (NCHW) buffer of rank 1 to 4, seen through
// Eigen::Map. No strides and no views: slicing copies. T is float for training and double for
// gradient checks. Storage is 64-byte aligned and counted (live_tensor_bytes), so tests can see
// that memory stays flat across training steps; freed large blocks are cached for reuse.
#pragma once
#include <Eigen/Core>
#include <algorithm>
#include <array>
#include <atomic>
#include <cstddef>
#include <cstdint>
#include <initializer_list>
#include <mutex>
#include <new>
#include <string>
#include <type_traits>
#include <unordered_map>
#include <utility>
#include <vector>

#include "alloc_plan.hpp"
#include "error.hpp"
#include "rng.hpp"

namespace tsfm {

using Index = std::int64_t;

class Shape {
 public:
  static constexpr int kMaxRank = 4;
  Shape() = default;
  Shape(std::initializer_list<Index> dims) {
    check(dims.size() >= 1 && dims.size() <= kMaxRank, "Shape: rank must be 1 to 4, got ",
          dims.size());
    for (Index d : dims) push(d);
  }
  template <class It>
  static Shape of(It first, It last) {
    Shape s;
    check(last - first >= 1 && last - first <= kMaxRank, "Shape: rank must be 1 to 4, got ",
          last - first);
    for (; first != last; ++first) s.push(static_cast<Index>(*first));
    return s;
  }
  int rank() const { return rank_; }
  Index operator[](int i) const { return d_[static_cast<std::size_t>(i)]; }
  Index numel() const {
    Index n = rank_ ? 1 : 0;
    for (int i = 0; i < rank_; ++i) n *= d_[static_cast<std::size_t>(i)];
    return n;
  }
  bool operator==(const Shape& o) const {
    if (rank_ != o.rank_) return false;
    for (int i = 0; i < rank_; ++i)
      if (d_[static_cast<std::size_t>(i)] != o.d_[static_cast<std::size_t>(i)]) return false;
    return true;
  }
  bool operator!=(const Shape& o) const { return !(*this == o); }
  std::string str() const {
    std::string s = "(";
    for (int i = 0; i < rank_; ++i) {
      if (i) s += ", ";
      s += std::to_string(d_[static_cast<std::size_t>(i)]);
    }
    return s + ")";
  }

 private:
  void push(Index d) {
    check(d >= 0, "Shape: dimensions must be non-negative, got ", d);
    d_[static_cast<std::size_t>(rank_++)] = d;
  }
  std::array<Index, kMaxRank> d_{};
  int rank_ = 0;
};

inline std::ostream& operator<<(std::ostream& os, const Shape& s) { return os << s.str(); }

namespace detail {
inline std::atomic<std::int64_t>& live_bytes_counter() {
  static std::atomic<std::int64_t> n{0};
  return n;
}
inline std::atomic<std::int64_t>& peak_bytes_counter() {
  static std::atomic<std::int64_t> n{0};
  return n;
}

// Freed large blocks, kept by exact size for the next allocation of that size. Training repeats
// the same shapes every step, and on many machines first touching fresh pages from the system
// costs more than the arithmetic done on them. At most kMaxCached bytes (4 GB: more than a
// 256 x 320 training step holds at once, so its tensors come back from the cache) are kept; the rest go
// back to the system. A miss first hands cached blocks back until live + cached bytes stay within
// the most ever live, so the cache never makes the footprint exceed the peak of live tensors.
// Thread-safe.
class BlockCache {
 public:
  static constexpr std::size_t kMinBlock = std::size_t(1) << 16;
  static constexpr std::size_t kMaxCached = std::size_t(1) << 32;
  static BlockCache& instance() {
    static BlockCache cache;
    return cache;
  }
  // live_after: the bytes live once this block is handed out.
  void* take(std::size_t bytes, std::size_t live_after) {
    std::lock_guard<std::mutex> lock(mutex_);
    high_water_ = std::max(high_water_, live_after);
    auto it = free_.find(bytes);
    if (it != free_.end() && !it->second.empty()) {
      void* p = it->second.back();
      it->second.pop_back();
      cached_ -= bytes;
      return p;
    }
    // A miss: the caller allocates `bytes` fresh; make room for them.
    for (auto f = free_.begin(); f != free_.end() && live_after + cached_ > high_water_;) {
      while (!f->second.empty() && live_after + cached_ > high_water_) {
        ::operator delete (f->second.back(), std::align_val_t{64});
        f->second.pop_back();
        cached_ -= f->first;
      }
      f = f->second.empty() ? free_.erase(f) : std::next(f);
    }
    return nullptr;
  }
  bool give(void* p, std::size_t bytes) {
    std::lock_guard<std::mutex> lock(mutex_);
    if (cached_ + bytes > kMaxCached) return false;
    free_[bytes].push_back(p);
    cached_ += bytes;
    return true;
  }
  // Returns every cached block to the system.
  void release() {
    std::lock_guard<std::mutex> lock(mutex_);
    for (auto& [bytes, blocks] : free_)
      for (void* p : blocks) ::operator delete (p, std::align_val_t{64});
    free_.clear();
    cached_ = 0;
  }
  std::size_t cached_bytes() {
    std::lock_guard<std::mutex> lock(mutex_);
    return cached_;
  }
  ~BlockCache() { release(); }

 private:
  std::mutex mutex_;
  std::unordered_map<std::size_t, std::vector<void*>> free_;
  std::size_t cached_ = 0;
  std::size_t high_water_ = 0;  // the most bytes ever live at once
};

// 64-byte aligned allocator that keeps a count of the bytes alive, and reuses large blocks.
template <class T>
struct TrackedAllocator {
  using value_type = T;
  TrackedAllocator() = default;
  template <class U>
  TrackedAllocator(const TrackedAllocator<U>&) {}
  T* allocate(std::size_t n) {
    const std::size_t bytes = n * sizeof(T);
    const std::int64_t now = live_bytes_counter() += static_cast<std::int64_t>(bytes);
    std::int64_t peak = peak_bytes_counter().load();
    while (now > peak && !peak_bytes_counter().compare_exchange_weak(peak, now)) {}
    const std::size_t live = std::size_t(std::max<std::int64_t>(now, 0));
    if (bytes >= AllocationPlanner::kMinBlock)
      if (void* p = AllocationPlanner::instance().take(bytes, live)) return static_cast<T*>(p);
    if (bytes >= BlockCache::kMinBlock)
      if (void* p = BlockCache::instance().take(bytes, live)) return static_cast<T*>(p);
    return static_cast<T*>(::operator new (bytes, std::align_val_t{64}));
  }
  void deallocate(T* p, std::size_t n) {
    const std::size_t bytes = n * sizeof(T);
    live_bytes_counter() -= static_cast<std::int64_t>(bytes);
    if (bytes >= AllocationPlanner::kMinBlock && AllocationPlanner::instance().give(p)) return;
    if (bytes >= BlockCache::kMinBlock && BlockCache::instance().give(p, bytes)) return;
    ::operator delete (p, std::align_val_t{64});
  }
  // Elements made without a value (vector(n), resize(n)) are left uninitialised: every such
  // buffer here (im2col columns, GEMM results, Tensor::uninitialized) is written in full before
  // it is read, and zero-filling it first cost a pass over memory for nothing.
  template <class U>
  void construct(U* p) noexcept(std::is_nothrow_default_constructible_v<U>) {
    ::new (static_cast<void*>(p)) U;
  }
  template <class U, class... Args>
  void construct(U* p, Args&&... args) {
    ::new (static_cast<void*>(p)) U(std::forward<Args>(args)...);
  }
  template <class U>
  bool operator==(const TrackedAllocator<U>&) const {
    return true;
  }
  template <class U>
  bool operator!=(const TrackedAllocator<U>&) const {
    return false;
  }
};
}  // namespace detail

// Bytes held by all tensors alive now, and the most held at once since the last reset.
inline std::int64_t live_tensor_bytes() { return detail::live_bytes_counter().load(); }
inline std::int64_t peak_tensor_bytes() { return detail::peak_bytes_counter().load(); }
inline void reset_peak_tensor_bytes() { detail::peak_bytes_counter() = live_tensor_bytes(); }
// Bytes of freed tensor storage kept for reuse, and a way to hand them back to the system.
inline std::int64_t cached_tensor_bytes() {
  return static_cast<std::int64_t>(detail::BlockCache::instance().cached_bytes());
}
inline void release_cached_tensor_memory() { detail::BlockCache::instance().release(); }

template <class T>
class Tensor {
 public:
  using Scalar = T;
  using Vec = Eigen::Array<T, Eigen::Dynamic, 1>;
  using Mat = Eigen::Matrix<T, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

  Tensor() = default;
  explicit Tensor(const Shape& s) : shape_(s), data_(static_cast<std::size_t>(s.numel()), T(0)) {}
  Tensor(const Shape& s, T fill) : shape_(s), data_(static_cast<std::size_t>(s.numel()), fill) {}
  Tensor(const Shape& s, const std::vector<T>& values) : Tensor(s) {
    check(static_cast<Index>(values.size()) == s.numel(), "Tensor: ", values.size(),
          " values given for shape ", s.str());
    std::copy(values.begin(), values.end(), data_.begin());
  }

  static Tensor zeros(const Shape& s) { return Tensor(s); }
  // Storage with unspecified contents, for outputs that are written in full before being read.
  static Tensor uninitialized(const Shape& s) {
    Tensor t;
    t.shape_ = s;
    t.data_ = std::vector<T, detail::TrackedAllocator<T>>(static_cast<std::size_t>(s.numel()));
    return t;
  }
  static Tensor full(const Shape& s, T v) { return Tensor(s, v); }
  static Tensor uniform(const Shape& s, Rng& rng, double lo = 0, double hi = 1) {
    Tensor t(s);
    for (auto& v : t.data_) v = static_cast<T>(rng.uniform(lo, hi));
    return t;
  }
  static Tensor normal(const Shape& s, Rng& rng, double mean = 0, double stddev = 1) {
    Tensor t(s);
    for (auto& v : t.data_) v = static_cast<T>(mean + stddev * rng.normal());
    return t;
  }

  const Shape& shape() const { return shape_; }
  int rank() const { return shape_.rank(); }
  Index dim(int i) const { return shape_[i]; }
  Index numel() const { return static_cast<Index>(data_.size()); }
  bool empty() const { return data_.empty(); }
  // NCHW accessors for rank-4 tensors.
  Index n() const { return shape_[0]; }
  Index c() const { return shape_[1]; }
  Index h() const { return shape_[2]; }
  Index w() const { return shape_[3]; }

  T* data() { return data_.data(); }
  const T* data() const { return data_.data(); }
  T& operator[](Index i) { return data_[static_cast<std::size_t>(i)]; }
  const T& operator[](Index i) const { return data_[static_cast<std::size_t>(i)]; }
  T& at(Index n, Index c, Index h, Index w) { return data_[offset(n, c, h, w)]; }
  const T& at(Index n, Index c, Index h, Index w) const { return data_[offset(n, c, h, w)]; }

  Eigen::Map<Vec, Eigen::Aligned64> vec() { return {data(), numel()}; }
  Eigen::Map<const Vec, Eigen::Aligned64> vec() const { return {data(), numel()}; }
  // The (H, W) plane of image n, channel c of a rank-4 tensor, as a row-major matrix.
  Eigen::Map<Mat> plane(Index n, Index c) { return {data() + offset(n, c, 0, 0), h(), w()}; }
  Eigen::Map<const Mat> plane(Index n, Index c) const {
    return {data() + offset(n, c, 0, 0), h(), w()};
  }

  void fill(T v) { std::fill(data_.begin(), data_.end(), v); }
  void set_zero() { fill(T(0)); }
  // Same data, another shape with as many elements.
  Tensor reshaped(const Shape& s) const& {
    Tensor t = *this;
    t.reshape(s);
    return t;
  }
  Tensor reshaped(const Shape& s) && {
    reshape(s);
    return std::move(*this);
  }
  void reshape(const Shape& s) {
    check(s.numel() == shape_.numel(), "reshape: cannot view ", shape_.str(), " as ", s.str());
    shape_ = s;
  }
  template <class U>
  Tensor<U> cast() const {
    Tensor<U> t(shape_);
    for (Index i = 0; i < numel(); ++i) t[i] = static_cast<U>(data_[static_cast<std::size_t>(i)]);
    return t;
  }

 private:
  std::size_t offset(Index n, Index c, Index h, Index w) const {
    return static_cast<std::size_t>(((n * shape_[1] + c) * shape_[2] + h) * shape_[3] + w);
  }
  Shape shape_;
  std::vector<T, detail::TrackedAllocator<T>> data_;
};

// Throws unless `t` is rank 4; names the op and the argument.
template <class T>
void check_rank4(const Tensor<T>& t, const char* op, const char* arg) {
  check(t.rank() == 4, op, ": ", arg, " must be (N, C, H, W), got ", t.shape().str());
}

}  // namespace tsfm
