#pragma once

#include <Eigen/Core>
#include <optional>

#include "common/sensor_data.hpp"
#include "host/state.hpp"

namespace qlio::host {

/// Static initialization (FAST-LIO2 IMU_init): average the first samples while the platform rests.
struct ImuInitConfig {
  int min_samples = 20;                 ///< samples averaged before the filter starts
  double gravity_norm_mps2 = 9.81;      ///< |g| used for the gravity state and acc rescaling
  double max_gyro_norm_radps = 0.05;    ///< a sample spinning faster restarts the average
  double max_acc_deviation_mps2 = 0.5;  ///< |acc - mean| beyond this restarts the average
  // Initial covariance diagonal (FAST-LIO2: identity except the biases and gravity).
  double p0_bias_gyro = 1e-4;
  double p0_bias_acc = 1e-3;
  double p0_gravity = 1e-5;
  /// Velocity [(m/s)^2]: FAST-LIO2's 1. The average was taken at rest, so a smaller value is
  /// consistent too; with 1 the second update reads the first scans' position noise as velocity.
  double p0_velocity = 1.0;
  double p0_other = 1.0;
};

/// The initializer's result: the first belief and the factor that rescales raw accelerometer
/// readings to m/s^2 (gravity_norm / |mean acc|: inputs in g or in m/s^2 both work).
struct ImuInitResult {
  Belief belief;
  double acc_scale = 1.0;
  common::Stamp stamp;  ///< time of the last sample used
};

class StaticImuInitializer {
 public:
  explicit StaticImuInitializer(const ImuInitConfig& config = {}) : config_(config) {}

  /// Adds a sample; returns the initial belief once enough consistent static samples are in.
  std::optional<ImuInitResult> add(const common::ImuSample& sample);

  int sample_count() const { return count_; }
  /// How many times motion restarted the average.
  int restarts() const { return restarts_; }

 private:
  ImuInitConfig config_;
  int count_ = 0, restarts_ = 0;
  Eigen::Vector3d mean_acc_ = Eigen::Vector3d::Zero();
  Eigen::Vector3d mean_gyro_ = Eigen::Vector3d::Zero();
};

}  // namespace qlio::host
