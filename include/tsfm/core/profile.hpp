// Where the time goes: self time by op and pass, on one thread. Off by default: a Profiler counts
// only while a profile::Session attaches it to the calling thread, and with none attached every
// hook below costs one branch on a thread-local pointer. It reads the clock and nothing else, so
// profiling changes no number.
//
// The tape calls the hooks (core/tape.hpp): detail::record() at each op's result, and a Scope
// around each node's backward. Every event closes the interval since the previous event on the
// thread and charges it to one entry:
//   record(op)       to (op, forward): an op computes its value just before it records it, so
//                    this is the op's forward time (glue between two ops counts to the second);
//                    while a backward is open, to (op, recompute): a recomputation's forward
//                    (core/recompute.hpp) running inside that backward;
//   Scope open/close to the innermost open scope, or to no entry (other) when none is open, and
//                    the Scope's own (name, pass) from its open to its close;
//   mark()           as a Scope's open, with nothing opened: glue outside ops ends here.
// So entries are self times (a recomputing node's backward excludes the ops it runs again, and
// their backward), and the entries and "other" add up to the sessions' time exactly. OpenMP
// regions inside an op count to it in full; time on other threads is not seen.
//
// FLOPs are counted for the convolutions, from shapes: 2·N·Cout·Ho·Wo·Cin·kh·kw for the forward
// of conv2d and of conv2d_act (ops/fused.hpp; N, Cout, Ho, Wo of the output, Cin, kh, kw of the
// weight, inputs[1]), the direct convolution's count whatever the kernel (Winograd does 2.25×
// fewer multiplications), so GFLOP/s are those of the equivalent direct convolution. A backward
// counts that once for the input's gradient (dX, or dx' = d(upsample, concat, pad) of x and skip
// in conv2d_act: wanted when any rank-4 input but the weight needs a gradient) and once for dW;
// the bias gradient, the activation's derivative and the fused input's building are not counted.
#pragma once
#include <algorithm>
#include <chrono>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <map>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "tensor.hpp"

namespace tsfm::profile {

enum class Pass { Forward, Backward, Recompute, Step };

// Forward, backward, recompute (an op's forward run again during backward), step (a named phase
// of a step outside the tape, such as the optimiser's update).
inline const char* pass_name(Pass p) {
  switch (p) {
    case Pass::Forward: return "forward";
    case Pass::Backward: return "backward";
    case Pass::Recompute: return "recompute";
    case Pass::Step: return "step";
  }
  return "?";
}

// Forward FLOPs of op `op` with output shape `out` and weight shape `w` (inputs[1]; null if the
// op has none): 2·N·Cout·Ho·Wo·Cin·kh·kw for conv2d and conv2d_act, else 0 (not counted).
inline double forward_flops(const char* op, const Shape& out, const Shape* w) {
  if (std::strcmp(op, "conv2d") != 0 && std::strcmp(op, "conv2d_act") != 0) return 0;
  if (!w || w->rank() != 4 || out.rank() != 4) return 0;
  const Shape& k = *w;
  return 2.0 * double(out[0]) * double(out[1]) * double(out[2]) * double(out[3]) * double(k[1]) *
         double(k[2]) * double(k[3]);
}

// Backward FLOPs of a tape node (core/tape.hpp's Node, before its backward runs): the forward's
// once for the input's gradient and once for dW, as far as they are needed.
template <class NodeT>
double backward_flops(const NodeT& n) {
  if (n.inputs.size() < 2) return 0;
  const double f = forward_flops(n.op, n.value.shape(), &n.inputs[1]->value.shape());
  if (f == 0) return 0;
  bool dx = false;
  for (std::size_t i = 0; i < n.inputs.size(); ++i)
    if (i != 1 && n.inputs[i]->requires_grad && n.inputs[i]->value.rank() == 4) dx = true;
  return f * (double(dx) + double(n.inputs[1]->requires_grad));
}

// One (op, pass): its seconds, calls and FLOPs over all sessions.
struct Entry {
  std::string op;
  Pass pass = Pass::Forward;
  double seconds = 0;
  std::int64_t calls = 0;
  double flops = 0;  // 0: not counted
};

// A line of the table, per session (a step): an entry, the entries after the top ones together
// (op "(N more)"), the time outside ops ("other") or all of it ("total").
struct Row {
  std::string op;
  std::string pass;  // empty for the summary rows
  double seconds = 0;
  double calls = 0;
  double share = 0;   // of the sessions' time
  double gflops = 0;  // GFLOP/s; 0: not counted
};

class Profiler {
 public:
  using Clock = std::chrono::steady_clock;

  // ---- the hooks (through the free functions below, on the attached thread) ----

  void record(const char* op, double flops) {
    const Clock::time_point now = Clock::now();
    Stat& s = stat(op, backward_depth_ > 0 ? Pass::Recompute : Pass::Forward);
    s.seconds += seconds_since(now);
    s.calls += 1;
    s.flops += flops;
  }
  void open(const char* name, Pass pass, double flops) {
    charge_to_open_scope();
    Stat& s = stat(name, pass);
    s.calls += 1;
    s.flops += flops;
    open_.push_back({&s, pass == Pass::Backward});
    backward_depth_ += pass == Pass::Backward;
  }
  void close() {
    charge_to_open_scope();
    backward_depth_ -= open_.back().backward;
    open_.pop_back();
  }
  void mark() { charge_to_open_scope(); }

  // ---- the sessions ----

  void begin_session() {
    start_ = last_ = Clock::now();
    open_.clear();
    backward_depth_ = 0;
  }
  void end_session() {
    seconds_ += std::chrono::duration<double>(Clock::now() - start_).count();
    ++sessions_;
  }

  // ---- results ----

  std::int64_t sessions() const { return sessions_; }
  double seconds() const { return seconds_; }  // all sessions
  // Every (op, pass), the most time first (ties: by op, then pass).
  std::vector<Entry> entries() const {
    std::vector<Entry> out;
    for (const auto& [key, s] : stats_)
      out.push_back({std::string(key.first), key.second, s.seconds, s.calls, s.flops});
    std::stable_sort(out.begin(), out.end(),
                     [](const Entry& a, const Entry& b) { return a.seconds > b.seconds; });
    return out;
  }
  // The sessions' time outside every entry.
  double other_seconds() const {
    double in_ops = 0;
    for (const auto& kv : stats_) in_ops += kv.second.seconds;
    return seconds_ - in_ops;
  }

  // Per session: the `top` entries with the most time, the rest as one row "(N more)" (if any),
  // "other" and "total"; shares of the sessions' time, the rows but "total" adding up to 1.
  std::vector<Row> rows(std::size_t top = 15) const {
    const double n = double(std::max<std::int64_t>(1, sessions_));
    const auto share = [&](double s) { return seconds_ > 0 ? s / seconds_ : 0; };
    const std::vector<Entry> all = entries();
    std::vector<Row> out;
    Row more;
    for (std::size_t i = 0; i < all.size(); ++i) {
      const Entry& e = all[i];
      if (i < top) {
        out.push_back({e.op, pass_name(e.pass), e.seconds / n, double(e.calls) / n,
                       share(e.seconds),
                       e.flops > 0 && e.seconds > 0 ? e.flops / e.seconds / 1e9 : 0});
      } else {
        more.seconds += e.seconds, more.calls += double(e.calls);
      }
    }
    if (all.size() > top) {
      more.op = "(" + std::to_string(all.size() - top) + " more)";
      more.share = share(more.seconds);
      more.seconds /= n, more.calls /= n;
      out.push_back(more);
    }
    const double other = other_seconds();
    out.push_back({"other", "", other / n, 0, share(other), 0});
    out.push_back({"total", "", seconds_ / n, 0, seconds_ > 0 ? 1.0 : 0.0, 0});
    return out;
  }

  // rows(top) as a Markdown table.
  std::string table(std::size_t top = 15) const {
    std::string s =
        "| op | pass | calls/step | ms/step | share | GFLOP/s |\n"
        "| --- | --- | --- | --- | --- | --- |\n";
    char b[256];
    for (const Row& r : rows(top)) {
      char calls[32] = "", gf[32] = "–";
      if (r.calls > 0) std::snprintf(calls, sizeof calls, "%g", r.calls);
      if (r.gflops > 0) std::snprintf(gf, sizeof gf, "%.1f", r.gflops);
      std::snprintf(b, sizeof b, "| %s | %s | %s | %.1f | %.1f %% | %s |\n", r.op.c_str(),
                    r.pass.c_str(), calls, r.seconds * 1e3, r.share * 100, gf);
      s += b;
    }
    return s;
  }

 private:
  struct Stat {
    double seconds = 0;
    std::int64_t calls = 0;
    double flops = 0;
  };
  struct Open {
    Stat* stat;
    bool backward;
  };

  // Op names are string literals (Node::op): keyed by their text, which outlives the profiler.
  Stat& stat(const char* op, Pass pass) { return stats_[{std::string_view(op), pass}]; }
  double seconds_since(Clock::time_point now) {
    const double s = std::chrono::duration<double>(now - last_).count();
    last_ = now;
    return s;
  }
  void charge_to_open_scope() {
    const double s = seconds_since(Clock::now());
    if (!open_.empty()) open_.back().stat->seconds += s;
  }

  std::map<std::pair<std::string_view, Pass>, Stat> stats_;  // std::map: stable addresses
  std::vector<Open> open_;
  int backward_depth_ = 0;
  Clock::time_point start_, last_;
  double seconds_ = 0;
  std::int64_t sessions_ = 0;
};

namespace detail {
inline Profiler*& attached() {
  thread_local Profiler* p = nullptr;
  return p;
}
}  // namespace detail

// The profiler attached to this thread, or nullptr (profiling off).
inline Profiler* active() { return detail::attached(); }

// While alive, `p` counts on this thread: one session (a training step, say). One profiler at a
// time on a thread.
class Session {
 public:
  explicit Session(Profiler& p) : p_(p) {
    check(detail::attached() == nullptr,
          "profile::Session: a profiler is already attached to this thread");
    p_.begin_session();
    detail::attached() = &p_;
  }
  ~Session() {
    detail::attached() = nullptr;
    p_.end_session();
  }
  Session(const Session&) = delete;
  Session& operator=(const Session&) = delete;

 private:
  Profiler& p_;
};

// While alive, its time (less that of the events inside it) is charged to (name, pass); `name`
// must outlive the profiler (a string literal). Nothing when profiling is off.
class Scope {
 public:
  explicit Scope(const char* name, Pass pass = Pass::Step, double flops = 0)
      : Scope(active(), name, pass, flops) {}
  Scope(Profiler* p, const char* name, Pass pass, double flops) : p_(p) {
    if (p_) p_->open(name, pass, flops);
  }
  ~Scope() {
    if (p_) p_->close();
  }
  Scope(const Scope&) = delete;
  Scope& operator=(const Scope&) = delete;

 private:
  Profiler* p_;
};

// The time since the previous event is glue: charged to the open scope, or to "other".
inline void mark() {
  if (Profiler* p = active()) p->mark();
}

}  // namespace tsfm::profile
