#include "host/state.hpp"

#include "common/geometry.hpp"

namespace qlio::host {

Eigen::Isometry3d NavState::T_world_body() const {
  return common::make_pose(R_world_body, p_world_m);
}

NavState boxplus(const NavState& x, const StateVector& dx) {
  NavState out = x;
  out.p_world_m += dx.segment<3>(kPos);
  out.R_world_body = x.R_world_body * common::so3_exp(dx.segment<3>(kRot));
  out.v_world_mps += dx.segment<3>(kVel);
  out.bias_gyro_radps += dx.segment<3>(kBg);
  out.bias_acc_mps2 += dx.segment<3>(kBa);
  out.gravity_mps2 += dx.segment<3>(kGrav);
  return out;
}

StateVector boxminus(const NavState& a, const NavState& b) {
  StateVector dx;
  dx.segment<3>(kPos) = a.p_world_m - b.p_world_m;
  dx.segment<3>(kRot) = common::so3_log(b.R_world_body.transpose() * a.R_world_body);
  dx.segment<3>(kVel) = a.v_world_mps - b.v_world_mps;
  dx.segment<3>(kBg) = a.bias_gyro_radps - b.bias_gyro_radps;
  dx.segment<3>(kBa) = a.bias_acc_mps2 - b.bias_acc_mps2;
  dx.segment<3>(kGrav) = a.gravity_mps2 - b.gravity_mps2;
  return dx;
}

}  // namespace qlio::host
