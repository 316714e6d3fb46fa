// Camera poses. A pose vector is [tx, ty, tz, rx, ry, rz] (metres, radians); its matrix is
// P = [R | t] with R = Rx(rx)·Ry(ry)·Rz(rz), acting on column vectors: X' = R·X + t.
// Batched matrices are tensors (N, 3, 4) or (N, 4, 4), row-major.
//
// - pose_vec2mat: (N, 6) -> (N, 3, 4), differentiable.
// - conjugate_pose: P ↦ T·P·T⁻¹ (top 3 × 4) for a fixed rigid transform T (no gradient to T),
//   e.g. the thermal pose carried into the visible camera, P_V = T_{T→V}·P_T·T_{V→T}.
// - premultiply_rotation: P ↦ R·P for fixed rotations R (no gradient to R), e.g. a derotated
//   pair's residual motion composed with the rotation it was derotated by (geometry/derotate.hpp).
// - Plain Eigen helpers (no tape): euler_to_rotation, se3_compose, se3_inverse, se3_at.
// Poses are a few numbers per image: loops are serial, arithmetic in double.
#pragma once
#include <Eigen/Core>
#include <Eigen/LU>
#include <cmath>

#include "../core/tape.hpp"

namespace tsfm {

template <class T>
using Mat3 = Eigen::Matrix<T, 3, 3>;
template <class T>
using Mat4 = Eigen::Matrix<T, 4, 4>;

// ---- plain helpers -----------------------------------------------------------------------------

// R = Rx(rx)·Ry(ry)·Rz(rz).
template <class T>
Mat3<T> euler_to_rotation(T rx, T ry, T rz) {
  using std::cos, std::sin;
  Mat3<T> X, Y, Z;
  X << 1, 0, 0, 0, cos(rx), -sin(rx), 0, sin(rx), cos(rx);
  Y << cos(ry), 0, sin(ry), 0, 1, 0, -sin(ry), 0, cos(ry);
  Z << cos(rz), -sin(rz), 0, sin(rz), cos(rz), 0, 0, 0, 1;
  return X * Y * Z;
}

// a·b: the transform that applies b, then a.
template <class T>
Mat4<T> se3_compose(const Mat4<T>& a, const Mat4<T>& b) {
  return a * b;
}

namespace detail {
// |det M| relative to the product of its row norms (Hadamard's bound): 1 for a rotation,
// 0 for a singular matrix. Non-finite entries give NaN.
template <class Derived>
double invertibility(const Eigen::MatrixBase<Derived>& m) {
  const Eigen::Matrix<double, Derived::RowsAtCompileTime, Derived::ColsAtCompileTime> d =
      m.template cast<double>();
  double bound = 1;
  for (Index r = 0; r < d.rows(); ++r) bound *= d.row(r).norm();
  return bound > 0 ? std::abs(d.determinant()) / bound : 0.0;
}
constexpr double kSingular = 1e-10;
}  // namespace detail

// [M | t; 0 1]⁻¹ = [M⁻¹ | -M⁻¹·t; 0 1] (for a rotation M⁻¹ = Mᵀ). Throws if M is singular or
// an entry is not finite.
template <class T>
Mat4<T> se3_inverse(const Mat4<T>& a) {
  const Mat3<T> M = a.template topLeftCorner<3, 3>();
  check(a.allFinite(), "se3_inverse: the transform has a non-finite entry");
  check(detail::invertibility(M) > detail::kSingular,
        "se3_inverse: the rotation block is singular (det ", double(M.determinant()), ")");
  const Mat3<T> Mi = M.inverse();
  Mat4<T> r = Mat4<T>::Identity();
  r.template topLeftCorner<3, 3>() = Mi;
  r.template topRightCorner<3, 1>() = -Mi * a.template topRightCorner<3, 1>();
  return r;
}

// Entry n of a batch of (N, 3, 4) or (N, 4, 4) matrices as a 4 × 4 transform.
template <class T>
Mat4<T> se3_at(const Tensor<T>& m, Index n) {
  check(m.rank() == 3 && (m.dim(1) == 3 || m.dim(1) == 4) && m.dim(2) == 4,
        "se3_at: expected (N, 3, 4) or (N, 4, 4), got ", m.shape().str());
  check(n >= 0 && n < m.dim(0), "se3_at: index ", n, " outside ", m.shape().str());
  Mat4<T> r = Mat4<T>::Identity();
  const T* p = m.data() + n * m.dim(1) * 4;
  for (Index i = 0; i < m.dim(1); ++i)
    for (Index j = 0; j < 4; ++j) r(i, j) = p[i * 4 + j];
  return r;
}

// ---- pose_vec2mat ------------------------------------------------------------------------------

// pose (N, 6) -> mat (N, 3, 4)
template <class T>
void pose_vec2mat_forward(Tensor<T>& mat, const Tensor<T>& pose) {
  for (Index n = 0; n < pose.dim(0); ++n) {
    const T* v = pose.data() + n * 6;
    const Mat3<double> R = euler_to_rotation<double>(v[3], v[4], v[5]);
    T* m = mat.data() + n * 12;
    for (int i = 0; i < 3; ++i) {
      for (int j = 0; j < 3; ++j) m[i * 4 + j] = T(R(i, j));
      m[i * 4 + 3] = v[i];
    }
  }
}

// With G = dMat (3 × 4) and R = Rx·Ry·Rz:
//   dt += G(:, 3);  drx += <G(:, :3), Rx'·Ry·Rz>,  dry += <G(:, :3), Rx·Ry'·Rz>,
//   drz += <G(:, :3), Rx·Ry·Rz'>,  where Rx' = dRx/drx = [0 0 0; 0 -s -c; 0 c -s] (s, c of rx),
//   Ry' = [-s 0 c; 0 0 0; -c 0 -s], Rz' = [-s -c 0; c -s 0; 0 0 0].
template <class T>
void pose_vec2mat_backward(Tensor<T>& dPose, const Tensor<T>& dMat, const Tensor<T>& pose) {
  using std::cos, std::sin;
  for (Index n = 0; n < pose.dim(0); ++n) {
    const T* v = pose.data() + n * 6;
    const double cx = cos(double(v[3])), sx = sin(double(v[3])), cy = cos(double(v[4])),
                 sy = sin(double(v[4])), cz = cos(double(v[5])), sz = sin(double(v[5]));
    Mat3<double> X, Y, Z, dX, dY, dZ, G;
    X << 1, 0, 0, 0, cx, -sx, 0, sx, cx;
    Y << cy, 0, sy, 0, 1, 0, -sy, 0, cy;
    Z << cz, -sz, 0, sz, cz, 0, 0, 0, 1;
    dX << 0, 0, 0, 0, -sx, -cx, 0, cx, -sx;
    dY << -sy, 0, cy, 0, 0, 0, -cy, 0, -sy;
    dZ << -sz, -cz, 0, cz, -sz, 0, 0, 0, 0;
    const T* g = dMat.data() + n * 12;
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) G(i, j) = g[i * 4 + j];
    T* d = dPose.data() + n * 6;
    for (int i = 0; i < 3; ++i) d[i] += g[i * 4 + 3];
    d[3] += T(G.cwiseProduct(dX * Y * Z).sum());
    d[4] += T(G.cwiseProduct(X * dY * Z).sum());
    d[5] += T(G.cwiseProduct(X * Y * dZ).sum());
  }
}

// pose (N, 6) [tx, ty, tz, rx, ry, rz] -> (N, 3, 4) [R | t]
template <class T>
Var<T> pose_vec2mat(const Var<T>& pose) {
  check(pose.shape().rank() == 2 && pose.shape()[1] == 6, "pose_vec2mat: pose must be (N, 6), got ",
        pose.shape().str());
  Tensor<T> mat(Shape{pose.shape()[0], 3, 4});
  pose_vec2mat_forward(mat, pose.value());
  return detail::record<T>("pose_vec2mat", std::move(mat), {pose}, [](Node<T>& self) {
    pose_vec2mat_backward(*detail::input_grad(self, 0), self.grad, detail::input_value(self, 0));
  });
}

// ---- conjugate_pose ----------------------------------------------------------------------------

namespace detail {
// Throws unless every T_t2v[n] is finite, has bottom row [0 0 0 1] and an invertible rotation
// block.
template <class T>
void check_rigid_batch(const Tensor<T>& Tm, const char* op) {
  for (Index n = 0; n < Tm.dim(0); ++n) {
    const Mat4<double> m = se3_at(Tm, n).template cast<double>();
    check(m.allFinite(), op, ": T_t2v[", n, "] has a non-finite entry");
    const T* b = Tm.data() + n * 16 + 12;
    check(b[0] == 0 && b[1] == 0 && b[2] == 0 && b[3] == 1, op, ": T_t2v[", n,
          "] must have bottom row [0, 0, 0, 1], got [", b[0], ", ", b[1], ", ", b[2], ", ", b[3],
          "]");
    check(invertibility(m.topLeftCorner<3, 3>()) > kSingular, op, ": T_t2v[", n,
          "] has a singular rotation block (det ", m.topLeftCorner<3, 3>().determinant(), ")");
  }
}
}  // namespace detail

// P (N, 3, 4), T_t2v (N, 4, 4) -> out = M·P·Ti + [0 | t_T] with M, t_T the blocks of T_t2v and
// Ti = T_t2v⁻¹ (bottom row [0 0 0 1]), i.e. the top 3 × 4 of T_t2v·[P; 0 0 0 1]·Ti.
template <class T>
void conjugate_pose_forward(Tensor<T>& out, const Tensor<T>& P, const Tensor<T>& T_t2v) {
  for (Index n = 0; n < P.dim(0); ++n) {
    const Mat4<double> Tn = se3_at(T_t2v, n).template cast<double>();
    const Mat4<double> Pn = se3_at(P, n).template cast<double>();
    const Mat4<double> r = Tn * Pn * se3_inverse(Tn);
    T* o = out.data() + n * 12;
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 4; ++j) o[i * 4 + j] = T(r(i, j));
  }
}

// out = M·P·Ti + const  =>  dP += Mᵀ·dOut·Tiᵀ (dOut (3 × 4), Ti (4 × 4)).
template <class T>
void conjugate_pose_backward(Tensor<T>& dP, const Tensor<T>& dOut, const Tensor<T>& T_t2v) {
  for (Index n = 0; n < dP.dim(0); ++n) {
    const Mat4<double> Tn = se3_at(T_t2v, n).template cast<double>();
    Eigen::Matrix<double, 3, 4> G;
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 4; ++j) G(i, j) = dOut[n * 12 + i * 4 + j];
    const Eigen::Matrix<double, 3, 4> d =
        Tn.topLeftCorner<3, 3>().transpose() * G * se3_inverse(Tn).transpose();
    T* o = dP.data() + n * 12;
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 4; ++j) o[i * 4 + j] += T(d(i, j));
  }
}

// P (N, 3, 4), T_t2v (N, 4, 4) rigid, no gradient -> (N, 3, 4) top rows of T_t2v·P·T_t2v⁻¹
template <class T>
Var<T> conjugate_pose(const Var<T>& P, const Tensor<T>& T_t2v) {
  const Shape& s = P.shape();
  check(s.rank() == 3 && s[1] == 3 && s[2] == 4, "conjugate_pose: P must be (N, 3, 4), got ",
        s.str());
  check(T_t2v.rank() == 3 && T_t2v.dim(0) == s[0] && T_t2v.dim(1) == 4 && T_t2v.dim(2) == 4,
        "conjugate_pose: T_t2v must be (", s[0], ", 4, 4) for P ", s.str(), ", got ",
        T_t2v.shape().str());
  detail::check_rigid_batch(T_t2v, "conjugate_pose");
  Tensor<T> out(s);
  conjugate_pose_forward(out, P.value(), T_t2v);
  return detail::record<T>("conjugate_pose", std::move(out), {P}, [T_t2v](Node<T>& self) {
    conjugate_pose_backward(*detail::input_grad(self, 0), self.grad, T_t2v);
  });
}

// ---- premultiply_rotation ----------------------------------------------------------------------

// out[n] = R[n]·P[n]: (3 × 3)·(3 × 4), i.e. [R·Rp | R·tp], the motion P followed by the rotation R.
template <class T>
void premultiply_rotation_forward(Tensor<T>& out, const Tensor<T>& P, const Tensor<T>& R) {
  for (Index n = 0; n < P.dim(0); ++n)
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 4; ++j) {
        double acc = 0;
        for (int k = 0; k < 3; ++k)
          acc += double(R[n * 9 + i * 3 + k]) * double(P[n * 12 + k * 4 + j]);
        out[n * 12 + i * 4 + j] = T(acc);
      }
}

// out = R·P  =>  dP += Rᵀ·dOut.
template <class T>
void premultiply_rotation_backward(Tensor<T>& dP, const Tensor<T>& dOut, const Tensor<T>& R) {
  for (Index n = 0; n < dP.dim(0); ++n)
    for (int k = 0; k < 3; ++k)
      for (int j = 0; j < 4; ++j) {
        double acc = 0;
        for (int i = 0; i < 3; ++i)
          acc += double(R[n * 9 + i * 3 + k]) * double(dOut[n * 12 + i * 4 + j]);
        dP[n * 12 + k * 4 + j] += T(acc);
      }
}

// P (N, 3, 4), R (N, 3, 3) finite, no gradient -> (N, 3, 4) R·P
template <class T>
Var<T> premultiply_rotation(const Var<T>& P, const Tensor<T>& R) {
  const Shape& s = P.shape();
  check(s.rank() == 3 && s[1] == 3 && s[2] == 4, "premultiply_rotation: P must be (N, 3, 4), got ",
        s.str());
  check(R.rank() == 3 && R.dim(0) == s[0] && R.dim(1) == 3 && R.dim(2) == 3,
        "premultiply_rotation: R must be (", s[0], ", 3, 3) for P ", s.str(), ", got ",
        R.shape().str());
  check(R.vec().allFinite(), "premultiply_rotation: R has a non-finite entry");
  Tensor<T> out(s);
  premultiply_rotation_forward(out, P.value(), R);
  return detail::record<T>("premultiply_rotation", std::move(out), {P}, [R](Node<T>& self) {
    premultiply_rotation_backward(*detail::input_grad(self, 0), self.grad, R);
  });
}

}  // namespace tsfm
