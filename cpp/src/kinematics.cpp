// The joint tree: configuration layout, integration on the manifold, limits, and the reprojection of
// every marker with its articulation matrix.
#include <Eigen/Geometry>
#include <cmath>
#include <limits>
#include <stdexcept>

#include "vvstrack/core.hpp"

namespace vvstrack {

namespace {

Mat3 skew(const Vec3& w) {
  Mat3 S;
  S << 0.0, -w.z(), w.y(), w.z(), 0.0, -w.x(), -w.y(), w.x(), 0.0;
  return S;
}

/// Rotation by the angle whose cosine and sine are (c, s) about a unit axis (Rodrigues).
Mat3 axis_rotation(const Vec3& a, double c, double s) {
  return c * Mat3::Identity() + s * skew(a) + (1.0 - c) * a * a.transpose();
}

/// SE(3) exponential of a twist (v, w) in the body frame: rotation exp(w), translation V(w) v.
void exp6(const Vec3& v, const Vec3& w, Mat3& R, Vec3& t) {
  const double theta2 = w.squaredNorm();
  const double theta = std::sqrt(theta2);
  const Mat3 W = skew(w);
  double a, b, c;  // sin(t)/t, (1 - cos t)/t^2, (t - sin t)/t^3
  if (theta < 1e-4) {
    a = 1.0 - theta2 / 6.0;
    b = 0.5 - theta2 / 24.0;
    c = 1.0 / 6.0 - theta2 / 120.0;
  } else {
    a = std::sin(theta) / theta;
    b = (1.0 - std::cos(theta)) / theta2;
    c = (theta - std::sin(theta)) / (theta2 * theta);
  }
  R = Mat3::Identity() + a * W + b * W * W;
  t = (Mat3::Identity() + b * W + c * W * W) * v;
}

/// The twist (v, w) whose exp6 is (R, t): w = log3(R) (Eigen's angle-axis, robust up to pi), v = V(w)^-1 t.
void log6(const Mat3& R, const Vec3& t, Vec3& v, Vec3& w) {
  const Eigen::AngleAxisd angle_axis(R);
  const double theta = angle_axis.angle();
  w = theta * angle_axis.axis();
  const Mat3 W = skew(w);
  double c;  // V^-1 = I - W / 2 + c W^2, c = (1 - theta sin(theta) / (2 (1 - cos theta))) / theta^2
  if (theta < 1e-4)
    c = 1.0 / 12.0 + theta * theta / 720.0;
  else
    c = (1.0 - theta * std::sin(theta) / (2.0 * (1.0 - std::cos(theta)))) / (theta * theta);
  v = (Mat3::Identity() - 0.5 * W + c * W * W) * t;
}

}  // namespace

Model::Model(std::vector<Joint> joints, std::vector<Marker> markers)
    : joints_(std::move(joints)), markers_(std::move(markers)) {
  const int n = static_cast<int>(joints_.size());
  for (int j = 0; j < n; ++j) {
    const Joint& joint = joints_[j];
    if (joint.parent < -1 || joint.parent >= j)
      throw std::invalid_argument("joint " + joint.name + ": its parent must come before it");
    if (std::abs(joint.axis.norm() - 1.0) > 1e-9) throw std::invalid_argument("joint " + joint.name + ": axis not unit");
    if (joint.type != JointType::Continuous && !(joint.lower <= joint.upper))
      throw std::invalid_argument("joint " + joint.name + ": lower limit above upper");
    if (joint.mimic >= 0) {
      idx_q_.push_back(-1);  // filled below, once every followed joint has its place
      idx_v_.push_back(-1);
      continue;
    }
    idx_q_.push_back(nq_);
    idx_v_.push_back(nv_);
    nq_ += joint.type == JointType::Continuous ? 2 : 1;
    nv_ += 1;
  }
  for (int j = 0; j < n; ++j) {
    const Joint& joint = joints_[j];
    if (joint.mimic < 0) continue;
    if (joint.mimic >= n || joints_[joint.mimic].mimic >= 0)
      throw std::invalid_argument("joint " + joint.name + ": mimics a joint that is missing or itself a mimic");
    if (joint.type == JointType::Continuous || joints_[joint.mimic].type == JointType::Continuous)
      throw std::invalid_argument("joint " + joint.name + ": a continuous joint cannot mimic or be mimicked");
    idx_q_[j] = idx_q_[joint.mimic];
    idx_v_[j] = idx_v_[joint.mimic];
  }
  for (const Marker& marker : markers_) {
    if (marker.joint < -1 || marker.joint >= n) throw std::invalid_argument("marker " + marker.name + ": bad joint");
    if (!marker.covariance.allFinite()) throw std::invalid_argument("marker " + marker.name + ": covariance not finite");
    uncertain_ = uncertain_ || marker.covariance.cwiseAbs().maxCoeff() > 0.0;
    std::vector<int> chain;
    for (int j = marker.joint; j >= 0; j = joints_[j].parent) chain.insert(chain.begin(), j);
    chains_.push_back(std::move(chain));
  }
}

Eigen::VectorXd Model::neutral() const {
  Eigen::VectorXd q = Eigen::VectorXd::Zero(nq_);
  q[2] = 1.0;
  q[6] = 1.0;
  for (std::size_t j = 0; j < joints_.size(); ++j) {
    const Joint& joint = joints_[j];
    if (joint.mimic >= 0) continue;
    if (joint.type == JointType::Continuous)
      q[idx_q_[j]] = 1.0;
    else
      q[idx_q_[j]] = std::min(std::max(0.0, joint.lower), joint.upper);
  }
  return q;
}

void Model::integrate(const Eigen::VectorXd& q, const Eigen::VectorXd& v, Eigen::VectorXd& out) const {
  out.resize(nq_);
  // base: M exp6(v), the quaternion kept in q's hemisphere and normalised to first order (as Pinocchio)
  const Eigen::Quaterniond quat(q[6], q[3], q[4], q[5]);
  const Mat3 R0 = quat.toRotationMatrix();
  Mat3 dR;
  Vec3 dt;
  exp6(v.head<3>(), v.segment<3>(3), dR, dt);
  out.head<3>() = q.head<3>() + R0 * dt;
  Eigen::Quaterniond result(Mat3(R0 * dR));
  if (result.coeffs().dot(quat.coeffs()) < 0.0) result.coeffs() *= -1.0;
  result.coeffs() *= (3.0 - result.coeffs().squaredNorm()) / 2.0;
  out[3] = result.x();
  out[4] = result.y();
  out[5] = result.z();
  out[6] = result.w();
  for (std::size_t j = 0; j < joints_.size(); ++j) {
    if (joints_[j].mimic >= 0) continue;
    const int i = idx_q_[j];
    const double w = v[idx_v_[j]];
    if (joints_[j].type == JointType::Continuous) {
      const double c = q[i], s = q[i + 1], cw = std::cos(w), sw = std::sin(w);
      double nc = cw * c - sw * s, ns = sw * c + cw * s;
      const double scale = (3.0 - (nc * nc + ns * ns)) / 2.0;
      out[i] = nc * scale;
      out[i + 1] = ns * scale;
    } else {
      out[i] = q[i] + w;
    }
  }
}

void Model::difference(const Eigen::VectorXd& q0, const Eigen::VectorXd& q1, Eigen::VectorXd& out) const {
  out.resize(nv());
  const Mat3 R0 = Eigen::Quaterniond(q0[6], q0[3], q0[4], q0[5]).normalized().toRotationMatrix();
  const Mat3 R1 = Eigen::Quaterniond(q1[6], q1[3], q1[4], q1[5]).normalized().toRotationMatrix();
  Vec3 v, w;
  log6(R0.transpose() * R1, R0.transpose() * (q1.head<3>() - q0.head<3>()), v, w);
  out.head<3>() = v;
  out.segment<3>(3) = w;
  for (std::size_t j = 0; j < joints_.size(); ++j) {
    if (joints_[j].mimic >= 0) continue;
    const int i = idx_q_[j];
    if (joints_[j].type == JointType::Continuous)  // the angle from (c0, s0) to (c1, s1)
      out[idx_v_[j]] = std::atan2(q0[i] * q1[i + 1] - q0[i + 1] * q1[i], q0[i] * q1[i] + q0[i + 1] * q1[i + 1]);
    else
      out[idx_v_[j]] = q1[i] - q0[i];
  }
}

void Model::clip(Eigen::VectorXd& q) const {
  for (std::size_t j = 0; j < joints_.size(); ++j) {
    const Joint& joint = joints_[j];
    if (joint.type == JointType::Continuous || joint.mimic >= 0) continue;
    double& value = q[idx_q_[j]];
    value = std::min(std::max(value, joint.lower), joint.upper);
  }
}

void Model::support(const Mask& visible, Mask& out) const {
  out.setConstant(nv(), false);
  for (int i = 0; i < n_markers(); ++i) {
    if (!visible[i]) continue;
    out.head<6>().setConstant(true);
    for (int j : chains_[i]) out[idx_v_[j]] = true;
  }
}

void Model::observed(const RowMatrix& measured, const Mask& estimated, Mask& visible, Mask& active) const {
  visible.resize(n_markers());
  for (int i = 0; i < n_markers(); ++i) visible[i] = std::isfinite(measured(i, 0)) && std::isfinite(measured(i, 1));
  support(visible, active);
  active = active.array() && estimated.array();
}

void Model::blocked_by_limits(const Eigen::VectorXd& q, const Eigen::VectorXd& dv, Mask& blocked) const {
  blocked.setConstant(nv(), false);
  for (std::size_t j = 0; j < joints_.size(); ++j) {
    const Joint& joint = joints_[j];
    if (joint.type == JointType::Continuous || joint.mimic >= 0) continue;
    const double value = q[idx_q_[j]], d = dv[idx_v_[j]];
    const bool at_lower = value <= joint.lower + 1e-12 * (1.0 + std::abs(joint.lower));
    const bool at_upper = value >= joint.upper - 1e-12 * (1.0 + std::abs(joint.upper));
    blocked[idx_v_[j]] = (at_lower && d < 0.0) || (at_upper && d > 0.0);
  }
}

namespace {

/// Every joint's frame in F_c at q (rotation, origin, axis), and the base's.
struct Frames {
  std::vector<Mat3> rotations;
  std::vector<Vec3> origins, axes;
  Mat3 R0;
  Vec3 p0;
};

/// Joint j's frame from its parent's (computed before it: the joints are in topological order).
void update_joint(const Model& model, const Eigen::VectorXd& q, Frames& f, int j) {
  const Joint& joint = model.joints()[j];
  const Mat3& Rp = joint.parent < 0 ? f.R0 : f.rotations[joint.parent];
  const Vec3& pp = joint.parent < 0 ? f.p0 : f.origins[joint.parent];
  const int i = model.idx_q(j);
  const Mat3 Rj = Rp * joint.rotation;
  if (joint.type == JointType::Prismatic) {
    f.rotations[j] = Rj;
    f.origins[j] = pp + Rp * joint.translation + Rj * (joint.axis * model.value(j, q));
  } else {
    const double angle = joint.type == JointType::Continuous ? 0.0 : model.value(j, q);
    const double c = joint.type == JointType::Continuous ? q[i] : std::cos(angle);
    const double s = joint.type == JointType::Continuous ? q[i + 1] : std::sin(angle);
    f.rotations[j] = Rj * axis_rotation(joint.axis, c, s);
    f.origins[j] = pp + Rp * joint.translation;
  }
  f.axes[j] = Rj * joint.axis;
}

void update_base(const Eigen::VectorXd& q, Frames& f) {
  f.R0 = Eigen::Quaterniond(q[6], q[3], q[4], q[5]).toRotationMatrix();
  f.p0 = q.head<3>();
}

const Frames& joint_frames(const Model& model, const Eigen::VectorXd& q) {
  thread_local Frames f;
  const int n = static_cast<int>(model.joints().size());
  f.rotations.resize(n);
  f.origins.resize(n);
  f.axes.resize(n);
  update_base(q, f);
  for (int j = 0; j < n; ++j) update_joint(model, q, f, j);
  return f;
}

Vec3 marker_position(const Model& model, const Frames& f, int m) {
  const Marker& marker = model.markers()[m];
  return marker.joint < 0 ? Vec3(f.R0 * marker.position + f.p0)
                          : Vec3(f.rotations[marker.joint] * marker.position + f.origins[marker.joint]);
}

}  // namespace

void marker_positions(const Model& model, const Eigen::VectorXd& q, RowMatrix& out) {
  const Frames& f = joint_frames(model, q);
  out.resize(model.n_markers(), 3);
  for (int m = 0; m < model.n_markers(); ++m) out.row(m) = marker_position(model, f, m).transpose();
}

void marker_loci(const Model& model, const Eigen::VectorXd& q, const Eigen::VectorXi& columns, const RowMatrix& samples,
                 const Eigen::VectorXi& markers, const RowMatrix& directions, RowMatrix& positions, RowMatrix& turned) {
  const Eigen::Index S = samples.rows(), g = markers.size();
  if (samples.cols() != columns.size() || directions.rows() != g || directions.cols() != 3)
    throw std::invalid_argument("marker_loci: samples must have one column per column, directions one row per marker");
  for (Eigen::Index c = 0; c < columns.size(); ++c)
    if (columns[c] < 0 || columns[c] >= model.nq()) throw std::invalid_argument("marker_loci: column out of range");
  for (Eigen::Index k = 0; k < g; ++k)
    if (markers[k] < 0 || markers[k] >= model.n_markers()) throw std::invalid_argument("marker_loci: bad marker");
  positions.resize(S * g, 3);
  turned.resize(S * g, 3);
  // the frames at q once; per sample only the joints that move the markers (their chains, root first)
  Frames f = joint_frames(model, q);
  std::vector<bool> moves(model.joints().size(), false);
  for (Eigen::Index k = 0; k < g; ++k)
    for (int j : model.chain(markers[k])) moves[j] = true;
  std::vector<int> needed;
  for (int j = 0; j < static_cast<int>(moves.size()); ++j)
    if (moves[j]) needed.push_back(j);
  const bool base = (columns.array() < 7).any();
  Eigen::VectorXd qs = q;
  for (Eigen::Index s = 0; s < S; ++s) {
    for (Eigen::Index c = 0; c < columns.size(); ++c) qs[columns[c]] = samples(s, c);
    if (base) update_base(qs, f);
    for (int j : needed) update_joint(model, qs, f, j);
    for (Eigen::Index k = 0; k < g; ++k) {
      const int m = markers[k];
      const int joint = model.markers()[m].joint;
      const Mat3& R = joint < 0 ? f.R0 : f.rotations[joint];
      positions.row(s * g + k) = marker_position(model, f, m).transpose();
      turned.row(s * g + k) = (R * directions.row(k).transpose()).transpose();
    }
  }
}

void reproject(const Model& model, const Camera& camera, const Eigen::VectorXd& q, Reprojection& out) {
  const int p = model.n_markers(), nv = model.nv();
  out.q = q;
  out.pixels.resize(p, 2);
  out.A.setZero(2 * p, nv);
  out.depths.resize(p);
  out.positions.resize(p, 3);
  const Frames& f = joint_frames(model, q);
  const Mat3& R0 = f.R0;
  const Vec3& p0 = f.p0;
  const auto& axes = f.axes;
  const auto& origins = f.origins;
  Eigen::Matrix<double, 2, 3> D;
  Eigen::Matrix<double, 3, 3> base_rotation;
  for (int m = 0; m < p; ++m) {
    const Vec3 P = marker_position(model, f, m);
    out.positions.row(m) = P.transpose();
    out.depths[m] = P.z();
    Vec2 uv;
    camera.project(P, uv, D);
    out.pixels.row(m) = uv.transpose();
    auto rows = out.A.middleRows<2>(2 * m);
    rows.leftCols<3>() = D * R0;  // linear twist in F_o
    base_rotation = -skew(P - p0) * R0;
    rows.middleCols<3>(3) = D * base_rotation;  // angular twist in F_o
    for (int j : model.chain(m)) {
      const Joint& joint = model.joints()[j];
      const Vec3 dP = joint.type == JointType::Prismatic ? axes[j] : Vec3(axes[j].cross(P - origins[j]));
      // a mimic joint moves with the joint it follows, ``scaling`` times as fast
      rows.col(model.idx_v(j)) += (joint.mimic < 0 ? 1.0 : joint.scaling) * (D * dP);
    }
  }
}

void model_error_terms(const Model& model, const Camera& camera, const Eigen::VectorXd& q, const Mask& visible,
                       RowMatrix& placement, RowMatrix& intrinsics) {
  const int p = model.n_markers(), n = camera.n_intrinsics();
  const int m = static_cast<int>(visible.count());
  placement.setZero(2 * m, 2);
  intrinsics.setZero(2 * m, camera.uncertain() ? n : 0);
  const Frames& f = joint_frames(model, q);
  Eigen::Matrix<double, 2, 3> D;
  IntrinsicsJacobian B(2, n);
  for (int i = 0, row = 0; i < p; ++i) {
    if (!visible[i]) continue;
    const Marker& marker = model.markers()[i];
    const Vec3 P = marker_position(model, f, i);
    Vec2 uv;
    camera.project(P, uv, D);
    if (model.uncertain()) {
      const Mat3& R = marker.joint < 0 ? f.R0 : f.rotations[marker.joint];
      const Eigen::Matrix<double, 2, 3> DR = D * R;
      placement.middleRows<2>(row) = DR * marker.covariance * DR.transpose();
    }
    if (camera.uncertain()) {
      camera.intrinsics_jacobian(P, B);
      intrinsics.middleRows<2>(row) = B;
    }
    row += 2;
  }
}

}  // namespace vvstrack
