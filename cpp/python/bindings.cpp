// vvstrack._core: the compiled core seen from Python (numpy arrays in and out).
#include <nanobind/eigen/dense.h>
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/tuple.h>
#include <nanobind/stl/vector.h>

#include <limits>
#include <stdexcept>

#include "vvstrack/core.hpp"
#include "vvstrack/occlusion.hpp"
#include "vvstrack/rings.hpp"

namespace nb = nanobind;
using namespace nb::literals;
using vvstrack::RowMatrix;

namespace {

using Array = Eigen::Ref<const RowMatrix>;
using Vector = Eigen::Ref<const Eigen::VectorXd>;

vvstrack::Model make_model(const std::vector<std::string>& names, const Eigen::VectorXi& parents, const Array& rotations,
                           const Array& translations, const std::vector<std::string>& types, const Array& axes,
                           const Vector& lower, const Vector& upper, const Eigen::VectorXi& marker_joints,
                           const Array& marker_positions, const Eigen::VectorXi& mimic, const Vector& scaling,
                           const Vector& offset, const Array& marker_covariances) {
  const auto n = static_cast<Eigen::Index>(names.size());
  const bool mimics = mimic.size() != 0;
  if (parents.size() != n || rotations.rows() != 3 * n || translations.rows() != n || axes.rows() != n ||
      static_cast<Eigen::Index>(types.size()) != n || lower.size() != n || upper.size() != n ||
      marker_positions.rows() != marker_joints.size() ||
      (marker_covariances.size() && (marker_covariances.rows() != 3 * marker_joints.size() || marker_covariances.cols() != 3)) ||
      (mimics && (mimic.size() != n || scaling.size() != n || offset.size() != n)))
    throw std::invalid_argument("Model: inconsistent array sizes");
  std::vector<vvstrack::Joint> joints(n);
  for (Eigen::Index j = 0; j < n; ++j) {
    vvstrack::Joint& joint = joints[j];
    joint.name = names[j];
    joint.parent = parents[j];
    joint.rotation = rotations.middleRows<3>(3 * j);
    joint.translation = translations.row(j).transpose();
    joint.axis = axes.row(j).transpose();
    joint.lower = lower[j];
    joint.upper = upper[j];
    if (mimics) {
      joint.mimic = mimic[j];
      joint.scaling = scaling[j];
      joint.offset = offset[j];
    }
    if (types[j] == "revolute")
      joint.type = vvstrack::JointType::Revolute;
    else if (types[j] == "continuous")
      joint.type = vvstrack::JointType::Continuous;
    else if (types[j] == "prismatic")
      joint.type = vvstrack::JointType::Prismatic;
    else
      throw std::invalid_argument("Model: unknown joint type " + types[j]);
  }
  std::vector<vvstrack::Marker> markers(marker_joints.size());
  for (Eigen::Index i = 0; i < marker_joints.size(); ++i) {
    markers[i].joint = marker_joints[i];
    markers[i].position = marker_positions.row(i).transpose();
    if (marker_covariances.size()) markers[i].covariance = marker_covariances.middleRows<3>(3 * i);
  }
  return vvstrack::Model(std::move(joints), std::move(markers));
}

vvstrack::Distortion distortion(const std::string& name) {
  if (name == "plumb_bob") return vvstrack::Distortion::PlumbBob;
  if (name == "rational_polynomial") return vvstrack::Distortion::RationalPolynomial;
  if (name == "equidistant") return vvstrack::Distortion::Equidistant;
  throw std::invalid_argument("Camera: unknown distortion model " + name);
}

vvstrack::Loss loss(const std::string& name) {
  if (name == "none") return vvstrack::Loss::None;
  if (name == "squared") return vvstrack::Loss::Squared;
  if (name == "huber") return vvstrack::Loss::Huber;
  if (name == "cauchy") return vvstrack::Loss::Cauchy;
  if (name == "tukey") return vvstrack::Loss::Tukey;
  throw std::invalid_argument("unknown loss " + name);
}

/// A matrix handed to Python as a NumPy array that owns it (moved, not copied again by NumPy).
template <typename T>
nb::object owned(T value) {
  return nb::cast(std::move(value), nb::rv_policy::move);
}

/// (q, pixels, A, depths) of a reprojection, as fresh arrays.
nb::tuple reprojection_tuple(const vvstrack::Reprojection& r) {
  return nb::make_tuple(owned(Eigen::VectorXd(r.q)), owned(RowMatrix(r.pixels)), owned(RowMatrix(r.A)),
                        owned(Eigen::VectorXd(r.depths)));
}

using BoolVector = Eigen::Matrix<bool, Eigen::Dynamic, 1>;
// Frame arguments are references to the NumPy arrays (no copy on the way in; read-only arrays, such as
// a State's configuration, are accepted as they are).
using Flags = Eigen::Ref<const BoolVector>;

/// One frame's arrays against the model: q (nq), measured (p, 2), a mask per tangent column (nv).
void check_frame(const vvstrack::Model& model, const Vector& q, const Array& measured, const Flags& columns,
                 const char* what) {
  if (q.size() != model.nq() || measured.rows() != model.n_markers() || measured.cols() != 2 ||
      columns.size() != model.nv())
    throw std::invalid_argument(std::string(what) + ": inconsistent sizes");
}

/// The same with a mask per marker (p): the visible rows.
void check_frame(const vvstrack::Model& model, const Vector& q, const Array& measured, const Flags& visible,
                 const Flags& columns, const char* what) {
  check_frame(model, q, measured, columns, what);
  if (visible.size() != model.n_markers()) throw std::invalid_argument(std::string(what) + ": inconsistent sizes");
}

/// (reprojection, cost, iterations, status, weights, norms) of a solve.
nb::tuple solution_tuple(const vvstrack::Solution& s) {
  return nb::make_tuple(reprojection_tuple(s.reprojection), s.cost, s.iterations, static_cast<int>(s.status),
                        owned(Eigen::VectorXd(s.weights)), owned(Eigen::VectorXd(s.norms)));
}

/// A frame's results leave the core packed into one float64 vector the caller allocates: NumPy makes
/// each array it receives from C++ through a Python call (about 0.7 us), so per-frame calls write into
/// the caller's buffer and Python takes views of it. Matrices go in their storage order; the packed
/// ones are row-major or symmetric, so Python reshapes them in C order.
using Out = nb::ndarray<double, nb::ndim<1>, nb::c_contig, nb::device::cpu>;

void check_out(const Out& out, Eigen::Index size, const char* what) {
  if (out.shape(0) != static_cast<std::size_t>(size))
    throw std::invalid_argument(std::string(what) + ": out must have " + std::to_string(size) + " elements");
}

/// Writes arrays one after the other into a checked buffer, each in a slot of at least its size (NaN-padded).
class Packer {
 public:
  explicit Packer(Out& out) : at_(out.data()) {}
  template <typename M>
  Packer& put(const M& matrix, Eigen::Index slot = -1) {
    const Eigen::Index size = matrix.size(), n = slot < 0 ? size : slot;
    std::copy(matrix.data(), matrix.data() + size, at_);
    std::fill(at_ + size, at_ + n, std::numeric_limits<double>::quiet_NaN());
    at_ += n;
    return *this;
  }

 private:
  double* at_;
};

/// The size of a summary in a buffer: covariance (nv * nv) | residuals (2p) | precision (nv) | checks (nv) |
/// model covariance (nv * nv).
Eigen::Index summary_size(const vvstrack::Model& model) {
  return model.nv() * (2 * model.nv() + 2) + 2 * model.n_markers();
}

void put_summary(Packer& packer, const vvstrack::Summary& summary) {
  packer.put(summary.covariance).put(summary.residuals).put(summary.precision).put(summary.checks);
  packer.put(summary.model_covariance);
}

/// A summary as Python unpacks it: the block's tail is covariance (nv * nv) | residuals (2p) | precision
/// (nv) | checks (nv) | model covariance (nv * nv); the tuple's is (full rank, largest ring [px], precision
/// finite, checked, model residual [px^2], model marker variance [px^2]).
nb::tuple summary_flags(const vvstrack::Summary& summary) {
  return nb::make_tuple(summary.full_rank, summary.max_ring_px, summary.precision.allFinite(), summary.checked,
                        summary.model_residual, summary.model_marker);
}

void check_diameters(const vvstrack::Model& model, const Vector& ring_diameters) {
  if (ring_diameters.size() != model.n_markers()) throw std::invalid_argument("one ring diameter per marker");
}

/// What stays the same from frame to frame of one estimator: the columns it estimates, the rings'
/// diameters and the solvers' options. Built once, so that a frame's call converts only its own
/// arrays (each NumPy argument costs a few hundred nanoseconds to check and wrap).
struct FrameSettings {
  vvstrack::Mask estimated;
  Eigen::VectorXd ring_diameters;
  vvstrack::SolveOptions fit;
  vvstrack::VvsOptions vvs;
};

void check_settings(const vvstrack::Model& model, const FrameSettings& settings, const char* what) {
  if (settings.estimated.size() != model.nv() || settings.ring_diameters.size() != model.n_markers())
    throw std::invalid_argument(std::string(what) + ": the settings are for another model");
}

/// (k, 3, 3) conics from a (3k, 3) row-major stack, and back.
std::vector<vvstrack::Conic> conics_from(const Array& stack) {
  if (stack.cols() != 3 || stack.rows() % 3) throw std::invalid_argument("conics: expected a (k, 3, 3) stack");
  std::vector<vvstrack::Conic> out(stack.rows() / 3);
  for (std::size_t i = 0; i < out.size(); ++i) out[i] = stack.middleRows<3>(3 * i);
  return out;
}

RowMatrix stack_of(const std::vector<vvstrack::Conic>& conics) {
  RowMatrix out(3 * conics.size(), 3);
  for (std::size_t i = 0; i < conics.size(); ++i) out.middleRows<3>(3 * i) = conics[i];
  return out;
}

}  // namespace

NB_MODULE(_core, m) {
  m.doc() = "vvstrack's compiled core: kinematics, projection, the estimator's solver and covariance.";
  m.attr("CHECKED_REDUNDANCY") = vvstrack::kCheckedRedundancy;
  m.def(
      "build_info",
      []() {
        nb::dict info;
#if defined(__clang__)
        info["compiler"] = std::string("clang ") + __clang_version__;
#elif defined(__GNUC__)
        info["compiler"] = std::string("gcc ") + __VERSION__;
#elif defined(_MSC_VER)
        info["compiler"] = std::string("msvc ") + std::to_string(_MSC_FULL_VER);
#else
        info["compiler"] = std::string("unknown");
#endif
        info["eigen"] = std::to_string(EIGEN_WORLD_VERSION) + "." + std::to_string(EIGEN_MAJOR_VERSION) + "." +
                        std::to_string(EIGEN_MINOR_VERSION);
        info["cplusplus"] = static_cast<long>(__cplusplus);
        return info;
      },
      "The core's build: {'compiler': name and version, 'eigen': 'world.major.minor', 'cplusplus': __cplusplus}.");
  nb::register_exception_translator([](const std::exception_ptr& p, void*) {
    try {
      std::rethrow_exception(p);
    } catch (const std::invalid_argument& e) {
      PyErr_SetString(PyExc_ValueError, e.what());
    }
  });

  nb::class_<vvstrack::Model>(m, "Model", "The joint tree (Pinocchio's layout) and the markers on it.")
      .def(nb::new_([](const std::vector<std::string>& names, const Eigen::VectorXi& parents, const Array& rotations,
                       const Array& translations, const std::vector<std::string>& types, const Array& axes,
                       const Vector& lower, const Vector& upper, const Eigen::VectorXi& marker_joints,
                       const Array& marker_positions, const Eigen::VectorXi& mimic, const Vector& scaling,
                       const Vector& offset, const Array& marker_covariances) {
             return make_model(names, parents, rotations, translations, types, axes, lower, upper, marker_joints,
                               marker_positions, mimic, scaling, offset, marker_covariances);
           }),
           "names"_a, "parents"_a, "rotations"_a, "translations"_a, "types"_a, "axes"_a, "lower"_a, "upper"_a,
           "marker_joints"_a, "marker_positions"_a, "mimic"_a, "scaling"_a, "offset"_a,
           "marker_covariances"_a = RowMatrix(0, 3),
           "The tree; ``mimic`` (n,) the index each joint follows (-1: its own), with ``scaling`` and ``offset`` "
           "(empty arrays: no mimic joint); ``marker_covariances`` (3p, 3) each marker position's covariance in its "
           "joint frame [m^2] (empty: exact).")
      .def_prop_ro("nq", &vvstrack::Model::nq)
      .def_prop_ro("uncertain", &vvstrack::Model::uncertain)
      .def_prop_ro("nv", &vvstrack::Model::nv)
      .def("neutral", &vvstrack::Model::neutral)
      .def("integrate",
           [](const vvstrack::Model& model, const Eigen::VectorXd& q, const Eigen::VectorXd& v) {
             if (q.size() != model.nq() || v.size() != model.nv()) throw std::invalid_argument("integrate: sizes");
             Eigen::VectorXd out;
             model.integrate(q, v, out);
             return out;
           })
      .def("difference",
           [](const vvstrack::Model& model, const Eigen::VectorXd& q0, const Eigen::VectorXd& q1) {
             if (q0.size() != model.nq() || q1.size() != model.nq()) throw std::invalid_argument("difference: sizes");
             Eigen::VectorXd out;
             model.difference(q0, q1, out);
             return out;
           })
      .def(
          "marker_positions",
          [](const vvstrack::Model& model, const Eigen::VectorXd& q) {
            if (q.size() != model.nq()) throw std::invalid_argument("marker_positions: q has the wrong size");
            RowMatrix out;
            vvstrack::marker_positions(model, q, out);
            return out;
          },
          "q"_a, "Marker centres (p, 3) in F_c at q (Pinocchio's layout) [m].")
      .def(
          "marker_loci",
          [](const vvstrack::Model& model, const Eigen::VectorXd& q, const Eigen::VectorXi& columns,
             const Array& samples, const Eigen::VectorXi& markers, const Array& directions) {
            if (q.size() != model.nq()) throw std::invalid_argument("marker_loci: q has the wrong size");
            RowMatrix positions, turned;
            vvstrack::marker_loci(model, q, columns, samples, markers, directions, positions, turned);
            return nb::make_tuple(positions, turned);
          },
          "q"_a, "columns"_a, "samples"_a, "markers"_a, "directions"_a,
          "Centres and turned directions (S * g, 3) in F_c of ``markers`` at q with its ``columns`` set to each "
          "row of ``samples``; ``directions`` (g, 3) in each marker's joint frame.")
      .def("clip", [](const vvstrack::Model& model, Eigen::VectorXd q) {
        model.clip(q);
        return q;
      });

  nb::class_<vvstrack::Camera>(m, "Camera", "A pinhole camera with OpenCV's distortion models.")
      .def(nb::new_([](double fx, double fy, double cx, double cy, double skew, const std::string& model,
                       const std::vector<double>& k, const std::vector<double>& intrinsics_std) {
             return vvstrack::Camera(fx, fy, cx, cy, skew, distortion(model), k, intrinsics_std);
           }),
           "fx"_a, "fy"_a, "cx"_a, "cy"_a, "skew"_a, "model"_a, "coefficients"_a,
           "intrinsics_std"_a = std::vector<double>{},
           "``intrinsics_std``: one-sigma of fx, fy, cx, cy [px] and the coefficients (empty: exact).")
      .def_prop_ro("uncertain", &vvstrack::Camera::uncertain)
      .def(
          "intrinsics_jacobian",
          [](const vvstrack::Camera& camera, const Array& points) {
            if (points.cols() != 3) throw std::invalid_argument("intrinsics_jacobian: expected (N, 3) points");
            RowMatrix out(2 * points.rows(), camera.n_intrinsics());
            vvstrack::IntrinsicsJacobian B(2, camera.n_intrinsics());
            for (Eigen::Index i = 0; i < points.rows(); ++i) {
              camera.intrinsics_jacobian(points.row(i).transpose(), B);
              out.middleRows<2>(2 * i) = B;
            }
            return out;
          },
          "points"_a, "d(u, v) / d(fx, fy, cx, cy, coefficients...) of points (N, 3) in F_c, as (2N, n).")
      .def("project", [](const vvstrack::Camera& camera, const Array& points) {
        if (points.cols() != 3) throw std::invalid_argument("project: expected (N, 3) points");
        RowMatrix pixels(points.rows(), 2), J(2 * points.rows(), 3);
        for (Eigen::Index i = 0; i < points.rows(); ++i) {
          vvstrack::Vec2 uv;
          Eigen::Matrix<double, 2, 3> D;
          camera.project(points.row(i).transpose(), uv, D);
          pixels.row(i) = uv.transpose();
          J.middleRows<2>(2 * i) = D;
        }
        return nb::make_tuple(owned(std::move(pixels)), owned(std::move(J)));
      }, "points"_a, "Pixels (N, 2) and d(u, v)/d(X, Y, Z) as (2N, 3); NaN for points not in front.")
      .def("distort", [](const vvstrack::Camera& camera, const Array& xy) {
        if (xy.cols() != 2) throw std::invalid_argument("distort: expected (N, 2) points");
        RowMatrix out(xy.rows(), 2), J(2 * xy.rows(), 2);
        for (Eigen::Index i = 0; i < xy.rows(); ++i) {
          Eigen::Matrix2d D;
          camera.distort(xy(i, 0), xy(i, 1), out(i, 0), out(i, 1), D);
          J.middleRows<2>(2 * i) = D;
        }
        return nb::make_tuple(owned(std::move(out)), owned(std::move(J)));
      }, "xy"_a, "Distorted normalised coordinates (N, 2) and their Jacobian (2N, 2).");

  nb::class_<vvstrack::Solver>(m, "Solver", "The estimator's solver with its buffers, for one model and camera.")
      .def(nb::init<vvstrack::Model, vvstrack::Camera>(), "model"_a, "camera"_a)
      .def(
          "reproject",
          [](vvstrack::Solver& solver, const Vector& q) {
            if (q.size() != solver.model().nq()) throw std::invalid_argument("reproject: q has the wrong size");
            return reprojection_tuple(solver.reproject(q));
          },
          "q"_a, "(q, pixels (p, 2), A (2p, nv), depths (p,)) at q.")
      .def(
          "solve",
          [](vvstrack::Solver& solver, const Vector& q, const Array& measured,
             const Flags& visible, const Flags& active,
             const std::string& loss_name, double loss_parameter, double noise_px, int max_iterations,
             double tolerance_px, double min_depth) {
            check_frame(solver.model(), q, measured, visible, active, "solve");
            vvstrack::SolveOptions options;
            options.loss = loss(loss_name);
            options.loss_parameter = loss_parameter;
            options.noise_px = noise_px;
            options.max_iterations = max_iterations;
            options.tolerance_px = tolerance_px;
            options.min_depth = min_depth;
            return solution_tuple(solver.solve(q, measured, visible, active, options));
          },
          "q"_a, "measured"_a, "visible"_a, "active"_a, "loss"_a, "loss_parameter"_a, "noise_px"_a,
          "max_iterations"_a, "tolerance_px"_a, "min_depth"_a,
          "Levenberg-Marquardt from q: ((q, pixels, A, depths), cost, iterations, status, weights, norms).")
      .def(
          "fit",
          [](vvstrack::Solver& solver, const Vector& q, const Array& measured, const FrameSettings& settings,
             double sigma, Out out) {
            const vvstrack::Model& model = solver.model();
            check_frame(model, q, measured, settings.estimated, "fit");
            check_settings(model, settings, "fit");
            check_out(out, model.nq() + model.nv() + summary_size(model), "fit");
            vvstrack::SolveOptions options = settings.fit;
            options.noise_px = sigma;
            const vvstrack::FrameFit& f = solver.fit(q, measured, settings.estimated, options, settings.ring_diameters);
            const vvstrack::Solution& s = *f.solution;
            const vvstrack::Summary& summary = f.summary;
            Packer packer(out);
            put_summary(packer.put(s.reprojection.q).put(f.step), summary);
            return nb::make_tuple(s.cost, s.iterations, static_cast<int>(s.status), f.worst_norm, f.n_visible,
                                  f.n_active, f.dof, summary.full_rank, summary.max_ring_px,
                                  summary.precision.allFinite(), summary.checked, summary.model_residual,
                                  summary.model_marker);
          },
          "q"_a, "measured"_a, "settings"_a, "sigma"_a, "out"_a,
          "A frame's least-squares fit from q and its summary in one call (markers: the finite rows of measured; "
          "the settings' estimated columns, iteration budget, tolerance and depth): (cost, iterations, status, worst "
          "marker norm, n visible, n active, dof, full rank, largest ring [px], precision finite, checked, model residual "
          "[px^2], model marker variance [px^2]); out receives q (nq) | step from q (nv) | covariance (nv * nv) | "
          "residuals (2p) | precision (nv) | checks (nv) | model covariance (nv * nv).")
      .def(
          "summarize",
          [](vvstrack::Solver& solver, const Vector& q, const Array& measured,
             const Flags& visible, const Flags& active, const Flags& estimated, double sigma,
             const Vector& ring_diameters, Out out) {
            const vvstrack::Model& model = solver.model();
            check_frame(model, q, measured, visible, active, "summarize");
            check_frame(model, q, measured, estimated, "summarize");
            check_diameters(model, ring_diameters);
            check_out(out, summary_size(model), "summarize");
            vvstrack::Summary summary;
            vvstrack::summarize(solver.reproject(q), measured, visible, active, estimated, sigma, ring_diameters,
                                solver.camera().fx, summary, &solver.model(), &solver.camera());
            Packer packer(out);
            put_summary(packer, summary);
            return summary_flags(summary);
          },
          "q"_a, "measured"_a, "visible"_a, "active"_a, "estimated"_a, "sigma"_a, "ring_diameters"_a, "out"_a,
          "(full rank, largest ring [px], precision finite, checked) of the visible markers at q; out receives covariance "
          "(nv * nv) | residuals (2p) | precision (nv) | checks (nv) | model covariance (nv * nv); the flags end with the "
          "model residual and marker variance [px^2].")
      .def(
          "vvs_frame",
          [](vvstrack::Solver& solver, const Vector& q, const Array& measured, const Array& feedforward,
             const Vector& previous_velocity, const Eigen::Vector3d& previous_base_velocity, double period,
             double sigma, const FrameSettings& settings, Out out) {
            const vvstrack::Model& model = solver.model();
            check_frame(model, q, measured, settings.estimated, "vvs_frame");
            check_settings(model, settings, "vvs_frame");
            const int p = model.n_markers();
            check_out(out, model.nq() + model.nv() + 3 + 3 * p + summary_size(model), "vvs_frame");
            if (previous_velocity.size() != model.nv() || (feedforward.size() && feedforward.rows() != p))
              throw std::invalid_argument("vvs_frame: inconsistent sizes");
            vvstrack::VvsOptions options = settings.vvs;
            options.noise_px = sigma;
            options.period = period;
            const vvstrack::VvsStep& s = solver.vvs_frame(q, measured, settings.estimated, feedforward,
                                                          previous_velocity, previous_base_velocity, options,
                                                          settings.ring_diameters);
            Packer packer(out);
            packer.put(s.reprojection.q).put(s.velocity).put(s.base_velocity).put(s.weights, p).put(s.norms, p);
            put_summary(packer.put(s.norms_after, p), s.summary);
            return nb::make_tuple(s.moved, s.weighted, s.scale, s.cost_after, static_cast<int>(s.norms.size()),
                                  static_cast<int>(s.active.count()), s.summary.full_rank, s.summary.max_ring_px,
                                  s.summary.precision.allFinite(), s.summary.checked, s.summary.model_residual,
                                  s.summary.model_marker);
          },
          "q"_a, "measured"_a, "feedforward"_a, "previous_velocity"_a, "previous_base_velocity"_a, "period"_a,
          "sigma"_a, "settings"_a, "out"_a,
          "One VVS update from q on the finite rows of measured (feedforward: sdot* (p, 2) [px/s] or empty): (moved, "
          "weighted, scale, cost after, m visible, n active, full rank, largest ring [px], precision finite, checked); out "
          "receives q (nq) | velocity (nv) | base velocity (3) | weights, norms, norms after (each p slots, the m "
          "visible first, NaN-padded) | the summary of every visible marker after the step: covariance (nv * nv) | "
          "residuals (2p) | precision (nv) | checks (nv) | model covariance (nv * nv); the flags end with the model "
          "residual and marker variance [px^2].");

  nb::class_<FrameSettings>(m, "FrameSettings", "An estimator's per-frame constants: columns, rings, options.")
      .def(
          "__init__",
          [](FrameSettings* self, const Eigen::Matrix<bool, Eigen::Dynamic, 1>& estimated,
             const Eigen::VectorXd& ring_diameters, int max_iterations, double tolerance_px, double min_depth,
             std::tuple<double, double, double> gain, const std::string& loss_name, double loss_parameter,
             double outlier_threshold) {
            if (ring_diameters.size() != 0 && !ring_diameters.allFinite())
              throw std::invalid_argument("FrameSettings: ring diameters must be finite");
            FrameSettings* s = new (self) FrameSettings();
            s->estimated = estimated;
            s->ring_diameters = ring_diameters;
            s->fit.max_iterations = max_iterations;
            s->fit.tolerance_px = tolerance_px;
            s->fit.min_depth = min_depth;
            s->vvs.gain = {std::get<0>(gain), std::get<1>(gain), std::get<2>(gain)};
            s->vvs.loss = loss(loss_name);
            s->vvs.loss_parameter = loss_parameter;
            s->vvs.outlier_threshold = outlier_threshold;
            s->vvs.min_depth = min_depth;
          },
          "estimated"_a, "ring_diameters"_a, "max_iterations"_a, "tolerance_px"_a, "min_depth"_a, "gain"_a, "loss"_a,
          "loss_parameter"_a, "outlier_threshold"_a,
          "estimated (nv) columns, ring outer diameters (p) [m]; fit: iteration budget, tolerance [px], min depth [m]; "
          "VVS: gain (lambda max, lambda min, slope), the robust loss by name and its parameter, the outlier threshold "
          "[robust scales].");

  m.def(
      "covariance",
      [](const RowMatrix& A, const Eigen::Matrix<bool, Eigen::Dynamic, 1>& active, double sigma) {
        if (A.cols() != active.count()) throw std::invalid_argument("covariance: A's columns and active disagree");
        Eigen::MatrixXd out;
        const bool full_rank = vvstrack::covariance(A, active, sigma, out);
        Eigen::VectorXd checks;
        vvstrack::redundancy_checks(A, active, sigma, out, full_rank, checks);
        return nb::make_tuple(owned(std::move(out)), full_rank, owned(std::move(checks)));
      },
      "A"_a, "active"_a, "sigma"_a,
      "(sigma^2 (A^T A)^-1 embedded in (nv, nv), full rank, each active column's sum of the redundancy numbers of "
      "the rows that move it (infinite elsewhere)).");
  m.def(
      "fit_conics",
      [](const Array& x, const Array& y, const Eigen::Ref<const Eigen::Matrix<bool, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>>& use,
         double reject, double refit_above) {
        if (x.rows() != y.rows() || x.cols() != y.cols() || use.rows() != x.rows() || use.cols() != x.cols())
          throw std::invalid_argument("fit_conics: x, y and weights differ in shape");
        std::vector<vvstrack::Conic> conics(x.rows());
        Eigen::VectorXd rms(x.rows());
        for (Eigen::Index i = 0; i < x.rows(); ++i)
          rms[i] = vvstrack::fit_conic(x.row(i).data(), y.row(i).data(), use.row(i).data(), static_cast<int>(x.cols()),
                                       reject, refit_above, conics[i]);
        return nb::make_tuple(owned(stack_of(conics)), owned(std::move(rms)));
      },
      "x"_a, "y"_a, "use"_a, "reject"_a, "refit_above"_a, "Ellipse conics (3k, 3) of each row's points and their RMS.");
  m.def(
      "projective_centres",
      [](const Array& outer, const Array& inner) {
        const auto o = conics_from(outer), i = conics_from(inner);
        if (o.size() != i.size()) throw std::invalid_argument("projective_centres: as many outer as inner conics");
        RowMatrix out(o.size(), 2);
        for (std::size_t r = 0; r < o.size(); ++r) out.row(r) = vvstrack::projective_centre(o[r], i[r]).transpose();
        return out;
      },
      "outer"_a, "inner"_a, "The projected common centre (k, 2) of each pair of concentric circles' conics.");
  m.def(
      "measure_rings",
      [](nb::ndarray<const std::uint8_t, nb::device::cpu> image, const RowMatrix& centres,
         const Array& outer, const Array& inner, const RowMatrix& radii, int passes,
         std::tuple<double, double, double, double, double, double, double, double> thresholds,
         const vvstrack::Camera* camera) {
        const int channels = image.ndim() == 3 ? static_cast<int>(image.shape(2)) : 1;
        if (!(image.ndim() == 2 || (image.ndim() == 3 && (channels == 3 || channels == 4))) || image.stride(image.ndim() - 1) != 1 ||
            (image.ndim() == 3 && image.stride(1) != channels))
          throw std::invalid_argument("measure_rings: expected an H x W grey or H x W x 3|4 BGR(A) image, rows contiguous");
        vvstrack::GreyImage grey{image.data(), static_cast<int>(image.shape(0)), static_cast<int>(image.shape(1)),
                                 static_cast<std::ptrdiff_t>(image.stride(0)), channels};
        if (grey.height < 2 || grey.width < 2) throw std::invalid_argument("measure_rings: image too small");
        vvstrack::RingOptions options;
        std::tie(options.ratio, options.max_diameter_px, options.ratio_tolerance, options.max_fit_error,
                 options.min_contrast, options.min_edge_fraction, options.max_offcentre, options.max_shape_mismatch) =
            thresholds;
        const auto o = conics_from(outer), i = conics_from(inner);
        if (centres.cols() != 2 || o.size() != static_cast<std::size_t>(centres.rows()) || i.size() != o.size() ||
            (radii.size() && (radii.rows() != 2 * centres.rows() || radii.cols() != vvstrack::kRays)))
          throw std::invalid_argument("measure_rings: inconsistent sizes");
        vvstrack::RingMeasurement out;
        {
          nb::gil_scoped_release release;
          vvstrack::measure_rings(grey, centres, o, i, radii, passes, options, camera, out);
        }
        Eigen::Matrix<bool, Eigen::Dynamic, 1> ok(out.ok.size());
        for (std::size_t r = 0; r < out.ok.size(); ++r) ok[r] = out.ok[r];
        return nb::make_tuple(owned(std::move(out.centres)), owned(stack_of(out.outer)), owned(stack_of(out.inner)),
                              owned(std::move(out.quality)), owned(std::move(out.thresholds)), owned(std::move(out.blur)),
                              owned(std::move(out.edge_radii)), owned(std::move(ok)), owned(stack_of(out.outer_n)),
                              owned(stack_of(out.inner_n)));
      },
      "image"_a, "centres"_a, "outer"_a, "inner"_a, "radii"_a, "passes"_a, "thresholds"_a, "camera"_a.none(),
      "Measure and test candidate rings: (centres, outer, inner, quality, thresholds, blur, edge radii (k, 2R), ok, "
      "outer_n, inner_n).");
  m.def(
      "measure_blurred_rings",
      [](nb::ndarray<const std::uint8_t, nb::device::cpu> image, const RowMatrix& centres,
         const Array& outer, const Array& inner, int passes,
         std::tuple<double, double, double, double, double, double, double, double> thresholds,
         const vvstrack::Camera* camera) {
        const int channels = image.ndim() == 3 ? static_cast<int>(image.shape(2)) : 1;
        if (!(image.ndim() == 2 || (image.ndim() == 3 && (channels == 3 || channels == 4))) || image.stride(image.ndim() - 1) != 1 ||
            (image.ndim() == 3 && image.stride(1) != channels))
          throw std::invalid_argument("measure_blurred_rings: expected an H x W grey or H x W x 3|4 BGR(A) image, rows contiguous");
        vvstrack::GreyImage grey{image.data(), static_cast<int>(image.shape(0)), static_cast<int>(image.shape(1)),
                                 static_cast<std::ptrdiff_t>(image.stride(0)), channels};
        if (grey.height < 2 || grey.width < 2) throw std::invalid_argument("measure_blurred_rings: image too small");
        vvstrack::RingOptions options;
        std::tie(options.ratio, options.max_diameter_px, options.ratio_tolerance, options.max_fit_error,
                 options.min_contrast, options.min_edge_fraction, options.max_offcentre, options.max_shape_mismatch) =
            thresholds;
        const auto o = conics_from(outer), i = conics_from(inner);
        if (centres.cols() != 2 || o.size() != static_cast<std::size_t>(centres.rows()) || i.size() != o.size())
          throw std::invalid_argument("measure_blurred_rings: inconsistent sizes");
        vvstrack::BlurredRingMeasurement out;
        {
          nb::gil_scoped_release release;
          vvstrack::measure_blurred_rings(grey, centres, o, i, passes, options, camera, out);
        }
        Eigen::Matrix<bool, Eigen::Dynamic, 1> ok(out.ok.size());
        for (std::size_t r = 0; r < out.ok.size(); ++r) ok[r] = out.ok[r];
        return nb::make_tuple(owned(std::move(out.centres)), owned(stack_of(out.outer)), owned(stack_of(out.inner)),
                              owned(std::move(out.quality)), owned(std::move(out.thresholds)), owned(std::move(out.blur)),
                              owned(std::move(out.edge_radii)), owned(std::move(ok)), owned(stack_of(out.outer_n)),
                              owned(stack_of(out.inner_n)), owned(std::move(out.motion)),
                              owned(std::move(out.tests)));
      },
      "image"_a, "centres"_a, "outer"_a, "inner"_a, "passes"_a, "thresholds"_a, "camera"_a.none(),
      "Measure and test motion-blurred candidate rings: (centres, outer, inner, quality, thresholds, blur, edge "
      "radii (k, 2R), ok, outer_n, inner_n, motion (k, 2), tests (k, 5): fit, ratio and off-centre over their "
      "tolerances, opposite ray pairs with both edges outer and inner).");
  m.def(
      "ellipses_from_conics",
      [](const Array& stack) {
        const auto conics = conics_from(stack);
        RowMatrix centres(conics.size(), 2), axes(conics.size(), 2);
        Eigen::VectorXd angles(conics.size());
        for (std::size_t i = 0; i < conics.size(); ++i) {
          vvstrack::Vec2 c, a;
          vvstrack::ellipse_parameters(conics[i], c, a, angles[i]);
          centres.row(i) = c.transpose();
          axes.row(i) = a.transpose();
        }
        return nb::make_tuple(owned(std::move(centres)), owned(std::move(axes)), owned(std::move(angles)));
      },
      "conics"_a, "Centres (k, 2), semi-axes (k, 2: major, minor) and angles (k,) of ellipse conics (3k, 3).");
  m.def(
      "polygon_moments",
      [](nb::ndarray<const std::int32_t, nb::c_contig, nb::device::cpu> contour) {
        if (contour.size() % 2) throw std::invalid_argument("polygon_moments: expected (N, 1, 2) points");
        const vvstrack::Moments m = vvstrack::polygon_moments(contour.data(), static_cast<int>(contour.size() / 2));
        return nb::make_tuple(m.m00, m.m10, m.m01, m.mu20, m.mu11, m.mu02);
      },
      "contour"_a, "(m00, m10, m01, mu20, mu11, mu02) of a contour, as cv2.moments.");
  m.def(
      "ring_candidates",
      [](const std::vector<nb::ndarray<const std::int32_t, nb::c_contig, nb::device::cpu>>& contours,
         const Eigen::Ref<const Eigen::Matrix<std::int32_t, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>>& hierarchy,
         double scale, const Eigen::Vector2d& offset, double min_diameter_px, double max_diameter_px, double ratio) {
        if (hierarchy.rows() != static_cast<Eigen::Index>(contours.size()) || hierarchy.cols() != 4)
          throw std::invalid_argument("ring_candidates: a hierarchy row (next, previous, child, parent) per contour");
        std::vector<const std::int32_t*> points(contours.size());
        std::vector<int> lengths(contours.size()), parents(contours.size());
        for (std::size_t i = 0; i < contours.size(); ++i) {
          points[i] = contours[i].data();
          lengths[i] = static_cast<int>(contours[i].size() / 2);
          parents[i] = hierarchy(i, 3);
        }
        vvstrack::Candidates out;
        vvstrack::ring_candidates(points, lengths, parents, scale, offset, min_diameter_px, max_diameter_px, ratio, out);
        return nb::make_tuple(owned(std::move(out.centres)), owned(stack_of(out.outer)), owned(stack_of(out.inner)));
      },
      "contours"_a, "hierarchy"_a, "scale"_a, "offset"_a, "min_diameter_px"_a, "max_diameter_px"_a, "ratio"_a,
      "Ring candidates among cv2.findContours' contours (RETR_CCOMP): centres (k, 2), outer and inner conics (3k, 3).");
  nb::class_<vvstrack::Occluders>(m, "Occluders",
                                  "The links' surfaces as bounding-volume hierarchies in their link frames.")
      .def(nb::init<const std::vector<RowMatrix>&>(), "links"_a,
           "Per link, its triangles (T, 9) in the link frame (the three vertices of each row).")
      .def_prop_ro("n_links", &vvstrack::Occluders::n_links)
      .def(
          "hidden",
          [](const vvstrack::Occluders& self, const RowMatrix& points, const RowMatrix& placements,
             const Eigen::Matrix<bool, Eigen::Dynamic, 1>& used, double margin) {
            vvstrack::Mask out;
            {
              nb::gil_scoped_release release;
              self.hidden(points, placements, used, margin, out);
            }
            return out;
          },
          "points"_a, "placements"_a, "used"_a, "margin"_a,
          "(m,) true where the segment from a point (m, 3) in the camera frame to the camera's centre crosses a "
          "used link's surface farther than margin from the point; placements (L, 12): each link's rotation "
          "(row-major) and translation in the camera frame.");
}
