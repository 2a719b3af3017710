// Estimate one frame from C++: the model from a URDF and markers, a camera, detected centres in.
//
//   vvstrack_estimate_frame MODEL.urdf NAME=LINK:X,Y,Z ...
//
// With no camera at hand it simulates the detections: the model 1 m ahead of the camera at its
// neutral configuration, seen by the paper's Asus Xtion, plus 0.5 px of noise; then it estimates the
// configuration from an offset start, as a control loop would each frame, and prints it with its
// standard deviations. In a controller, keep one Solver and call fit() on every frame.
#include <cmath>
#include <cstdio>
#include <random>
#include <string>

#include "vvstrack/core.hpp"
#include "vvstrack/urdf.hpp"

int main(int argc, char** argv) {
  if (argc < 2) {
    std::fprintf(stderr, "usage: %s MODEL.urdf NAME=LINK:X,Y,Z ...\n", argv[0]);
    return 2;
  }
  std::vector<vvstrack::MarkerSpec> markers;
  for (int k = 2; k < argc; ++k) {
    const std::string text = argv[k];
    const auto equals = text.find('='), colon = text.find(':');
    vvstrack::MarkerSpec spec;
    if (equals == std::string::npos || colon == std::string::npos ||
        std::sscanf(text.c_str() + colon + 1, "%lf,%lf,%lf", &spec.position.x(), &spec.position.y(),
                    &spec.position.z()) != 3) {
      std::fprintf(stderr, "marker %s: expected NAME=LINK:X,Y,Z\n", text.c_str());
      return 2;
    }
    spec.name = text.substr(0, equals);
    spec.link = text.substr(equals + 1, colon - equals - 1);
    markers.push_back(spec);
  }
  try {
    const vvstrack::Model model = vvstrack::read_urdf_file(argv[1], markers);
    const vvstrack::Camera camera(570.3422, 570.3422, 319.5, 239.5, 0.0, vvstrack::Distortion::PlumbBob, {});
    vvstrack::Solver solver(model, camera);

    const Eigen::VectorXd truth = model.neutral();
    vvstrack::RowMatrix measured = solver.reproject(truth).pixels;
    std::mt19937 random(1);
    std::normal_distribution<double> noise(0.0, 0.5);
    for (Eigen::Index i = 0; i < measured.size(); ++i) measured.data()[i] += noise(random);

    // every joint estimated; the frame's measured markers (finite rows) decide what is observed
    const vvstrack::Mask estimated = vvstrack::Mask::Constant(model.nv(), true);
    Eigen::VectorXd start;
    model.integrate(truth, Eigen::VectorXd::Constant(model.nv(), 0.02), start);
    vvstrack::SolveOptions options;
    options.noise_px = 0.5;
    options.tolerance_px = 1e-2;
    const vvstrack::FrameFit& fit =
        solver.fit(start, measured, estimated, options, Eigen::VectorXd::Constant(model.n_markers(), 0.04));
    const vvstrack::Solution& solution = *fit.solution;
    const vvstrack::Summary& summary = fit.summary;
    const Eigen::VectorXd& q = solution.reprojection.q;
    std::printf("%d iterations, RMS error %.3f px\n", solution.iterations,
                std::sqrt(solution.cost / model.n_markers()));
    std::printf("base position %.4f %.4f %.4f m, quaternion (xyzw) %.4f %.4f %.4f %.4f\n", q[0], q[1], q[2], q[3],
                q[4], q[5], q[6]);
    for (std::size_t j = 0; j < model.joints().size(); ++j) {
      const vvstrack::Joint& joint = model.joints()[j];
      const int i = model.idx_q(static_cast<int>(j));
      const double value = joint.type == vvstrack::JointType::Continuous ? std::atan2(q[i + 1], q[i])
                                                                          : model.value(static_cast<int>(j), q);
      const double sigma = std::sqrt(summary.covariance(model.idx_v(static_cast<int>(j)), model.idx_v(static_cast<int>(j))));
      std::printf("joint %s = %.5f (sigma %.2g)\n", joint.name.c_str(), value, sigma);
    }
    return 0;
  } catch (const std::exception& error) {
    std::fprintf(stderr, "%s\n", error.what());
    return 2;
  }
}
