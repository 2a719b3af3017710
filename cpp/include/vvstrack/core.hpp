// vvstrack's compiled core: the estimator frame of an articulated object seen through a camera.
//
// Conventions are those of the Python package (DESIGN.md section 3): the configuration q is in
// Pinocchio's layout, (x, y, z, qx, qy, qz, qw) of the base frame F_o in the camera frame F_c, then
// one value per joint ((cos, sin) for a continuous joint); the tangent v is the free-flyer twist
// (linear, angular) in F_o, then one velocity per joint. The camera frame is the kinematic "world".
//
// Everything here is plain Eigen: the Python side hands over the joint tree Pinocchio built from the
// URDF (tests check it against Pinocchio on every model); C++ users read a URDF with vvstrack/urdf.hpp.
#pragma once

#include <Eigen/Cholesky>
#include <Eigen/Core>
#include <Eigen/QR>
#include <array>
#include <string>
#include <vector>

namespace vvstrack {

using Vec2 = Eigen::Vector2d;
using Vec3 = Eigen::Vector3d;
using Mat3 = Eigen::Matrix3d;
using RowMatrix = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using Mask = Eigen::Matrix<bool, Eigen::Dynamic, 1>;

enum class JointType { Revolute, Continuous, Prismatic };

/// One single-degree-of-freedom joint of the tree (fixed joints are merged into placements).
struct Joint {
  std::string name;
  int parent = -1;                     ///< index of the parent joint, -1 for the floating base F_o
  Mat3 rotation = Mat3::Identity();    ///< placement of the joint frame in its parent's frame
  Vec3 translation = Vec3::Zero();
  JointType type = JointType::Revolute;
  Vec3 axis = Vec3::UnitZ();           ///< unit axis in the joint frame
  double lower = -1e300, upper = 1e300;  ///< limits [rad or m], ignored for continuous joints
  /// A URDF mimic joint: index of the joint it follows (-1: none), its value being
  /// ``scaling * value(mimic) + offset``; it has no configuration or tangent entry of its own, and its
  /// motion adds ``scaling`` times to the followed joint's column (its limits are not enforced).
  int mimic = -1;
  double scaling = 1.0, offset = 0.0;
};

/// A marker centre, rigidly attached to a joint's frame.
struct Marker {
  std::string name;
  int joint = -1;          ///< the joint whose frame carries it, -1 for F_o
  Vec3 position = Vec3::Zero();  ///< in that frame [m]
  /// How uncertain that position is (a ring glued by hand), in the same frame [m^2]: its error moves the
  /// marker's pixel by ``(d proj / d P) R Sigma R^T (d proj / d P)^T``, an error no averaging removes.
  Mat3 covariance = Mat3::Zero();
};

/// The joint tree and its markers, with Pinocchio's configuration layout.
class Model {
 public:
  /// Joints must be in topological order (a parent before its children); throws std::invalid_argument.
  Model(std::vector<Joint> joints, std::vector<Marker> markers);

  int nq() const { return nq_; }
  int nv() const { return nv_; }
  int n_markers() const { return static_cast<int>(markers_.size()); }
  /// Some marker's position has a covariance (the model is not taken as exact).
  bool uncertain() const { return uncertain_; }
  const std::vector<Joint>& joints() const { return joints_; }
  const std::vector<Marker>& markers() const { return markers_; }
  /// Where a joint's value is in q (a mimic joint: the followed joint's), and its tangent column.
  int idx_q(int joint) const { return idx_q_[joint]; }
  int idx_v(int joint) const { return idx_v_[joint]; }
  /// A joint's value at q [rad or m] (a continuous joint: use its (cos, sin) at idx_q instead).
  double value(int joint, const Eigen::VectorXd& q) const {
    const Joint& j = joints_[joint];
    return j.mimic < 0 ? q[idx_q_[joint]] : j.scaling * q[idx_q_[joint]] + j.offset;
  }
  /// Joints that move marker i, root first.
  const std::vector<int>& chain(int marker) const { return chains_[marker]; }
  /// The tangent columns (nv) that the ``visible`` markers (p) move: the base's, and their chains' joints.
  void support(const Mask& visible, Mask& out) const;
  /// The markers a frame measured (the finite rows of ``measured``, p x 2; NaN: not seen) and the
  /// ``estimated`` columns they move.
  void observed(const RowMatrix& measured, const Mask& estimated, Mask& visible, Mask& active) const;

  /// Base 1 m ahead on the optical axis, identity orientation, joints at 0 clipped to their limits.
  Eigen::VectorXd neutral() const;
  /// ``q (+) v`` on the configuration manifold, as Pinocchio's ``integrate`` computes it.
  void integrate(const Eigen::VectorXd& q, const Eigen::VectorXd& v, Eigen::VectorXd& out) const;
  /// The tangent v with ``integrate(q0, v) == q1``, as Pinocchio's ``difference`` computes it (the
  /// base's twist is log6(M0^-1 M1) in F_o at q0).
  void difference(const Eigen::VectorXd& q0, const Eigen::VectorXd& q1, Eigen::VectorXd& out) const;
  /// Clip every bounded joint to its limits, in place.
  void clip(Eigen::VectorXd& q) const;
  /// True for the bounded joints sitting at a limit that ``dv`` pushes beyond (indexed by tangent).
  void blocked_by_limits(const Eigen::VectorXd& q, const Eigen::VectorXd& dv, Mask& blocked) const;

 private:
  std::vector<Joint> joints_;
  std::vector<Marker> markers_;
  std::vector<int> idx_q_, idx_v_;
  std::vector<std::vector<int>> chains_;
  int nq_ = 7, nv_ = 6;
  bool uncertain_ = false;
};

enum class Distortion { PlumbBob, RationalPolynomial, Equidistant };

/// fx, fy, cx, cy and at most eight distortion coefficients.
constexpr int kMaxIntrinsics = 12;
/// d(u, v) / d intrinsics of one point, on the stack.
using IntrinsicsJacobian = Eigen::Matrix<double, 2, Eigen::Dynamic, 0, 2, kMaxIntrinsics>;

/// A calibrated pinhole camera with OpenCV's distortion models (coefficients in OpenCV's order).
struct Camera {
  double fx = 1, fy = 1, cx = 0, cy = 0, skew = 0;
  Distortion model = Distortion::PlumbBob;
  std::array<double, 8> k{};  ///< k1 k2 p1 p2 k3 k4 k5 k6, or k1 k2 k3 k4 (equidistant)

  /// One-sigma of the intrinsics in OpenCV's ``stdDeviationsIntrinsics`` order: fx, fy, cx, cy [px], then
  /// the model's coefficients (``n_intrinsics()`` entries; empty or zero: the camera is taken as exact).
  Eigen::VectorXd intrinsics_std;

  Camera() = default;
  Camera(double fx, double fy, double cx, double cy, double skew, Distortion model, const std::vector<double>& k,
         const std::vector<double>& intrinsics_std = {});
  bool distortion_free() const { return distortion_free_; }
  /// fx, fy, cx, cy and the model's coefficients: 9, 12 or 8.
  int n_intrinsics() const;
  /// Some intrinsic has a non-zero standard deviation.
  bool uncertain() const { return uncertain_; }
  /// d(u, v) / d(fx, fy, cx, cy, coefficients...) of a point in F_c (2 x n_intrinsics); false when z <= 0.
  bool intrinsics_jacobian(const Vec3& P, IntrinsicsJacobian& B) const;
  /// Pixel of a point in F_c and d(u, v) / d(X, Y, Z); false (and NaN) when z <= 0.
  bool project(const Vec3& P, Vec2& uv, Eigen::Matrix<double, 2, 3>& J) const;
  /// Undistorted normalised coordinates (X/Z, Y/Z) of a pixel: the distortion inverted by Newton's method.
  Vec2 normalised(const Vec2& pixel, int iterations = 20) const;
  /// Distorted normalised coordinates of (x, y) = (X/Z, Y/Z) and d(xd, yd) / d(x, y).
  void distort(double x, double y, double& xd, double& yd, Eigen::Matrix2d& D) const;

 private:
  bool distortion_free_ = true;
  bool uncertain_ = false;
};

/// The model's markers seen through the camera at one configuration (every marker, seen or not).
struct Reprojection {
  Eigen::VectorXd q;        ///< configuration (nq)
  RowMatrix pixels;         ///< (p, 2) [px]
  RowMatrix A;              ///< (2 p, nv) d pixels / d v, rows (u_i, v_i) [px per tangent unit]
  Eigen::VectorXd depths;   ///< (p) z in F_c [m]
  RowMatrix positions;      ///< (p, 3) marker centres in F_c [m]
};

/// Marker centres (p, 3) in F_c at q [m].
void marker_positions(const Model& model, const Eigen::VectorXd& q, RowMatrix& out);

/// Some markers' centres and directions at many configurations that differ from q in a few coordinates:
/// q with ``columns`` set to each row of ``samples`` (S, c); ``directions`` (g, 3) are in each marker's
/// joint frame. Fills ``positions`` and ``turned`` (S * g, 3) in F_c, sample-major. Used to draw a link's
/// loci over its unobserved joints without S calls from Python.
void marker_loci(const Model& model, const Eigen::VectorXd& q, const Eigen::VectorXi& columns, const RowMatrix& samples,
                 const Eigen::VectorXi& markers, const RowMatrix& directions, RowMatrix& positions, RowMatrix& turned);

/// Projection and the articulation matrix A = (d proj / d P) (d P / d v) of every marker.
void reproject(const Model& model, const Camera& camera, const Eigen::VectorXd& q, Reprojection& out);

/// What the model's own errors do to the ``visible`` markers' pixels at q, stacked like A's rows (2 m):
/// ``placement`` (2 m, 2), each marker's 2 x 2 pixel covariance from its position's covariance
/// (Marker::covariance), and ``intrinsics`` (2 m, n_intrinsics), d pixels / d intrinsics.
void model_error_terms(const Model& model, const Camera& camera, const Eigen::VectorXd& q, const Mask& visible,
                       RowMatrix& placement, RowMatrix& intrinsics);

/// Robust losses on a marker's residual norm in noise units (rho(r) ~ r^2 / 2 near 0).
enum class Loss { None, Squared, Huber, Cauchy, Tukey };
double loss_rho(Loss loss, double c, double r);
double loss_weight(Loss loss, double c, double r);

enum class SolverStatus { Converged, MaxIterations, Stalled };

struct SolveOptions {
  Loss loss = Loss::None;     ///< None: least squares
  double loss_parameter = 2.385;
  double noise_px = 1.0;      ///< the robust scale never goes below it [px]
  int max_iterations = 30;
  double tolerance_px = 1e-3; ///< stop after an accepted step moving no marker more than this [px]
  double min_depth = 0.01;    ///< every marker stays this far in front of the camera [m]
};

struct Solution {
  Reprojection reprojection;  ///< at the final configuration
  double cost = 0;            ///< ||e||^2, unweighted [px^2]
  int iterations = 0;
  SolverStatus status = SolverStatus::MaxIterations;
  Eigen::VectorXd weights;    ///< (m) final weight of each visible marker
  Eigen::VectorXd norms;      ///< (m) final residual norm of each visible marker [px]
};

/// The paper's adaptive gain, lambda(x) = (max - min) exp(-slope / (max - min) x) + min [1/s].
struct AdaptiveGain {
  double lambda_max = 5.0, lambda_min = 2.0, slope = 0.1;
  double operator()(double error_norm) const;
};

struct VvsOptions {
  AdaptiveGain gain;
  Loss loss = Loss::Cauchy;       ///< weights a marker that stands out from the others
  double loss_parameter = 2.385;
  double noise_px = 1.0;
  double outlier_threshold = 4.3; ///< a marker is weighted when its norm exceeds this many robust scales
  double period = 1.0 / 30.0;     ///< Ts [s]
  double min_depth = 0.01;
};

/// Below this sum of redundancy numbers a parameter is unchecked: the rings that fix it fix it exactly (a
/// two-axis wrist seen through one ring sums to 0 and has two solutions; one ring on a hinge, 0.03 to 1).
constexpr double kCheckedRedundancy = 1e-3;

/// What a frame's state reports about a solution, beyond the configuration.
struct Summary {
  Eigen::MatrixXd covariance;  ///< (nv, nv) sigma^2 (A^T A)^-1 of the visible rows on the active columns,
                               ///< infinite variance on the estimated columns that are not active
  bool full_rank = false;
  RowMatrix residuals;         ///< (p, 2) projected - measured of every measured marker (finite row), else NaN [px]
  double max_ring_px = 0;      ///< largest visible ring's outer diameter in the image (NaN if not finite) [px]
  Eigen::VectorXd precision;   ///< (nv) each active parameter's sigma per pixel of noise (0 elsewhere)
  Eigen::VectorXd checks;      ///< (nv) the redundancy numbers 1 - a_i^T (A^T A)^-1 a_i (Baarda) of the
                               ///< visible rows that move each column, summed (infinite for inactive columns):
                               ///< a parameter whose rows sum to about 0 is fixed by them exactly, nothing checks it
  bool checked = true;         ///< every active column's checks reach kCheckedRedundancy
  /// (nv, nv) the part of ``covariance`` the model's errors give, to first order: with G = (A^T A)^-1 A^T
  /// and the pixel errors' covariance C of the camera's intrinsics and the markers' positions,
  /// G C G^T (included in ``covariance``; zero when camera and model are taken as exact).
  Eigen::MatrixXd model_covariance;
  double model_residual = 0;   ///< E ||e||^2 the model's errors add to the fit's residual: tr((I - A G) C) [px^2]
  double model_marker = 0;     ///< the largest variance they add to one marker's residual, in any direction [px^2]
};

/// One update of the paper's law (eq. 5) integrated with eq. 6, robustly weighted.
struct VvsStep {
  Reprojection reprojection;      ///< after the step (the start if no shortened step kept the markers in front)
  Eigen::VectorXd velocity;       ///< (nv) v_k of the step taken (shortened if it was)
  Vec3 base_velocity = Vec3::Zero();  ///< pdot_k in F_c [m/s]
  bool moved = false;
  bool weighted = false;          ///< a marker's norm exceeded the outlier threshold: the law was weighted
  Eigen::VectorXd weights;        ///< (m) the law's marker weights
  Eigen::VectorXd norms;          ///< (m) residual norms before the step [px]
  double scale = 1.0;             ///< the robust scale [px]
  Eigen::VectorXd norms_after;    ///< (m) residual norms after the step [px]
  double cost_after = 0.0;        ///< ||e||^2 after the step [px^2]
  // filled by Solver::vvs_frame only:
  Mask visible;                   ///< (p) the markers the frame measured (finite rows)
  Mask active;                    ///< (nv) the estimated columns they move
  Summary summary;                ///< of every visible marker after the step, sigma = the options' noise_px
};

/// The covariance, residuals and ring sizes of the visible markers at a reprojection. ``estimated``
/// (nv) are the columns the caller estimates: those no visible marker moves (not ``active``) are
/// unobserved and get an infinite variance; the others outside ``active`` (locked) keep zero rows.
/// With ``model`` and ``camera`` (the reprojection's), the model's errors are added to the covariance
/// (Summary::model_covariance); without them the model is taken as exact.
void summarize(const Reprojection& r, const RowMatrix& measured, const Mask& visible, const Mask& active,
               const Mask& estimated, double sigma, const Eigen::VectorXd& ring_diameters, double fx, Summary& out,
               const Model* model = nullptr, const Camera* camera = nullptr);

/// One frame's least-squares fit (Solver::fit): the markers and columns it used, and its summary.
struct FrameFit {
  const Solution* solution = nullptr;  ///< the solver's own (valid until its next call)
  Mask visible;                        ///< (p) the markers the frame measured (finite rows)
  Mask active;                         ///< (nv) the estimated columns the visible markers move
  int n_visible = 0, n_active = 0;
  int dof = 0;                         ///< redundancy 2 n_visible - n_active (0 or less: nothing checks the fit)
  double worst_norm = 0;               ///< the largest residual norm of a visible marker [px]
  Eigen::VectorXd step;                ///< (nv) the tangent from q0 to the solution (difference)
  Summary summary;                     ///< at the solution, with sigma = the options' noise_px
};

/// Levenberg-Marquardt on the reprojection error with joint limits, markers kept in front, and an
/// optional M-estimator (IRLS). Holds its buffers: one solver per thread, reused frame after frame.
class Solver {
 public:
  Solver(Model model, Camera camera);
  const Model& model() const { return model_; }
  const Camera& camera() const { return camera_; }

  /// Minimise from q0 the error of the ``visible`` rows of ``measured`` (p, 2) on the ``active`` columns.
  const Solution& solve(const Eigen::VectorXd& q0, const RowMatrix& measured, const Mask& visible, const Mask& active,
                        const SolveOptions& options);
  /// A whole frame: the markers of ``measured`` (p, 2) with finite rows (NaN: not seen), the
  /// ``estimated`` columns (nv) they move, solved from q0 and summarized at the solution, in one call.
  const FrameFit& fit(const Eigen::VectorXd& q0, const RowMatrix& measured, const Mask& estimated,
                      const SolveOptions& options, const Eigen::VectorXd& ring_diameters);
  /// The reprojection at q (kept until the next call).
  const Reprojection& reproject(const Eigen::VectorXd& q);
  /// One VVS update from q (eq. 5, 6). ``feedforward`` is sdot* (p, 2) [px/s] or empty; the previous
  /// velocity and base velocity enter the trapezoid.
  const VvsStep& vvs_step(const Eigen::VectorXd& q, const RowMatrix& measured, const Mask& visible, const Mask& active,
                          const RowMatrix& feedforward, const Eigen::VectorXd& previous_velocity,
                          const Vec3& previous_base_velocity, const VvsOptions& options);
  /// A whole paper-mode frame: the markers of ``measured`` with finite rows, the ``estimated`` columns
  /// they move, one VVS update from q and the summary of every visible marker after it, in one call.
  const VvsStep& vvs_frame(const Eigen::VectorXd& q, const RowMatrix& measured, const Mask& estimated,
                           const RowMatrix& feedforward, const Eigen::VectorXd& previous_velocity,
                           const Vec3& previous_base_velocity, const VvsOptions& options,
                           const Eigen::VectorXd& ring_diameters);

 private:
  struct Terms {
    Eigen::VectorXd e, norms, weights;
    double objective = 0;
  };
  /// The frame's measurements, its visible rows and its active columns.
  void select(const RowMatrix& measured, const Mask& visible, const Mask& active);
  void terms(const Reprojection& r, Terms& t, Loss loss, double c, double scale) const;
  void normal_equations(const Reprojection& r, const Terms& t, bool weighted);
  double robust_scale(const Eigen::VectorXd& norms, double noise) const;
  /// The minimum-norm least-squares solution of A x = b.
  void minimum_norm_solve(const RowMatrix& A, const Eigen::VectorXd& b, Eigen::VectorXd& x);

  Model model_;
  Camera camera_;
  Reprojection current_, candidate_, scratch_;
  Solution solution_;
  FrameFit fit_;
  VvsStep step_result_;
  Terms terms_, new_terms_;
  const RowMatrix* measured_ = nullptr;
  std::vector<int> rows_, active_;
  RowMatrix Aa_;
  Eigen::MatrixXd H_, damped_;
  Eigen::VectorXd g_, diagonal_, step_, dv_, q_next_, rhs_, norms_;
  Eigen::LLT<Eigen::MatrixXd> llt_;
  RowMatrix vvs_A_;
  Eigen::VectorXd vvs_target_, vvs_velocity_, vvs_v_, vvs_joints_, vvs_solution_, scale_;
  Eigen::MatrixXd normal_;
  Eigen::LLT<Eigen::MatrixXd> normal_llt_;  // the VVS law's, apart from the Levenberg-Marquardt solve's llt_
  Eigen::CompleteOrthogonalDecomposition<Eigen::MatrixXd> cod_;
  Mask blocked_, limits_;
  std::vector<int> free_;
  mutable Eigen::VectorXd median_buffer_;
};

/// ``sigma^2 (A^T A)^-1`` of a (2 m, k) articulation matrix on its k active columns, embedded in
/// (nv, nv) with zeros elsewhere; the pseudo-inverse where A^T A is singular. Returns full rank
/// (Cholesky pivots within 1e-6 of the largest).
bool covariance(const RowMatrix& A, const Mask& active, double sigma, Eigen::MatrixXd& out);

/// Each active column's sum of the redundancy numbers 1 - a_i^T (A^T A)^-1 a_i (Baarda) of the rows of A that
/// move it, from ``covariance`` (as :func:`covariance` returns it, with ``full_rank``); infinite elsewhere.
void redundancy_checks(const RowMatrix& A, const Mask& active, double sigma, const Eigen::MatrixXd& covariance,
                       bool full_rank, Eigen::VectorXd& out);

}  // namespace vvstrack
