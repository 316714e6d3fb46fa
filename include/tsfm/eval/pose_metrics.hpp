// Ego-motion errors (reference-notes §6), in double, as SC-SfMLearner's test_pose.py computes
// them.
//
// Snippets of L frames (L = 5). The pose network gives T_i, the motion frame i -> frame i + 1
// (it maps camera-i points into camera i + 1). Chained, G_0 = I, G_{i+1} = G_i·T_i⁻¹: G_i maps
// camera-i points into camera-0 coordinates, like the GT P_0⁻¹·P_i of camera-to-world poses P.
// With t_i, g_i the translations of G_i and of the GT, and R̂_i, R_i their rotations:
//   s   = Σ_i g_i·t_i / Σ_i t_i·t_i            (least squares; 0 when every t_i is 0)
//   ATE = ‖(g_0 - s·t_0, ..., g_{L-1} - s·t_{L-1})‖ / L
//   RE  = (1/L) Σ_i angle(R_i·R̂_i⁻¹)
//   angle(R) = atan2(‖(R21 - R12, R02 - R20, R10 - R01)‖, tr R - 1)
// ATE takes one Euclidean norm over all 3L numbers (numpy's norm of the reshaped residual, as in
// compute_pose_error), not a sum of per-frame norms. Frame 0, the identity in both, counts in
// L. RE is in radians.
//
// Trajectory: the camera centres of a whole chained trajectory, aligned to the GT centres by the
// least-squares similarity (Umeyama 1991); the error is the RMSE of the aligned centres, metres.
#pragma once
#include <Eigen/Core>
#include <Eigen/LU>
#include <Eigen/SVD>
#include <cmath>
#include <vector>

#include "../core/error.hpp"
#include "../core/tensor.hpp"

namespace tsfm::eval {

struct PoseMetrics {
  double ate = 0, re = 0;  // snippet means
  Index snippets = 0;
  double trajectory_ate = 0;  // full-trajectory ATE after Umeyama sim(3) alignment, RMSE in metres
};

// The rotation angle of R in [0, π], radians.
inline double rotation_angle(const Eigen::Matrix3d& R) {
  const Eigen::Vector3d w(R(2, 1) - R(1, 2), R(0, 2) - R(2, 0), R(1, 0) - R(0, 1));  // 2 sin θ·axis
  return std::atan2(w.norm(), R.trace() - 1);  // (2 sin θ, 2 cos θ)
}

// Relative motions T_i (frame i -> i + 1) to poses in frame 0: G_0 = I, G_{i+1} = G_i·T_i⁻¹.
inline std::vector<Eigen::Matrix4d> chain_poses(const std::vector<Eigen::Matrix4d>& motions) {
  std::vector<Eigen::Matrix4d> G{Eigen::Matrix4d::Identity()};
  for (const Eigen::Matrix4d& T : motions) {
    check(T.allFinite(), "chain_poses: motion ", G.size() - 1, " has a non-finite entry");
    G.push_back(G.back() * T.inverse());
  }
  return G;
}

// One snippet: gt and pred are the poses of its frames in its first frame's coordinates
// (gt: P_0⁻¹·P_i; pred: chain_poses). Returns ate and re with snippets = 1.
inline PoseMetrics snippet_errors(const std::vector<Eigen::Matrix4d>& gt,
                                  const std::vector<Eigen::Matrix4d>& pred) {
  check(!gt.empty() && gt.size() == pred.size(), "snippet_errors: ", gt.size(), " GT poses and ",
        pred.size(), " predicted ones; expected the same positive number");
  double gp = 0, pp = 0;
  for (std::size_t i = 0; i < gt.size(); ++i) {
    gp += gt[i].topRightCorner<3, 1>().dot(pred[i].topRightCorner<3, 1>());
    pp += pred[i].topRightCorner<3, 1>().squaredNorm();
  }
  const double s = pp > 0 ? gp / pp : 0.0;
  double sq = 0, re = 0;
  for (std::size_t i = 0; i < gt.size(); ++i) {
    sq += (gt[i].topRightCorner<3, 1>() - s * pred[i].topRightCorner<3, 1>()).squaredNorm();
    re += rotation_angle(gt[i].topLeftCorner<3, 3>() * pred[i].topLeftCorner<3, 3>().inverse());
  }
  const double L = static_cast<double>(gt.size());
  return {std::sqrt(sq) / L, re / L, 1, 0.0};
}

// The mean over snippets of snippet metrics; each add() weighs by its snippet count, so adding
// group means gives the mean over all their snippets. trajectory_ate is one number per
// trajectory and is not accumulated here.
class PoseAccumulator {
 public:
  void add(const PoseMetrics& m) {
    const double w = static_cast<double>(m.snippets);
    ate_ += w * m.ate, re_ += w * m.re;
    snippets_ += m.snippets;
  }
  Index snippets() const { return snippets_; }
  PoseMetrics mean() const {
    if (snippets_ == 0) return {};
    const double k = static_cast<double>(snippets_);
    return {ate_ / k, re_ / k, snippets_, 0.0};
  }

 private:
  double ate_ = 0, re_ = 0;
  Index snippets_ = 0;
};

// y ≈ scale·R·x + t.
struct Similarity {
  Eigen::Matrix3d R = Eigen::Matrix3d::Identity();
  Eigen::Vector3d t = Eigen::Vector3d::Zero();
  double scale = 1;
  Eigen::Vector3d operator()(const Eigen::Vector3d& x) const { return scale * (R * x) + t; }
};

// The similarity minimising (1/n) Σ ‖y_i - (s·R·x_i + t)‖² over s ≥ 0, R ∈ SO(3), t (Umeyama
// 1991). With means μx, μy, σx² = (1/n) Σ ‖x_i - μx‖² and Σxy = (1/n) Σ (y_i - μy)(x_i - μx)ᵀ
// = U·D·Vᵀ (SVD): S = diag(1, 1, det U·det V < 0 ? -1 : 1), R = U·S·Vᵀ, s = tr(D·S) / σx²,
// t = μy - s·R·μx. When the x_i all coincide (σx² = 0), s = 0, R = I and t = μy.
// x, y: (3, n) point sets, column i of one matching column i of the other.
inline Similarity umeyama_alignment(const Eigen::Matrix3Xd& x, const Eigen::Matrix3Xd& y) {
  check(x.cols() > 0 && x.cols() == y.cols(), "umeyama_alignment: ", x.cols(),
        " source points and ", y.cols(), " targets; expected the same positive number");
  check(x.allFinite() && y.allFinite(), "umeyama_alignment: a point has a non-finite coordinate");
  const double n = static_cast<double>(x.cols());
  const Eigen::Vector3d mx = x.rowwise().mean(), my = y.rowwise().mean();
  const Eigen::Matrix3Xd xc = x.colwise() - mx, yc = y.colwise() - my;
  const double var_x = xc.squaredNorm() / n;
  Similarity sim;
  if (var_x == 0) {
    sim.scale = 0;
    sim.t = my;
    return sim;
  }
  const Eigen::Matrix3d cov = yc * xc.transpose() / n;
  const Eigen::JacobiSVD<Eigen::Matrix3d> svd(cov, Eigen::ComputeFullU | Eigen::ComputeFullV);
  Eigen::Vector3d S = Eigen::Vector3d::Ones();
  if (svd.matrixU().determinant() * svd.matrixV().determinant() < 0) S(2) = -1;
  sim.R = svd.matrixU() * S.asDiagonal() * svd.matrixV().transpose();
  sim.scale = svd.singularValues().dot(S) / var_x;
  sim.t = my - sim.scale * (sim.R * mx);
  return sim;
}

// RMSE (metres) of the predicted camera centres after the similarity that best maps them onto
// the GT ones. gt, pred: (3, n).
inline double trajectory_ate(const Eigen::Matrix3Xd& gt, const Eigen::Matrix3Xd& pred) {
  const Similarity sim = umeyama_alignment(pred, gt);
  double sq = 0;
  for (Index i = 0; i < gt.cols(); ++i) sq += (gt.col(i) - sim(pred.col(i))).squaredNorm();
  return std::sqrt(sq / static_cast<double>(gt.cols()));
}

// The camera centres (translations) of poses, as a (3, n) matrix.
inline Eigen::Matrix3Xd centres(const std::vector<Eigen::Matrix4d>& poses) {
  Eigen::Matrix3Xd c(3, static_cast<Index>(poses.size()));
  for (std::size_t i = 0; i < poses.size(); ++i)
    c.col(static_cast<Index>(i)) = poses[i].topRightCorner<3, 1>();
  return c;
}

}  // namespace tsfm::eval
