// The paper's mode: the VVS law (eq. 5), v = -lambda(||e||) A^+ e + A^+ sdot*, with the robust weights of
// Comport et al. (2006), integrated with eq. 6 (trapezoid for position and joints, the exponential map
// for the orientation). Agrees with the Python formulation in the tests to 1e-9.
#include <Eigen/Geometry>
#include <Eigen/QR>
#include <algorithm>
#include <cmath>

#include "small_matrices.hpp"
#include "vvstrack/core.hpp"

namespace vvstrack {

double AdaptiveGain::operator()(double error_norm) const {
  const double span = lambda_max - lambda_min;
  if (span == 0.0) return lambda_max;
  return span * std::exp(-(slope / span) * error_norm) + lambda_min;
}

namespace {

Mat3 exp3(const Vec3& w) {
  const double theta = w.norm();
  if (theta < 1e-12) return Mat3::Identity();
  return Eigen::AngleAxisd(theta, w / theta).toRotationMatrix();
}

}  // namespace

void Solver::minimum_norm_solve(const RowMatrix& A, const Eigen::VectorXd& b, Eigen::VectorXd& x) {
  // Cholesky of the column-scaled normal equations when A is well conditioned (the usual frame: about
  // cond(A)^2 1e-16 relative, well inside the 1e-9 the tests ask), else a rank-revealing complete
  // orthogonal decomposition: the minimum-norm solution an SVD gives (singular values below 1e-10 of
  // the largest cut)
  scale_ = A.colwise().norm().transpose();
  bool scaled = scale_.minCoeff() > 0.0 && scale_.allFinite();
  if (scaled) {
    scale_ = scale_.cwiseInverse();
    gram(A, normal_);
    normal_ = scale_.asDiagonal() * normal_ * scale_.asDiagonal();
    normal_llt_.compute(normal_);
    const auto d = normal_llt_.matrixLLT().diagonal();
    scaled = normal_llt_.info() == Eigen::Success && d.minCoeff() > 1e-3 * d.maxCoeff();
  }
  if (scaled) {
    x.noalias() = A.transpose() * b;
    x = scale_.cwiseProduct(x);
    normal_llt_.solveInPlace(x);
    x = scale_.cwiseProduct(x);
    return;
  }
  cod_.setThreshold(1e-10);
  cod_.compute(A);
  x = cod_.solve(b);
}

const VvsStep& Solver::vvs_step(const Eigen::VectorXd& q, const RowMatrix& measured, const Mask& visible,
                                const Mask& active, const RowMatrix& feedforward,
                                const Eigen::VectorXd& previous_velocity, const Vec3& previous_base_velocity,
                                const VvsOptions& options) {
  select(measured, visible, active);
  const int m = static_cast<int>(rows_.size()), k = static_cast<int>(active_.size()), nv = model_.nv();
  VvsStep& out = step_result_;
  vvstrack::reproject(model_, camera_, q, current_);
  terms(current_, terms_, Loss::None, 1.0, 1.0);
  out.norms.resize(m);
  for (int i = 0; i < m; ++i) out.norms[i] = terms_.e.segment<2>(2 * i).norm();
  out.scale = robust_scale(out.norms, options.noise_px);
  out.weights.setOnes(m);
  out.weighted = m && out.norms.maxCoeff() > options.outlier_threshold * out.scale;
  if (out.weighted)
    for (int i = 0; i < m; ++i) out.weights[i] = loss_weight(options.loss, options.loss_parameter, out.norms[i] / out.scale);
  const bool weighted = m && out.weights.minCoeff() < 1.0;

  // eq. 5 on the active columns, a minimum-norm least-squares solve
  const double gain = options.gain(terms_.e.norm());
  RowMatrix& A = vvs_A_;
  Eigen::VectorXd& target = vvs_target_;
  A.resize(2 * m, k);
  target.resize(2 * m);
  const bool feeds = feedforward.rows() == measured.rows();
  for (int i = 0; i < m; ++i) {
    const double root = weighted ? std::sqrt(out.weights[i]) : 1.0;
    for (int c = 0; c < 2; ++c) {
      double value = -gain * terms_.e[2 * i + c];
      if (feeds) {
        const double rate = feedforward(rows_[i], c);
        value += std::isfinite(rate) ? rate : 0.0;
      }
      target[2 * i + c] = root * value;
      for (int a = 0; a < k; ++a) A(2 * i + c, a) = root * current_.A(2 * rows_[i] + c, active_[a]);
    }
  }
  Eigen::VectorXd& velocity = vvs_velocity_;
  velocity.setZero(nv);
  if (k > 0 && m > 0) minimum_norm_solve(A, target, vvs_solution_);
  for (int a = 0; a < k && m > 0; ++a) velocity[active_[a]] = vvs_solution_[a];

  // eq. 6, shortened until every marker stays in front of the camera
  const Eigen::Quaterniond quaternion(q[6], q[3], q[4], q[5]);
  const Mat3 R = quaternion.toRotationMatrix();
  out.moved = false;
  std::swap(out.reprojection, current_);  // kept if no step is taken (current_ is scratch)
  out.velocity = previous_velocity;
  out.base_velocity = previous_base_velocity;
  double shorten = 1.0;
  Eigen::VectorXd& v = vvs_v_;
  for (int attempt = 0; attempt < 12; ++attempt, shorten *= 0.5) {
    v = shorten * velocity;
    const Vec3 base_velocity = R * v.head<3>();
    q_next_ = q;
    q_next_.head<3>() = q.head<3>() + (base_velocity + previous_base_velocity) * (options.period / 2.0);
    Eigen::Quaterniond rotated(Mat3(R * exp3(v.segment<3>(3) * options.period)));
    rotated.normalize();
    q_next_[3] = rotated.x();
    q_next_[4] = rotated.y();
    q_next_[5] = rotated.z();
    q_next_[6] = rotated.w();
    if (nv > 6) {
      dv_.setZero(nv);
      dv_.tail(nv - 6) = (v.tail(nv - 6) + previous_velocity.tail(nv - 6)) * (options.period / 2.0);
      model_.integrate(q, dv_, vvs_joints_);
      q_next_.tail(model_.nq() - 7) = vvs_joints_.tail(model_.nq() - 7);
    }
    model_.clip(q_next_);
    vvstrack::reproject(model_, camera_, q_next_, candidate_);
    if (candidate_.depths.minCoeff() > options.min_depth) {
      std::swap(out.reprojection, candidate_);
      out.velocity = v;
      out.base_velocity = base_velocity;
      out.moved = true;
      break;
    }
  }
  terms(out.reprojection, terms_, Loss::None, 1.0, 1.0);
  out.norms_after.resize(m);
  for (int i = 0; i < m; ++i) out.norms_after[i] = terms_.e.segment<2>(2 * i).norm();
  out.cost_after = terms_.e.squaredNorm();
  return out;
}

const VvsStep& Solver::vvs_frame(const Eigen::VectorXd& q, const RowMatrix& measured, const Mask& estimated,
                                 const RowMatrix& feedforward, const Eigen::VectorXd& previous_velocity,
                                 const Vec3& previous_base_velocity, const VvsOptions& options,
                                 const Eigen::VectorXd& ring_diameters) {
  VvsStep& out = step_result_;
  model_.observed(measured, estimated, out.visible, out.active);  // vvs_step reads them before writing out
  vvs_step(q, measured, out.visible, out.active, feedforward, previous_velocity, previous_base_velocity, options);
  summarize(out.reprojection, measured, out.visible, out.active, estimated, options.noise_px, ring_diameters,
            camera_.fx, out.summary, &model_, &camera_);
  return out;
}

}  // namespace vvstrack
