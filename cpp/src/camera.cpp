// Pinhole projection with OpenCV's plumb_bob, rational_polynomial and equidistant (fisheye) models.
#include <cmath>
#include <limits>
#include <stdexcept>

#include "vvstrack/core.hpp"

namespace vvstrack {

Camera::Camera(double fx_, double fy_, double cx_, double cy_, double skew_, Distortion model_,
               const std::vector<double>& coefficients, const std::vector<double>& std_)
    : fx(fx_), fy(fy_), cx(cx_), cy(cy_), skew(skew_), model(model_) {
  const std::size_t size = model == Distortion::PlumbBob ? 5 : model == Distortion::RationalPolynomial ? 8 : 4;
  if (coefficients.size() > size) throw std::invalid_argument("camera: too many distortion coefficients");
  if (!(fx > 0 && fy > 0)) throw std::invalid_argument("camera: focal lengths must be positive");
  bool any = false;
  for (std::size_t i = 0; i < coefficients.size(); ++i) {
    k[i] = coefficients[i];
    any = any || coefficients[i] != 0.0;
  }
  distortion_free_ = model != Distortion::Equidistant && !any;
  const int n = n_intrinsics();
  if (std_.size() > static_cast<std::size_t>(n))
    throw std::invalid_argument("camera: more intrinsics standard deviations than intrinsics");
  intrinsics_std.setZero(n);
  for (std::size_t i = 0; i < std_.size(); ++i) {
    if (!(std_[i] >= 0.0 && std::isfinite(std_[i])))
      throw std::invalid_argument("camera: intrinsics standard deviations must be finite and non-negative");
    intrinsics_std[static_cast<Eigen::Index>(i)] = std_[i];
    uncertain_ = uncertain_ || std_[i] > 0.0;
  }
}

int Camera::n_intrinsics() const {
  return 4 + (model == Distortion::PlumbBob ? 5 : model == Distortion::RationalPolynomial ? 8 : 4);
}

bool Camera::intrinsics_jacobian(const Vec3& P, IntrinsicsJacobian& B) const {
  const int n = n_intrinsics();
  B.setZero(2, n);
  if (!(P.z() > 0.0)) {
    B.setConstant(std::numeric_limits<double>::quiet_NaN());
    return false;
  }
  const double x = P.x() / P.z(), y = P.y() / P.z();
  double xd, yd;
  Eigen::Matrix2d D;
  distort(x, y, xd, yd, D);
  // u = fx xd + skew yd + cx, v = fy yd + cy
  B(0, 0) = xd;
  B(1, 1) = yd;
  B(0, 2) = 1.0;
  B(1, 3) = 1.0;
  // d(xd, yd) / d coefficient, then through (fx, skew; 0, fy)
  Eigen::Matrix<double, 2, Eigen::Dynamic, 0, 2, kMaxIntrinsics> d(2, n - 4);
  d.setZero();
  if (model == Distortion::Equidistant) {
    const double r = std::sqrt(x * x + y * y), theta = std::atan(r), t2 = theta * theta;
    const double s = r < 1e-12 ? 1.0 : theta / r;  // theta_d = theta (1 + k1 t^2 + ...), xd = theta_d / r x
    double power = t2;
    for (int i = 0; i < 4; ++i, power *= t2) {
      d(0, i) = s * power * x;
      d(1, i) = s * power * y;
    }
  } else {
    const double r2 = x * x + y * y, xy = x * y;
    double denominator = 1.0, numerator = 1.0 + r2 * (k[0] + r2 * (k[1] + r2 * k[4]));
    if (model == Distortion::RationalPolynomial) denominator = 1.0 + r2 * (k[5] + r2 * (k[6] + r2 * k[7]));
    const double r4 = r2 * r2, r6 = r4 * r2;
    const double radial[3] = {r2 / denominator, r4 / denominator, r6 / denominator};  // d radial / d k1, k2, k3
    d(0, 0) = x * radial[0];
    d(1, 0) = y * radial[0];
    d(0, 1) = x * radial[1];
    d(1, 1) = y * radial[1];
    d(0, 2) = 2 * xy;  // p1
    d(1, 2) = r2 + 2 * y * y;
    d(0, 3) = r2 + 2 * x * x;  // p2
    d(1, 3) = 2 * xy;
    d(0, 4) = x * radial[2];
    d(1, 4) = y * radial[2];
    if (model == Distortion::RationalPolynomial) {
      const double q = numerator / (denominator * denominator);  // d radial / d k4.. = -num / den^2 r2^i
      const double powers[3] = {r2, r4, r6};
      for (int i = 0; i < 3; ++i) {
        d(0, 5 + i) = -x * q * powers[i];
        d(1, 5 + i) = -y * q * powers[i];
      }
    }
  }
  B.row(0).tail(n - 4) = fx * d.row(0) + skew * d.row(1);
  B.row(1).tail(n - 4) = fy * d.row(1);
  return true;
}

void Camera::distort(double x, double y, double& xd, double& yd, Eigen::Matrix2d& D) const {
  if (distortion_free_) {
    xd = x;
    yd = y;
    D.setIdentity();
    return;
  }
  if (model == Distortion::Equidistant) {
    const double k1 = k[0], k2 = k[1], k3 = k[2], k4 = k[3];
    const double r2 = x * x + y * y, r = std::sqrt(r2), theta = std::atan(r), t2 = theta * theta;
    const double poly = 1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)));
    const double dpoly = 1.0 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)));
    double s, g;  // theta_d / r and (ds/dr) / r
    if (r < 1e-8) {
      s = 1.0;
      g = 2.0 * (k1 - 1.0 / 3.0);
    } else {
      s = theta * poly / r;
      g = (dpoly / (1.0 + r2) * r - theta * poly) / (r * r) / r;
    }
    D << s + g * x * x, g * x * y, g * x * y, s + g * y * y;
    xd = s * x;
    yd = s * y;
  } else {
    const double k1 = k[0], k2 = k[1], p1 = k[2], p2 = k[3], k3 = k[4];
    const double r2 = x * x + y * y;
    const double numerator = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
    const double dnumerator = k1 + r2 * (2 * k2 + r2 * 3 * k3);
    double radial = numerator, dradial = dnumerator;
    if (model == Distortion::RationalPolynomial) {
      const double k4 = k[5], k5 = k[6], k6 = k[7];
      const double denominator = 1.0 + r2 * (k4 + r2 * (k5 + r2 * k6));
      const double ddenominator = k4 + r2 * (2 * k5 + r2 * 3 * k6);
      radial = numerator / denominator;
      dradial = (dnumerator * denominator - numerator * ddenominator) / (denominator * denominator);
    }
    const double xy = x * y;
    xd = x * radial + 2 * p1 * xy + p2 * (r2 + 2 * x * x);
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * xy;
    const double off = 2 * xy * dradial + 2 * p1 * x + 2 * p2 * y;
    D << radial + 2 * x * x * dradial + 2 * p1 * y + 6 * p2 * x, off, off,
        radial + 2 * y * y * dradial + 6 * p1 * y + 2 * p2 * x;
  }
}

Vec2 Camera::normalised(const Vec2& pixel, int iterations) const {
  const double yd = (pixel.y() - cy) / fy, xd = (pixel.x() - cx - skew * yd) / fx;
  if (distortion_free_) return Vec2(xd, yd);
  double x = xd, y = yd;
  for (int i = 0; i < iterations; ++i) {
    double fxd, fyd;
    Eigen::Matrix2d D;
    distort(x, y, fxd, fyd, D);
    const double rx = fxd - xd, ry = fyd - yd;
    const double det = D(0, 0) * D(1, 1) - D(0, 1) * D(1, 0);
    const double dx = (D(1, 1) * rx - D(0, 1) * ry) / det, dy = (D(0, 0) * ry - D(1, 0) * rx) / det;
    x -= dx;
    y -= dy;
    if (!(std::abs(dx) + std::abs(dy) >= 1e-13)) break;
  }
  return Vec2(x, y);
}

bool Camera::project(const Vec3& P, Vec2& uv, Eigen::Matrix<double, 2, 3>& J) const {
  const double Z = P.z();
  if (!(Z > 0.0)) {
    const double nan = std::numeric_limits<double>::quiet_NaN();
    uv.setConstant(nan);
    J.setConstant(nan);
    return false;
  }
  const double inv_z = 1.0 / Z, x = P.x() * inv_z, y = P.y() * inv_z;
  if (distortion_free_) {
    uv << fx * x + skew * y + cx, fy * y + cy;
    J << fx * inv_z, skew * inv_z, -(uv.x() - cx) * inv_z, 0.0, fy * inv_z, -(uv.y() - cy) * inv_z;
    return true;
  }
  double xd, yd;
  Eigen::Matrix2d D;  // d(xd, yd) / d(x, y)
  distort(x, y, xd, yd, D);
  uv << fx * xd + skew * yd + cx, fy * yd + cy;
  Eigen::Matrix2d F;
  F << fx, skew, 0.0, fy;
  Eigen::Matrix<double, 2, 3> dn;
  dn << inv_z, 0.0, -x * inv_z, 0.0, inv_z, -y * inv_z;
  J = F * D * dn;
  return true;
}

}  // namespace vvstrack
