// Checks the hand-written backward of every core op against central differences, in double,
// and prints one line per op: what a user runs to see that the engine's gradients are right.
#include <cstdio>
#include <functional>
#include <tsfm/tsfm.hpp>

using namespace tsfm;
using V = Var<double>;
using Vs = std::vector<V>;

int main() {
  Rng rng(2026);
  const Tensor<double> x = Tensor<double>::normal({2, 3, 9, 10}, rng);
  const Tensor<double> y = Tensor<double>::uniform({2, 3, 9, 10}, rng, 0.5, 2);
  const Tensor<double> w = Tensor<double>::normal({4, 3, 3, 3}, rng);
  const Tensor<double> g = Tensor<double>::uniform({3}, rng, 0.5, 1.5);
  const Tensor<double> b = Tensor<double>::normal({3}, rng);
  const std::pair<const char*, std::function<Vs(const Vs&)>> ops[] = {
      {"conv2d 3x3/1",
       [](const Vs& v) {
         return Vs{conv2d(v[0], v[2], {1, 1})};
       }},
      {"conv2d 3x3/2",
       [](const Vs& v) {
         return Vs{conv2d(v[0], v[2], {2, 1})};
       }},
      {"batch_norm2d",
       [](const Vs& v) {
         Tensor<double> rm({3}), rv({3}, 1.0);
         return Vs{batch_norm2d(v[0], v[3], v[4], rm, rv, Mode::Train)};
       }},
      {"reflection_pad", [](const Vs& v) { return Vs{reflection_pad(v[0], 1)}; }},
      {"max_pool2d", [](const Vs& v) { return Vs{max_pool2d(v[0])}; }},
      {"upsample_nearest2", [](const Vs& v) { return Vs{upsample_nearest2(v[0])}; }},
      {"elu", [](const Vs& v) { return Vs{elu(v[0])}; }},
      {"sigmoid", [](const Vs& v) { return Vs{sigmoid(v[0])}; }},
      {"div", [](const Vs& v) { return Vs{v[0] / v[1]}; }},
      {"mean_channels", [](const Vs& v) { return Vs{mean_channels(v[0] * v[1])}; }},
  };
  int failed = 0;
  for (const auto& [name, f] : ops) {
    const GradcheckResult r = gradcheck(f, {x, y, w, g, b}, {true, true, true, true, true});
    std::printf("%-18s %s  %6lld elements  max |error| %.2e\n", name, r.ok ? "ok  " : "FAIL",
                static_cast<long long>(r.checked), r.max_abs_error);
    if (!r.ok) std::printf("%s", r.report.c_str()), ++failed;
  }
  return failed ? 1 : 0;
}
