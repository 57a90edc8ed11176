#include "host/imu_init.hpp"

namespace qlio::host {

std::optional<ImuInitResult> StaticImuInitializer::add(const common::ImuSample& sample) {
  const bool moving =
      sample.gyro_radps.norm() > config_.max_gyro_norm_radps ||
      (count_ > 0 && (sample.acc_mps2 - mean_acc_).norm() > config_.max_acc_deviation_mps2);
  if (moving) {
    if (count_ > 0) ++restarts_;
    count_ = 0;
    mean_acc_.setZero();
    mean_gyro_.setZero();
    return std::nullopt;
  }
  ++count_;
  mean_acc_ += (sample.acc_mps2 - mean_acc_) / count_;
  mean_gyro_ += (sample.gyro_radps - mean_gyro_) / count_;
  if (count_ < config_.min_samples || mean_acc_.norm() < 1e-6) return std::nullopt;

  ImuInitResult result;
  result.stamp = sample.stamp;
  result.acc_scale = config_.gravity_norm_mps2 / mean_acc_.norm();
  NavState& x = result.belief.x;
  x.gravity_mps2 = -mean_acc_.normalized() * config_.gravity_norm_mps2;
  x.bias_gyro_radps = mean_gyro_;
  StateVector p0 = StateVector::Constant(config_.p0_other);
  p0.segment<3>(kVel).setConstant(config_.p0_velocity);
  p0.segment<3>(kBg).setConstant(config_.p0_bias_gyro);
  p0.segment<3>(kBa).setConstant(config_.p0_bias_acc);
  p0.segment<3>(kGrav).setConstant(config_.p0_gravity);
  result.belief.P = p0.asDiagonal();
  return result;
}

}  // namespace qlio::host
