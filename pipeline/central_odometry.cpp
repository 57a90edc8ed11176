#include "pipeline/central_odometry.hpp"

#include <algorithm>

#include "coprocessor/undistort.hpp"
#include "coprocessor/voxel_downsample.hpp"

namespace qlio::pipeline {

host::PoseInformation linearize_point_to_plane(coprocessor::PlaneAssociator& associator,
                                               const coprocessor::LocalMap& map,
                                               const host::NavState& x, bool search,
                                               const Eigen::Isometry3d& T_body_lidar,
                                               double point_var_m2, std::size_t* matches) {
  const Eigen::Isometry3d T_world_body = x.T_world_body();
  const auto found = associator.associate(map, T_world_body * T_body_lidar, search);
  host::PoseInformation info;
  for (const auto& match : found) {
    const auto row = coprocessor::measurement_row(match, T_world_body, T_body_lidar);
    info.add(row.H, row.residual_m, point_var_m2);
  }
  if (matches) *matches = found.size();
  return info;
}

CentralOdometry::CentralOdometry(const CentralConfig& config, StageClock clock)
    : config_(config),
      clock_(std::move(clock)),
      estimator_(config.estimator),
      map_(config.map),
      associator_(config.association) {}

std::vector<ScanReport> CentralOdometry::add(const common::SensorEvent& event) {
  if (const auto* imu = std::get_if<common::ImuSample>(&event)) {
    imu_queue_.push_back(*imu);
  } else {
    scan_queue_.push_back(std::get<common::LidarScan>(event));
  }
  return drain(false);
}

std::vector<ScanReport> CentralOdometry::finish() { return drain(true); }

std::vector<ScanReport> CentralOdometry::drain(bool flush) {
  std::vector<ScanReport> reports;
  while (true) {
    if (scan_queue_.empty()) {
      for (const auto& imu : imu_queue_) estimator_.add_imu(imu);
      imu_queue_.clear();
      return reports;
    }
    const common::LidarScan& scan = scan_queue_.front();
    while (!imu_queue_.empty() && imu_queue_.front().stamp <= scan.end) {
      estimator_.add_imu(imu_queue_.front());
      imu_queue_.pop_front();
    }
    if (imu_queue_.empty() && !flush) return reports;
    if (!estimator_.initialized()) {
      ++scans_before_init_;
    } else if (scan.end < estimator_.stamp()) {
      ++scans_late_;  // the filter is already past this sweep's end: it cannot be fused
    } else {
      reports.push_back(process_scan(scan, imu_queue_.empty() ? nullptr : &imu_queue_.front()));
    }
    scan_queue_.pop_front();
  }
}

coprocessor::IntraScanMotion CentralOdometry::intra_scan_motion(
    const common::LidarScan& scan) const {
  const auto& history = estimator_.history();
  const Eigen::Isometry3d T_end_world = history.newest().T_world_body.inverse();
  // The poses before the last update are predictions the update has since corrected: start at
  // the later of the sweep start and that update (earlier points extrapolate the first segment).
  common::Stamp from = std::max(scan.start, history.oldest().stamp);
  if (last_update_) from = std::max(from, *last_update_);
  coprocessor::IntraScanMotion motion;
  const auto poses = history.between(from, scan.end);
  if (const auto at_from = history.pose_at(from); at_from && poses.front().stamp > from) {
    motion.push_back({from.sec_since(scan.end), T_end_world * *at_from});
  }
  for (const auto& pose : poses) {
    motion.push_back({pose.stamp.sec_since(scan.end), T_end_world * pose.T_world_body});
  }
  return motion;
}

host::PoseInformation CentralOdometry::linearize(const host::NavState& x, bool search) {
  const double t0 = now();
  host::PoseInformation info =
      linearize_point_to_plane(associator_, map_, x, search, config_.T_body_lidar,
                               config_.laser_point_var_m2, &last_match_count_);
  association_s_ += now() - t0;
  return info;
}

ScanReport CentralOdometry::process_scan(const common::LidarScan& scan,
                                         const common::ImuSample* next_imu) {
  ScanReport report;
  const double t_start = now();
  if (next_imu) {
    estimator_.propagate_to(scan.end, *next_imu);
  } else {
    estimator_.propagate_to(scan.end);
  }
  report.points_in = scan.points.size();
  const double t_propagated = now();

  coprocessor::TimedCloud cloud = coprocessor::preprocess(scan, config_.preprocess);
  report.points_preprocessed = cloud.size();
  const double t_pre = now();
  coprocessor::undistort(cloud, intra_scan_motion(scan), config_.T_body_lidar);
  const double t_undistort = now();
  const coprocessor::TimedCloud down = coprocessor::voxel_downsample(cloud, config_.scan_voxel_m);
  std::vector<Eigen::Vector3f> p_lidar;
  p_lidar.reserve(down.size());
  for (const auto& point : down) p_lidar.push_back(point.p_lidar);
  report.points_downsampled = p_lidar.size();
  const double t_down = now();
  report.times.preprocess_ms = 1e3 * (t_pre - t_propagated);
  report.times.undistort_ms = 1e3 * (t_undistort - t_pre);
  report.times.downsample_ms = 1e3 * (t_down - t_undistort);

  double t_solved = t_down;
  if (map_.point_count() == 0) {
    report.map_initialized = true;
  } else {
    associator_.reset(p_lidar);
    association_s_ = 0.0;
    const host::UpdateResult result = estimator_.update(
        [this](const host::NavState& x, bool search) { return linearize(x, search); });
    t_solved = now();
    report.times.association_ms = 1e3 * association_s_;
    report.times.solve_ms = 1e3 * (t_solved - t_down - association_s_);
    report.iterations = result.iterations;
    report.searches = result.searches;
    report.converged = result.converged;
    report.updated = result.applied;
    report.points_used = last_match_count_;
  }

  const Eigen::Isometry3d T_world_lidar =
      estimator_.belief().x.T_world_body() * config_.T_body_lidar;
  std::vector<Eigen::Vector3f> p_world;
  p_world.reserve(p_lidar.size());
  const Eigen::Isometry3f T_wl = T_world_lidar.cast<float>();
  for (const auto& p : p_lidar) p_world.push_back(T_wl * p);
  if (report.map_initialized) {
    map_.add_points(p_world);
    report.points_inserted = p_world.size();
  } else {
    report.points_inserted = map_.insert(p_world, associator_.neighbors());
  }
  const double t_end = now();
  report.times.map_insert_ms = 1e3 * (t_end - t_solved);
  report.times.total_ms = 1e3 * (t_end - t_start);
  report.map_points = map_.point_count();
  report.pose = {estimator_.stamp(), estimator_.belief().x.T_world_body()};
  last_update_ = estimator_.stamp();
  return report;
}

}  // namespace qlio::pipeline
