#include <tsfm/core/profile.hpp>
#include <tsfm/core/recompute.hpp>
#include <tsfm/core/rng.hpp>
#include <tsfm/ops/activation.hpp>
#include <tsfm/ops/conv.hpp>
#include <tsfm/ops/fused.hpp>
#include <tsfm/ops/reduce.hpp>

#include "test_util.hpp"

// Its own namespace: the tests of a layer compile as one translation unit.
namespace test_profile {

using namespace tsfm;
using profile::Pass;

// The entry (op, pass), or a default one (no calls) if there is none.
profile::Entry entry_of(const profile::Profiler& p, const std::string& op, Pass pass) {
  for (const profile::Entry& e : p.entries())
    if (e.op == op && e.pass == pass) return e;
  return {};
}

std::vector<std::pair<std::string, Pass>> keys(const profile::Profiler& p) {
  std::vector<std::pair<std::string, Pass>> k;
  for (const profile::Entry& e : p.entries()) k.emplace_back(e.op, e.pass);
  std::sort(k.begin(), k.end());
  return k;
}

// The entries and "other" are the sessions' time, split; no interval is counted twice.
void check_accounts(const profile::Profiler& p) {
  double in_ops = 0;
  for (const profile::Entry& e : p.entries()) {
    CHECK(e.seconds >= 0);
    in_ops += e.seconds;
  }
  CHECK(in_ops + p.other_seconds() == doctest::Approx(p.seconds()).epsilon(1e-12));
  CHECK(p.other_seconds() >= -1e-12 * p.seconds());
}

struct Graph {
  Rng rng{7};
  Var<double> x = parameter(Tensor<double>::normal({2, 3, 9, 8}, rng));  // (N, Cin, H, W)
  Var<double> w = parameter(Tensor<double>::normal({4, 3, 3, 3}, rng));  // (Cout, Cin, kh, kw)
  // sum(relu(conv2d(x, w))), stride 2, padding 1: output (2, 4, 5, 4)
  Var<double> loss() const { return sum(relu(conv2d(x, w, {2, 1}))); }
};
constexpr double kConvFlops = 2.0 * 2 * 4 * 5 * 4 * 3 * 3 * 3;

TEST_CASE("profile: off by default; a profiler not attached records nothing") {
  CHECK(profile::active() == nullptr);
  profile::Profiler p;
  Graph g;
  g.loss().backward();
  profile::mark();
  { const profile::Scope s("adam"); }
  CHECK(p.entries().empty());
  CHECK(p.sessions() == 0);
  CHECK(p.seconds() == 0);
  {
    const profile::Session on(p);
    CHECK(profile::active() == &p);
  }
  CHECK(profile::active() == nullptr);
  g.loss().backward();  // after the session: not counted
  CHECK(p.entries().empty());
  CHECK(p.sessions() == 1);
}

TEST_CASE("profile: a small graph's ops by pass, calls and exact conv FLOPs") {
  Graph g;
  profile::Profiler p;
  {
    const profile::Session on(p);
    g.loss().backward();
  }
  using K = std::pair<std::string, Pass>;
  CHECK(keys(p) == std::vector<K>{{"conv2d", Pass::Forward},
                                  {"conv2d", Pass::Backward},
                                  {"relu", Pass::Forward},
                                  {"relu", Pass::Backward},
                                  {"sum", Pass::Forward},
                                  {"sum", Pass::Backward}});
  for (const profile::Entry& e : p.entries()) {
    CAPTURE(e.op);
    CHECK(e.calls == 1);
    if (e.op != "conv2d") CHECK(e.flops == 0);
  }
  // Forward 2·N·Cout·Ho·Wo·Cin·kh·kw; backward that for dX and again for dW.
  CHECK(entry_of(p, "conv2d", Pass::Forward).flops == kConvFlops);
  CHECK(entry_of(p, "conv2d", Pass::Backward).flops == 2 * kConvFlops);
  check_accounts(p);

  SUBCASE("a backward that needs only dW counts the forward's FLOPs once") {
    profile::Profiler q;
    {
      const profile::Session on(q);
      sum(conv2d(Var<double>(g.x.value()), g.w, {2, 1})).backward();
    }
    CHECK(entry_of(q, "conv2d", Pass::Backward).flops == kConvFlops);
  }
  SUBCASE("a second session adds to the first") {
    {
      const profile::Session on(p);
      g.loss().backward();
    }
    CHECK(p.sessions() == 2);
    CHECK(entry_of(p, "relu", Pass::Backward).calls == 2);
    CHECK(entry_of(p, "conv2d", Pass::Forward).flops == 2 * kConvFlops);
    for (const profile::Row& r : p.rows())
      if (!r.pass.empty()) CHECK(r.calls == 1);  // a step's
    check_accounts(p);
  }
}

TEST_CASE("profile: conv2d_act's FLOPs from its output and weight, with a skip and upsampling") {
  Rng rng(3);
  const Var<double> x(Tensor<double>::normal({1, 2, 4, 5}, rng));       // upsampled to 8×10
  const Var<double> skip(Tensor<double>::normal({1, 3, 8, 10}, rng));   // (N, Cs, H, W)
  const auto w = parameter(Tensor<double>::normal({6, 5, 3, 3}, rng));  // Cin = 2 + 3
  const auto b = parameter(Tensor<double>::normal({6}, rng));
  const FusedConvArgs a{1, 1, ConvPadding::Reflect, Activation::Elu, true};
  const double f = 2.0 * 1 * 6 * 8 * 10 * 5 * 3 * 3;  // output (1, 6, 8, 10)
  SUBCASE("x and skip constants: dW only") {
    profile::Profiler p;
    {
      const profile::Session on(p);
      sum(conv2d_act(x, skip, w, b, a)).backward();
    }
    CHECK(entry_of(p, "conv2d_act", Pass::Forward).flops == f);
    CHECK(entry_of(p, "conv2d_act", Pass::Backward).flops == f);
  }
  SUBCASE("the skip needs a gradient: dx' and dW") {
    const auto s = parameter(skip.value());
    profile::Profiler p;
    {
      const profile::Session on(p);
      sum(conv2d_act(x, s, w, b, a)).backward();
    }
    CHECK(entry_of(p, "conv2d_act", Pass::Backward).flops == 2 * f);
  }
  SUBCASE("no FLOPs counted for other ops with a weight-like second input") {
    const Shape out{1, 6, 8, 10}, wt{6, 5, 3, 3};
    CHECK(profile::forward_flops("conv2d", out, &wt) == f);
    CHECK(profile::forward_flops("add", out, &wt) == 0);
    CHECK(profile::forward_flops("conv2d", out, nullptr) == 0);
  }
}

TEST_CASE("profile: a recomputation's ops run again under 'recompute', each time counted once") {
  Graph g;
  const auto f = [&g](const std::vector<Var<double>>& in) {
    return std::vector<Var<double>>{relu(conv2d(in[0], g.w, {2, 1}))};
  };
  profile::Profiler p;
  {
    const profile::Session on(p);
    sum(recompute<double>("block", {g.x}, f)[0]).backward();
  }
  using K = std::pair<std::string, Pass>;
  CHECK(keys(p) == std::vector<K>{{"block", Pass::Backward},
                                  {"conv2d", Pass::Forward},
                                  {"conv2d", Pass::Backward},
                                  {"conv2d", Pass::Recompute},
                                  {"relu", Pass::Forward},
                                  {"relu", Pass::Backward},
                                  {"relu", Pass::Recompute},
                                  {"sum", Pass::Forward},
                                  {"sum", Pass::Backward}});
  for (const profile::Entry& e : p.entries()) CHECK(e.calls == 1);
  CHECK(entry_of(p, "conv2d", Pass::Recompute).flops == kConvFlops);
  CHECK(entry_of(p, "block", Pass::Backward).flops == 0);
  check_accounts(p);
}

TEST_CASE("profile: scopes, marks and the table's rows") {
  Graph g;
  profile::Profiler p;
  {
    const profile::Session on(p);
    g.loss().backward();
    profile::mark();
    {
      const profile::Scope outer("update");
      const profile::Scope inner("inner", Pass::Step);
    }
  }
  CHECK(entry_of(p, "update", Pass::Step).calls == 1);
  CHECK(entry_of(p, "inner", Pass::Step).calls == 1);
  check_accounts(p);

  // 8 entries: the top 3, "(5 more)", "other", "total".
  const std::vector<profile::Row> rows = p.rows(3);
  REQUIRE(rows.size() == 6);
  CHECK(rows[3].op == "(5 more)");
  CHECK(rows[4].op == "other");
  CHECK(rows[5].op == "total");
  CHECK(rows[5].share == 1);
  CHECK(rows[5].seconds == p.seconds());
  double share = 0, calls = 0;
  for (std::size_t i = 0; i + 1 < rows.size(); ++i) share += rows[i].share, calls += rows[i].calls;
  CHECK(share == doctest::Approx(1).epsilon(1e-12));
  CHECK(calls == 8);
  const std::vector<profile::Entry> e = p.entries();
  for (std::size_t i = 0; i < 3; ++i) {
    CHECK(rows[i].op == e[i].op);
    CHECK(rows[i].pass == profile::pass_name(e[i].pass));
  }
  for (std::size_t i = 1; i < e.size(); ++i) CHECK(e[i - 1].seconds >= e[i].seconds);

  const std::string t = p.table(3);
  CHECK(t.rfind("| op | pass | calls/step | ms/step | share | GFLOP/s |\n", 0) == 0);
  CHECK(std::count(t.begin(), t.end(), '\n') == 2 + 6);
  CHECK(t.find("| (5 more) |  | 5 |") != std::string::npos);
  CHECK(t.find("| total |  |  |") != std::string::npos);
  CHECK(t.find("100.0 % | – |\n") != std::string::npos);
  CHECK(p.rows().size() == 8 + 2);  // all 8 fit in the default 15: no "(more)" row
}

TEST_CASE("profile: the numbers are the same with and without it") {
  Graph a, b;
  const auto f = [](Graph& g) { return std::vector<Var<double>>{relu(conv2d(g.x, g.w, {2, 1}))}; };
  const Var<double> la = sum(recompute<double>("f", {}, [&](const auto&) { return f(a); })[0]);
  la.backward();
  profile::Profiler p;
  Var<double> lb;
  {
    const profile::Session on(p);
    lb = sum(recompute<double>("f", {}, [&](const auto&) { return f(b); })[0]);
    lb.backward();
  }
  CHECK(la.value()[0] == lb.value()[0]);
  CHECK(a.x.grad().vec().cwiseEqual(b.x.grad().vec()).all());
  CHECK(a.w.grad().vec().cwiseEqual(b.w.grad().vec()).all());
  CHECK(!p.entries().empty());
}

TEST_CASE("profile: one profiler at a time on a thread") {
  profile::Profiler p, q;
  const profile::Session on(p);
  CHECK_THROWS_WITH(profile::Session{q},
                    "profile::Session: a profiler is already attached to this thread");
  CHECK(profile::active() == &p);
}

}  // namespace test_profile
