#pragma once

#include <Eigen/Geometry>
#include <deque>
#include <functional>
#include <optional>
#include <vector>

#include "common/geometry.hpp"
#include "common/sensor_data.hpp"
#include "coprocessor/local_map.hpp"
#include "coprocessor/plane_association.hpp"
#include "coprocessor/preprocess.hpp"
#include "host/estimator.hpp"

namespace qlio::pipeline {

/// Everything the centralized (unsplit, float) LIO needs. Defaults: the paper's Ouster set-up.
struct CentralConfig {
  host::EstimatorConfig estimator;
  coprocessor::PreprocessConfig preprocess;
  double scan_voxel_m = 0.4;  ///< scan downsampling leaf [m]
  coprocessor::LocalMapConfig map;
  coprocessor::AssociationConfig association;
  double laser_point_var_m2 = 0.001;  ///< point-to-plane measurement variance (LASER_POINT_COV)
  /// LiDAR -> body (IMU) extrinsic, fixed: p_body = T_body_lidar * p_lidar.
  Eigen::Isometry3d T_body_lidar = Eigen::Isometry3d::Identity();
};

/// Wall time per stage of one scan [ms], measured with the clock the driver supplies.
struct StageTimes {
  double preprocess_ms = 0, undistort_ms = 0, downsample_ms = 0, association_ms = 0, solve_ms = 0,
         map_insert_ms = 0, total_ms = 0;
};

/// What happened to one scan.
struct ScanReport {
  common::StampedPose pose;  ///< posterior body pose at the scan end
  std::size_t points_in = 0, points_preprocessed = 0, points_downsampled = 0, points_used = 0;
  std::size_t points_inserted = 0, map_points = 0;
  int iterations = 0, searches = 0;
  bool converged = false;
  bool map_initialized = false;  ///< this scan started the map (no update)
  bool updated = false;          ///< the iterated update ran with measurements
  StageTimes times;
};

/// The point-to-plane measurement model at x: associate the scan (re-running the k-NN search when
/// `search`), and accumulate each match's row (FAST-LIO2 h_share_model) with variance
/// `point_var_m2`. `matches` (optional) receives the number of accepted matches.
host::PoseInformation linearize_point_to_plane(coprocessor::PlaneAssociator& associator,
                                               const coprocessor::LocalMap& map,
                                               const host::NavState& x, bool search,
                                               const Eigen::Isometry3d& T_body_lidar,
                                               double point_var_m2, std::size_t* matches = nullptr);

/// A monotonic clock in seconds, supplied by the driver (the core holds no clock). Empty: stage
/// times stay zero.
using StageClock = std::function<double()>;

/// FAST-LIO2 run in one process: the host estimator and the co-processor front end composed,
/// re-associating inside the iterated update. Sans-IO: feed events in availability order (by
/// common::available_at, IMU first on ties, as SimSource and BagSource deliver them). A scan that
/// arrives after an IMU sample past its end was already consumed is dropped as late.
class CentralOdometry {
 public:
  explicit CentralOdometry(const CentralConfig& config, StageClock clock = {});

  /// Feeds one event; returns the reports of the scans it completed (a scan completes when an IMU
  /// sample after its end has arrived).
  std::vector<ScanReport> add(const common::SensorEvent& event);
  /// Completes the scans still waiting, propagating with the last input held.
  std::vector<ScanReport> finish();

  const host::Estimator& estimator() const { return estimator_; }
  const coprocessor::LocalMap& map() const { return map_; }
  /// Scans dropped because they arrived before the IMU initialization finished.
  int64_t scans_before_init() const { return scans_before_init_; }
  /// Scans dropped because they ended before the filter's current time (out of order input).
  int64_t scans_late() const { return scans_late_; }

 private:
  std::vector<ScanReport> drain(bool flush);
  ScanReport process_scan(const common::LidarScan& scan, const common::ImuSample* next_imu);
  coprocessor::IntraScanMotion intra_scan_motion(const common::LidarScan& scan) const;
  host::PoseInformation linearize(const host::NavState& x, bool search);
  double now() const { return clock_ ? clock_() : 0.0; }

  CentralConfig config_;
  StageClock clock_;
  host::Estimator estimator_;
  coprocessor::LocalMap map_;
  coprocessor::PlaneAssociator associator_;
  std::deque<common::ImuSample> imu_queue_;
  std::deque<common::LidarScan> scan_queue_;
  int64_t scans_before_init_ = 0;
  int64_t scans_late_ = 0;
  std::optional<common::Stamp> last_update_;  ///< the last scan end the filter updated at
  std::size_t last_match_count_ = 0;
  double association_s_ = 0.0;  ///< accumulated inside the update's measurement model
};

}  // namespace qlio::pipeline
