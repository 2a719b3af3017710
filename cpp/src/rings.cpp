// Ring measurement: the Python formulation is documented in vvstrack/detect/rings.py; the tests check
// this against its numpy reference (tests/reference.py) to 1e-9 px.
#include "vvstrack/rings.hpp"

#include <Eigen/Dense>
#include <Eigen/Eigenvalues>
#include <algorithm>
#include <array>
#include <cmath>
#include <limits>

namespace vvstrack {

namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr double kPi = 3.14159265358979323846;
constexpr double kBlurCorrectionPx2 = 1.5;  // rings blurred more than this along some direction are corrected
constexpr double kBlurFitPx2 = 4.0;         // the fit tolerance doubles for every this much blur variance

struct Directions {
  double dx[kRays], dy[kRays];
  Directions() {
    for (int r = 0; r < kRays; ++r) {
      dx[r] = std::cos(r * 2 * kPi / kRays);
      dy[r] = std::sin(r * 2 * kPi / kRays);
    }
  }
};
const Directions kDirections;

/// Distance from a centre inside an ellipse to it along a unit direction.
double ellipse_radius(const Conic& C, const Vec2& c, double dx, double dy) {
  const double a = C(0, 0), b = C(0, 1), cc = C(1, 1), d = C(0, 2), e = C(1, 2), f = C(2, 2);
  const double x = c.x(), y = c.y();
  const double value = a * x * x + 2 * b * x * y + cc * y * y + 2 * d * x + 2 * e * y + f;
  const double quadratic = a * dx * dx + 2 * b * dx * dy + cc * dy * dy;
  const double linear = dx * (a * x + b * y + d) + dy * (b * x + cc * y + e);
  return (-linear + std::sqrt(linear * linear - quadratic * value)) / quadratic;
}

/// Edge crossings of one ring's rays (rows 0: outer edge, 1: inner edge).
struct Edges {
  double x[2][kRays], y[2][kRays], radius[2][kRays], level[2][kRays], slope[2][kRays], contrast[2][kRays];
  bool valid[2][kRays];
};

void sample_edges(const GreyImage& image, const Vec2& centre, const double* r_outer, const double* r_inner,
                  double min_contrast, Edges& edges) {
  for (int ray = 0; ray < kRays; ++ray) {
    const double dx = kDirections.dx[ray], dy = kDirections.dy[ray];
    const double half_width = std::clamp(0.45 * (r_outer[ray] - r_inner[ray]), 0.8, 4.5);
    for (int edge = 0; edge < 2; ++edge) {
      const double r = edge == 0 ? r_outer[ray] : r_inner[ray];
      const double step = (edge == 0 ? half_width : -half_width) * (2.0 / (kSamples - 1));  // dark to light
      double profile[kSamples], along[kSamples];
      for (int s = 0; s < kSamples; ++s) along[s] = r - step * (kSamples / 2) + step * s;
      const double x_first = centre.x() + along[0] * dx, y_first = centre.y() + along[0] * dy;
      const double x_last = centre.x() + along[kSamples - 1] * dx, y_last = centre.y() + along[kSamples - 1] * dy;
      // rays leaving the image sample the replicated border: not edges
      const bool inside = x_first >= 0 && y_first >= 0 && x_first <= image.width - 1 && y_first <= image.height - 1 &&
                          x_last >= 0 && y_last >= 0 && x_last <= image.width - 1 && y_last <= image.height - 1;
      // the samples lie on the segment between the first and the last: strictly inside, no clamping
      const bool interior = inside && std::max(x_first, x_last) < image.width - 1 &&
                            std::max(y_first, y_last) < image.height - 1;
      for (int s = 0; s < kSamples; ++s) {
        const double X = centre.x() + along[s] * dx, Y = centre.y() + along[s] * dy;
        profile[s] = interior ? image.inside(X, Y) : image.at(X, Y);
      }
      double& out_s = edges.radius[edge][ray];
      edges.valid[edge][ray] = false;
      out_s = 0.0;
      {
        const double dark = profile[0] + profile[1], light = profile[kSamples - 1] + profile[kSamples - 2];
        const double level = 0.25 * (dark + light);
        int j = 0;
        bool crossing = false;
        for (; j < kSamples - 1; ++j)
          if (profile[j] < level && profile[j + 1] >= level) {
            crossing = true;
            break;
          }
        if (!crossing) j = 0;
        const double p0 = profile[j], rise = profile[j + 1] - p0;
        const double contrast = 0.5 * (light - dark);
        edges.level[edge][ray] = level;
        edges.slope[edge][ray] = rise / std::abs(step);
        edges.contrast[edge][ray] = contrast;
        if (inside && crossing && contrast >= min_contrast) {
          edges.valid[edge][ray] = true;
          out_s = along[j] + (level - p0) / rise * step;
        }
      }
      edges.x[edge][ray] = centre.x() + out_s * dx;
      edges.y[edge][ray] = centre.y() + out_s * dy;
    }
  }
}

/// Edge points moved back out by the shrinking a blur causes on curved edges; returns the ring's largest
/// blur variance [px^2] (see RingDetector._deblurred).
double deblur(Edges& edges, const Vec2& centre, const Conic* conics) {
  const double root_2pi = std::sqrt(2 * kPi);
  double along[2][kRays], mean[2];
  for (int edge = 0; edge < 2; ++edge) {
    double sum = 0.0;
    int n = 0;
    for (int ray = 0; ray < kRays; ++ray) {
      const double v = edges.contrast[edge][ray] / (edges.slope[edge][ray] * root_2pi);
      along[edge][ray] = v * v;
      if (edges.valid[edge][ray] && along[edge][ray] < 100.0) {
        sum += along[edge][ray];
        ++n;
      }
    }
    mean[edge] = sum / std::max(n, 1);
  }
  const double ring_mean = std::fmax(mean[0], mean[1]);
  if (!(ring_mean > 0.8 * kBlurCorrectionPx2)) return ring_mean;  // sharp (the common case)
  // a ray crossing the edge obliquely sees it wider by 1 / cos: back to the normal; then S fitted to
  // the variances along the rays, n^T S n, over both edges
  Eigen::Matrix3d normal = 1e-9 * Eigen::Matrix3d::Identity();
  Eigen::Vector3d rhs = Eigen::Vector3d::Zero();
  for (int edge = 0; edge < 2; ++edge) {
    const Conic& C = conics[edge];
    for (int ray = 0; ray < kRays; ++ray) {
      const double dx = kDirections.dx[ray], dy = kDirections.dy[ray];
      const double x = edges.x[edge][ray], y = edges.y[edge][ray];
      const double gx = C(0, 0) * x + C(0, 1) * y + C(0, 2), gy = C(1, 0) * x + C(1, 1) * y + C(1, 2);
      const double cosine = std::abs(gx * dx + gy * dy) / std::hypot(gx, gy);
      double v = along[edge][ray] * (std::isfinite(cosine) ? cosine * cosine : 1.0);
      if (!(edges.valid[edge][ray] && std::isfinite(v) && v < 100.0)) continue;
      const Eigen::Vector3d basis(dx * dx, 2 * dx * dy, dy * dy);
      normal += basis * basis.transpose();
      rhs += basis * v;
    }
  }
  const Eigen::Vector3d S = normal.partialPivLu().solve(rhs);
  const double sxx = S[0], sxy = S[1], syy = S[2];
  const double largest = 0.5 * (sxx + syy) + std::hypot(0.5 * (sxx - syy), sxy);
  if (!(largest > kBlurCorrectionPx2)) return largest;
  for (int ray = 0; ray < kRays; ++ray) {
    const double dx = kDirections.dx[ray], dy = kDirections.dy[ray];
    const double tangent = std::max(sxx * dy * dy - 2 * sxy * dx * dy + syy * dx * dx, 0.0);
    for (int edge = 0; edge < 2; ++edge) {
      if (!edges.valid[edge][ray]) continue;
      double& radius = edges.radius[edge][ray];
      radius += tangent / (2.0 * std::max(radius, 1.0));
      edges.x[edge][ray] = centre.x() + radius * dx;
      edges.y[edge][ray] = centre.y() + radius * dy;
    }
  }
  return largest;
}

}  // namespace

double GreyImage::at(double x, double y) const {
  if (!(std::isfinite(x) && std::isfinite(y))) return kNaN;
  // clamped into [0, size - 1]; the last row and column interpolate towards themselves
  x = std::clamp(x, 0.0, static_cast<double>(width - 1));
  y = std::clamp(y, 0.0, static_cast<double>(height - 1));
  const int x0 = std::min(static_cast<int>(x), width - 2), y0 = std::min(static_cast<int>(y), height - 2);
  const double fx = x - x0, fy = y - y0;
  const int p00 = pixel(x0, y0), p01 = pixel(x0 + 1, y0), p10 = pixel(x0, y0 + 1), p11 = pixel(x0 + 1, y0 + 1);
  const double top = p00 + fx * (p01 - p00), bottom = p10 + fx * (p11 - p10);
  return top + fy * (bottom - top);
}

double fit_conic(const double* x, const double* y, const bool* use, int n, double reject, double refit_above,
                 Conic& conic) {
  thread_local std::vector<double> w, xc, yc, distance;
  w.assign(n, 0.0);
  xc.resize(n);
  yc.resize(n);
  distance.resize(n);
  double count = 0.0, mx = 0.0, my = 0.0;
  for (int i = 0; i < n; ++i) {
    w[i] = use[i] ? 1.0 : 0.0;
    count += w[i];
    if (use[i]) {
      mx += x[i];
      my += y[i];
    }
  }
  const double total = std::max(count, 1.0);
  mx /= total;
  my /= total;
  double spread = 0.0;
  for (int i = 0; i < n; ++i) {
    xc[i] = x[i] - mx;
    yc[i] = y[i] - my;
    if (use[i]) spread += xc[i] * xc[i] + yc[i] * yc[i];
  }
  double scale = std::sqrt(spread / total);
  if (!(scale > 0)) scale = 1.0;
  for (int i = 0; i < n; ++i) {
    xc[i] /= scale;
    yc[i] /= scale;
  }
  Eigen::Matrix<double, 5, 1> p = Eigen::Matrix<double, 5, 1>::Zero();
  for (int attempt = 0; attempt < 2; ++attempt) {
    Eigen::Matrix<double, 5, 5> normal = 1e-12 * Eigen::Matrix<double, 5, 5>::Identity();
    Eigen::Matrix<double, 5, 1> rhs = Eigen::Matrix<double, 5, 1>::Zero();
    for (int i = 0; i < n; ++i) {
      if (w[i] == 0.0) continue;
      Eigen::Matrix<double, 5, 1> phi;
      phi << xc[i] * xc[i], xc[i] * yc[i], yc[i] * yc[i], xc[i], yc[i];
      normal.noalias() += phi * phi.transpose();
      rhs += phi;
    }
    p = normal.partialPivLu().solve(rhs);
    const double a = p[0], b = p[1], c = p[2], d = p[3], e = p[4];
    double sum = 0.0, worst = 0.0, kept = 0.0;
    for (int i = 0; i < n; ++i) {
      const double X = xc[i], Y = yc[i];
      const double algebraic = a * X * X + b * X * Y + c * Y * Y + d * X + e * Y - 1.0;
      const double gradient = std::hypot(2 * a * X + b * Y + d, b * X + 2 * c * Y + e);
      distance[i] = std::abs(algebraic) / std::max(gradient, 1e-12) * scale;
      if (w[i] != 0.0) {
        sum += distance[i] * distance[i];
        worst = std::max(worst, distance[i]);
        kept += 1.0;
      }
    }
    const double sigma = std::sqrt(sum / std::max(kept, 1.0));
    if (attempt == 1 || (refit_above > 0 && worst <= refit_above)) break;
    const double limit = std::max(reject, 3.0 * sigma);
    for (int i = 0; i < n; ++i)
      if (!(distance[i] <= limit)) w[i] = 0.0;
  }
  double sum = 0.0, kept = 0.0;
  for (int i = 0; i < n; ++i)
    if (w[i] != 0.0) {
      sum += distance[i] * distance[i];
      kept += 1.0;
    }
  // the conic in scaled coordinates x_n = T x, then C = T^T C_n T
  Conic Cn;
  Cn << p[0], p[1] / 2, p[3] / 2, p[1] / 2, p[2], p[4] / 2, p[3] / 2, p[4] / 2, -1.0;
  Eigen::Matrix3d T = Eigen::Matrix3d::Zero();
  T(0, 0) = T(1, 1) = 1.0 / scale;
  T(0, 2) = -mx / scale;
  T(1, 2) = -my / scale;
  T(2, 2) = 1.0;
  conic = T.transpose() * Cn * T;
  return kept < 6 ? kNaN : std::sqrt(sum / std::max(kept, 1.0));
}

Vec2 projective_centre(const Conic& outer, const Conic& inner) {
  const Eigen::PartialPivLU<Eigen::Matrix3d> lu(outer);
  if (!(std::abs(outer.determinant()) > 1e-300)) return Vec2::Constant(kNaN);
  const Eigen::Matrix3d M = lu.solve(inner);
  if (!M.allFinite()) return Vec2::Constant(kNaN);
  const Eigen::EigenSolver<Eigen::Matrix3d> eigen(M);
  if (eigen.info() != Eigen::Success) return Vec2::Constant(kNaN);
  const Eigen::Vector3d values = eigen.eigenvalues().real();
  const double total = values.sum();
  int simple = 0;  // the odd one: farthest from the mean
  for (int i = 1; i < 3; ++i)
    if (std::abs(3.0 * values[i] - total) > std::abs(3.0 * values[simple] - total)) simple = i;
  const Eigen::Vector3d v = eigen.eigenvectors().col(simple).real();
  return Vec2(v[0] / v[2], v[1] / v[2]);
}

bool ellipse_parameters(const Conic& C, Vec2& centre, Vec2& axes, double& angle) {
  const double a = C(0, 0), b = C(0, 1), c = C(1, 1), d = C(0, 2), e = C(1, 2), f = C(2, 2);
  const double det = a * c - b * b;
  const double x0 = (b * e - c * d) / det, y0 = (b * d - a * e) / det;
  const double scale = -1.0 / (f + d * x0 + e * y0);
  const double mean = 0.5 * (a + c) * scale, spread = std::hypot(0.5 * (a - c), b) * std::abs(scale);
  const double small = mean - spread, large = mean + spread;
  angle = 0.5 * std::atan2(2 * b * scale, (a - c) * scale) + 0.5 * kPi;
  if (angle > 0.5 * kPi) angle -= kPi;
  if (!(det > 0 && small > 0)) {
    centre.setConstant(kNaN);
    axes.setConstant(kNaN);
    return false;
  }
  centre << x0, y0;
  axes << 1.0 / std::sqrt(small), 1.0 / std::sqrt(large);
  return true;
}

Moments polygon_moments(const std::int32_t* xy, int n) {
  Moments m;
  if (n == 0) return m;
  double a00 = 0, a10 = 0, a01 = 0, a20 = 0, a11 = 0, a02 = 0;
  double xi_1 = xy[2 * (n - 1)], yi_1 = xy[2 * (n - 1) + 1];
  for (int i = 0; i < n; ++i) {  // Green's theorem over the edges (x_{i-1}, y_{i-1}) -> (x_i, y_i)
    const double xi = xy[2 * i], yi = xy[2 * i + 1];
    const double dxy = xi_1 * yi - xi * yi_1, xii_1 = xi_1 + xi, yii_1 = yi_1 + yi;
    a00 += dxy;
    a10 += dxy * xii_1;
    a01 += dxy * yii_1;
    a20 += dxy * (xi_1 * xii_1 + xi * xi);
    a11 += dxy * (xi_1 * (yii_1 + yi_1) + xi * (yii_1 + yi));
    a02 += dxy * (yi_1 * yii_1 + yi * yi);
    xi_1 = xi;
    yi_1 = yi;
  }
  if (!(std::abs(a00) > 1.1920928955078125e-07)) return m;  // FLT_EPSILON, as OpenCV
  const double sign = a00 > 0 ? 1.0 : -1.0;
  m.m00 = sign * a00 / 2;
  m.m10 = sign * a10 / 6;
  m.m01 = sign * a01 / 6;
  const double m20 = sign * a20 / 12, m11 = sign * a11 / 24, m02 = sign * a02 / 12;
  const double cx = m.m10 / m.m00, cy = m.m01 / m.m00;
  m.mu20 = m20 - m.m10 * cx;
  m.mu11 = m11 - m.m10 * cy;
  m.mu02 = m02 - m.m01 * cy;
  return m;
}

namespace {

/// The conic of a filled region's ellipse from its centroid and second moments, axes grown by ``grow``.
Conic conic_from_moments(const Vec2& centre, double c20, double c11, double c02, double grow) {
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix2d> eigen((Eigen::Matrix2d() << c20, c11, c11, c02).finished());
  Eigen::Vector2d axes;
  for (int i = 0; i < 2; ++i) axes[i] = std::max(2.0 * std::sqrt(std::max(eigen.eigenvalues()[i], 1e-6)) + grow, 0.5);
  const Eigen::Matrix2d Q = eigen.eigenvectors() * axes.cwiseInverse().cwiseAbs2().asDiagonal() *
                            eigen.eigenvectors().transpose();
  Conic C;
  C.topLeftCorner<2, 2>() = Q;
  const Vec2 b = -Q * centre;
  C.topRightCorner<2, 1>() = b;
  C.bottomLeftCorner<1, 2>() = b.transpose();
  C(2, 2) = centre.dot(Q * centre) - 1.0;
  return C;
}

/// The ellipses refitted to edge points in undistorted normalised coordinates; the exact centre mapped
/// back to pixels (kept when that fails).
void undistorted_fit(const Camera& camera, const double (*x)[kRays], const double (*y)[kRays],
                     const bool (*valid)[kRays], Conic& outer_n, Conic& inner_n, Vec2& centre) {
  double xn[2][kRays], yn[2][kRays];
  for (int edge = 0; edge < 2; ++edge)
    for (int ray = 0; ray < kRays; ++ray) {
      const Vec2 n = camera.normalised(Vec2(x[edge][ray], y[edge][ray]));
      xn[edge][ray] = n.x();
      yn[edge][ray] = n.y();
    }
  for (int edge = 0; edge < 2; ++edge)
    fit_conic(xn[edge], yn[edge], valid[edge], kRays, 0.5 / camera.fx, 0.0, edge == 0 ? outer_n : inner_n);
  const Vec2 centre_n = projective_centre(outer_n, inner_n);
  Vec2 pixel;
  Eigen::Matrix<double, 2, 3> J;
  camera.project(Vec3(centre_n.x(), centre_n.y(), 1.0), pixel, J);
  if (pixel.allFinite()) centre = pixel;
}

}  // namespace

void ring_candidates(const std::vector<const std::int32_t*>& contours, const std::vector<int>& lengths,
                     const std::vector<int>& parents, double scale, const Vec2& offset, double min_diameter_px,
                     double max_diameter_px, double ratio, Candidates& out) {
  const double d_min = min_diameter_px / scale, d_max = max_diameter_px / scale, r = ratio;
  const double low_ratio = 0.3 * r * r, high_ratio = std::min(2.5 * r * r, 0.9);
  std::vector<std::array<double, 10>> rows;
  for (std::size_t hole = 0; hole < contours.size(); ++hole) {
    const int parent = parents[hole];
    if (parent < 0) continue;
    const double lh = lengths[hole], lp = lengths[parent];
    if (!(lh >= std::max(0.5 * kPi * r * d_min, 4.0) && lp >= 0.5 * kPi * d_min && lp <= 1.5 * kPi * d_max &&
          lh >= 0.4 * r * lp && lh <= std::min(2.0 * r, 0.95) * lp + 4))
      continue;
    const Moments mo = polygon_moments(contours[parent], lengths[parent]);
    const Moments mi = polygon_moments(contours[hole], lengths[hole]);
    if (mo.m00 <= 0 || mi.m00 <= 0 || !(low_ratio <= mi.m00 / mo.m00 && mi.m00 / mo.m00 <= high_ratio)) continue;
    const double xo = mo.m10 / mo.m00, yo = mo.m01 / mo.m00, xi = mi.m10 / mi.m00, yi = mi.m01 / mi.m00;
    const double a20 = mo.mu20 / mo.m00, a11 = mo.mu11 / mo.m00, a02 = mo.mu02 / mo.m00;
    const double smallest = 0.5 * (a20 + a02) - std::hypot(0.5 * (a20 - a02), a11);
    const double minor = 2.0 * std::sqrt(std::max(smallest, 0.0));
    if (minor < 0.25 * d_min || std::hypot(xo - xi, yo - yi) > 0.25 * minor + 1.0) continue;
    // a filled ellipse's area is 4 pi sqrt(det C): rings and their holes fill theirs
    const double fill = mo.m00 / (4 * kPi * std::sqrt(std::max(a20 * a02 - a11 * a11, 1e-12)));
    if (!(0.8 < fill && fill < 1.2)) continue;
    rows.push_back({xo, yo, a20, a11, a02, xi, yi, mi.mu20 / mi.m00, mi.mu11 / mi.m00, mi.mu02 / mi.m00});
  }
  const int k = static_cast<int>(rows.size());
  out.centres.resize(k, 2);
  out.outer.resize(k);
  out.inner.resize(k);
  const double s2 = scale * scale;
  for (int i = 0; i < k; ++i) {
    const auto& m = rows[i];
    const Vec2 co = Vec2(m[0], m[1]) * scale + offset, ci = Vec2(m[5], m[6]) * scale + offset;
    out.centres.row(i) = co.transpose();
    // contours run through the dark pixels along each edge: the edges lie half a pixel beyond
    out.outer[i] = conic_from_moments(co, m[2] * s2, m[3] * s2, m[4] * s2, 0.5 * scale);
    out.inner[i] = conic_from_moments(ci, m[7] * s2, m[8] * s2, m[9] * s2, -0.5 * scale);
  }
}

void measure_rings(const GreyImage& image, const RowMatrix& centres_in, const std::vector<Conic>& outer_in,
                   const std::vector<Conic>& inner_in, const RowMatrix& radii, int passes, const RingOptions& options,
                   const Camera* camera, RingMeasurement& out) {
  const int k = static_cast<int>(centres_in.rows());
  out.centres = centres_in;
  out.outer = outer_in;
  out.inner = inner_in;
  out.outer_n.assign(camera && !camera->distortion_free() ? k : 0, Conic::Zero());
  out.inner_n = out.outer_n;
  out.quality.resize(k);
  out.thresholds.resize(k);
  out.blur.resize(k);
  out.edge_radii.resize(k, 2 * kRays);
  out.ok.assign(k, false);
  const double root_2pi = std::sqrt(2 * kPi);
  for (int ring = 0; ring < k; ++ring) {
    Vec2 centre = centres_in.row(ring).transpose();
    Conic conics[2] = {outer_in[ring], inner_in[ring]};
    double r_outer[kRays], r_inner[kRays], rms[2] = {kNaN, kNaN}, blur_variance = 0.0;
    Edges edges;
    const bool given = radii.rows() == 2 * k;
    for (int pass = 0; pass < passes; ++pass) {
      for (int ray = 0; ray < kRays; ++ray) {
        if (given && pass == 0) {
          r_outer[ray] = radii(ring, ray);
          r_inner[ray] = radii(k + ring, ray);
        } else {
          r_outer[ray] = ellipse_radius(conics[0], centre, kDirections.dx[ray], kDirections.dy[ray]);
          r_inner[ray] = ellipse_radius(conics[1], centre, kDirections.dx[ray], kDirections.dy[ray]);
        }
      }
      sample_edges(image, centre, r_outer, r_inner, options.min_contrast, edges);
      blur_variance = deblur(edges, centre, conics);
      for (int edge = 0; edge < 2; ++edge)
        rms[edge] = fit_conic(edges.x[edge], edges.y[edge], edges.valid[edge], kRays, 0.5, 0.5, conics[edge]);
      const Vec2 moved = projective_centre(conics[0], conics[1]);
      const double shift = (moved - centre).norm();
      if (moved.allFinite()) centre = moved;
      if (!(shift > 0.3)) break;  // NaN too: as numpy's any(shift > 0.3)
    }
    Vec2 e[2], axes[2];
    double angle;
    ellipse_parameters(conics[0], e[0], axes[0], angle);
    ellipse_parameters(conics[1], e[1], axes[1], angle);
    int count[2] = {0, 0};
    double level_sum = 0.0, weight_sum = 0.0, blur_sum = 0.0;
    for (int ray = 0; ray < kRays; ++ray) {
      count[0] += edges.valid[0][ray];
      count[1] += edges.valid[1][ray];
      if (edges.valid[0][ray] || edges.valid[1][ray]) {
        level_sum += edges.level[0][ray] + edges.level[1][ray];
        weight_sum += 1.0;
      }
      if (edges.valid[0][ray]) blur_sum += edges.contrast[0][ray] / (edges.slope[0][ray] * root_2pi);
      out.edge_radii(ring, ray) = edges.radius[0][ray];
      out.edge_radii(ring, kRays + ray) = edges.radius[1][ray];
    }
    // per ring: fit residual / size, ratio error, off-centre, shape mismatch (all small for a ring); a
    // blurred ring is not an ellipse any more: the fit tolerance grows with its measured blur
    const double fit = std::fmax(rms[0] / axes[0][1], rms[1] / (axes[1][1] + 1.0));
    const double fit_tolerance = options.max_fit_error * (1.0 + std::clamp(blur_variance, 0.0, 16.0) / kBlurFitPx2);
    const double ratio_error =
        std::abs(std::sqrt(axes[1].prod() / axes[0].prod()) / options.ratio - 1.0);
    const double offcentre = (e[0] - e[1]).norm() / axes[0][1];
    const double shape = std::abs(axes[1][1] / axes[1][0] - axes[0][1] / axes[0][0]);
    const double fraction = static_cast<double>(std::min(count[0], count[1])) / kRays;
    const bool blurred = blur_variance > kBlurCorrectionPx2;
    const double needed = blurred ? std::max(options.min_edge_fraction, 0.9) : options.min_edge_fraction;
    out.ok[ring] = fraction >= needed && fit <= fit_tolerance && ratio_error <= options.ratio_tolerance &&
                   offcentre <= (blurred ? 0.5 : 1.0) * options.max_offcentre && shape <= options.max_shape_mismatch &&
                   2 * axes[0][0] <= options.max_diameter_px && centre.x() >= 0 && centre.y() >= 0 &&
                   centre.x() <= image.width - 1 && centre.y() <= image.height - 1;
    double agreement = std::clamp(1.0 - fit / fit_tolerance, 0.0, 1.0);
    agreement *= std::clamp(1.0 - ratio_error / options.ratio_tolerance, 0.0, 1.0);
    const double quality = (count[0] * count[1] / double(kRays * kRays)) * std::sqrt(agreement);
    out.quality[ring] = quality > 0 ? quality : 0.0;  // NaN too
    out.thresholds[ring] = level_sum / (2.0 * weight_sum);
    out.blur[ring] = blur_sum / std::max(count[0], 1);
    out.outer[ring] = conics[0];
    out.inner[ring] = conics[1];
    if (camera && !camera->distortion_free())
      undistorted_fit(*camera, edges.x, edges.y, edges.valid, out.outer_n[ring], out.inner_n[ring], centre);
    out.centres.row(ring) = centre.transpose();
  }
}

}  // namespace vvstrack

// ---------------------------------------------------------------------------------------------------
// Rings smeared by motion blur (see RingDetector._measure_blurred)

namespace vvstrack {

namespace {

constexpr int kProfile = 96;           // samples per ray of a blurred ring's profile, centre to pad
constexpr double kProfileStepPx = 0.5; // their spacing, coarser only for rings over 60 px across
constexpr double kCrossingMargin = 0.1;  // a crossing needs the profile this share of the contrast beyond mid-grey
constexpr double kHoleContrast = 0.15;   // a smeared white centre must be lighter than the band by this share

/// One blurred ring's edges along the rays (rows 0: outer, 1: inner) and its levels.
struct BlurredEdges {
  double x[2][kRays], y[2][kRays], radius[2][kRays], width[2][kRays];
  bool valid[2][kRays];
  bool weak[kRays];  ///< inner crossings of a lower grey level (the white centre smeared below the mid-grey)
  double dark = kNaN, light = kNaN;
};

/// Linear interpolation of a profile sampled every ``step`` at ``s`` (clamped to its ends).
double profile_at(const double* profile, int n, double step, double s) {
  const double f = std::clamp(s / step, 0.0, n - 1.000001);
  const int j = static_cast<int>(f);
  return profile[j] + (f - j) * (profile[j + 1] - profile[j]);
}

/// The edges of a ring blurred along one direction: per ray, the crossings of the ring's own mid-grey
/// (between the darkest of its band and the lightest of its pad, over all rays) found walking from the
/// band's darkest point outwards and inwards, and the ramp's width there (contrast / slope); a ray whose
/// profile does not pass the mid-grey by a margin on both sides has no edge there. Returns false when the
/// levels are not those of a ring (contrast under ``min_contrast``, too few rays in the image).
bool blurred_edges(const GreyImage& image, const Vec2& centre, const double* r_outer, const double* r_inner,
                   double min_contrast, BlurredEdges& edges) {
  thread_local std::vector<double> profiles;
  profiles.resize(kRays * kProfile);
  int n[kRays], darkest[kRays];
  double step[kRays], band_min[kRays], pad_max[kRays], centre_max[kRays];
  bool inside[kRays];
  double lows[kRays], highs[kRays];
  int m = 0;
  for (int ray = 0; ray < kRays; ++ray) {
    const double dx = kDirections.dx[ray], dy = kDirections.dy[ray];
    const double ro = r_outer[ray], ri = r_inner[ray];
    for (int edge = 0; edge < 2; ++edge) edges.valid[edge][ray] = false;
    edges.weak[ray] = false;
    inside[ray] = false;
    if (!(ro > ri && ri > 0 && std::isfinite(ro))) continue;
    const double reach = ro + std::max(0.5 * ro, 4.0);  // over the ring's light pad
    n[ray] = std::min(kProfile, static_cast<int>(std::ceil(reach / kProfileStepPx)) + 1);
    step[ray] = reach / (n[ray] - 1);
    const double x_last = centre.x() + reach * dx, y_last = centre.y() + reach * dy;
    if (!(x_last >= 0 && y_last >= 0 && x_last < image.width - 1 && y_last < image.height - 1 && centre.x() >= 0 &&
          centre.y() >= 0 && centre.x() < image.width - 1 && centre.y() < image.height - 1))
      continue;
    inside[ray] = true;
    double* p = &profiles[ray * kProfile];
    for (int s = 0; s < n[ray]; ++s) p[s] = image.inside(centre.x() + s * step[ray] * dx, centre.y() + s * step[ray] * dy);
    const int first = std::clamp(static_cast<int>(ri / step[ray]), 1, n[ray] - 2);
    const int last = std::clamp(static_cast<int>(std::ceil(ro / step[ray])), first, n[ray] - 2);
    darkest[ray] = first;
    for (int s = first; s <= last; ++s)
      if (p[s] < p[darkest[ray]]) darkest[ray] = s;
    band_min[ray] = p[darkest[ray]];
    pad_max[ray] = *std::max_element(p + darkest[ray], p + n[ray]);
    centre_max[ray] = *std::max_element(p, p + darkest[ray] + 1);
    lows[m] = band_min[ray];
    highs[m] = pad_max[ray];
    ++m;
  }
  if (m < kRays / 2) return false;
  // the band's dark and the pad's light are reached where the blur runs along the edges (a quarter of
  // the rays at least): the darkest and the lightest quartiles' boundaries
  std::nth_element(lows, lows + m / 4, lows + m);
  std::nth_element(highs, highs + (3 * m) / 4, highs + m);
  edges.dark = lows[m / 4];
  edges.light = highs[(3 * m) / 4];
  const double contrast = edges.light - edges.dark;
  if (!(contrast >= min_contrast)) return false;
  const double mid = 0.5 * (edges.dark + edges.light), margin = kCrossingMargin * contrast;
  for (int ray = 0; ray < kRays; ++ray) {
    if (!inside[ray] || !(band_min[ray] <= mid - margin)) continue;
    const double* p = &profiles[ray * kProfile];
    const double h = step[ray];
    for (int edge = 0; edge < 2; ++edge) {
      // a white centre smeared below the mid-grey everywhere on this ray is still lighter than the band:
      // its crossing of the mid-grey between the two (the same on the opposite ray of a symmetric ring)
      // is no edge but keeps the centre of symmetry (kept apart: no size from it)
      double level = mid;
      if (edge == 1 && !(centre_max[ray] >= mid + margin)) {
        if (!(centre_max[ray] - band_min[ray] >= kHoleContrast * contrast)) continue;
        level = 0.5 * (centre_max[ray] + band_min[ray]);
        edges.weak[ray] = true;
      } else if (!((edge == 0 ? pad_max[ray] : centre_max[ray]) >= mid + margin)) {
        continue;
      }
      const int direction = edge == 0 ? 1 : -1;  // outwards to the pad, inwards to the centre
      int j = darkest[ray];
      while (j + direction >= 0 && j + direction < n[ray] && p[j + direction] < level) j += direction;
      const int k = j + direction;
      if (k < 0 || k >= n[ray]) continue;
      const double s = h * (j + direction * (level - p[j]) / (p[k] - p[j]));
      const double slope = direction * (profile_at(p, n[ray], h, s + 1.0) - profile_at(p, n[ray], h, s - 1.0)) / 2.0;
      if (!(slope > 0) || !(s > 0)) continue;
      edges.valid[edge][ray] = true;
      edges.radius[edge][ray] = s;
      edges.width[edge][ray] = contrast / slope;
    }
  }
  return true;
}

/// The blur covariance S (xx, xy, yy) fitted to the edges' ramp widths: n^T S n = w_n^2 / 12 with w_n the
/// width along the edge's normal n (from the fitted ellipses, rays from ``origin``). A box of length L
/// along d gives L^2 d d^T / 12, the optics an isotropic part.
Eigen::Vector3d blurred_covariance(const BlurredEdges& edges, const Vec2& origin, const Conic* conics) {
  Eigen::Matrix3d normal = 1e-9 * Eigen::Matrix3d::Identity();
  Eigen::Vector3d rhs = Eigen::Vector3d::Zero();
  for (int edge = 0; edge < 2; ++edge) {
    const Conic& C = conics[edge];
    for (int ray = 0; ray < kRays; ++ray) {
      if (!edges.valid[edge][ray] || (edge == 1 && edges.weak[ray])) continue;
      const double dx = kDirections.dx[ray], dy = kDirections.dy[ray], r = edges.radius[edge][ray];
      const double x = origin.x() + r * dx, y = origin.y() + r * dy;
      double gx = C(0, 0) * x + C(0, 1) * y + C(0, 2), gy = C(1, 0) * x + C(1, 1) * y + C(1, 2);
      const double norm = std::hypot(gx, gy);
      if (!(norm > 0)) continue;
      gx /= norm;
      gy /= norm;
      const double w = edges.width[edge][ray] * std::abs(gx * dx + gy * dy);
      const Eigen::Vector3d basis(gx * gx, 2 * gx * gy, gy * gy);
      normal += basis * basis.transpose();
      rhs += basis * (w * w / 12.0);
    }
  }
  return normal.partialPivLu().solve(rhs);
}

/// The centre of symmetry of one edge's crossings. Rays come in opposite pairs from ``centre``; the chord
/// through c along u of a curve symmetric about e has its midpoint at c + u u^T (e - c) (exact for a
/// circle, nearly so for an ellipse: the passes iterate to the fixed point, where every chord through e
/// has its midpoint at e), so e - c solves sum(u u^T) (e - c) = the sum of the midpoints' offsets. A
/// symmetric blur keeps the curve symmetric about the same point, however it distorts it (weighting the
/// chords by the last fit's shape did worse: the blur's stadium is no ellipse). Returns the number of
/// pairs (NaN centre under ``min_pairs``).
int symmetry_centre(const BlurredEdges& edges, int edge, const Vec2& centre, int min_pairs, Vec2& out) {
  Eigen::Matrix2d A = Eigen::Matrix2d::Zero();
  Eigen::Vector2d b = Eigen::Vector2d::Zero();
  int pairs = 0;
  for (int ray = 0; ray < kRays / 2; ++ray) {
    if (!(edges.valid[edge][ray] && edges.valid[edge][ray + kRays / 2])) continue;
    const Eigen::Vector2d u(kDirections.dx[ray], kDirections.dy[ray]);
    A += u * u.transpose();
    b += 0.5 * (edges.radius[edge][ray] - edges.radius[edge][ray + kRays / 2]) * u;
    ++pairs;
  }
  out = pairs >= min_pairs ? Vec2(centre + A.ldlt().solve(b)) : Vec2::Constant(kNaN);
  return pairs;
}

/// The centred ellipse (conic of centred_ellipse's form) with its quadratic part times ``factor``, centred on ``e``.
Conic scaled_about(const Conic& conic, double factor, const Vec2& e) {
  const Eigen::Matrix2d Q = conic.topLeftCorner<2, 2>() * factor;
  Conic out;
  out.topLeftCorner<2, 2>() = Q;
  const Eigen::Vector2d b = -Q * e;
  out.topRightCorner<2, 1>() = b;
  out.bottomLeftCorner<1, 2>() = b.transpose();
  out(2, 2) = e.dot(Q * e) - 1.0;
  return out;
}

/// The ellipse centred on ``e`` fitted to one edge's crossings ((p - e)^T Q (p - e) = 1, linear in Q);
/// returns the RMS geometric distance of the points (NaN when Q is no ellipse or under 6 points).
double centred_ellipse(const BlurredEdges& edges, int edge, const Vec2& centre, const Vec2& e, Conic& conic) {
  Eigen::Matrix3d normal = 1e-12 * Eigen::Matrix3d::Identity();
  Eigen::Vector3d rhs = Eigen::Vector3d::Zero();
  int n = 0;
  for (int ray = 0; ray < kRays; ++ray) {
    if (!edges.valid[edge][ray]) continue;
    const double r = edges.radius[edge][ray];
    const double x = centre.x() + r * kDirections.dx[ray] - e.x(), y = centre.y() + r * kDirections.dy[ray] - e.y();
    const Eigen::Vector3d phi(x * x, 2 * x * y, y * y);
    normal += phi * phi.transpose();
    rhs += phi;
    ++n;
  }
  const Eigen::Vector3d q = normal.ldlt().solve(rhs);
  Eigen::Matrix2d Q;
  Q << q[0], q[1], q[1], q[2];
  if (!(n >= 6 && q[0] > 0 && Q.determinant() > 0)) return kNaN;
  double sum = 0.0;
  for (int ray = 0; ray < kRays; ++ray) {
    if (!edges.valid[edge][ray]) continue;
    const double r = edges.radius[edge][ray];
    const Eigen::Vector2d p(centre.x() + r * kDirections.dx[ray] - e.x(), centre.y() + r * kDirections.dy[ray] - e.y());
    const double distance = (p.dot(Q * p) - 1.0) / (2.0 * (Q * p).norm());
    sum += distance * distance;
  }
  conic.topLeftCorner<2, 2>() = Q;
  const Eigen::Vector2d b = -Q * e;
  conic.topRightCorner<2, 1>() = b;
  conic.bottomLeftCorner<1, 2>() = b.transpose();
  conic(2, 2) = e.dot(Q * e) - 1.0;
  return std::sqrt(sum / n);
}

}  // namespace

void measure_blurred_rings(const GreyImage& image, const RowMatrix& centres_in, const std::vector<Conic>& outer_in,
                           const std::vector<Conic>& inner_in, int passes, const RingOptions& options,
                           const Camera* camera, BlurredRingMeasurement& out) {
  const int k = static_cast<int>(centres_in.rows());
  const double rho2 = options.ratio * options.ratio;
  out.centres = centres_in;
  out.outer = outer_in;
  out.inner = inner_in;
  out.outer_n.assign(camera && !camera->distortion_free() ? k : 0, Conic::Zero());
  out.inner_n = out.outer_n;
  out.quality.setZero(k);
  out.thresholds.setConstant(k, kNaN);
  out.blur.setZero(k);
  out.motion.setZero(k, 2);
  out.tests.setConstant(k, 5, kNaN);
  out.edge_radii.setZero(k, 2 * kRays);
  out.ok.assign(k, false);
  for (int ring = 0; ring < k; ++ring) {
    Vec2 centre = centres_in.row(ring).transpose();
    Conic conics[2] = {outer_in[ring], inner_in[ring]};
    double rms[2] = {kNaN, kNaN};
    int pairs[2] = {0, 0};
    Vec2 e[2];
    BlurredEdges edges;
    Vec2 origin = centre;  // where the rays of the last pass start
    bool measured = false;
    for (int pass = 0; pass < passes; ++pass) {
      origin = centre;
      double r_outer[kRays], r_inner[kRays];
      for (int ray = 0; ray < kRays; ++ray) {
        r_outer[ray] = ellipse_radius(conics[0], centre, kDirections.dx[ray], kDirections.dy[ray]);
        r_inner[ray] = ellipse_radius(conics[1], centre, kDirections.dx[ray], kDirections.dy[ray]);
      }
      measured = blurred_edges(image, centre, r_outer, r_inner, options.min_contrast, edges);
      if (!measured) break;
      // each edge's centre of symmetry; the circles' common centre from the two, as perspective moves an
      // ellipse's centre from the projected centre by a shift proportional to the circle's area (exact to
      // 1e-4 px on rings of 22-40 px seen up to 60 degrees from face-on)
      pairs[0] = symmetry_centre(edges, 0, centre, kRays / 6, e[0]);
      pairs[1] = symmetry_centre(edges, 1, centre, kRays / 8, e[1]);
      const Vec2 moved = (e[1] - rho2 * e[0]) / (1.0 - rho2);
      if (!moved.allFinite()) {
        measured = false;
        break;
      }
      for (int edge = 0; edge < 2; ++edge) rms[edge] = centred_ellipse(edges, edge, centre, e[edge], conics[edge]);
      const double shift = (moved - centre).norm();
      centre = moved;
      if (!std::isfinite(rms[0])) {
        measured = false;
        break;
      }
      // a white centre smeared into a grey bar gives crossings on two nearly straight sides: no ellipse
      if (!std::isfinite(rms[1])) conics[1] = scaled_about(conics[0], 1.0 / rho2, e[1]);
      if (!(shift > 0.05)) break;
    }
    out.tests(ring, 3) = pairs[0];
    out.tests(ring, 4) = pairs[1];
    if (!measured) continue;
    Vec2 ellipse_centre[2], axes[2];
    double angle;
    const bool ellipses = ellipse_parameters(conics[0], ellipse_centre[0], axes[0], angle) &
                          ellipse_parameters(conics[1], ellipse_centre[1], axes[1], angle);
    int count[2] = {0, 0};
    for (int ray = 0; ray < kRays; ++ray) {
      for (int edge = 0; edge < 2; ++edge) {
        count[edge] += edges.valid[edge][ray];
        // the next frame starts from the crossings, or the fitted ellipse where a ray has none
        const double r = edges.valid[edge][ray]
                             ? edges.radius[edge][ray]
                             : ellipse_radius(conics[edge], origin, kDirections.dx[ray], kDirections.dy[ray]);
        out.edge_radii(ring, edge * kRays + ray) = r;
      }
    }
    // the blur: S's anisotropic part is the box's L^2 d d^T / 12, its isotropic part the optics'
    const Eigen::Vector3d S = blurred_covariance(edges, origin, conics);
    const double mean = 0.5 * (S[0] + S[2]), spread = std::hypot(0.5 * (S[0] - S[2]), S[1]);
    const double length = std::sqrt(24.0 * spread), direction = 0.5 * std::atan2(2.0 * S[1], S[0] - S[2]);
    const double fit = std::isfinite(rms[1]) ? std::fmax(rms[0] / axes[0][1], rms[1] / (axes[1][1] + 1.0))
                                             : rms[0] / axes[0][1];
    const double fit_tolerance = options.max_fit_error * (1.0 + std::clamp(mean + spread, 0.0, 16.0) / kBlurFitPx2);
    const double ratio_error = std::abs(std::sqrt(axes[1].prod() / axes[0].prod()) / options.ratio - 1.0);
    const double offcentre = (e[0] - e[1]).norm() / axes[0][1];
    // the blur stretches the outer edge along d and squeezes the inner one across it: their shapes
    // differ (no shape test), but their centres of symmetry stay together (half the usual tolerance)
    int weak = 0;
    for (int ray = 0; ray < kRays; ++ray) weak += edges.valid[1][ray] && edges.weak[ray];
    const bool sized = std::isfinite(rms[1]) && 2 * weak <= count[1];  // the inner edge mostly at mid-grey
    out.ok[ring] = ellipses && fit <= fit_tolerance && (!sized || ratio_error <= options.ratio_tolerance) &&
                   offcentre <= 0.5 * options.max_offcentre && 2 * axes[0][0] <= options.max_diameter_px &&
                   centre.x() >= 0 && centre.y() >= 0 && centre.x() <= image.width - 1 &&
                   centre.y() <= image.height - 1;
    if (!sized) conics[1] = scaled_about(conics[0], 1.0 / rho2, e[1]);  // the design's inner edge
    double agreement = std::clamp(1.0 - fit / fit_tolerance, 0.0, 1.0);
    if (sized) agreement *= std::clamp(1.0 - ratio_error / options.ratio_tolerance, 0.0, 1.0);
    const double quality = (count[0] * count[1] / double(kRays * kRays)) * std::sqrt(agreement);
    out.quality[ring] = quality > 0 ? quality : 0.0;
    out.tests.row(ring) << fit / fit_tolerance, ratio_error / options.ratio_tolerance,
        offcentre / (0.5 * options.max_offcentre), pairs[0], pairs[1];
    out.thresholds[ring] = 0.5 * (edges.dark + edges.light);
    out.blur[ring] = std::sqrt(std::max(mean - spread, 0.0));
    out.motion.row(ring) << length * std::cos(direction), length * std::sin(direction);
    out.outer[ring] = conics[0];
    out.inner[ring] = conics[1];
    for (int edge = 0; edge < 2; ++edge)
      for (int ray = 0; ray < kRays; ++ray) {
        const double r = edges.valid[edge][ray] ? edges.radius[edge][ray] : 0.0;
        edges.x[edge][ray] = origin.x() + r * kDirections.dx[ray];
        edges.y[edge][ray] = origin.y() + r * kDirections.dy[ray];
      }
    if (camera && !camera->distortion_free())
      undistorted_fit(*camera, edges.x, edges.y, edges.valid, out.outer_n[ring], out.inner_n[ring], centre);
    out.centres.row(ring) = centre.transpose();
  }
}

}  // namespace vvstrack
