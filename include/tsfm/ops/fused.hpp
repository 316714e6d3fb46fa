// Fused forms of the networks' hot chains, one node each, for memory. A node keeps its inputs
// alive until its backward has run, so in conv → bn → relu the batch-norm output lives only to
// feed the relu, and in the depth decoder's upsample → concat → pad → conv → elu every copy and
// the pre-activation live only to feed the next op. These ops compute the same values with the
// same kernels, in the same order, and keep only their inputs and their output:
//   batch_norm2d_relu(x, ...)               = relu(batch_norm2d(x, ...))
//   batch_norm2d_add_relu(x, identity, ...) = relu(batch_norm2d(x, ...) + identity)
//   conv2d_act(x, [skip,] w, b, {stride, pad, padding, act, upsample})
//       = act(conv2d(pad(concat_channels({upsample_nearest2?(x), skip})), w, b))
// The activation's derivative is read from the output (relu: z > 0 ⟺ y > 0; elu: z > 0 ⟺ y > 0,
// and elu'(y) = z + α for y <= 0), so the pre-activation is not kept. The conv's input x' (upsampled,
// concatenated, reflection-padded) exists only inside forward and again, rebuilt from x, inside
// backward: a copy's worth of time for a copy's worth of memory.
// Values, gradients and running statistics are bit-identical to the unfused ops' in float and
// double (the tests compare them with ==). Threading: that of the kernels reused (batch norm over
// channels, conv2d as conv.hpp); building x' and folding its gradient over N·C planes; the
// elementwise passes over chunks, as ops/elementwise.hpp.
#pragma once
#include <algorithm>
#include <cmath>

#include "batchnorm.hpp"
#include "conv.hpp"
#include "detail/expm1.hpp"
#include "elementwise.hpp"
#include "pad.hpp"

namespace tsfm {

enum class Activation { None, Relu, Elu };
enum class ConvPadding { Zeros, Reflect };

struct FusedConvArgs {
  Index stride = 1;
  Index pad = 0;
  ConvPadding padding = ConvPadding::Zeros;
  Activation act = Activation::None;
  bool upsample = false;  // nearest ×2 of x before the convolution (and any concatenation)
  double alpha = 1;       // of elu
};

namespace detail {

// y ← act(y), with the expressions of ops/activation.hpp.
template <class T>
void activation_forward(Tensor<T>& y, Activation act, T alpha) {
  T* p = y.data();
  if (act == Activation::Relu)
    for_chunks(y.numel(), [&](Index i) { p[i] = p[i] > 0 ? p[i] : T(0); });
  else if (act == Activation::Elu)
    for_chunks(y.numel(), [&](Index i) { p[i] = elu_value(p[i], alpha); });
}

// g ← g · act'(y), from the output z = act(y): relu' = [z > 0]; elu' = 1 for z > 0, else z + α.
template <class T>
void activation_backward(Tensor<T>& g, const Tensor<T>& z, Activation act, T alpha) {
  T* d = g.data();
  const T* p = z.data();
  if (act == Activation::Relu)
    for_chunks(g.numel(), [&](Index i) { d[i] = p[i] > 0 ? d[i] : T(0); });
  else if (act == Activation::Elu)
    for_chunks(g.numel(), [&](Index i) { d[i] = p[i] > 0 ? d[i] : d[i] * (p[i] + alpha); });
}

template <class T>
void check_batch_norm(const char* op, const Tensor<T>& x, const Tensor<T>& gamma,
                      const Tensor<T>& beta, const Tensor<T>& running_mean,
                      const Tensor<T>& running_var, Mode mode) {
  check_rank4(x, op, "x");
  const Shape sc{x.c()};
  check(gamma.shape() == sc && beta.shape() == sc && running_mean.shape() == sc &&
            running_var.shape() == sc,
        op, ": input ", x.shape().str(), " has ", x.c(), " channels but gamma is ",
        gamma.shape().str(), ", beta ", beta.shape().str(), ", running_mean ",
        running_mean.shape().str(), ", running_var ", running_var.shape().str());
  check(mode == Mode::Eval || x.n() * x.h() * x.w() > 1, op,
        ": training needs more than one value per channel, got input ", x.shape().str());
}

// Shared by both batch-norm ops: inputs {x, gamma, beta[, identity]}, output z = relu(bn(x) [+ identity]).
template <class T>
Var<T> batch_norm_relu_op(const char* op, const Var<T>& x, const Var<T>& gamma, const Var<T>& beta,
                          const Var<T>* identity, Tensor<T>& running_mean, Tensor<T>& running_var,
                          Mode mode, double momentum, double eps) {
  // One pass: the batch norm's kernel with the relu (and the identity's add) as its epilogue.
  Tensor<T> out = Tensor<T>::uninitialized(x.shape());  // (N, C, H, W), written in full
  BatchNormSaved<T> saved;
  batch_norm_forward(out, saved, x.value(), gamma.value(), beta.value(), running_mean, running_var,
                     mode, momentum, eps, identity ? identity->value().data() : nullptr, true);
  std::vector<Var<T>> inputs{x, gamma, beta};
  if (identity) inputs.push_back(*identity);
  // With g the upstream gradient and z the output: g' = g·[z > 0] is the gradient of the
  // batch-norm output (and, with an identity, of the identity: d(a + b)/db = 1); the batch-norm
  // backward applies the mask as it reads g, and recomputes x̂ = (x - μ)·invstd from x and the
  // saved statistics.
  return detail::record<T>(
      op, std::move(out), std::move(inputs), [saved = std::move(saved), mode](Node<T>& self) {
        // x and the identity are distinct tensors (a block's input and its branch); each
        // buffer is written where this is its first gradient.
        bool fresh_x = false, fresh_id = false;
        T* dId = nullptr;
        if (self.inputs.size() > 3)
          if (Tensor<T>* g = input_grad_to_write(self, 3, fresh_id)) dId = g->data();
        Tensor<T>* dX = input_grad_to_write(self, 0, fresh_x);
        batch_norm_backward(dX, input_grad(self, 1), input_grad(self, 2), self.grad, saved,
                            input_value(self, 0), input_value(self, 1), mode, self.value.data(),
                            dId, fresh_x, fresh_id);
      });
}

// The convolution's input x' = concat_channels(upsample_nearest2?(x), skip?), reflection-padded by
// p (0: not padded), shape (N, Cx + Cs, H + 2p, W + 2p) with H, W those of x after upsampling.
struct FusedInput {
  Index N, Cx, Cs, H, W, p;
  bool up;
  bool built() const { return up || Cs > 0 || p > 0; }  // else x' is x itself
  Index C() const { return Cx + Cs; }
};

template <class T>
FusedInput check_fused_conv(const Tensor<T>& x, const Tensor<T>* skip, const Tensor<T>& w,
                            const Tensor<T>* b, const FusedConvArgs& a) {
  const char* op = "conv2d_act";
  check_rank4(x, op, "input");
  const Index s = a.upsample ? 2 : 1;
  FusedInput in{x.n(), x.c(), 0, s * x.h(), s * x.w(), 0, a.upsample};
  if (skip) {
    check_rank4(*skip, op, "skip");
    check(skip->n() == in.N && skip->h() == in.H && skip->w() == in.W, op, ": skip ",
          skip->shape().str(), " does not match input ", x.shape().str(),
          a.upsample ? " upsampled" : "", " in N, H or W");
    in.Cs = skip->c();
  }
  check(w.rank() == 4, op, ": weight must be (Cout, Cin, kh, kw), got ", w.shape().str());
  check(in.C() == w.dim(1), op, ": input has ", in.C(), " channels but weight ", w.shape().str(),
        " expects ", w.dim(1));
  check(!b || b->shape() == Shape{w.dim(0)}, op, ": bias ", b ? b->shape().str() : "", " must be (",
        w.dim(0), ") for weight ", w.shape().str());
  check(a.stride >= 1 && a.pad >= 0, op, ": stride ", a.stride, " must be >= 1 and padding ", a.pad,
        " >= 0");
  check(a.padding != ConvPadding::Reflect || (a.pad < in.H && a.pad < in.W), op,
        ": reflection padding ", a.pad, " must be below H and W of the input, ", in.H, "×", in.W);
  check(in.H + 2 * a.pad >= w.dim(2) && in.W + 2 * a.pad >= w.dim(3), op, ": input of ", in.H, "×",
        in.W, " with padding ", a.pad, " is smaller than the kernel of weight ", w.shape().str());
  check(a.act != Activation::Elu || a.alpha > 0, op,
        ": elu's alpha must be positive (its derivative is read from the output), got ", a.alpha);
  if (a.padding == ConvPadding::Reflect) in.p = a.pad;
  return in;
}

// x (N, Cx, H/s, W/s), skip (N, Cs, H, W) or null -> x' (N, Cx + Cs, H + 2p, W + 2p): the values
// of reflection_pad(concat_channels(upsample_nearest2?(x), skip), p).
template <class T>
Tensor<T> build_input(const FusedInput& in, const Tensor<T>& x, const Tensor<T>* skip) {
  const Index C = in.C(), Hp = in.H + 2 * in.p, Wp = in.W + 2 * in.p;
  Tensor<T> out = Tensor<T>::uninitialized(Shape{in.N, C, Hp, Wp});  // written in full
  parallel_for(
      in.N * C,
      [&](Index nc) {
        const Index n = nc / C, c = nc % C;
        const bool from_x = c < in.Cx, up = from_x && in.up;
        const Index Ws = up ? in.W / 2 : in.W, HWs = up ? in.H * in.W / 4 : in.H * in.W;
        const T* src = from_x ? x.data() + (n * in.Cx + c) * HWs
                              : skip->data() + (n * in.Cs + c - in.Cx) * HWs;
        T* dst = out.data() + nc * Hp * Wp;
        const Index p = in.p, W = in.W;
        for (Index i = 0; i < Hp; ++i) {
          const T* row = src + (reflect(i - p, in.H) / (up ? 2 : 1)) * Ws;
          T* d = dst + i * Wp;
          // The interior as a plain (or, upsampling, doubling) copy, then its reflected borders.
          T* mid = d + p;
          if (up)
            for (Index j = 0; j < W / 2; ++j) mid[2 * j] = mid[2 * j + 1] = row[j];
          else
            std::copy(row, row + W, mid);
          reflect_row_borders(d, W, p);
        }
      },
      out.numel());
  return out;
}

// The adjoint of build_input, in the order of the unfused ops' backward passes: the padding's
// (each padded pixel added into its source, row by row), then the concatenation's (a copy), then
// the upsampling's (each 2×2 block summed). Padding alone adds straight into dX, as
// reflection_pad's backward does; before a concatenation or upsampling it adds into a zeroed
// plane, as into their fresh gradient. dX, dSkip may be null.
template <class T>
void fold_input_grad(Tensor<T>* dX, Tensor<T>* dSkip, const Tensor<T>& dXp, const FusedInput& in) {
  if (!in.up && in.Cs == 0) {
    if (dX) reflection_pad_backward(*dX, dXp, in.p);
    return;
  }
  const Index C = in.C(), Hp = in.H + 2 * in.p, Wp = in.W + 2 * in.p, HW = in.H * in.W;
  const bool padded = in.p > 0;
  std::vector<std::vector<T, TrackedAllocator<T>>> planes(static_cast<std::size_t>(max_threads()));
  parallel_for(
      in.N * C,
      [&](Index nc) {
        const Index n = nc / C, c = nc % C;
        const bool from_x = c < in.Cx;
        if (!(from_x ? dX : dSkip)) return;
        const T* g = dXp.data() + nc * Hp * Wp;
        if (padded) {
          auto& plane = planes[static_cast<std::size_t>(thread_id())];
          plane.assign(static_cast<std::size_t>(HW), T(0));
          const Index p = in.p, W = in.W;
          for (Index i = 0; i < Hp; ++i)
            reflect_add_row(plane.data() + reflect(i - p, in.H) * W, g + i * Wp, W, p);
          g = plane.data();
        }
        if (!from_x) {
          T* d = dSkip->data() + (n * in.Cs + c - in.Cx) * HW;
          for (Index i = 0; i < HW; ++i) d[i] += g[i];
        } else if (!in.up) {
          T* d = dX->data() + (n * in.Cx + c) * HW;
          for (Index i = 0; i < HW; ++i) d[i] += g[i];
        } else {
          const Index H = in.H / 2, W = in.W / 2;
          T* d = dX->data() + (n * in.Cx + c) * H * W;
          for (Index i = 0; i < H; ++i)
            for (Index j = 0; j < W; ++j) {
              const T* g0 = g + (2 * i) * 2 * W + 2 * j;
              d[i * W + j] += g0[0] + g0[1] + g0[2 * W] + g0[2 * W + 1];
            }
        }
      },
      dXp.numel());
}

// act(conv2d(x', w, b)); skip may be null.
template <class T>
Var<T> conv2d_act_op(const Var<T>& x, const Var<T>* skip, const Var<T>& w, const Var<T>& b,
                     FusedConvArgs a) {
  const Tensor<T>* bias = b.defined() ? &b.value() : nullptr;
  const FusedInput in =
      check_fused_conv(x.value(), skip ? &skip->value() : nullptr, w.value(), bias, a);
  const Index conv_pad = in.p > 0 ? 0 : a.pad;  // reflection is built into x', zeros are the conv's
  const ConvGeom g = conv_geom(Shape{in.N, in.C(), in.H + 2 * in.p, in.W + 2 * in.p}, w.shape(),
                               a.stride, conv_pad);
  Tensor<T> out = Tensor<T>::uninitialized(Shape{in.N, g.Cout, g.Ho, g.Wo});  // written in full
  if (in.built())
    conv2d_forward_fast(out, build_input(in, x.value(), skip ? &skip->value() : nullptr), w.value(),
                        bias, a.stride, conv_pad);
  else
    conv2d_forward_fast(out, x.value(), w.value(), bias, a.stride, conv_pad);
  activation_forward(out, a.act, T(a.alpha));
  std::vector<Var<T>> inputs{x, w};
  if (skip) inputs.push_back(*skip);
  if (bias) inputs.push_back(b);
  // g' = g·act'(z) is the gradient of the convolution's output; conv2d's backward takes it to
  // dW, dB and dx', which build_input's adjoint folds onto dX and dSkip. x' is rebuilt from x.
  return record<T>(
      "conv2d_act", std::move(out), std::move(inputs),
      [a, in, conv_pad, has_skip = skip != nullptr](Node<T>& self) {
        activation_backward(self.grad, self.value, a.act, T(a.alpha));
        const std::size_t ib = has_skip ? 3 : 2;
        Tensor<T>* dX = input_grad(self, 0);
        Tensor<T>* dW = input_grad(self, 1);
        Tensor<T>* dSkip = has_skip ? input_grad(self, 2) : nullptr;
        Tensor<T>* dB = self.inputs.size() > ib ? input_grad(self, ib) : nullptr;
        const Tensor<T>& x = input_value(self, 0);
        const Tensor<T>& w = input_value(self, 1);
        if (!in.built())
          return conv2d_backward_fast(dX, dW, dB, self.grad, x, w, a.stride, conv_pad);
        // dW and dB need x'; dx' needs only its shape, so once dW is done x''s buffer, zeroed, takes
        // dx' (conv2d's backward reads the input's values for dW alone). The two calls do the
        // arithmetic of one.
        Tensor<T> xp = build_input(in, x, has_skip ? &input_value(self, 2) : nullptr);
        if (dW || dB)
          conv2d_backward_fast<T>(nullptr, dW, dB, self.grad, xp, w, a.stride, conv_pad);
        if (!dX && !dSkip) return;
        Tensor<T>& dXp = xp;
        dXp.set_zero();
        conv2d_backward_fast<T>(&dXp, nullptr, nullptr, self.grad, dXp, w, a.stride, conv_pad);
        fold_input_grad(dX, dSkip, dXp, in);
      });
}

}  // namespace detail

// relu(batch_norm2d(x, gamma, beta, ...)), one node that keeps x, not the batch-norm output.
// x (N, C, H, W); gamma, beta (C); running_mean, running_var (C), updated in training.
template <class T>
Var<T> batch_norm2d_relu(const Var<T>& x, const Var<T>& gamma, const Var<T>& beta,
                         Tensor<T>& running_mean, Tensor<T>& running_var, Mode mode,
                         double momentum = 0.1, double eps = 1e-5) {
  detail::check_batch_norm("batch_norm2d_relu", x.value(), gamma.value(), beta.value(),
                           running_mean, running_var, mode);
  return detail::batch_norm_relu_op<T>("batch_norm2d_relu", x, gamma, beta, nullptr, running_mean,
                                       running_var, mode, momentum, eps);
}

// relu(batch_norm2d(x, gamma, beta, ...) + identity): the tail of a ResNet BasicBlock.
// x, identity (N, C, H, W); gamma, beta, running_mean, running_var (C).
template <class T>
Var<T> batch_norm2d_add_relu(const Var<T>& x, const Var<T>& identity, const Var<T>& gamma,
                             const Var<T>& beta, Tensor<T>& running_mean, Tensor<T>& running_var,
                             Mode mode, double momentum = 0.1, double eps = 1e-5) {
  detail::check_batch_norm("batch_norm2d_add_relu", x.value(), gamma.value(), beta.value(),
                           running_mean, running_var, mode);
  check(identity.shape() == x.shape(), "batch_norm2d_add_relu: identity ", identity.shape().str(),
        " must match input ", x.shape().str());
  return detail::batch_norm_relu_op<T>("batch_norm2d_add_relu", x, gamma, beta, &identity,
                                       running_mean, running_var, mode, momentum, eps);
}

// act(conv2d(pad(x'), w, b)) with x' = upsample_nearest2(x) if a.upsample, else x; a.pad pixels of
// zero or reflection padding, stride a.stride.
// x (N, Cin, H, W) (H/2, W/2 with upsampling), w (Cout, Cin, kh, kw), b (Cout) or undefined
// -> (N, Cout, Ho, Wo)
template <class T>
Var<T> conv2d_act(const Var<T>& x, const Var<T>& w, const Var<T>& b, FusedConvArgs a) {
  return detail::conv2d_act_op<T>(x, nullptr, w, b, a);
}
template <class T>
Var<T> conv2d_act(const Var<T>& x, const Var<T>& w, FusedConvArgs a) {
  return detail::conv2d_act_op<T>(x, nullptr, w, Var<T>(), a);
}
// The same on x' = concat_channels({upsample_nearest2?(x), skip}): the depth decoder's second
// conv of a level. skip (N, Cs, H, W); w (Cout, Cx + Cs, kh, kw).
template <class T>
Var<T> conv2d_act(const Var<T>& x, const Var<T>& skip, const Var<T>& w, const Var<T>& b,
                  FusedConvArgs a) {
  return detail::conv2d_act_op<T>(x, skip.defined() ? &skip : nullptr, w, b, a);
}

// elu(conv2d(reflection_pad(x, pad), w, b)): the depth decoder's conv block.
template <class T>
Var<T> conv2d_reflect_elu(const Var<T>& x, const Var<T>& w, const Var<T>& b, Index pad = 1) {
  return conv2d_act(x, w, b, {1, pad, ConvPadding::Reflect, Activation::Elu});
}

}  // namespace tsfm
