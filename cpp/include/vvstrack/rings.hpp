// Ring markers measured after segmentation: sub-pixel edges along rays, ellipse fits with outlier
// rejection, the blur correction, the projective centre and the acceptance tests (the Python
// RingDetector segments with OpenCV and hands the candidates here).
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <vector>

#include "vvstrack/core.hpp"

namespace vvstrack {

using Conic = Eigen::Matrix3d;  ///< x^T C x = 0 for the homogeneous points x = (u, v, 1) of the ellipse

constexpr int kRays = 48;    ///< rays per ring
constexpr int kSamples = 13; ///< grey samples per ray and edge

/// An 8-bit grey, BGR or BGRA image, not owned; read as grey (OpenCV's BGR2GRAY weights and rounding).
struct GreyImage {
  const std::uint8_t* data = nullptr;
  int height = 0, width = 0;
  std::ptrdiff_t stride = 0;  ///< bytes per row
  int channels = 1;           ///< 1 (grey), 3 (BGR) or 4 (BGRA)

  /// The grey level of pixel (x, y), inside the image.
  int pixel(int x, int y) const {
    const std::uint8_t* p = data + y * stride + x * channels;
    if (channels == 1) return p[0];
    return (p[0] * 3735 + p[1] * 19235 + p[2] * 9798 + (1 << 14)) >> 15;
  }
  /// Bilinear, coordinates clamped to the image (replicated border); NaN for non-finite coordinates.
  double at(double x, double y) const;
  /// Bilinear at a point with 0 <= x < width - 1 and 0 <= y < height - 1 (no checks).
  double inside(double x, double y) const {
    const int x0 = static_cast<int>(x), y0 = static_cast<int>(y);
    const double fx = x - x0, fy = y - y0;
    if (channels == 1) {
      const std::uint8_t* row0 = data + y0 * stride + x0;
      const std::uint8_t* row1 = row0 + stride;
      const double top = row0[0] + fx * (row0[1] - row0[0]);
      const double bottom = row1[0] + fx * (row1[1] - row1[0]);
      return top + fy * (bottom - top);
    }
    const int p00 = pixel(x0, y0), p01 = pixel(x0 + 1, y0), p10 = pixel(x0, y0 + 1), p11 = pixel(x0 + 1, y0 + 1);
    const double top = p00 + fx * (p01 - p00), bottom = p10 + fx * (p11 - p10);
    return top + fy * (bottom - top);
  }
};

/// Every acceptance threshold of the detector (RingDetectorOptions on the Python side).
struct RingOptions {
  double ratio = 0.4;
  double max_diameter_px = 1e300;
  double ratio_tolerance = 0.2;
  double max_fit_error = 0.025;
  double min_contrast = 25.0;
  double min_edge_fraction = 0.75;
  double max_offcentre = 0.1;
  double max_shape_mismatch = 0.2;
};

/// Least-squares ellipse of points (one pass of rejection beyond max(reject, 3 sigma), skipped when no
/// point lies farther than ``refit_above`` > 0); returns the RMS distance of the kept points (NaN under 6).
double fit_conic(const double* x, const double* y, const bool* use, int n, double reject, double refit_above,
                 Conic& conic);

/// Image of the common centre of two concentric circles from their conics (NaN if degenerate).
Vec2 projective_centre(const Conic& outer, const Conic& inner);

/// Centre, semi-axes (major, minor) and angle of an ellipse conic; false (NaN) if not a real ellipse.
bool ellipse_parameters(const Conic& conic, Vec2& centre, Vec2& axes, double& angle);

/// Area moments of a closed polygon (a contour): m00, m10, m01 and the central mu20, mu11, mu02, as OpenCV.
struct Moments {
  double m00 = 0, m10 = 0, m01 = 0, mu20 = 0, mu11 = 0, mu02 = 0;
};
Moments polygon_moments(const std::int32_t* xy, int n);

/// Ring candidates among the contours of a thresholded image: dark regions with a hole whose lengths,
/// areas, concentricity and filling fit a ring of the design ratio; their centres and edge conics (from
/// the moments, the edges half a pixel beyond the contours), in full-resolution pixels.
struct Candidates {
  RowMatrix centres;  ///< (k, 2)
  std::vector<Conic> outer, inner;
};
/// ``contours[i]`` has ``lengths[i]`` points; ``parents[i]`` is the enclosing contour (-1: none).
void ring_candidates(const std::vector<const std::int32_t*>& contours, const std::vector<int>& lengths,
                     const std::vector<int>& parents, double scale, const Vec2& offset, double min_diameter_px,
                     double max_diameter_px, double ratio, Candidates& out);

/// The measurement of k candidate rings.
struct RingMeasurement {
  RowMatrix centres;                 ///< (k, 2) [px] (through the undistortion when a camera has distortion)
  std::vector<Conic> outer, inner;   ///< pixel conics
  std::vector<Conic> outer_n, inner_n;  ///< conics in undistorted normalised coordinates (with distortion)
  Eigen::VectorXd quality, thresholds, blur;
  RowMatrix edge_radii;              ///< (k, 2 R): outer radii along the rays, then inner [px]
  std::vector<bool> ok;              ///< passed every test
};

/// Measure rings from first guesses of their centres and edges (``radii`` (2k, R) along the rays, or
/// empty to take them from the conics), at most ``passes`` times until the centre moves under 0.3 px.
/// With a distorted ``camera`` the ellipses are refitted in undistorted normalised coordinates.
void measure_rings(const GreyImage& image, const RowMatrix& centres, const std::vector<Conic>& outer,
                   const std::vector<Conic>& inner, const RowMatrix& radii, int passes, const RingOptions& options,
                   const Camera* camera, RingMeasurement& out);

/// The measurement of k candidate rings smeared by motion blur (a box along one direction, longer than
/// the ring's band is wide): edges at the crossings of each ring's own mid-grey, the blur fitted to the
/// ramps' widths, the projective centre (the middle of the exposure: the box is symmetric).
struct BlurredRingMeasurement {
  RowMatrix centres;                    ///< (k, 2) [px]
  std::vector<Conic> outer, inner;      ///< pixel conics
  std::vector<Conic> outer_n, inner_n;  ///< conics in undistorted normalised coordinates (with distortion)
  Eigen::VectorXd quality, thresholds;
  Eigen::VectorXd blur;                 ///< the isotropic (optics) part of the blur, as a Gaussian sigma [px]
  RowMatrix motion;                     ///< (k, 2) the blur's length along its direction [px] (sign arbitrary)
  RowMatrix tests;  ///< (k, 5) fit, ratio and off-centre over their tolerances, opposite ray pairs with both edges
  RowMatrix edge_radii;                 ///< (k, 2 R): outer radii along the rays, then inner [px] (NaN: no edge)
  std::vector<bool> ok;                 ///< passed every test
};

/// Measure motion-blurred rings from first guesses of their centres and edges, at most ``passes`` times
/// until the centre moves under 0.1 px.
void measure_blurred_rings(const GreyImage& image, const RowMatrix& centres, const std::vector<Conic>& outer,
                           const std::vector<Conic>& inner, int passes, const RingOptions& options,
                           const Camera* camera, BlurredRingMeasurement& out);

}  // namespace vvstrack
