#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <cstdint>
#include <vector>

namespace qlio::coprocessor {

/// A LiDAR point after preprocessing: coordinates in the LiDAR frame and its time relative to the
/// scan end (<= 0 for points inside the sweep).
struct TimedPoint {
  Eigen::Vector3f p_lidar = Eigen::Vector3f::Zero();  ///< [m]
  float t_rel_end_s = 0.f;                            ///< point time - scan end time [s]
};

using TimedCloud = std::vector<TimedPoint>;

/// A pose of the body at a time inside a scan, relative to the body at the scan end:
/// p_body_end = T_end_body * p_body(t).
struct RelativePoseSample {
  double t_rel_end_s = 0.0;  ///< sample time - scan end time [s]
  Eigen::Isometry3d T_end_body = Eigen::Isometry3d::Identity();
};

/// Intra-scan motion, as samples sorted by time (at least one; the scan end sample is identity).
using IntraScanMotion = std::vector<RelativePoseSample>;

/// One point-to-plane association: a downsampled point (LiDAR frame at scan end) and the plane
/// u . p_world + d = 0 fitted to its map neighbours (paper Eq. for r_i; FAST-LIO2 Sec. V-C).
struct PlaneMatch {
  uint32_t index = 0;                                      ///< into the downsampled cloud
  Eigen::Vector3d p_lidar = Eigen::Vector3d::Zero();       ///< [m]
  Eigen::Vector3d normal_world = Eigen::Vector3d::Zero();  ///< unit normal u
  double offset_m = 0.0;                                   ///< plane offset d
  double residual_m = 0.0;                                 ///< r = u . p_world + d [m]
};

/// One scalar measurement row for the estimator: residual r and its Jacobian with respect to the
/// body position and attitude error (right perturbation R Exp(dtheta)).
struct MeasurementRow {
  Eigen::Matrix<double, 1, 6> H = Eigen::Matrix<double, 1, 6>::Zero();  ///< [dr/dp, dr/dtheta]
  double residual_m = 0.0;
};

}  // namespace qlio::coprocessor
