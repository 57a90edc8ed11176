#pragma once

#include <Eigen/Geometry>
#include <cmath>

#include "coprocessor/front_end_types.hpp"

namespace qlio::coprocessor {

/// The relative pose of the body at time t (relative to scan end), interpolated between the
/// bracketing samples of `motion` (SLERP on rotation, linear on translation); outside the sampled
/// span it extrapolates the nearest segment at constant velocity (a single sample: held constant).
Eigen::Isometry3d interpolate_motion(const IntraScanMotion& motion, double t_rel_end_s);

/// Exp(w) applied to vectors by Rodrigues' formula v + A w x v + B w x (w x v), with
/// A = sin(theta) / theta and B = (1 - cos(theta)) / theta^2 (theta = |w|). Below
/// kSeriesMaxAngle_rad both come from their Taylor series to theta^8, whose truncation error
/// (< theta^10 / 4e7, i.e. < 3e-15 at 0.2 rad) is far below double rounding; above it from sin and
/// cos. Undistortion needs one per point time, and the intra-segment angles are small, so this
/// saves the trigonometry and the matrix products of a full SO(3) exp per point.
class RotationIncrement {
 public:
  static constexpr double kSeriesMaxAngle_rad = 0.2;

  RotationIncrement() = default;
  explicit RotationIncrement(const Eigen::Vector3d& w_rad) : w_rad_(w_rad) {
    const double theta2 = w_rad.squaredNorm();
    if (theta2 < kSeriesMaxAngle_rad * kSeriesMaxAngle_rad) {
      a_ = 1.0 -
           theta2 / 6.0 * (1.0 - theta2 / 20.0 * (1.0 - theta2 / 42.0 * (1.0 - theta2 / 72.0)));
      b_ = 0.5 * (1.0 - theta2 / 12.0 *
                            (1.0 - theta2 / 30.0 * (1.0 - theta2 / 56.0 * (1.0 - theta2 / 90.0))));
    } else {
      const double theta = std::sqrt(theta2);
      a_ = std::sin(theta) / theta;
      b_ = (1.0 - std::cos(theta)) / theta2;
    }
  }

  /// Exp(w) v.
  Eigen::Vector3d apply(const Eigen::Vector3d& v) const {
    const Eigen::Vector3d wv = w_rad_.cross(v);
    return v + a_ * wv + b_ * w_rad_.cross(wv);
  }

 private:
  Eigen::Vector3d w_rad_ = Eigen::Vector3d::Zero();
  double a_ = 1.0, b_ = 0.5;
};

/// Moves every point to the LiDAR frame at scan end (FAST-LIO2 backward propagation):
/// p_L' = T_LB^-1 * T_end_body(t_j) * T_BL * p_L. Points must be sorted by time.
void undistort(TimedCloud& cloud, const IntraScanMotion& motion,
               const Eigen::Isometry3d& T_body_lidar);

}  // namespace qlio::coprocessor
