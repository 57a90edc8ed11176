#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>

namespace qlio::host {

/// Error-state dimension and block offsets: [dp, dtheta, dv, dbg, dba, dg] (gravity as a free
/// 3-vector; its norm is kept by the prior, LiDAR-IMU extrinsics are fixed and not in the state).
inline constexpr int kStateDim = 18;
inline constexpr int kPos = 0;
inline constexpr int kRot = 3;
inline constexpr int kVel = 6;
inline constexpr int kBg = 9;
inline constexpr int kBa = 12;
inline constexpr int kGrav = 15;

using StateVector = Eigen::Matrix<double, kStateDim, 1>;
using StateMatrix = Eigen::Matrix<double, kStateDim, kStateDim>;

/// The navigation state of the body (IMU) frame in the world (paper Sec. III-A; FAST-LIO2 Eq. 2).
struct NavState {
  Eigen::Matrix3d R_world_body = Eigen::Matrix3d::Identity();
  Eigen::Vector3d p_world_m = Eigen::Vector3d::Zero();
  Eigen::Vector3d v_world_mps = Eigen::Vector3d::Zero();
  Eigen::Vector3d bias_gyro_radps = Eigen::Vector3d::Zero();
  Eigen::Vector3d bias_acc_mps2 = Eigen::Vector3d::Zero();
  Eigen::Vector3d gravity_mps2 = Eigen::Vector3d(0.0, 0.0, -9.81);

  Eigen::Isometry3d T_world_body() const;
};

/// x [+] dx: right perturbation on attitude (R Exp(dtheta)), addition elsewhere.
NavState boxplus(const NavState& x, const StateVector& dx);

/// a [-] b: the dx with b [+] dx == a.
StateVector boxminus(const NavState& a, const NavState& b);

/// A state and its error covariance.
struct Belief {
  NavState x;
  StateMatrix P = StateMatrix::Identity();
};

}  // namespace qlio::host
