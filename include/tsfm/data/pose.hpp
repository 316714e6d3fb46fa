// Ground-truth pose algebra in double: Euler angles with R = Rx(rx)·Ry(ry)·Rz(rz) (the pose
// network's convention), 6-vectors [tx, ty, tz, rx, ry, rz] <-> rigid 4 x 4 matrices, and the
// relative pose between two camera-to-world poses, target -> reference.
//
// Euler decomposition. Writing a = rx, b = ry, c = rz,
//   Rx·Ry·Rz = [ cb·cc            -cb·sc             sb     ]
//              [ ca·sc + sa·sb·cc  ca·cc - sa·sb·sc  -sa·cb ]
//              [ sa·sc - ca·sb·cc  sa·cc + ca·sb·sc   ca·cb ]
// so ry = atan2(R02, |cos ry|) with |cos ry| = hypot(R00, R01), rx = atan2(-R12, R22),
// rz = atan2(-R01, R00), ry in [-pi/2, pi/2]. At gimbal lock (|cos ry| < 1e-6) only rx ± rz is
// determined: rz is set to 0 and rx = atan2(R21, R11).
#pragma once
#include <Eigen/Core>
#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>

namespace tsfm::data {

using Vec6 = Eigen::Matrix<double, 6, 1>;

inline Eigen::Matrix3d rotation_xyz(double rx, double ry, double rz) {
  return (Eigen::AngleAxisd(rx, Eigen::Vector3d::UnitX()) *
          Eigen::AngleAxisd(ry, Eigen::Vector3d::UnitY()) *
          Eigen::AngleAxisd(rz, Eigen::Vector3d::UnitZ()))
      .toRotationMatrix();
}

// (rx, ry, rz) with R = Rx(rx)·Ry(ry)·Rz(rz).
inline Eigen::Vector3d euler_xyz(const Eigen::Matrix3d& R) {
  const double cb = std::hypot(R(0, 0), R(0, 1));  // |cos ry|
  const double ry = std::atan2(R(0, 2), cb);
  if (cb < 1e-6) return {std::atan2(R(2, 1), R(1, 1)), ry, 0.0};
  return {std::atan2(-R(1, 2), R(2, 2)), ry, std::atan2(-R(0, 1), R(0, 0))};
}

// [tx, ty, tz, rx, ry, rz] of a rigid transform [R | t].
template <class Derived>
Vec6 pose_vec(const Eigen::MatrixBase<Derived>& T) {
  Vec6 v;
  v.head<3>() = T.template topRightCorner<3, 1>();
  v.tail<3>() = euler_xyz(T.template topLeftCorner<3, 3>());
  return v;
}

inline Eigen::Matrix4d pose_mat(const Vec6& v) {
  Eigen::Matrix4d T = Eigen::Matrix4d::Identity();
  T.topLeftCorner<3, 3>() = rotation_xyz(v(3), v(4), v(5));
  T.topRightCorner<3, 1>() = v.head<3>();
  return T;
}

// A 3 x 4 [R | t] completed with the row 0 0 0 1.
template <class Derived>
Eigen::Matrix4d homogeneous(const Eigen::MatrixBase<Derived>& P) {
  Eigen::Matrix4d T = Eigen::Matrix4d::Identity();
  T.topRows<3>() = P.template topRows<3>();
  return T;
}

inline Eigen::Matrix4d rigid_inverse(const Eigen::Matrix4d& T) {
  Eigen::Matrix4d I = Eigen::Matrix4d::Identity();
  I.topLeftCorner<3, 3>() = T.topLeftCorner<3, 3>().transpose();
  I.topRightCorner<3, 1>() = -I.topLeftCorner<3, 3>() * T.topRightCorner<3, 1>();
  return I;
}

// The motion from the target camera to the reference camera: maps a point in target camera
// coordinates to reference camera coordinates, X_ref = inv(P_ref)·P_tgt·X_tgt, for
// camera-to-world poses P (4 x 4 or 3 x 4).
template <class A, class B>
Eigen::Matrix4d relative_pose(const Eigen::MatrixBase<A>& c2w_tgt,
                              const Eigen::MatrixBase<B>& c2w_ref) {
  return rigid_inverse(homogeneous(c2w_ref)) * homogeneous(c2w_tgt);
}

// The same as a 6-vector for the pose network's convention.
template <class A, class B>
Vec6 relative_pose_vec(const Eigen::MatrixBase<A>& c2w_tgt, const Eigen::MatrixBase<B>& c2w_ref) {
  return pose_vec(relative_pose(c2w_tgt, c2w_ref));
}

// The horizontal-flip mirror M = diag(-1, 1, 1, 1) applied to a rigid transform: M·T·M.
inline Eigen::Matrix4d mirror_x(const Eigen::Matrix4d& T) {
  const Eigen::Vector4d m(-1, 1, 1, 1);
  return m.asDiagonal() * T * m.asDiagonal();
}

}  // namespace tsfm::data
