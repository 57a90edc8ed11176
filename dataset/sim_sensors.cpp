#include "dataset/sim_sensors.hpp"

#include <algorithm>
#include <cmath>
#include <numbers>

namespace qlio::dataset {
namespace {

constexpr double kDeg = kPi / 180.0;
constexpr int kOusterRings = 128;
constexpr double kOusterTopDeg = 20.95, kOusterBottomDeg = -21.82;
// Azimuth offsets of the four staggered beam groups, repeating down the column [deg].
constexpr double kOusterAzimuthOffsetsDeg[4] = {4.23, 1.41, -1.42, -4.21};
constexpr double kReferenceReflectivity = 0.8;  // the datasheet's max range holds at 80%

uint16_t to_u16(double v) { return static_cast<uint16_t>(std::clamp(v, 0.0, 65535.0)); }

}  // namespace

std::vector<double> ouster_beam_altitudes_rad() {
  // Spacing 0.32 deg at the horizon growing to 0.37 deg at the edges (the real sensor spans
  // 0.28-0.37), scaled to the datasheet's exact span.
  std::vector<double> steps(kOusterRings - 1);
  double total = 0.0;
  for (int i = 0; i < kOusterRings - 1; ++i) {
    const double x = (i - 0.5 * (kOusterRings - 2)) / (0.5 * (kOusterRings - 2));
    steps[static_cast<size_t>(i)] = 0.32 + 0.05 * x * x;
    total += steps[static_cast<size_t>(i)];
  }
  const double scale = (kOusterTopDeg - kOusterBottomDeg) / total;
  std::vector<double> alt(kOusterRings);
  alt[0] = kOusterTopDeg * kDeg;
  for (int i = 1; i < kOusterRings; ++i) {
    alt[static_cast<size_t>(i)] =
        alt[static_cast<size_t>(i - 1)] - steps[static_cast<size_t>(i - 1)] * scale * kDeg;
  }
  return alt;
}

LidarSimulator::LidarSimulator(const Scene& scene, const SimTrajectory& trajectory,
                               const Eigen::Isometry3d& T_body_lidar, uint64_t seed)
    : raycaster_(scene), trajectory_(trajectory), T_body_lidar_(T_body_lidar), rng_(seed) {}

Eigen::Isometry3d LidarSimulator::lidar_pose(double t_s) const {
  const KinematicState st = trajectory_.state(t_s);
  Eigen::Isometry3d T_world_body = Eigen::Isometry3d::Identity();
  T_world_body.linear() = st.R_world_body;
  T_world_body.translation() = st.p_world_m;
  return T_world_body * T_body_lidar_;
}

void LidarSimulator::measure(const Eigen::Isometry3d& T_world_lidar,
                             const Eigen::Vector3d& dir_lidar, double min_range_m,
                             double max_range_m, double noise_m, common::LidarPoint& point) {
  const Eigen::Vector3d dir_world = T_world_lidar.linear() * dir_lidar;
  RayHit hit;
  if (!raycaster_.cast(T_world_lidar.translation(), dir_world, max_range_m, hit)) return;
  // Darker surfaces return from less far: range limit scales with sqrt(reflectivity).
  const double reach_m = max_range_m * std::sqrt(hit.reflectivity / kReferenceReflectivity);
  if (hit.range_m < min_range_m || hit.range_m > reach_m) return;
  const double range_m = noise_m > 0.0 ? hit.range_m + noise_m * rng_.normal() : hit.range_m;
  if (range_m < min_range_m) return;
  const double cos_incidence = std::abs(hit.normal.dot(dir_world));
  point.p_lidar = (range_m * dir_lidar).cast<float>();
  // The range channel as a driver derives it from the published (float) coordinates.
  point.range_mm =
      static_cast<uint32_t>(std::llround(point.p_lidar.cast<double>().norm() * 1000.0));
  point.reflectivity = to_u16(255.0 * hit.reflectivity);
  point.intensity = static_cast<float>(3000.0 * hit.reflectivity * cos_incidence /
                                       (1.0 + 0.01 * range_m * range_m));
  const double ambient = night_ ? 5.0 + 3.0 * rng_.uniform() : 150.0 + 100.0 * rng_.uniform();
  point.ambient = to_u16(ambient);
}

OusterSimulator::OusterSimulator(const Scene& scene, const SimTrajectory& trajectory,
                                 const Eigen::Isometry3d& T_body_lidar, uint64_t seed,
                                 const OusterConfig& config)
    : LidarSimulator(scene, trajectory, T_body_lidar, seed), config_(config) {
  const std::vector<double> alt = ouster_beam_altitudes_rad();
  directions_.resize(static_cast<size_t>(config_.columns) * kOusterRings);
  for (int col = 0; col < config_.columns; ++col) {
    // Column 0 faces the back (-x); the head spins clockwise seen from above.
    const double encoder = kPi - 2.0 * kPi * col / config_.columns;
    for (int ring = 0; ring < kOusterRings; ++ring) {
      const double offset =
          config_.beam_azimuth_offsets ? kOusterAzimuthOffsetsDeg[ring % 4] * kDeg : 0.0;
      const double az = encoder + offset, el = alt[static_cast<size_t>(ring)];
      directions_[static_cast<size_t>(col * kOusterRings + ring)] =
          Eigen::Vector3d(std::cos(el) * std::cos(az), std::cos(el) * std::sin(az), std::sin(el));
    }
  }
}

Eigen::Vector3d OusterSimulator::direction(int col, int ring) const {
  return directions_[static_cast<size_t>(col * kOusterRings + ring)];
}

uint32_t OusterSimulator::column_offset_ns(int col) const {
  return static_cast<uint32_t>(std::llround(1e9 * col / (config_.columns * config_.rate_hz)));
}

common::LidarScan OusterSimulator::scan(int64_t k, common::Stamp t0) {
  const auto period_ns = static_cast<int64_t>(std::llround(1e9 / config_.rate_hz));
  common::LidarScan scan;
  scan.kind = common::LidarKind::kOuster;
  scan.start = t0.plus_ns(k * period_ns);
  scan.end = scan.start.plus_ns(period_ns);
  scan.height = kOusterRings;
  const auto width = static_cast<size_t>(config_.columns);
  scan.points.resize(width * kOusterRings);
  for (int col = 0; col < config_.columns; ++col) {
    const uint32_t offset_ns = column_offset_ns(col);
    const Eigen::Isometry3d T_world_lidar = lidar_pose(scan.start.sec_since(t0) + offset_ns * 1e-9);
    for (int ring = 0; ring < kOusterRings; ++ring) {
      common::LidarPoint& p =
          scan.points[static_cast<size_t>(ring) * width + static_cast<size_t>(col)];
      p.offset_ns = offset_ns;
      p.ring = static_cast<uint16_t>(ring);
      measure(T_world_lidar, direction(col, ring), config_.min_range_m, config_.max_range_m,
              config_.range_noise_m, p);
    }
  }
  return scan;
}

LivoxSimulator::LivoxSimulator(const Scene& scene, const SimTrajectory& trajectory,
                               const Eigen::Isometry3d& T_body_lidar, uint64_t seed,
                               const LivoxConfig& config)
    : LidarSimulator(scene, trajectory, T_body_lidar, seed), config_(config) {}

Eigen::Vector3d LivoxSimulator::direction(double t_s) const {
  // Each prism deflects the beam by half the cone angle; their sum traces the rosette.
  const double half = 0.5 * config_.half_angle_deg * kDeg;
  const double a1 = 2.0 * kPi * config_.prism1_hz * t_s, a2 = 2.0 * kPi * config_.prism2_hz * t_s;
  const Eigen::Vector2d deflect =
      half * Eigen::Vector2d(std::cos(a1) + std::cos(a2), std::sin(a1) + std::sin(a2));
  const double theta = deflect.norm();
  if (theta < 1e-12) return Eigen::Vector3d::UnitX();
  const Eigen::Vector2d u = deflect / theta;
  return {std::cos(theta), std::sin(theta) * u.x(), std::sin(theta) * u.y()};
}

common::LidarScan LivoxSimulator::scan(int64_t k, common::Stamp t0) {
  const auto period_ns = static_cast<int64_t>(std::llround(1e9 / config_.rate_hz));
  const auto point_ns = static_cast<int64_t>(std::llround(1e9 * config_.point_period_s));
  common::LidarScan scan;
  scan.kind = common::LidarKind::kLivox;
  scan.start = t0.plus_ns(k * period_ns);
  scan.end = scan.start.plus_ns(period_ns);
  scan.height = 1;
  scan.points.resize(static_cast<size_t>(config_.points_per_scan));
  for (int i = 0; i < config_.points_per_scan; ++i) {
    common::LidarPoint& p = scan.points[static_cast<size_t>(i)];
    p.offset_ns = static_cast<uint32_t>(i * point_ns);
    const double t_s = scan.start.sec_since(t0) + p.offset_ns * 1e-9;
    measure(lidar_pose(t_s), direction(t_s), config_.min_range_m, config_.max_range_m,
            config_.range_noise_m, p);
    // The Mid-70 reports an 8-bit reflectivity and nothing else: no ambient, no separate signal.
    p.ambient = 0;
    p.reflectivity = std::min<uint16_t>(p.reflectivity, 255);
    p.intensity = static_cast<float>(p.reflectivity);
  }
  return scan;
}

ImuSimulator::ImuSimulator(const SimTrajectory& trajectory, const ImuConfig& config, uint64_t seed)
    : trajectory_(trajectory), config_(config), rng_(seed) {
  if (config_.noise) {
    for (int a = 0; a < 3; ++a) {
      acc_bias_[a] = config_.acc_bias_init_sigma * rng_.normal();
      gyro_bias_[a] = config_.gyro_bias_init_sigma * rng_.normal();
    }
  }
}

common::ImuSample ImuSimulator::sample(int64_t i, common::Stamp t0) {
  const double dt = period_s();
  if (config_.noise && last_index_ >= 0) {
    // Bias random walk between consecutive samples (samples are drawn in order).
    const double walk = std::sqrt(dt * static_cast<double>(std::max<int64_t>(i - last_index_, 0)));
    for (int a = 0; a < 3; ++a) {
      acc_bias_[a] += config_.acc_bias_walk * walk * rng_.normal();
      gyro_bias_[a] += config_.gyro_bias_walk * walk * rng_.normal();
    }
  }
  last_index_ = i;
  const auto period_ns = static_cast<int64_t>(std::llround(1e9 * dt));
  const double t_s = static_cast<double>(i) * dt;
  const KinematicState st = trajectory_.state(t_s);
  const Eigen::Vector3d g_world(0.0, 0.0, -config_.gravity_mps2);
  common::ImuSample s;
  s.stamp = t0.plus_ns(i * period_ns);
  s.acc_mps2 = st.R_world_body.transpose() * (st.a_world_mps2 - g_world);
  s.gyro_radps = st.omega_body_radps;
  if (config_.noise) {
    const double sqrt_rate = std::sqrt(config_.rate_hz);  // density -> per-sample sigma
    for (int a = 0; a < 3; ++a) {
      s.acc_mps2[a] += acc_bias_[a] + config_.acc_noise_density * sqrt_rate * rng_.normal();
      s.gyro_radps[a] += gyro_bias_[a] + config_.gyro_noise_density * sqrt_rate * rng_.normal();
    }
  }
  return s;
}

}  // namespace qlio::dataset
