#pragma once

#include <cstdint>
#include <filesystem>
#include <memory>
#include <string_view>

#include "common/sensor_data.hpp"
#include "dataset/profile.hpp"

namespace qlio::dataset {

enum class BagCompression { kNone, kLz4, kBz2 };

std::string_view to_string(BagCompression compression);

/// Parses "none", "lz4" or "bz2"; throws common::InputError listing the valid names.
BagCompression parse_bag_compression(std::string_view name);

struct BagWriterConfig {
  BagCompression compression = BagCompression::kNone;
  uint32_t chunk_threshold_bytes = 768 * 1024;  ///< rosbag's chunk size before compression [bytes]
};

/// Writes sensor data as a ROS1 bag in exactly the MCD layout (docs/bag-format.md): IMU samples
/// as sensor_msgs/Imu on profile.imu_topic; scans as sensor_msgs/PointCloud2 (Ouster) or
/// livox_ros_driver/CustomMsg (Livox) on profile.lidar_topic, with the profile's header-stamp
/// convention. Errors writing the file throw common::InputError naming it; data that cannot be
/// represented (a scan of the wrong kind, stamps before the epoch) throws std::invalid_argument.
class BagWriter {
 public:
  BagWriter(const std::filesystem::path& path, const DatasetProfile& profile,
            const BagWriterConfig& config = {});
  ~BagWriter();  ///< closes the bag (errors are swallowed here: call close() to see them)
  BagWriter(BagWriter&&) noexcept;
  BagWriter& operator=(BagWriter&&) noexcept;

  void write(const common::ImuSample& imu);
  void write(const common::LidarScan& scan);

  /// Writes the index and closes the file; further writes throw std::logic_error.
  void close();

  /// Bytes written to the file so far.
  uint64_t bytes() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace qlio::dataset
