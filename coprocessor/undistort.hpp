#pragma once

#include <Eigen/Geometry>

#include "coprocessor/front_end_types.hpp"

namespace qlio::coprocessor {

/// The relative pose of the body at time t (relative to scan end), interpolated between the
/// bracketing samples of `motion` (SLERP on rotation, linear on translation); outside the sampled
/// span it extrapolates the nearest segment at constant velocity (a single sample: held constant).
Eigen::Isometry3d interpolate_motion(const IntraScanMotion& motion, double t_rel_end_s);

/// Moves every point to the LiDAR frame at scan end (FAST-LIO2 backward propagation):
/// p_L' = T_LB^-1 * T_end_body(t_j) * T_BL * p_L. Points must be sorted by time.
void undistort(TimedCloud& cloud, const IntraScanMotion& motion,
               const Eigen::Isometry3d& T_body_lidar);

}  // namespace qlio::coprocessor
