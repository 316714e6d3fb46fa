// Shared test helpers: fixture loading, closeness checks with a message naming the worst element,
// and scratch folders. It includes only core and io/safetensors: each test includes what it tests.
#pragma once
#include <doctest/doctest.h>
#include <unistd.h>

#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>
#include <tsfm/core/gradcheck.hpp>
#include <tsfm/core/tape.hpp>
#include <tsfm/io/safetensors.hpp>

namespace tsfm::test {

inline std::string data_path(const std::string& rel) {
  return std::string(TSFM_DATA_DIR) + "/" + rel;
}
// A file's bytes ("" when it cannot be read).
inline std::string slurp(const std::string& p) {
  std::ifstream f(p, std::ios::binary);
  std::stringstream s;
  s << f.rdbuf();
  return s.str();
}
// How much this process's peak resident memory grew while f ran, in MB; -1 where Linux's
// /proc/self/clear_refs cannot reset the peak (then nothing can be said).
template <class F>
double peak_rss_growth_mb(F&& f) {
  const auto kb = [](const char* field) {
    std::ifstream s("/proc/self/status");
    std::string line;
    while (std::getline(s, line))
      if (line.rfind(field, 0) == 0) return std::stol(line.substr(std::strlen(field)));
    return -1L;
  };
  {
    std::ofstream reset("/proc/self/clear_refs");
    reset << "5";
    reset.close();
    if (reset.fail()) return -1;
  }
  const long before = kb("VmHWM:");
  if (before < 0 || before > kb("VmRSS:") + 1024) return -1;  // the peak was not reset
  f();
  const long after = kb("VmHWM:");
  return before < 0 || after < 0 ? -1 : double(after - before) / 1024.0;
}

inline io::SafeTensors fixture(const std::string& name) {
  return io::SafeTensors::read(data_path("fixtures/" + name + ".safetensors"));
}

// Empty when |a - b| <= rtol·(|b| + max|b|) everywhere; otherwise says where and by how much.
template <class A, class B>
std::string mismatch(const Tensor<A>& a, const Tensor<B>& b, double rtol) {
  if (a.shape() != b.shape()) return "shape " + a.shape().str() + " vs " + b.shape().str();
  double scale = 0;
  for (Index i = 0; i < b.numel(); ++i) scale = std::max(scale, std::abs(double(b[i])));
  for (Index i = 0; i < a.numel(); ++i) {
    const double x = a[i], y = b[i];
    if (!(std::abs(x - y) <= rtol * (std::abs(y) + scale)))
      return "element " + std::to_string(i) + ": " + std::to_string(x) + " vs " +
             std::to_string(y) + " (scale " + std::to_string(scale) + ")";
  }
  return "";
}

// Empty when a and b have one shape and equal elements (== : -0 equals +0), else the first
// difference.
template <class T>
std::string differ(const Tensor<T>& a, const Tensor<T>& b) {
  if (a.shape() != b.shape()) return "shape " + a.shape().str() + " vs " + b.shape().str();
  for (Index i = 0; i < a.numel(); ++i)
    if (!(a[i] == b[i]))
      return "element " + std::to_string(i) + ": " + std::to_string(double(a[i])) + " vs " +
             std::to_string(double(b[i]));
  return "";
}
#define CHECK_IDENTICAL(a, b)                       \
  do {                                              \
    const std::string tsfm_d_ = test::differ(a, b); \
    CHECK_MESSAGE(tsfm_d_.empty(), tsfm_d_);        \
  } while (0)

#define TSFM_CHECK_CLOSE(a, b, rtol)                                 \
  do {                                                               \
    const std::string tsfm_mm_ = ::tsfm::test::mismatch(a, b, rtol); \
    CHECK_MESSAGE(tsfm_mm_.empty(), tsfm_mm_);                       \
  } while (0)

#define TSFM_CHECK_GRADCHECK(res)                    \
  do {                                               \
    const ::tsfm::GradcheckResult& tsfm_gc_ = (res); \
    CHECK_MESSAGE(tsfm_gc_.ok, tsfm_gc_.report);     \
    CHECK(tsfm_gc_.checked > 0);                     \
  } while (0)

// Runs the op `f` on the fixture's inputs (in T), checks each output against the fixture, then
// back-propagates the fixture's upstream weights w_<output> and checks d_<input> for the inputs
// listed in `grads`.
template <class T, class F>
void check_fixture(const std::string& name, const std::vector<std::string>& inputs,
                   const std::vector<std::string>& grads, const std::vector<std::string>& outputs,
                   F&& f, double rtol) {
  CAPTURE(name);
  const io::SafeTensors st = fixture(name);
  std::vector<Var<T>> in;
  for (const auto& k : inputs) {
    const bool g = std::find(grads.begin(), grads.end(), k) != grads.end();
    in.emplace_back(st.tensor<T>(k), g);
  }
  std::vector<Var<T>> out = f(in);
  REQUIRE(out.size() == outputs.size());
  std::vector<Tensor<T>> seeds;
  for (std::size_t i = 0; i < outputs.size(); ++i) {
    CAPTURE(outputs[i]);
    Tensor<double> ref = st.tensor<double>(outputs[i]);
    TSFM_CHECK_CLOSE(out[i].value(), ref.reshaped(out[i].shape()), rtol);
    seeds.push_back(st.tensor<T>("w_" + outputs[i]).reshaped(out[i].shape()));
  }
  backward(out, seeds);
  for (std::size_t i = 0; i < inputs.size(); ++i) {
    if (std::find(grads.begin(), grads.end(), inputs[i]) == grads.end()) continue;
    CAPTURE(inputs[i]);
    TSFM_CHECK_CLOSE(in[i].grad(), st.tensor<double>("d_" + inputs[i]), rtol);
  }
}

template <class T>
std::vector<Tensor<double>> as_inputs(std::initializer_list<Tensor<T>> ts) {
  return std::vector<Tensor<double>>(ts);
}

// This process's scratch folder, made on first use and removed at exit. ctest runs each test case
// in a process of its own, so a test case must not count on another one having made it.
inline const std::filesystem::path& scratch_dir() {
  static const std::filesystem::path dir = [] {
    const std::filesystem::path d =
        std::filesystem::temp_directory_path() / ("tsfm_test_" + std::to_string(::getpid()));
    std::filesystem::create_directories(d);
    return d;
  }();
  static const struct Cleanup {
    ~Cleanup() { std::filesystem::remove_all(dir); }
  } cleanup;
  return dir;
}

// An empty folder `tag` in the scratch folder (emptied if it was there).
inline std::string fresh_dir(const std::string& tag) {
  const std::filesystem::path p = scratch_dir() / tag;
  std::filesystem::remove_all(p);
  std::filesystem::create_directories(p);
  return p.string();
}

}  // namespace tsfm::test
