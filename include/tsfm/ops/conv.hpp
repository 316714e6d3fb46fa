// 2-D convolution (cross-correlation, PyTorch Conv2d): any kernel size, stride s, zero padding p,
// optional bias. out(n, co, oi, oj) = b(co) + Σ_{ci,ky,kx} w(co, ci, ky, kx) · x(n, ci, oi·s-p+ky, oj·s-p+kx).
//
// Three implementations with one interface (ConvImpl):
// - naive: the loop above, the reference that tests hold the others to;
// - gemm: im2col over a band of output rows (sized for L2), then one GEMM per band.
//   Per image, with col (K, P), w (Cout, K) and out (Cout, P) row-major:
//     out = w·col,  dcol = wᵀ·dout (then col2im),  dw += dout·colᵀ,  db += Σ_p dout.
//   The GEMM (detail/gemm.hpp, column-major) sees the transposes: row-major (Cout, P) is
//   column-major (P, Cout).
//   Small images (the deep layers) instead stack the whole batch: col (K, N·P), one GEMM each
//   for out, dcol and dW, so the GEMM's inner dimension is N·P rather than P.
// - fast: Winograd (detail/winograd.hpp) for the 3×3 stride-1 convolutions with at least 8
//   channels in and out, which are most of the networks' arithmetic: F(4×4, 3×3) on the wide
//   layers (winograd4.hpp), F(2×2, 3×3) on the others; a direct convolution for one output
//   channel at stride 1 (detail/conv_single.hpp: the disparity heads); gemm for the rest.
// Threading (gemm): forward splits (image, band) tasks between threads; backward splits images,
// each thread adding dW into its own buffer, and the buffers are summed in thread order. With
// fewer images than threads, and on the stacked path, the GEMM splits its columns between the
// threads instead.
#pragma once
#include <Eigen/Core>
#include <vector>

#include "../core/parallel.hpp"
#include "../core/tape.hpp"
#include "detail/conv_single.hpp"
#include "detail/gemm.hpp"
#include "detail/im2col.hpp"
#include "detail/lanes.hpp"
#include "detail/winograd.hpp"

namespace tsfm {

// Fast: Winograd where it applies (3×3, stride 1, padding ≤ 2, ≥ 8 channels in and out), the
// direct single-channel kernel for one output channel at stride 1, else Gemm; Gemm: banded im2col + GEMM for every shape; Naive: the plain loops.
enum class ConvImpl { Fast, Gemm, Naive };

struct Conv2dArgs {
  Index stride = 1;
  Index pad = 0;
};

namespace detail {
inline ConvGeom conv_geom(const Shape& x, const Shape& w, Index stride, Index pad) {
  ConvGeom g{x[1], x[2], x[3], w[0], w[2], w[3], stride, pad, 0, 0};
  g.Ho = (g.H + 2 * pad - g.kh) / stride + 1;
  g.Wo = (g.W + 2 * pad - g.kw) / stride + 1;
  return g;
}

// Output rows per band: at least 256 output pixels (the GEMM's inner dimension; smaller is
// slow) and otherwise about 256 K floats of col (1 MB in float, within L2), never past the image.
inline Index band_rows(const ConvGeom& g) {
  const Index by_size = (Index(1) << 18) / std::max<Index>(1, g.K() * g.Wo);
  const Index by_width = (256 + g.Wo - 1) / std::max<Index>(1, g.Wo);
  return std::max<Index>(1, std::min<Index>(g.Ho, std::max(by_size, by_width)));
}

template <class T>
using MatC = Eigen::Matrix<T, Eigen::Dynamic, Eigen::Dynamic, Eigen::ColMajor>;

inline bool is_pointwise(const ConvGeom& g) {
  return g.kh == 1 && g.kw == 1 && g.stride == 1 && g.pad == 0;
}
}  // namespace detail

// ---- naive reference -------------------------------------------------------------------------

// x (N, Cin, H, W), w (Cout, Cin, kh, kw), b (Cout) or null -> out (N, Cout, Ho, Wo)
template <class T>
void conv2d_forward_naive(Tensor<T>& out, const Tensor<T>& x, const Tensor<T>& w,
                          const Tensor<T>* b, Index stride, Index pad) {
  const detail::ConvGeom g = detail::conv_geom(x.shape(), w.shape(), stride, pad);
  parallel_for(x.n(), [&](Index n) {
    for (Index co = 0; co < g.Cout; ++co)
      for (Index oi = 0; oi < g.Ho; ++oi)
        for (Index oj = 0; oj < g.Wo; ++oj) {
          T acc = b ? (*b)[co] : T(0);
          for (Index ci = 0; ci < g.Cin; ++ci)
            for (Index ky = 0; ky < g.kh; ++ky) {
              const Index i = oi * stride - pad + ky;
              if (i < 0 || i >= g.H) continue;
              for (Index kx = 0; kx < g.kw; ++kx) {
                const Index j = oj * stride - pad + kx;
                if (j < 0 || j >= g.W) continue;
                acc += w.at(co, ci, ky, kx) * x.at(n, ci, i, j);
              }
            }
          out.at(n, co, oi, oj) = acc;
        }
  });
}

// dX += Σ w·dout over the windows that read x; dW += Σ dout·x; dB += Σ dout. Any may be null.
template <class T>
void conv2d_backward_naive(Tensor<T>* dX, Tensor<T>* dW, Tensor<T>* dB, const Tensor<T>& dOut,
                           const Tensor<T>& x, const Tensor<T>& w, Index stride, Index pad) {
  const detail::ConvGeom g = detail::conv_geom(x.shape(), w.shape(), stride, pad);
  for (Index n = 0; n < x.n(); ++n)
    for (Index co = 0; co < g.Cout; ++co)
      for (Index oi = 0; oi < g.Ho; ++oi)
        for (Index oj = 0; oj < g.Wo; ++oj) {
          const T go = dOut.at(n, co, oi, oj);
          if (dB) (*dB)[co] += go;
          for (Index ci = 0; ci < g.Cin; ++ci)
            for (Index ky = 0; ky < g.kh; ++ky) {
              const Index i = oi * stride - pad + ky;
              if (i < 0 || i >= g.H) continue;
              for (Index kx = 0; kx < g.kw; ++kx) {
                const Index j = oj * stride - pad + kx;
                if (j < 0 || j >= g.W) continue;
                if (dX) dX->at(n, ci, i, j) += w.at(co, ci, ky, kx) * go;
                if (dW) dW->at(co, ci, ky, kx) += x.at(n, ci, i, j) * go;
              }
            }
        }
}

// ---- fast: banded im2col + GEMM ---------------------------------------------------------------

namespace detail {
// The stacked path pays off where a band would be the whole image and still small.
// dB += Σ over images and pixels of dOut, in double: a channel's sum is one thread's, in 8 lanes
// (detail/lanes.hpp), the same numbers whatever the thread count. Output channels are split
// between threads.
template <class T>
void conv2d_backward_bias(Tensor<T>& dB, const Tensor<T>& dOut, const ConvGeom& g) {
  const Index HoWo = g.Ho * g.Wo, N = dOut.n();
  parallel_for(
      g.Cout,
      [&](Index co) {
        double lane[kSumLanes] = {};
        for (Index n = 0; n < N; ++n) {
          const T* p = dOut.data() + (n * g.Cout + co) * HoWo;
          add_lanes(lane, HoWo, [p](Index i) { return double(p[i]); });
        }
        dB[co] += T(sum_lanes(lane));
      },
      N * g.Cout * HoWo);
}

inline bool use_stacked(const ConvGeom& g, Index N) {
  return g.Ho * g.Wo <= 1024 && N > 1 && N * g.Ho * g.Wo * g.K() <= (Index(1) << 24);
}

// Stacked forward: colT (N·P, K) from every image, outT (N·P, Cout) = colT · wᵀ, then scattered.
template <class T>
void conv2d_forward_stacked(Tensor<T>& out, const Tensor<T>& x, const Tensor<T>& w,
                            const Tensor<T>* b, const ConvGeom& g) {
  const Index N = x.n(), P = g.Ho * g.Wo, NP = N * P, K = g.K();
  std::vector<T, TrackedAllocator<T>> col(static_cast<std::size_t>(NP * K)),
      res(static_cast<std::size_t>(NP * g.Cout));
  parallel_for(
      N,
      [&](Index n) {
        im2col(col.data() + n * P, x.data() + n * g.Cin * g.H * g.W, g, 0, g.Ho, NP);
      },
      NP * K);
  gemm(NP, g.Cout, K, col.data(), NP, false, w.data(), K, false, res.data(), NP, false);
  parallel_for(
      N,
      [&](Index n) {
        for (Index co = 0; co < g.Cout; ++co) {
          const T bias = b ? (*b)[co] : T(0);
          const T* src = res.data() + co * NP + n * P;
          T* dst = out.data() + (n * g.Cout + co) * P;
          for (Index p = 0; p < P; ++p) dst[p] = src[p] + bias;
        }
      },
      NP * g.Cout);
}

// Stacked backward: G (N·P, Cout) gathered from dOut; dWᵀ += colᵀ·G; dcolT = G·w, then col2im.
template <class T>
void conv2d_backward_stacked(Tensor<T>* dX, Tensor<T>* dW, const Tensor<T>& dOut,
                             const Tensor<T>& x, const Tensor<T>& w, const ConvGeom& g) {
  const Index N = x.n(), P = g.Ho * g.Wo, NP = N * P, K = g.K();
  std::vector<T, TrackedAllocator<T>> G(static_cast<std::size_t>(NP * g.Cout)),
      col(static_cast<std::size_t>(NP * K));
  parallel_for(
      N,
      [&](Index n) {
        for (Index co = 0; co < g.Cout; ++co)
          std::copy_n(dOut.data() + (n * g.Cout + co) * P, P, G.data() + co * NP + n * P);
      },
      NP * g.Cout);
  if (dW) {
    parallel_for(
        N,
        [&](Index n) {
          im2col(col.data() + n * P, x.data() + n * g.Cin * g.H * g.W, g, 0, g.Ho, NP);
        },
        NP * K);
    gemm(K, g.Cout, NP, col.data(), NP, true, G.data(), NP, false, dW->data(), K, true);
  }
  if (dX) {
    gemm(NP, K, g.Cout, G.data(), NP, false, w.data(), K, true, col.data(), NP, false);
    parallel_for(
        N,
        [&](Index n) {
          col2im_add(dX->data() + n * g.Cin * g.H * g.W, col.data() + n * P, g, 0, g.Ho, NP);
        },
        NP * K);
  }
}
}  // namespace detail

template <class T>
void conv2d_forward_gemm(Tensor<T>& out, const Tensor<T>& x, const Tensor<T>& w, const Tensor<T>* b,
                         Index stride, Index pad) {
  using namespace detail;
  const ConvGeom g = conv_geom(x.shape(), w.shape(), stride, pad);
  if (use_stacked(g, x.n())) return conv2d_forward_stacked(out, x, w, b, g);
  const Index K = g.K(), HoWo = g.Ho * g.Wo, rows = band_rows(g);
  const Index bands = (g.Ho + rows - 1) / rows, tasks = x.n() * bands;
  const bool pointwise = is_pointwise(g);
  const int threads = max_threads();
  const bool outer = tasks >= threads;  // else: serial tasks, threaded GEMM
  std::vector<std::vector<T, detail::TrackedAllocator<T>>> cols(
      static_cast<std::size_t>(outer ? threads : 1));
  auto task = [&](Index t, int tid) {
    const Index n = t / bands, r0 = (t % bands) * rows, r1 = std::min(g.Ho, r0 + rows);
    const Index P = (r1 - r0) * g.Wo;
    const T* xn = x.data() + n * g.Cin * g.H * g.W;
    T* on = out.data() + n * g.Cout * HoWo + r0 * g.Wo;  // outᵀ (P, Cout), leading dim HoWo
    if (pointwise) {
      gemm(P, g.Cout, K, xn + r0 * g.Wo, HoWo, false, w.data(), K, false, on, HoWo, false);
    } else {
      auto& col = cols[static_cast<std::size_t>(tid)];
      col.resize(static_cast<std::size_t>(K * P));
      im2col(col.data(), xn, g, r0, r1);
      gemm(P, g.Cout, K, col.data(), P, false, w.data(), K, false, on, HoWo, false);
    }
    if (b)
      for (Index co = 0; co < g.Cout; ++co) {
        T* o = on + co * HoWo;
        const T bias = (*b)[co];
        for (Index p = 0; p < P; ++p) o[p] += bias;
      }
  };
  if (outer) {
#pragma omp parallel for schedule(static) if (threads > 1)
    for (Index t = 0; t < tasks; ++t) task(t, thread_id());
  } else {
    for (Index t = 0; t < tasks; ++t) task(t, 0);
  }
}

template <class T>
void conv2d_backward_gemm(Tensor<T>* dX, Tensor<T>* dW, Tensor<T>* dB, const Tensor<T>& dOut,
                          const Tensor<T>& x, const Tensor<T>& w, Index stride, Index pad) {
  using namespace detail;
  const ConvGeom g = conv_geom(x.shape(), w.shape(), stride, pad);
  const Index K = g.K(), HoWo = g.Ho * g.Wo, rows = band_rows(g), N = x.n();
  if (use_stacked(g, N)) {
    conv2d_backward_stacked(dX, dW, dOut, x, w, g);
    if (dB) conv2d_backward_bias(*dB, dOut, g);
    return;
  }
  const bool pointwise = is_pointwise(g);
  const int threads = max_threads();
  const bool outer = N >= threads;
  const int slots = outer ? threads : 1;
  // Per-thread dWᵀ (K, Cout), col and dcol buffers. The dWᵀ parts come from the tensor
  // allocator's cache too: fresh pages for several MB a layer cost more than zeroing reused ones.
  std::vector<std::vector<T, detail::TrackedAllocator<T>>> parts(
      static_cast<std::size_t>(dW ? slots : 0));
  for (auto& part : parts) part.assign(static_cast<std::size_t>(K * g.Cout), T(0));
  std::vector<std::vector<T, detail::TrackedAllocator<T>>> cols(static_cast<std::size_t>(slots)),
      dcols(static_cast<std::size_t>(slots));
  auto image = [&](Index n, int tid) {
    const T* xn = x.data() + n * g.Cin * g.H * g.W;
    T* dxn = dX ? dX->data() + n * g.Cin * g.H * g.W : nullptr;
    auto& col = cols[static_cast<std::size_t>(tid)];
    auto& dcol = dcols[static_cast<std::size_t>(tid)];
    for (Index r0 = 0; r0 < g.Ho; r0 += rows) {
      const Index r1 = std::min(g.Ho, r0 + rows), P = (r1 - r0) * g.Wo;
      // doutᵀ (P, Cout) and, pointwise, xᵀ and dxᵀ (P, K), all with leading dim HoWo.
      const T* Gt = dOut.data() + n * g.Cout * HoWo + r0 * g.Wo;
      T* dWt = dW ? parts[static_cast<std::size_t>(tid)].data() : nullptr;  // dWᵀ (K, Cout)
      if (pointwise) {
        if (dW) gemm(K, g.Cout, P, xn + r0 * g.Wo, HoWo, true, Gt, HoWo, false, dWt, K, true);
        if (dxn)
          gemm(P, K, g.Cout, Gt, HoWo, false, w.data(), K, true, dxn + r0 * g.Wo, HoWo, true);
        continue;
      }
      if (dW) {
        col.resize(static_cast<std::size_t>(K * P));
        im2col(col.data(), xn, g, r0, r1);
        gemm(K, g.Cout, P, col.data(), P, true, Gt, HoWo, false, dWt, K, true);
      }
      if (dxn) {
        dcol.resize(static_cast<std::size_t>(K * P));
        gemm(P, K, g.Cout, Gt, HoWo, false, w.data(), K, true, dcol.data(), P, false);
        col2im_add(dxn, dcol.data(), g, r0, r1);
      }
    }
  };
  if (outer) {
#pragma omp parallel for schedule(static) if (threads > 1)
    for (Index n = 0; n < N; ++n) image(n, thread_id());
  } else {
    for (Index n = 0; n < N; ++n) image(n, 0);
  }
  if (dW) {
    Eigen::Map<MatC<T>> dWmap(dW->data(), K, g.Cout);
    for (const auto& part : parts) dWmap += Eigen::Map<const MatC<T>>(part.data(), K, g.Cout);
  }
  if (dB) conv2d_backward_bias(*dB, dOut, g);
}

// ---- fast: Winograd where it applies, else GEMM -----------------------------------------------

template <class T>
void conv2d_forward_fast(Tensor<T>& out, const Tensor<T>& x, const Tensor<T>& w, const Tensor<T>* b,
                         Index stride, Index pad) {
  const detail::ConvGeom g = detail::conv_geom(x.shape(), w.shape(), stride, pad);
  if (detail::conv_single_applies(g))
    return detail::conv_single_forward(out.data(), x.data(), w.data(), b ? b->data() : nullptr,
                                       x.n(), g);
  if (!detail::winograd_applies(g)) return conv2d_forward_gemm(out, x, w, b, stride, pad);
  detail::winograd_forward(out.data(), x.data(), w.data(), b ? b->data() : nullptr, x.n(), g);
}

template <class T>
void conv2d_backward_fast(Tensor<T>* dX, Tensor<T>* dW, Tensor<T>* dB, const Tensor<T>& dOut,
                          const Tensor<T>& x, const Tensor<T>& w, Index stride, Index pad) {
  const detail::ConvGeom g = detail::conv_geom(x.shape(), w.shape(), stride, pad);
  if (detail::conv_single_applies(g)) {
    // dW first: with dX the input's own buffer (conv2d_act's backward), x is read before dX is.
    if (dW) detail::conv_single_backward_dw(dW->data(), x.data(), dOut.data(), x.n(), g);
    if (dX) detail::conv_single_backward_dx(dX->data(), dOut.data(), w.data(), x.n(), g);
    if (dB) detail::conv2d_backward_bias(*dB, dOut, g);
    return;
  }
  if (!detail::winograd_applies(g))
    return conv2d_backward_gemm(dX, dW, dB, dOut, x, w, stride, pad);
  detail::winograd_backward(dX ? dX->data() : nullptr, dW ? dW->data() : nullptr, dOut.data(),
                            x.data(), w.data(), x.n(), g);
  if (dB) detail::conv2d_backward_bias(*dB, dOut, g);
}

// While alive on the thread that made it, the conv weight tensors given are fixed: the fast path
// transforms each one once and reuses that in every forward and backward until then (a training
// step runs each layer several times). Their values must not change meanwhile.
template <class T>
using FixedConvWeights = detail::WinoWeightCache<T>;

// ---- op --------------------------------------------------------------------------------------

namespace detail {
template <class T>
void check_conv(const Tensor<T>& x, const Tensor<T>& w, const Tensor<T>* b, Index stride,
                Index pad) {
  check_rank4(x, "conv2d", "input");
  check(w.rank() == 4, "conv2d: weight must be (Cout, Cin, kh, kw), got ", w.shape().str());
  check(x.c() == w.dim(1), "conv2d: input ", x.shape().str(), " has ", x.c(),
        " channels but weight ", w.shape().str(), " expects ", w.dim(1));
  check(!b || b->shape() == Shape{w.dim(0)}, "conv2d: bias ", b ? b->shape().str() : "",
        " must be (", w.dim(0), ") for weight ", w.shape().str());
  check(stride >= 1 && pad >= 0, "conv2d: stride ", stride, " must be >= 1 and padding ", pad,
        " >= 0");
  check(x.h() + 2 * pad >= w.dim(2) && x.w() + 2 * pad >= w.dim(3), "conv2d: input ",
        x.shape().str(), " with padding ", pad, " is smaller than the kernel of weight ",
        w.shape().str());
}
}  // namespace detail

// x (N, Cin, H, W), w (Cout, Cin, kh, kw), b (Cout) or undefined -> (N, Cout, Ho, Wo)
template <class T>
Var<T> conv2d(const Var<T>& x, const Var<T>& w, const Var<T>& b, Conv2dArgs a,
              ConvImpl impl = ConvImpl::Fast) {
  const Tensor<T>* bias = b.defined() ? &b.value() : nullptr;
  detail::check_conv(x.value(), w.value(), bias, a.stride, a.pad);
  const detail::ConvGeom g = detail::conv_geom(x.shape(), w.shape(), a.stride, a.pad);
  Tensor<T> out =
      Tensor<T>::uninitialized(Shape{x.value().n(), g.Cout, g.Ho, g.Wo});  // written in full
  if (impl == ConvImpl::Fast)
    conv2d_forward_fast(out, x.value(), w.value(), bias, a.stride, a.pad);
  else if (impl == ConvImpl::Gemm)
    conv2d_forward_gemm(out, x.value(), w.value(), bias, a.stride, a.pad);
  else
    conv2d_forward_naive(out, x.value(), w.value(), bias, a.stride, a.pad);
  std::vector<Var<T>> inputs{x, w};
  if (bias) inputs.push_back(b);
  return detail::record<T>("conv2d", std::move(out), std::move(inputs), [a, impl](Node<T>& self) {
    Tensor<T>* dB = self.inputs.size() > 2 ? detail::input_grad(self, 2) : nullptr;
    const auto run = impl == ConvImpl::Fast   ? conv2d_backward_fast<T>
                     : impl == ConvImpl::Gemm ? conv2d_backward_gemm<T>
                                              : conv2d_backward_naive<T>;
    run(detail::input_grad(self, 0), detail::input_grad(self, 1), dB, self.grad,
        detail::input_value(self, 0), detail::input_value(self, 1), a.stride, a.pad);
  });
}

template <class T>
Var<T> conv2d(const Var<T>& x, const Var<T>& w, Conv2dArgs a, ConvImpl impl = ConvImpl::Fast) {
  return conv2d(x, w, Var<T>(), a, impl);
}

// ---- explicit instantiations -----------------------------------------------------------------
// The kernels in float and double. The project's own targets (TSFM_COMPILED) take them from
// src/kernels_*.cpp, compiled once, instead of instantiating them in every translation unit.
#define TSFM_CONV_KERNELS(EXTERN, T)                                                           \
  EXTERN template void conv2d_forward_naive<T>(Tensor<T>&, const Tensor<T>&, const Tensor<T>&, \
                                               const Tensor<T>*, Index, Index);                \
  EXTERN template void conv2d_backward_naive<T>(Tensor<T>*, Tensor<T>*, Tensor<T>*,            \
                                                const Tensor<T>&, const Tensor<T>&,            \
                                                const Tensor<T>&, Index, Index);               \
  EXTERN template void conv2d_forward_gemm<T>(Tensor<T>&, const Tensor<T>&, const Tensor<T>&,  \
                                              const Tensor<T>*, Index, Index);                 \
  EXTERN template void conv2d_backward_gemm<T>(Tensor<T>*, Tensor<T>*, Tensor<T>*,             \
                                               const Tensor<T>&, const Tensor<T>&,             \
                                               const Tensor<T>&, Index, Index);                \
  EXTERN template void conv2d_forward_fast<T>(Tensor<T>&, const Tensor<T>&, const Tensor<T>&,  \
                                              const Tensor<T>*, Index, Index);                 \
  EXTERN template void conv2d_backward_fast<T>(Tensor<T>*, Tensor<T>*, Tensor<T>*,             \
                                               const Tensor<T>&, const Tensor<T>&,             \
                                               const Tensor<T>&, Index, Index);
#if defined(TSFM_COMPILED) && !defined(TSFM_INSTANTIATE_CONV)
TSFM_CONV_KERNELS(extern, float)
TSFM_CONV_KERNELS(extern, double)
#endif

}  // namespace tsfm
