#pragma once

#include <deque>
#include <optional>

#include "common/geometry.hpp"
#include "common/stamp.hpp"

namespace qlio::host {

/// The pose database (paper Sec. III-B): stamped body poses in time order, answering "pose at t"
/// and "relative pose between t_a and t_b" by interpolation (SLERP on rotation, linear on
/// translation). Entries older than `window_s` before the newest are dropped.
class PoseHistory {
 public:
  explicit PoseHistory(double window_s = 5.0) : window_s_(window_s) {}

  /// Appends a pose; a pose with the newest entry's stamp replaces it (the posterior after an
  /// update replaces the prediction). Older stamps than the newest are ignored (returns false).
  bool add(const common::StampedPose& pose);

  /// The pose at t, interpolated; nullopt outside [oldest, newest].
  std::optional<Eigen::Isometry3d> pose_at(common::Stamp t) const;

  /// T_a_b = T_world_a^-1 T_world_b: maps points from the body at t_b to the body at t_a.
  std::optional<Eigen::Isometry3d> relative_pose(common::Stamp t_a, common::Stamp t_b) const;

  /// All entries with stamps in [t0, t1].
  std::vector<common::StampedPose> between(common::Stamp t0, common::Stamp t1) const;

  bool empty() const { return poses_.empty(); }
  std::size_t size() const { return poses_.size(); }
  const common::StampedPose& newest() const { return poses_.back(); }
  const common::StampedPose& oldest() const { return poses_.front(); }

 private:
  /// The first entry with stamp >= t (end() if none).
  std::deque<common::StampedPose>::const_iterator first_not_before(common::Stamp t) const;

  double window_s_;
  std::deque<common::StampedPose> poses_;
};

/// SLERP + linear interpolation between two poses, s in [0, 1].
Eigen::Isometry3d interpolate_pose(const Eigen::Isometry3d& a, const Eigen::Isometry3d& b,
                                   double s);

}  // namespace qlio::host
