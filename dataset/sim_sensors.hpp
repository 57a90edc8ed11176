#pragma once

#include <Eigen/Geometry>
#include <cstdint>
#include <vector>

#include "common/sensor_data.hpp"
#include "dataset/sim_random.hpp"
#include "dataset/sim_scene.hpp"
#include "dataset/sim_trajectory.hpp"

namespace qlio::dataset {

/// Ouster OS1-128: 128 beams over +20.95..-21.82 deg, a spinning column pattern, one column
/// fired at a time, the organized cloud stored row-major (ring-major) like the ROS driver.
struct OusterConfig {
  int columns = 1024;     ///< 512, 1024 or 2048
  double rate_hz = 10.0;  ///< 10 or 20
  double min_range_m = 0.8;
  double max_range_m = 120.0;        ///< at 80% reflectivity; darker targets fade sooner
  double range_noise_m = 0.015;      ///< 1-sigma along the beam
  bool beam_azimuth_offsets = true;  ///< the four staggered beam groups of the real sensor
};

/// Livox Mid-70: a two-prism Risley scanner tracing a non-repetitive rosette in a 70.4 deg cone.
struct LivoxConfig {
  int points_per_scan = 9984;    ///< 104 packets of 96 points, as in the MCD bags
  double point_period_s = 1e-5;  ///< 100 k points/s
  double rate_hz = 10.0;
  double half_angle_deg = 35.2;  ///< the cone's half angle
  double prism1_hz = 7294.0;
  double prism2_hz = -4664.0;
  double min_range_m = 0.05;
  double max_range_m = 260.0;  ///< at 80% reflectivity
  double range_noise_m = 0.02;
};

/// VN-100-like IMU: white noise and bias random walk at the datasheet densities.
struct ImuConfig {
  double rate_hz = 400.0;
  double acc_noise_density = 1.37e-3;  ///< [m/s^2/sqrt(Hz)]
  double gyro_noise_density = 6.1e-5;  ///< [rad/s/sqrt(Hz)]
  double acc_bias_walk = 5e-5;         ///< [m/s^3/sqrt(Hz)]
  double gyro_bias_walk = 1e-5;        ///< [rad/s^2/sqrt(Hz)] (about 10 deg/h over a minute)
  double acc_bias_init_sigma = 0.02;   ///< turn-on bias 1-sigma per axis [m/s^2]
  double gyro_bias_init_sigma = 5e-4;  ///< [rad/s]
  double gravity_mps2 = 9.81;
  bool noise = true;  ///< false: exact derivatives of the ground truth
};

/// Beam elevation angles of the OS1-128 [rad], top beam first (ring 0).
std::vector<double> ouster_beam_altitudes_rad();

/// Makes one sweep of a simulated LiDAR by ray casting along the true motion, so every point
/// carries its own time and the scan is motion-distorted exactly as a real one.
class LidarSimulator {
 public:
  LidarSimulator(const Scene& scene, const SimTrajectory& trajectory,
                 const Eigen::Isometry3d& T_body_lidar, uint64_t seed);
  virtual ~LidarSimulator() = default;

  virtual common::LidarKind kind() const = 0;
  virtual double period_s() const = 0;
  /// Sweep k covers [k * period, (k + 1) * period) since the sequence start.
  virtual common::LidarScan scan(int64_t k, common::Stamp t0) = 0;
  /// Night scenes have almost no ambient light.
  void set_night(bool night) { night_ = night; }

 protected:
  /// Casts one ray from the LiDAR at time t_s; fills `point` (no-return points stay zero).
  void measure(const Eigen::Isometry3d& T_world_lidar, const Eigen::Vector3d& dir_lidar,
               double min_range_m, double max_range_m, double noise_m, common::LidarPoint& point);
  Eigen::Isometry3d lidar_pose(double t_s) const;

  SceneRaycaster raycaster_;
  const SimTrajectory& trajectory_;
  Eigen::Isometry3d T_body_lidar_;
  SimRandom rng_;
  bool night_ = false;
};

class OusterSimulator final : public LidarSimulator {
 public:
  OusterSimulator(const Scene& scene, const SimTrajectory& trajectory,
                  const Eigen::Isometry3d& T_body_lidar, uint64_t seed,
                  const OusterConfig& config = {});
  common::LidarKind kind() const override { return common::LidarKind::kOuster; }
  double period_s() const override { return 1.0 / config_.rate_hz; }
  common::LidarScan scan(int64_t k, common::Stamp t0) override;

  /// Direction of beam `ring` in column `col`, LiDAR frame (unit).
  Eigen::Vector3d direction(int col, int ring) const;
  /// Time of column `col` since the sweep start [ns].
  uint32_t column_offset_ns(int col) const;

 private:
  OusterConfig config_;
  std::vector<Eigen::Vector3d> directions_;  ///< [col * 128 + ring]
};

class LivoxSimulator final : public LidarSimulator {
 public:
  LivoxSimulator(const Scene& scene, const SimTrajectory& trajectory,
                 const Eigen::Isometry3d& T_body_lidar, uint64_t seed,
                 const LivoxConfig& config = {});
  common::LidarKind kind() const override { return common::LidarKind::kLivox; }
  double period_s() const override { return 1.0 / config_.rate_hz; }
  common::LidarScan scan(int64_t k, common::Stamp t0) override;

  /// Rosette direction at absolute time t_s since the sequence start, LiDAR frame (x forward).
  Eigen::Vector3d direction(double t_s) const;

 private:
  LivoxConfig config_;
};

/// Samples the IMU along the trajectory in time order (the bias random walk is sequential).
class ImuSimulator {
 public:
  ImuSimulator(const SimTrajectory& trajectory, const ImuConfig& config, uint64_t seed);

  /// Sample i at i / rate since the sequence start.
  common::ImuSample sample(int64_t i, common::Stamp t0);
  double period_s() const { return 1.0 / config_.rate_hz; }
  const Eigen::Vector3d& acc_bias() const { return acc_bias_; }
  const Eigen::Vector3d& gyro_bias() const { return gyro_bias_; }

 private:
  const SimTrajectory& trajectory_;
  ImuConfig config_;
  SimRandom rng_;
  Eigen::Vector3d acc_bias_ = Eigen::Vector3d::Zero();
  Eigen::Vector3d gyro_bias_ = Eigen::Vector3d::Zero();
  int64_t last_index_ = -1;
};

}  // namespace qlio::dataset
