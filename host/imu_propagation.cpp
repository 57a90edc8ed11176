#include "host/imu_propagation.hpp"

#include "common/geometry.hpp"

namespace qlio::host {

using common::hat;

ImuInput lerp(const ImuInput& a, const ImuInput& b, double s) {
  return ImuInput{a.acc_mps2 + s * (b.acc_mps2 - a.acc_mps2),
                  a.gyro_radps + s * (b.gyro_radps - a.gyro_radps)};
}

namespace {

Eigen::Vector3d world_acceleration(const NavState& x, const ImuInput& u) {
  return x.R_world_body * (u.acc_mps2 - x.bias_acc_mps2) + x.gravity_mps2;
}

}  // namespace

NavState integrate_step(const NavState& x, const ImuInput& u, double dt_s) {
  const Eigen::Vector3d a_world = world_acceleration(x, u);
  NavState out = x;
  out.p_world_m += x.v_world_mps * dt_s + 0.5 * a_world * dt_s * dt_s;
  out.v_world_mps += a_world * dt_s;
  out.R_world_body = x.R_world_body * common::so3_exp((u.gyro_radps - x.bias_gyro_radps) * dt_s);
  return out;
}

StepJacobians step_jacobians(const NavState& x, const ImuInput& u, double dt_s) {
  const Eigen::Vector3d omega_dt = (u.gyro_radps - x.bias_gyro_radps) * dt_s;
  const Eigen::Matrix3d& R = x.R_world_body;
  const Eigen::Matrix3d Jr = common::so3_right_jacobian(omega_dt);
  const Eigen::Matrix3d d_acc_d_theta = -R * hat(u.acc_mps2 - x.bias_acc_mps2);
  const Eigen::Matrix3d I = Eigen::Matrix3d::Identity();
  const double half_dt2 = 0.5 * dt_s * dt_s;

  StepJacobians J;
  auto& F = J.F;
  F.block<3, 3>(kPos, kVel) = I * dt_s;
  F.block<3, 3>(kPos, kRot) = d_acc_d_theta * half_dt2;
  F.block<3, 3>(kPos, kBa) = -R * half_dt2;
  F.block<3, 3>(kPos, kGrav) = I * half_dt2;
  F.block<3, 3>(kRot, kRot) = common::so3_exp(-omega_dt);
  F.block<3, 3>(kRot, kBg) = -Jr * dt_s;
  F.block<3, 3>(kVel, kRot) = d_acc_d_theta * dt_s;
  F.block<3, 3>(kVel, kBa) = -R * dt_s;
  F.block<3, 3>(kVel, kGrav) = I * dt_s;

  auto& G = J.G;  // columns: n_g, n_a, n_bg, n_ba
  G.block<3, 3>(kRot, 0) = -Jr * dt_s;
  G.block<3, 3>(kPos, 3) = -R * half_dt2;
  G.block<3, 3>(kVel, 3) = -R * dt_s;
  G.block<3, 3>(kBg, 6) = I * dt_s;
  G.block<3, 3>(kBa, 9) = I * dt_s;
  return J;
}

void propagate(Belief& belief, const ImuInput& u, double dt_s, const ImuNoiseConfig& noise) {
  if (dt_s <= 0.0) return;
  const StepJacobians J = step_jacobians(belief.x, u, dt_s);
  Eigen::Matrix<double, 12, 1> q;
  q << Eigen::Vector3d::Constant(noise.gyr_cov), Eigen::Vector3d::Constant(noise.acc_cov),
      Eigen::Vector3d::Constant(noise.b_gyr_cov), Eigen::Vector3d::Constant(noise.b_acc_cov);
  belief.x = integrate_step(belief.x, u, dt_s);
  StateMatrix P = J.F * belief.P * J.F.transpose();
  P.noalias() += J.G * q.asDiagonal() * J.G.transpose();
  belief.P = 0.5 * (P + P.transpose());
}

}  // namespace qlio::host
