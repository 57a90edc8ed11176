#pragma once

#include <Eigen/Geometry>
#include <cstdint>
#include <filesystem>
#include <string>
#include <string_view>

#include "common/sensor_data.hpp"

namespace YAML {
class Node;
}

namespace qlio::dataset {

/// What the header stamp of a LiDAR message marks.
enum class LidarStamp {
  kSweepEnd,    ///< the sweep's end (Ouster driver in MCD): start = stamp - scan period
  kSweepStart,  ///< the sweep's first point (Livox driver): end = stamp + scan period
};

std::string_view to_string(LidarStamp stamp);

/// How a dataset's recordings look: which sensor, topics, stamp conventions and extrinsics.
/// Read from the `dataset:` section of a profile YAML (config/<name>.yaml).
struct DatasetProfile {
  std::string name = "mcd-ouster";
  common::LidarKind lidar = common::LidarKind::kOuster;
  std::string lidar_topic = "/os_cloud_node/points";
  std::string imu_topic = "/vn100/imu";
  std::string lidar_frame_id = "os_sensor";  ///< header.frame_id the bag writer puts on scans
  std::string imu_frame_id = "vn100";        ///< header.frame_id the bag writer puts on IMU samples
  LidarStamp lidar_stamp = LidarStamp::kSweepEnd;
  double scan_period_s = 0.1;  ///< duration of one sweep [s]
  /// LiDAR -> body (VN100) extrinsic: p_body = T_body_lidar * p_lidar. Rotation orthonormalized.
  Eigen::Isometry3d T_body_lidar = Eigen::Isometry3d::Identity();
  /// Ouster only: the sensor's nominal mode, columns (width) and beams (height) of an organized
  /// cloud. For consumers that need the geometry; the bag reader takes the shape from each message.
  uint32_t ouster_columns = 1024;
  uint32_t ouster_rings = 128;

  /// The scan period in integer nanoseconds.
  int64_t scan_period_ns() const;
};

/// The directory bare profile names resolve in: $QLIO_CONFIG_DIR if set, else the source tree's
/// config/ directory.
std::filesystem::path dataset_config_dir();

/// Loads a profile: a bare name like `mcd-ouster` means `<dataset_config_dir()>/mcd-ouster.yaml`;
/// anything with a '/' or a .yaml/.yml ending is a file path. Throws common::InputError naming the
/// file and the problem (missing file, YAML syntax, unknown key, bad enum name, bad value).
DatasetProfile load_dataset_profile(std::string_view name_or_path);

/// Parses the `dataset:` section of a profile document. Unknown top-level sections are ignored
/// (they belong to other modules); unknown keys inside `dataset:` are errors. `source` names the
/// document in error messages; `default_name` is used when the section has no `name:`.
DatasetProfile parse_dataset_profile(std::string_view yaml_text, std::string_view source,
                                     std::string_view default_name);
/// The same on a document already parsed (parse_yaml_document), for readers of its other
/// sections.
DatasetProfile parse_dataset_profile(const YAML::Node& root, std::string_view source,
                                     std::string_view default_name);

}  // namespace qlio::dataset
