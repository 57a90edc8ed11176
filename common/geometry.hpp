#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <vector>

#include "common/stamp.hpp"

namespace qlio::common {

/// Skew-symmetric matrix [v]x, so that hat(a) * b == a.cross(b).
Eigen::Matrix3d hat(const Eigen::Vector3d& v);

/// SO(3) exponential map (Rodrigues), exact for small angles too.
Eigen::Matrix3d so3_exp(const Eigen::Vector3d& omega_rad);

/// SO(3) logarithm: the rotation vector [rad] of R, angle in [0, pi].
Eigen::Vector3d so3_log(const Eigen::Matrix3d& R);

/// Right Jacobian of SO(3): Exp(phi + dphi) ~= Exp(phi) Exp(J_r(phi) dphi).
Eigen::Matrix3d so3_right_jacobian(const Eigen::Vector3d& phi_rad);

/// The nearest rotation matrix (SVD projection); for rounded extrinsics from configs.
Eigen::Matrix3d nearest_rotation(const Eigen::Matrix3d& M);

/// Rotation angle of R [rad], in [0, pi].
double rotation_angle(const Eigen::Matrix3d& R);

/// A pose of the body in the world at a time.
struct StampedPose {
  Stamp stamp;
  Eigen::Isometry3d T_world_body = Eigen::Isometry3d::Identity();
};

using Trajectory = std::vector<StampedPose>;

/// Builds an isometry from a rotation and a translation.
Eigen::Isometry3d make_pose(const Eigen::Matrix3d& R, const Eigen::Vector3d& t);

}  // namespace qlio::common
