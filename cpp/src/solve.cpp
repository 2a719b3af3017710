// Levenberg-Marquardt on the VVS error (projected on the joint limits, markers kept in front, IRLS for
// a robust loss), and the covariance of an estimate. The Python reference is estimate/solve.py's
// documentation: the two agree to 1e-9 (tests/test_core.py).
#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <algorithm>
#include <cmath>
#include <limits>

#include "small_matrices.hpp"
#include "vvstrack/core.hpp"

namespace vvstrack {

namespace {
constexpr double kMedianNorm = 1.1774100225154747;  // median norm of a 2D standard Gaussian, sqrt(2 ln 2)
constexpr double kMaxDamping = 1e8;
}  // namespace

double loss_rho(Loss loss, double c, double r) {
  switch (loss) {
    case Loss::None:
    case Loss::Squared:
      return 0.5 * r * r;
    case Loss::Huber:
      return r <= c ? 0.5 * r * r : c * (r - 0.5 * c);
    case Loss::Cauchy:
      return 0.5 * c * c * std::log1p((r / c) * (r / c));
    case Loss::Tukey: {
      const double u = std::min(r / c, 1.0), v = 1.0 - u * u;
      return c * c / 6.0 * (1.0 - v * v * v);
    }
  }
  return 0.0;
}

double loss_weight(Loss loss, double c, double r) {
  switch (loss) {
    case Loss::None:
    case Loss::Squared:
      return 1.0;
    case Loss::Huber:
      return r <= c ? 1.0 : c / std::max(r, 1e-300);
    case Loss::Cauchy:
      return 1.0 / (1.0 + (r / c) * (r / c));
    case Loss::Tukey: {
      const double u = r / c;
      return u < 1.0 ? (1.0 - u * u) * (1.0 - u * u) : 0.0;
    }
  }
  return 1.0;
}

Solver::Solver(Model model, Camera camera) : model_(std::move(model)), camera_(camera) {}

const Reprojection& Solver::reproject(const Eigen::VectorXd& q) {
  vvstrack::reproject(model_, camera_, q, scratch_);
  return scratch_;
}

double Solver::robust_scale(const Eigen::VectorXd& norms, double noise) const {
  const Eigen::Index m = norms.size();
  if (m == 0) return noise;
  median_buffer_ = norms;
  double* data = median_buffer_.data();
  std::sort(data, data + m);
  const double median = m % 2 ? data[m / 2] : 0.5 * (data[m / 2 - 1] + data[m / 2]);
  return std::max(noise, median / kMedianNorm);
}

void Solver::terms(const Reprojection& r, Terms& t, Loss loss, double c, double scale) const {
  const int m = static_cast<int>(rows_.size());
  const RowMatrix& measured = *measured_;
  t.e.resize(2 * m);
  for (int i = 0; i < m; ++i) {
    t.e[2 * i] = r.pixels(rows_[i], 0) - measured(rows_[i], 0);
    t.e[2 * i + 1] = r.pixels(rows_[i], 1) - measured(rows_[i], 1);
  }
  if (loss == Loss::None) {
    t.norms.resize(0);
    t.weights.resize(0);
    t.objective = t.e.squaredNorm();
    return;
  }
  t.norms.resize(m);
  t.weights.resize(m);
  double sum = 0.0;
  for (int i = 0; i < m; ++i) {
    const double norm = std::sqrt(t.e[2 * i] * t.e[2 * i] + t.e[2 * i + 1] * t.e[2 * i + 1]);
    t.norms[i] = norm;
    t.weights[i] = loss_weight(loss, c, norm / scale);
    sum += loss_rho(loss, c, norm / scale);
  }
  t.objective = 2.0 * scale * scale * sum;
}

void Solver::normal_equations(const Reprojection& r, const Terms& t, bool weighted) {
  const int m = static_cast<int>(rows_.size()), k = static_cast<int>(active_.size());
  Aa_.resize(2 * m, k);
  for (int i = 0; i < m; ++i)
    for (int a = 0; a < k; ++a) {
      Aa_(2 * i, a) = r.A(2 * rows_[i], active_[a]);
      Aa_(2 * i + 1, a) = r.A(2 * rows_[i] + 1, active_[a]);
    }
  if (weighted) {
    thread_local RowMatrix WA;
    WA = Aa_;
    for (int i = 0; i < m; ++i) WA.middleRows<2>(2 * i) *= t.weights[i];
    H_.noalias() = Aa_.transpose() * WA;
    g_.noalias() = WA.transpose() * t.e;
  } else {
    gram(Aa_, H_);
    g_.noalias() = Aa_.transpose() * t.e;
  }
  const double floor = 1e-12 * std::max(H_.maxCoeff(), 1.0);
  diagonal_ = H_.diagonal().cwiseMax(floor);
}

void Solver::select(const RowMatrix& measured, const Mask& visible, const Mask& active) {
  measured_ = &measured;
  rows_.clear();
  active_.clear();
  for (int i = 0; i < visible.size(); ++i)
    if (visible[i]) rows_.push_back(i);
  for (int j = 0; j < active.size(); ++j)
    if (active[j]) active_.push_back(j);
}

const Solution& Solver::solve(const Eigen::VectorXd& q0, const RowMatrix& measured, const Mask& visible,
                              const Mask& active, const SolveOptions& options) {
  select(measured, visible, active);
  const int m = static_cast<int>(rows_.size()), k = static_cast<int>(active_.size());
  const bool robust = options.loss != Loss::None;
  const double c = options.loss_parameter;
  vvstrack::reproject(model_, camera_, q0, current_);
  Solution& out = solution_;
  if (k == 0) {
    terms(current_, terms_, Loss::None, c, 1.0);
    out.reprojection = current_;
    out.cost = terms_.e.squaredNorm();
    out.iterations = 0;
    out.status = SolverStatus::Converged;
    out.weights.setOnes(m);
    out.norms.resize(m);
    for (int i = 0; i < m; ++i) out.norms[i] = terms_.e.segment<2>(2 * i).norm();
    return out;
  }
  double scale = options.noise_px;
  if (robust) {
    terms(current_, terms_, Loss::None, c, 1.0);
    norms_.resize(m);
    for (int i = 0; i < m; ++i) norms_[i] = terms_.e.segment<2>(2 * i).norm();
    scale = robust_scale(norms_, options.noise_px);
  }
  terms(current_, terms_, options.loss, c, scale);
  double mu = 1e-6;
  Mask& blocked = blocked_;
  Mask& limits = limits_;
  blocked.setConstant(k, false);
  limits.resize(model_.nv());
  int iterations = 0;
  SolverStatus status = SolverStatus::MaxIterations;
  normal_equations(current_, terms_, robust);
  std::vector<int>& free = free_;
  while (iterations < options.max_iterations) {
    ++iterations;
    free.clear();
    for (int a = 0; a < k; ++a)
      if (!blocked[a]) free.push_back(a);
    const int f = static_cast<int>(free.size());
    damped_.resize(f, f);
    Eigen::VectorXd& rhs = rhs_;
    rhs.resize(f);
    for (int a = 0; a < f; ++a) {
      for (int b = 0; b < f; ++b) damped_(a, b) = H_(free[a], free[b]);
      damped_(a, a) += mu * diagonal_[free[a]];
      rhs[a] = g_[free[a]];
    }
    Eigen::LLT<Eigen::MatrixXd>& llt = llt_;
    llt.compute(damped_);
    if (llt.info() != Eigen::Success) {
      mu *= 10.0;
      if (mu > kMaxDamping) {
        status = SolverStatus::Stalled;
        break;
      }
      continue;
    }
    step_ = llt.solve(rhs);
    dv_.setZero(model_.nv());
    for (int a = 0; a < f; ++a) dv_[active_[free[a]]] = -step_[a];
    model_.blocked_by_limits(current_.q, dv_, limits);
    bool newly = false;
    for (int a = 0; a < f; ++a)
      if (limits[active_[free[a]]]) {
        blocked[free[a]] = true;
        newly = true;
      }
    if (newly) continue;  // these joints sit at a limit the step pushes through: solve without them
    double moved = 0.0;
    for (int row = 0; row < 2 * m; ++row) {
      double sum = 0.0;
      for (int a = 0; a < f; ++a) sum += Aa_(row, free[a]) * step_[a];
      moved = std::max(moved, std::abs(sum));
    }
    if (moved < 1e-9) {
      status = SolverStatus::Converged;  // at the minimum already
      break;
    }
    model_.integrate(current_.q, dv_, q_next_);
    model_.clip(q_next_);
    vvstrack::reproject(model_, camera_, q_next_, candidate_);
    if (candidate_.depths.minCoeff() > options.min_depth) {
      terms(candidate_, new_terms_, options.loss, c, scale);
      if (new_terms_.objective <= terms_.objective) {
        std::swap(current_, candidate_);
        mu = std::max(mu * 0.1, 1e-9);
        if (moved < options.tolerance_px) {
          std::swap(terms_, new_terms_);
          status = SolverStatus::Converged;
          break;
        }
        if (robust) {  // the scale follows the fit down to the noise
          scale = robust_scale(new_terms_.norms, options.noise_px);
          terms(current_, new_terms_, options.loss, c, scale);
        }
        std::swap(terms_, new_terms_);
        blocked.setConstant(false);
        normal_equations(current_, terms_, robust);
        continue;
      }
    }
    mu *= 10.0;
    if (mu > kMaxDamping) {
      status = SolverStatus::Stalled;
      break;
    }
  }
  out.reprojection = current_;
  out.cost = terms_.e.squaredNorm();
  out.iterations = iterations;
  out.status = status;
  if (robust)
    out.weights = terms_.weights;
  else
    out.weights.setOnes(m);
  out.norms.resize(m);
  for (int i = 0; i < m; ++i) out.norms[i] = terms_.e.segment<2>(2 * i).norm();
  return out;
}

bool covariance(const RowMatrix& A, const Mask& active, double sigma, Eigen::MatrixXd& out) {
  // buffers kept per thread: a control loop calls this every frame, with the same sizes
  thread_local std::vector<int> columns;
  thread_local Eigen::MatrixXd information, inverse, inverse_factor;
  thread_local Eigen::LLT<Eigen::MatrixXd> llt;
  const int nv = static_cast<int>(active.size()), k = static_cast<int>(A.cols());
  columns.clear();
  for (int j = 0; j < nv; ++j)
    if (active[j]) columns.push_back(j);
  out.setZero(nv, nv);
  gram(A, information);
  if (!information.allFinite()) {  // a degenerate configuration (markers at infinity)
    for (int j : columns) out(j, j) = std::numeric_limits<double>::infinity();
    return false;
  }
  llt.compute(information);
  bool full_rank = false;
  if (llt.info() == Eigen::Success && k > 0) {
    const auto d = llt.matrixLLT().diagonal().cwiseAbs();
    full_rank = d.minCoeff() > 1e-6 * d.maxCoeff();
  }
  if (full_rank) {
    inverse_from_cholesky(llt.matrixLLT(), inverse, inverse_factor);
  } else {  // the pseudo-inverse (as numpy's pinv, hermitian, rcond 1e-15)
    const Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> eigen(information);
    if (eigen.info() != Eigen::Success) {
      for (int j : columns) out(j, j) = std::numeric_limits<double>::infinity();
      return false;
    }
    const Eigen::VectorXd s = eigen.eigenvalues().cwiseAbs();
    const double cutoff = 1e-15 * (k ? s.maxCoeff() : 0.0);
    Eigen::VectorXd inv_s(k);
    for (int i = 0; i < k; ++i) inv_s[i] = s[i] > cutoff ? 1.0 / eigen.eigenvalues()[i] : 0.0;
    inverse = eigen.eigenvectors() * inv_s.asDiagonal() * eigen.eigenvectors().transpose();
  }
  const double variance = sigma * sigma;
  for (int a = 0; a < k; ++a)
    for (int b = 0; b < k; ++b) out(columns[a], columns[b]) = variance * inverse(a, b);
  return full_rank;
}

// The base's six columns are moved by every row: at full rank theirs is the trace identity, 2 m - k (the
// dof), and only the rows that move a joint need their own sums. Plain loops: at a frame's sizes (12 x 8)
// Eigen's general products cost more than the arithmetic.
void redundancy_checks(const RowMatrix& A, const Mask& active, double sigma, const Eigen::MatrixXd& covariance,
                       bool full_rank, Eigen::VectorXd& out) {
  const int nv = static_cast<int>(active.size()), k = static_cast<int>(A.cols());
  thread_local std::vector<int> columns;
  columns.clear();
  out.setConstant(nv, std::numeric_limits<double>::infinity());
  for (int j = 0; j < nv; ++j)
    if (active[j]) columns.push_back(j);
  int base = 0;  // the leading active columns that are the base's (the trace holds at full rank only)
  while (full_rank && A.rows() >= k && base < k && columns[base] < 6) ++base;
  for (int c = 0; c < k; ++c) out[columns[c]] = c < base ? static_cast<double>(A.rows() - k) : 0.0;
  if (base == k) return;
  const double scale = 1.0 / (sigma * sigma);
  for (Eigen::Index row = 0; row < A.rows(); ++row) {
    const double* a = A.row(row).data();
    bool joint = false;
    for (int c = base; c < k && !joint; ++c) joint = a[c] != 0.0;
    if (!joint) continue;
    double leverage = 0.0;
    for (int i = 0; i < k; ++i) {
      if (a[i] == 0.0) continue;
      double w = 0.0;
      for (int j = 0; j < k; ++j) w += covariance(columns[j], columns[i]) * a[j];
      leverage += a[i] * w;
    }
    const double redundancy = std::max(0.0, 1.0 - leverage * scale);
    for (int c = base; c < k; ++c)
      if (a[c] != 0.0) out[columns[c]] += redundancy;
  }
  for (int c = 0; c < k; ++c)
    if (!std::isfinite(out[columns[c]])) out[columns[c]] = 0.0;
}

namespace {

/// Adds to ``out`` the covariance the model's errors give the estimate (first order): with the pixel errors'
/// covariance C = blockdiag(C_i) + B S B^T (C_i a marker's placement, B = d pixels / d intrinsics, S their
/// variances) and G = (A^T A)^-1 A^T, the estimate moves by -G (pixel error), so its covariance gains
/// G C G^T; the residual keeps tr((I - A G) C) of it.
void add_model_errors(const RowMatrix& A, const Mask& active, double sigma, const Model& model, const Camera& camera,
                      const Reprojection& r, const Mask& visible, Summary& out) {
  // every buffer kept per thread: a control loop calls this every frame with the same sizes (no allocation)
  thread_local RowMatrix placement, intrinsics, W, V, BS, AB;
  thread_local Eigen::MatrixXd inverse, Mp, M, IM, added;
  thread_local std::vector<int> columns;
  const int k = static_cast<int>(A.cols()), m = static_cast<int>(A.rows() / 2);
  columns.clear();
  for (int j = 0; j < active.size(); ++j)
    if (active[j]) columns.push_back(j);
  inverse.resize(k, k);
  const double variance = sigma * sigma;
  for (int a = 0; a < k; ++a)
    for (int b = 0; b < k; ++b) inverse(a, b) = out.covariance(columns[a], columns[b]) / variance;
  if (!inverse.allFinite()) return;
  model_error_terms(model, camera, r.q, visible, placement, intrinsics);
  W.noalias() = A * inverse;  // row block i: A_i (A^T A)^-1, so that G = W^T and H_i = W_i A_i^T
  // M = A^T C A: the placements' part Mp (C block diagonal), then the intrinsics' (B S)(B S)^T
  Mp.setZero(k, k);
  double trace = 0.0;  // tr(C)
  for (int i = 0; i < m; ++i) {
    const auto Ai = A.middleRows<2>(2 * i);
    const Eigen::Matrix2d Ci = placement.middleRows<2>(2 * i);
    Mp.noalias() += Ai.transpose() * (Ci * Ai);
    trace += Ci.trace();
  }
  M = Mp;
  const bool intrinsic = intrinsics.cols() > 0;
  if (intrinsic) {
    BS.noalias() = intrinsics * camera.intrinsics_std.asDiagonal();
    trace += BS.squaredNorm();
    AB.noalias() = A.transpose() * BS;
    M.noalias() += AB * AB.transpose();
    BS.noalias() -= W * AB;  // (I - A G) B S: what the intrinsics' errors leave in the residual
  }
  IM.noalias() = inverse * M;
  added.noalias() = IM * inverse;  // G C G^T
  out.model_residual = std::max(0.0, trace - IM.trace());  // tr((I - A G) C)
  // each marker's residual block [(I - A G) C (I - A G)^T]_ii: the placements give C_i - H_i C_i - C_i H_i^T
  // + W_i Mp W_i^T, the intrinsics the block of (I - A G) B S; its largest eigenvalue is what the marker's
  // test allows for
  V.noalias() = W * Mp;
  for (int i = 0; i < m; ++i) {
    const Eigen::Matrix2d Ci = placement.middleRows<2>(2 * i);
    const Eigen::Matrix2d Hi = W.middleRows<2>(2 * i) * A.middleRows<2>(2 * i).transpose();
    Eigen::Matrix2d block = Ci - Hi * Ci - Ci * Hi.transpose();
    block.noalias() += V.middleRows<2>(2 * i) * W.middleRows<2>(2 * i).transpose();
    if (intrinsic) block.noalias() += BS.middleRows<2>(2 * i) * BS.middleRows<2>(2 * i).transpose();
    const double half = 0.5 * block.trace(), det = block.determinant();
    out.model_marker = std::max(out.model_marker, half + std::sqrt(std::max(0.0, half * half - det)));
  }
  for (int a = 0; a < k; ++a)
    for (int b = 0; b < k; ++b) {
      const double v = 0.5 * (added(a, b) + added(b, a));
      out.model_covariance(columns[a], columns[b]) = v;
      out.covariance(columns[a], columns[b]) += v;
    }
}

}  // namespace

void summarize(const Reprojection& r, const RowMatrix& measured, const Mask& visible, const Mask& active,
               const Mask& estimated, double sigma, const Eigen::VectorXd& ring_diameters, double fx, Summary& out,
               const Model* model, const Camera* camera) {
  const int p = static_cast<int>(r.pixels.rows());
  int m = 0;
  for (int i = 0; i < p; ++i) m += visible[i];
  thread_local RowMatrix A;
  A.resize(2 * m, active.count());
  double max_ring = 0.0;
  bool finite = true;
  out.residuals.resize(p, 2);
  for (int i = 0, row = 0; i < p; ++i) {
    if (std::isfinite(measured(i, 0)) && std::isfinite(measured(i, 1)))
      out.residuals.row(i) = r.pixels.row(i) - measured.row(i);
    else
      out.residuals.row(i).setConstant(std::numeric_limits<double>::quiet_NaN());
    if (!visible[i]) continue;
    for (int j = 0, col = 0; j < active.size(); ++j)
      if (active[j]) {
        A(row, col) = r.A(2 * i, j);
        A(row + 1, col) = r.A(2 * i + 1, j);
        ++col;
      }
    row += 2;
    const double diameter = fx * ring_diameters[i] / r.depths[i];
    finite = finite && std::isfinite(diameter);
    max_ring = std::max(max_ring, diameter);
  }
  out.max_ring_px = finite ? max_ring : std::numeric_limits<double>::quiet_NaN();
  out.full_rank = covariance(A, active, sigma, out.covariance);
  out.precision = out.covariance.diagonal().cwiseAbs().cwiseSqrt() / sigma;
  redundancy_checks(A, active, sigma, out.covariance, out.full_rank, out.checks);
  out.checked = out.checks.minCoeff() >= kCheckedRedundancy;
  out.model_covariance.setZero(active.size(), active.size());
  out.model_residual = out.model_marker = 0.0;
  if (model && camera && (model->uncertain() || camera->uncertain()) && m > 0)
    add_model_errors(A, active, sigma, *model, *camera, r, visible, out);
  for (int j = 0; j < active.size(); ++j)
    if (estimated[j] && !active[j]) out.covariance(j, j) = std::numeric_limits<double>::infinity();
}

const FrameFit& Solver::fit(const Eigen::VectorXd& q0, const RowMatrix& measured, const Mask& estimated,
                            const SolveOptions& options, const Eigen::VectorXd& ring_diameters) {
  FrameFit& out = fit_;
  model_.observed(measured, estimated, out.visible, out.active);
  out.n_visible = static_cast<int>(out.visible.count());
  out.n_active = static_cast<int>(out.active.count());
  out.dof = 2 * out.n_visible - out.n_active;
  const Solution& solution = solve(q0, measured, out.visible, out.active, options);
  out.solution = &solution;
  out.worst_norm = solution.norms.size() ? solution.norms.maxCoeff() : 0.0;
  model_.difference(q0, solution.reprojection.q, out.step);
  summarize(solution.reprojection, measured, out.visible, out.active, estimated, options.noise_px, ring_diameters,
            camera_.fx, out.summary, &model_, &camera_);
  return out;
}

}  // namespace vvstrack
