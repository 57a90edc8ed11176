#include "host/pose_history.hpp"

#include <algorithm>

namespace qlio::host {

Eigen::Isometry3d interpolate_pose(const Eigen::Isometry3d& a, const Eigen::Isometry3d& b,
                                   double s) {
  const Eigen::Quaterniond qa(a.linear()), qb(b.linear());
  Eigen::Isometry3d out = Eigen::Isometry3d::Identity();
  out.linear() = qa.slerp(s, qb).toRotationMatrix();
  out.translation() = a.translation() + s * (b.translation() - a.translation());
  return out;
}

std::deque<common::StampedPose>::const_iterator PoseHistory::first_not_before(
    common::Stamp t) const {
  return std::lower_bound(
      poses_.begin(), poses_.end(), t,
      [](const common::StampedPose& p, common::Stamp s) { return p.stamp < s; });
}

bool PoseHistory::add(const common::StampedPose& pose) {
  if (!poses_.empty()) {
    if (pose.stamp < poses_.back().stamp) return false;
    if (pose.stamp == poses_.back().stamp) {
      poses_.back() = pose;
      return true;
    }
  }
  poses_.push_back(pose);
  while (poses_.size() > 2 && pose.stamp.sec_since(poses_[1].stamp) > window_s_) {
    poses_.pop_front();
  }
  return true;
}

std::optional<Eigen::Isometry3d> PoseHistory::pose_at(common::Stamp t) const {
  if (poses_.empty() || t < poses_.front().stamp || t > poses_.back().stamp) return std::nullopt;
  const auto after =
      std::lower_bound(poses_.begin(), poses_.end(), t,
                       [](const common::StampedPose& p, common::Stamp s) { return p.stamp < s; });
  if (after->stamp == t) return after->T_world_body;
  const auto before = std::prev(after);
  const double s = t.sec_since(before->stamp) / after->stamp.sec_since(before->stamp);
  return interpolate_pose(before->T_world_body, after->T_world_body, s);
}

std::optional<Eigen::Isometry3d> PoseHistory::relative_pose(common::Stamp t_a,
                                                            common::Stamp t_b) const {
  const auto a = pose_at(t_a);
  const auto b = pose_at(t_b);
  if (!a || !b) return std::nullopt;
  return a->inverse() * *b;
}

std::vector<common::StampedPose> PoseHistory::between(common::Stamp t0, common::Stamp t1) const {
  std::vector<common::StampedPose> out;
  for (auto it = first_not_before(t0); it != poses_.end() && it->stamp <= t1; ++it) {
    out.push_back(*it);
  }
  return out;
}

}  // namespace qlio::host
