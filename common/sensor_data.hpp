#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <string_view>
#include <variant>
#include <vector>

#include "common/stamp.hpp"

namespace qlio::common {

/// One inertial sample in the IMU (body) frame.
struct ImuSample {
  Stamp stamp;
  Eigen::Vector3d acc_mps2 = Eigen::Vector3d::Zero();    ///< specific force [m/s^2]
  Eigen::Vector3d gyro_radps = Eigen::Vector3d::Zero();  ///< angular rate [rad/s]
};

/// One LiDAR return. Coordinates are in the LiDAR frame at the point's own measurement time.
struct LidarPoint {
  Eigen::Vector3f p_lidar = Eigen::Vector3f::Zero();  ///< [m]; all zero for "no return"
  float intensity = 0.f;                              ///< signal strength (sensor units)
  uint32_t offset_ns = 0;                             ///< time since the sweep start [ns]
  uint32_t range_mm = 0;                              ///< measured range [mm]; 0 for no return
  uint16_t reflectivity = 0;                          ///< calibrated reflectivity (sensor units)
  uint16_t ambient = 0;                               ///< ambient light (Ouster only)
  uint16_t ring = 0;                                  ///< beam (Ouster) or line (Livox) index
  uint8_t tag = 0;                                    ///< Livox point tag

  bool operator==(const LidarPoint&) const = default;
};

enum class LidarKind { kOuster, kLivox };

std::string_view to_string(LidarKind kind);

/// One LiDAR sweep with per-point time offsets (so it carries the motion distortion).
struct LidarScan {
  LidarKind kind = LidarKind::kOuster;
  Stamp start;          ///< time of the sweep's first measurement
  Stamp end;            ///< time the sweep is complete (what a driver publishes at)
  uint32_t height = 1;  ///< rows of an organized cloud (Ouster: 128 beams, row-major); 1 if not
  std::vector<LidarPoint> points;

  Stamp point_stamp(const LidarPoint& point) const { return start.plus_ns(point.offset_ns); }
};

/// What a sensor source yields: IMU samples and LiDAR scans, merged in time order.
using SensorEvent = std::variant<ImuSample, LidarScan>;

/// The time an event becomes available: an IMU sample's stamp, a scan's end.
Stamp available_at(const SensorEvent& event);

}  // namespace qlio::common
