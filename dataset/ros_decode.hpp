#pragma once
// Private header: decoders for the ROS1 wire format of the messages qlio reads from bags.
// They work on the raw serialized bytes, check every length against the bytes that are really
// there (never trusting a length field) and throw common::InputError describing the problem.
// No ROS headers: the wire format is plain little-endian data.

#include <cstdint>
#include <span>
#include <string>

#include "common/sensor_data.hpp"
#include "common/stamp.hpp"

namespace qlio::dataset {

/// std_msgs/Header.
struct RosHeader {
  uint32_t seq = 0;
  common::Stamp stamp;
  std::string frame_id;
};

/// A decoded LiDAR message. `scan.start`/`scan.end` are left zero: which one the header stamp
/// is depends on the dataset profile.
struct DecodedLidar {
  RosHeader header;
  common::LidarScan scan;
  uint32_t width = 0;  ///< columns of an organized cloud (points / height)
};

struct DecodedImu {
  RosHeader header;
  common::ImuSample imu;
};

/// PointCloud2 datatype codes (sensor_msgs/PointField).
enum class PointFieldType : uint8_t {
  kInt8 = 1,
  kUInt8 = 2,
  kInt16 = 3,
  kUInt16 = 4,
  kInt32 = 5,
  kUInt32 = 6,
  kFloat32 = 7,
  kFloat64 = 8,
};

/// Decodes an Ouster sensor_msgs/PointCloud2 by its PointField list (any order, any point_step,
/// rows padded to row_step). Required fields: x, y, z, t; optional (0 when absent): intensity,
/// reflectivity, ambient, range, ring. Little-endian data only.
DecodedLidar decode_point_cloud2(std::span<const uint8_t> bytes);

/// Decodes a livox_ros_driver/CustomMsg. Livox has no intensity, range or ambient: the points get
/// intensity = reflectivity and range_mm = |p| in mm (0 for no return), ambient 0, ring = line.
DecodedLidar decode_livox_custom_msg(std::span<const uint8_t> bytes);

/// Decodes a sensor_msgs/Imu (angular_velocity, linear_acceleration; orientation ignored).
DecodedImu decode_imu(std::span<const uint8_t> bytes);

/// The range [mm] a Livox reader derives from a point: round(|p| * 1000), 0 if not finite.
uint32_t range_mm_of(const Eigen::Vector3f& p_lidar);

}  // namespace qlio::dataset
