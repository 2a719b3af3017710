// The core from C++ alone: a URDF and markers in, checks against finite differences and a known truth.
//
//   vvstrack_core_test MODEL.urdf MARKERS.txt [q...]
//
// MARKERS.txt has one marker per line, "name link x y z". The program prints the joint order and every
// marker's position in F_c at q (Pinocchio's layout; default: the neutral configuration) for the Python
// test to compare with Pinocchio, then checks: the articulation matrix against central differences
// through integrate(), a noise-free frame solved back to its truth from an offset start, and the
// covariance against the inverse of A^T A. Exit status 0 when every check passes.
#include <Eigen/Dense>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <iostream>
#include <limits>
#include <sstream>

#include "vvstrack/core.hpp"
#include "vvstrack/urdf.hpp"

namespace {

int failures = 0;

void check(bool ok, const std::string& what) {
  std::printf("%s %s\n", ok ? "ok" : "FAILED", what.c_str());
  failures += !ok;
}

}  // namespace

int main(int argc, char** argv) {
  if (argc < 3) {
    std::fprintf(stderr, "usage: %s MODEL.urdf MARKERS.txt [q...]\n", argv[0]);
    return 2;
  }
  std::vector<vvstrack::MarkerSpec> specs;
  std::ifstream file(argv[2]);
  for (std::string line; std::getline(file, line);) {
    std::istringstream fields(line);
    vvstrack::MarkerSpec spec;
    if (fields >> spec.name >> spec.link >> spec.position.x() >> spec.position.y() >> spec.position.z())
      specs.push_back(spec);
  }
  const vvstrack::Model model = vvstrack::read_urdf_file(argv[1], specs);
  Eigen::VectorXd q = model.neutral();
  if (argc > 3) {
    if (argc - 3 != model.nq()) {
      std::fprintf(stderr, "expected %d configuration values, got %d\n", model.nq(), argc - 3);
      return 2;
    }
    for (int i = 0; i < model.nq(); ++i) q[i] = std::stod(argv[3 + i]);
  }
  const vvstrack::Camera camera(570.3422, 570.3422, 319.5, 239.5, 0.0, vvstrack::Distortion::PlumbBob,
                                {0.05, -0.1, 0.001, 0.002, 0.02});
  vvstrack::Reprojection r;
  vvstrack::reproject(model, camera, q, r);
  for (const vvstrack::Joint& joint : model.joints())  // a mimic joint is no parameter: listed apart
    std::printf("%s %s\n", joint.mimic < 0 ? "joint" : "mimic", joint.name.c_str());
  for (int i = 0; i < model.n_markers(); ++i)
    std::printf("marker %s %.17g %.17g %.17g\n", model.markers()[i].name.c_str(), r.positions(i, 0), r.positions(i, 1),
                r.positions(i, 2));

  // the articulation matrix is d pixels / d v
  const double h = 1e-6;
  double worst = 0.0, scale = 1.0;
  for (int j = 0; j < model.nv(); ++j) {
    Eigen::VectorXd dv = Eigen::VectorXd::Zero(model.nv()), qp, qm;
    dv[j] = h;
    model.integrate(q, dv, qp);
    model.integrate(q, -dv, qm);
    vvstrack::Reprojection rp, rm;
    vvstrack::reproject(model, camera, qp, rp);
    vvstrack::reproject(model, camera, qm, rm);
    for (int i = 0; i < model.n_markers(); ++i)
      for (int c = 0; c < 2; ++c) {
        const double fd = (rp.pixels(i, c) - rm.pixels(i, c)) / (2 * h);
        worst = std::max(worst, std::abs(fd - r.A(2 * i + c, j)));
        scale = std::max(scale, std::abs(fd));
      }
  }
  check(worst <= 1e-5 * scale, "articulation matrix equals central differences");

  // a noise-free frame is solved back to its truth
  vvstrack::Solver solver(model, camera);
  const vvstrack::RowMatrix measured = r.pixels;
  const vvstrack::Mask visible = vvstrack::Mask::Constant(model.n_markers(), true);
  vvstrack::Mask active;
  model.support(visible, active);
  Eigen::VectorXd offset = Eigen::VectorXd::Constant(model.nv(), 0.01), start;
  model.integrate(q, offset, start);
  vvstrack::SolveOptions options;
  options.tolerance_px = 1e-8;
  options.max_iterations = 50;
  const vvstrack::Solution& solution = solver.solve(start, measured, visible, active, options);
  std::printf("solved in %d iterations, cost %.3g px^2\n", solution.iterations, solution.cost);
  check(solution.status == vvstrack::SolverStatus::Converged && solution.cost < 1e-12,
        "a noise-free frame converges to zero error");

  // the covariance is sigma^2 (A^T A)^-1 on the active columns
  vvstrack::Summary summary;
  const Eigen::VectorXd diameters = Eigen::VectorXd::Constant(model.n_markers(), 0.04);
  vvstrack::summarize(solution.reprojection, measured, visible, active, active, 0.5, diameters, camera.fx, summary);
  std::vector<int> columns;
  for (int j = 0; j < model.nv(); ++j)
    if (active[j]) columns.push_back(j);
  Eigen::MatrixXd A(2 * model.n_markers(), columns.size());
  for (std::size_t c = 0; c < columns.size(); ++c) A.col(c) = solution.reprojection.A.col(columns[c]);
  const Eigen::MatrixXd expected = 0.25 * (A.transpose() * A).inverse();
  double difference = 0.0;
  for (std::size_t a = 0; a < columns.size(); ++a)
    for (std::size_t b = 0; b < columns.size(); ++b)
      difference = std::max(difference, std::abs(summary.covariance(columns[a], columns[b]) - expected(a, b)));
  std::printf("full rank: %s\n", summary.full_rank ? "yes" : "no");
  if (summary.full_rank) check(difference <= 1e-9 * expected.cwiseAbs().maxCoeff(), "covariance equals sigma^2 (A^T A)^-1");

  // a whole frame in one call equals the solve and the summary; a marker not seen leaves its columns
  const Eigen::VectorXd solved = solution.reprojection.q;
  const Eigen::MatrixXd solved_covariance = summary.covariance;
  options.noise_px = 0.5;
  vvstrack::Mask all = vvstrack::Mask::Constant(model.nv(), true);
  const vvstrack::FrameFit& fit = solver.fit(start, measured, all, options, diameters);
  double fit_difference = (fit.solution->reprojection.q - solved).cwiseAbs().maxCoeff();
  for (int a : columns)
    for (int b : columns)
      fit_difference = std::max(fit_difference, std::abs(fit.summary.covariance(a, b) - solved_covariance(a, b)) /
                                                    solved_covariance.cwiseAbs().maxCoeff());
  bool unobserved_infinite = true;
  for (int j = 0; j < model.nv(); ++j)
    if (!active[j]) unobserved_infinite = unobserved_infinite && std::isinf(fit.summary.covariance(j, j));
  check(fit.n_visible == model.n_markers() && fit.dof == 2 * model.n_markers() - static_cast<int>(active.count()) &&
            fit_difference <= 1e-12 && unobserved_infinite,
        "Solver::fit equals solve() then summarize(), with infinite variance where no marker observes");
  vvstrack::RowMatrix partial = measured;
  partial.row(model.n_markers() - 1).setConstant(std::numeric_limits<double>::quiet_NaN());
  const vvstrack::FrameFit& unseen = solver.fit(start, partial, all, options, diameters);
  check(!unseen.visible[model.n_markers() - 1] && unseen.n_visible == model.n_markers() - 1 &&
            std::isnan(unseen.summary.residuals(model.n_markers() - 1, 0)),
        "Solver::fit leaves out a marker whose row is NaN");
  return failures ? 1 : 0;
}
