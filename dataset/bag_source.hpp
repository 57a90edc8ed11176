#pragma once

#include <cstdint>
#include <filesystem>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "common/sensor_source.hpp"
#include "dataset/profile.hpp"

namespace qlio::dataset {

/// One of the profile's topics as found in one bag.
struct BagTopic {
  std::filesystem::path bag;
  std::string topic;
  std::string datatype;
  uint64_t messages = 0;
};

struct BagSourceConfig {
  /// Also check the inside of compressed chunks at open, by decompressing each one once more
  /// (doubles the decompression work). Without it, a corrupt index offset into a compressed chunk
  /// is only range-checked before rosbag_storage follows it.
  bool verify_compressed_chunks = false;
};

/// Streams IMU samples and LiDAR scans from one or more ROS1 bags (MCD splits its sensors over
/// separate bags), in time order by common::available_at. Each (bag, topic) is read with its own
/// rosbag::View and the streams are merged, so memory does not grow with the bag length.
///
/// The constructor checks every file (structure, see bag_validate.hpp) and that the profile's
/// lidar and IMU topics exist with the expected message type; next() decodes one message at a
/// time. Any problem throws common::InputError naming the file, the topic and what is wrong.
/// Scan times follow the profile: lidar_stamp sweep_end gives end = header.stamp and start = end
/// - scan_period; sweep_start gives start = header.stamp and end = start + scan_period.
class BagSource : public common::SensorSource {
 public:
  BagSource(const std::vector<std::filesystem::path>& bag_paths, const DatasetProfile& profile,
            const BagSourceConfig& config = {});
  ~BagSource() override;
  BagSource(BagSource&&) noexcept;
  BagSource& operator=(BagSource&&) noexcept;

  std::optional<common::SensorEvent> next() override;
  std::string describe() const override;

  /// The profile's topics in each bag that has them, in bag order (lidar before IMU in a bag).
  const std::vector<BagTopic>& topics() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace qlio::dataset
