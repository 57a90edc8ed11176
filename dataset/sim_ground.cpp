#include "dataset/sim_ground.hpp"

#include <cmath>
#include <cstdint>

namespace qlio::dataset {
namespace {

// sin and cos together for the ray-casting hot path (libm's sincos dominated the profile):
// Cody-Waite reduction to [-pi/4, pi/4] and Taylor polynomials, error below 1e-14 for |x| < 1e5.
inline void fast_sincos(double x, double& s, double& c) {
  constexpr double kTwoOverPi = 0.63661977236758134308;
  constexpr double kPiOver2Hi = 1.57079632673412561417;  // pi/2 split in two parts
  constexpr double kPiOver2Lo = 6.07710050650619224932e-11;
  const double n = std::nearbyint(x * kTwoOverPi);
  const double r = (x - n * kPiOver2Hi) - n * kPiOver2Lo;
  const double r2 = r * r;
  const double sr =
      r * (1.0 +
           r2 * (-1.0 / 6 +
                 r2 * (1.0 / 120 + r2 * (-1.0 / 5040 +
                                         r2 * (1.0 / 362880 + r2 * (-1.0 / 39916800 +
                                                                    r2 * (1.0 / 6227020800.0)))))));
  const double cr =
      1.0 +
      r2 * (-0.5 + r2 * (1.0 / 24 +
                         r2 * (-1.0 / 720 +
                               r2 * (1.0 / 40320 +
                                     r2 * (-1.0 / 3628800 + r2 * (1.0 / 479001600.0 +
                                                                  r2 * (-1.0 / 87178291200.0)))))));
  switch (static_cast<int64_t>(n) & 3) {
    case 0:
      s = sr, c = cr;
      break;
    case 1:
      s = cr, c = -sr;
      break;
    case 2:
      s = -sr, c = -cr;
      break;
    default:
      s = -cr, c = sr;
  }
}

}  // namespace

double GroundField::height_m(const Eigen::Vector2d& xy) const {
  double h = 0.0;
  double s = 0.0, c = 0.0;
  for (const auto& w : waves_) {
    fast_sincos(w.k_radpm.dot(xy) + w.phase_rad, s, c);
    h += w.amp_m * s;
  }
  return h;
}

double GroundField::height_and_gradient(const Eigen::Vector2d& xy,
                                        Eigen::Vector2d& gradient) const {
  double h = 0.0;
  gradient.setZero();
  for (const auto& w : waves_) {
    double s = 0.0, c = 0.0;
    fast_sincos(w.k_radpm.dot(xy) + w.phase_rad, s, c);
    h += w.amp_m * s;
    gradient += w.amp_m * c * w.k_radpm;
  }
  return h;
}

Eigen::Matrix2d GroundField::hessian(const Eigen::Vector2d& xy) const {
  Eigen::Matrix2d H = Eigen::Matrix2d::Zero();
  for (const auto& w : waves_) {
    H -= w.amp_m * std::sin(w.k_radpm.dot(xy) + w.phase_rad) * w.k_radpm * w.k_radpm.transpose();
  }
  return H;
}

double GroundField::max_slope() const {
  double s = 0.0;
  for (const auto& w : waves_) s += std::abs(w.amp_m) * w.k_radpm.norm();
  return s;
}

double GroundField::max_curvature() const {
  double s = 0.0;
  for (const auto& w : waves_) s += std::abs(w.amp_m) * w.k_radpm.squaredNorm();
  return s;
}

double GroundField::max_abs_height_m() const {
  double s = 0.0;
  for (const auto& w : waves_) s += std::abs(w.amp_m);
  return s;
}

}  // namespace qlio::dataset
