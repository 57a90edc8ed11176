#pragma once

#include <functional>
#include <optional>

#include "common/sensor_data.hpp"
#include "host/imu_init.hpp"
#include "host/imu_propagation.hpp"
#include "host/iterated_update.hpp"
#include "host/pose_history.hpp"

namespace qlio::host {

struct EstimatorConfig {
  ImuInitConfig init;
  ImuNoiseConfig noise;
  IteratedUpdateConfig update;
  double history_window_s = 5.0;  ///< how far back the pose database answers [s]
};

/// The host's estimator: static initialization, midpoint IMU propagation between consecutive
/// samples, the iterated update at arbitrary times between samples, and the pose database.
class Estimator {
 public:
  explicit Estimator(const EstimatorConfig& config = {});

  /// Feeds one IMU sample: until initialized it goes to the static initializer, then the belief is
  /// propagated to its stamp with the midpoint of the current and the new input. Returns false
  /// (and ignores the sample) when its stamp is not after the current time.
  bool add_imu(const common::ImuSample& sample);

  /// Propagates to t, between the current time and `next` (the first sample after t), with the
  /// input interpolated to t. No-op when t is not after the current time.
  void propagate_to(common::Stamp t, const common::ImuSample& next);
  /// Propagates to t holding the current input (no later sample known).
  void propagate_to(common::Stamp t);

  /// Runs the iterated update at the current time and records the posterior in the history.
  UpdateResult update(const MeasurementModel& model);
  /// Runs any update (e.g. quantized_update) on the belief at the current time and records the
  /// posterior in the history when it reports applied.
  UpdateResult apply_update(const std::function<UpdateResult(Belief&)>& update);

  bool initialized() const { return initialized_; }
  common::Stamp stamp() const { return stamp_; }
  const Belief& belief() const { return belief_; }
  const PoseHistory& history() const { return history_; }
  double acc_scale() const { return acc_scale_; }
  const EstimatorConfig& config() const { return config_; }

 private:
  ImuInput scaled(const common::ImuSample& sample) const;
  void step_to(common::Stamp t, const ImuInput& u_end);
  void record_pose();

  EstimatorConfig config_;
  StaticImuInitializer initializer_;
  bool initialized_ = false;
  Belief belief_;
  common::Stamp stamp_;
  ImuInput input_;  ///< the input at stamp_
  double acc_scale_ = 1.0;
  PoseHistory history_;
};

}  // namespace qlio::host
