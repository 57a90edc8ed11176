#pragma once

#include <Eigen/Geometry>
#include <memory>
#include <string>

#include "common/geometry.hpp"
#include "common/sensor_source.hpp"
#include "dataset/profile.hpp"
#include "dataset/sim_scene.hpp"
#include "dataset/sim_sensors.hpp"
#include "dataset/sim_trajectory.hpp"

namespace qlio::dataset {

/// Everything a simulated run needs. Defaults: MCD-like ATV, OS1-128 1024 columns, 60 s.
struct SimConfig {
  std::string sequence = "day02";
  uint64_t seed = 0;  ///< 0: the sequence's own seed
  /// Sensor noise only (LiDAR ranges, IMU noise and biases): another realization of the same
  /// world and route. 0: derived from `seed`, as the sequence records it.
  uint64_t noise_seed = 0;
  common::LidarKind lidar = common::LidarKind::kOuster;
  double duration_s = 60.0;
  double start_time_s = 1644822000.0;  ///< sensor clock at t = 0 (ROS time)
  Eigen::Isometry3d T_body_lidar = Eigen::Isometry3d::Identity();  ///< LiDAR -> body (VN100)
  OusterConfig ouster;
  LivoxConfig livox;
  ImuConfig imu;
  SceneConfig scene;
  bool noise = true;  ///< false: exact IMU and exact ranges (for tests)
};

/// The simulation of `sequence` as the profile's sensor set-up records it: its LiDAR, extrinsic
/// and Ouster columns; everything else at the SimConfig defaults.
SimConfig sim_config_for(const DatasetProfile& profile, std::string sequence);

/// A deterministic simulated sequence, streamed: IMU samples and LiDAR sweeps merged by the time
/// they become available. Nothing is precomputed beyond the scene and the route parameter.
class SimSource final : public common::SensorSource {
 public:
  explicit SimSource(const SimConfig& config);

  std::optional<common::SensorEvent> next() override;
  std::string describe() const override;

  const SimTrajectory& trajectory() const { return *trajectory_; }
  const Scene& scene() const { return *scene_; }
  const SimConfig& config() const { return config_; }
  common::Stamp t0() const { return t0_; }
  /// The seed in effect (the sequence's own when the config says 0).
  uint64_t seed() const { return seed_; }
  int64_t scan_count() const { return scan_count_; }
  int64_t imu_count() const { return imu_count_; }

  /// True body pose at a stamp on the sensor clock.
  common::StampedPose ground_truth(common::Stamp stamp) const;
  /// Ground truth at every sweep end (the MCD pose_inW.csv cadence, one row per cloud).
  common::Trajectory ground_truth_at_scans() const;

 private:
  SimConfig config_;
  common::Stamp t0_;
  uint64_t seed_ = 0;
  std::unique_ptr<SimTrajectory> trajectory_;
  std::unique_ptr<Scene> scene_;
  std::unique_ptr<LidarSimulator> lidar_;
  std::unique_ptr<ImuSimulator> imu_;
  int64_t scan_count_ = 0, imu_count_ = 0;
  int64_t next_scan_ = 0, next_imu_ = 0;
};

}  // namespace qlio::dataset
