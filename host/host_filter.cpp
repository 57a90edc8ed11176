#include "host/host_filter.hpp"

#include <stdexcept>
#include <string>

namespace qlio::host {

HostFilter::HostFilter(const EstimatorConfig& config, double max_delay_s)
    : max_delay_s_(max_delay_s), anchor_(config), live_(config) {
  if (!(max_delay_s >= 0.0)) throw std::invalid_argument("HostFilter: max_delay_s must be >= 0");
}

bool HostFilter::add_imu(const common::ImuSample& sample) {
  if (!live_.initialized()) {
    const bool accepted = live_.add_imu(sample);
    if (live_.initialized()) anchor_ = live_;  // the initial belief is the first anchor
    return accepted;
  }
  if (!live_.add_imu(sample)) return false;
  pending_.push_back(sample);
  fold_old_imu();
  return true;
}

void HostFilter::fold_old_imu() {
  // The same add_imu calls the replay would make, so folding does not change any result.
  while (!pending_.empty() && live_.stamp().sec_since(pending_.front().stamp) > max_delay_s_) {
    anchor_.add_imu(pending_.front());
    pending_.pop_front();
  }
}

bool HostFilter::can_update_at(common::Stamp t_k) const {
  return initialized() && t_k >= anchor_.stamp() && t_k <= live_.stamp();
}

std::pair<Estimator, std::size_t> HostFilter::replay_to(common::Stamp t) const {
  Estimator e = anchor_;
  std::size_t used = 0;
  while (used < pending_.size() && pending_[used].stamp <= t) e.add_imu(pending_[used++]);
  // t <= live_stamp(), so a sample after t exists whenever t is not on a sample's stamp.
  if (e.stamp() < t) e.propagate_to(t, pending_[used]);
  return {std::move(e), used};
}

std::optional<Belief> HostFilter::prior_at(common::Stamp t_k) const {
  if (!can_update_at(t_k)) return std::nullopt;
  return replay_to(t_k).first.belief();
}

UpdateResult HostFilter::update_at(common::Stamp t_k, const Update& update) {
  if (!initialized()) throw std::invalid_argument("HostFilter::update_at: not initialized");
  if (t_k < anchor_.stamp()) {
    throw std::invalid_argument("HostFilter::update_at: t_k = " + std::to_string(t_k.ns) +
                                " ns is before the anchor (" + std::to_string(anchor_.stamp().ns) +
                                " ns: the last update or the re-propagation window)");
  }
  if (t_k > live_.stamp()) {
    throw std::invalid_argument("HostFilter::update_at: t_k = " + std::to_string(t_k.ns) +
                                " ns is after the latest IMU sample (" +
                                std::to_string(live_.stamp().ns) + " ns)");
  }
  auto [e, used] = replay_to(t_k);
  const UpdateResult result = e.apply_update(update);
  // Commit: the posterior at t_k is the new anchor, the IMU after it is re-propagated.
  anchor_ = e;
  pending_.erase(pending_.begin(), pending_.begin() + static_cast<std::ptrdiff_t>(used));
  for (const common::ImuSample& sample : pending_) e.add_imu(sample);
  live_ = std::move(e);
  last_update_ = t_k;
  return result;
}

Eigen::Isometry3d HostFilter::posterior_pose(common::Stamp t_k) const {
  const std::optional<Eigen::Isometry3d> pose = live_.history().pose_at(t_k);
  if (!pose) {
    throw std::out_of_range("HostFilter::posterior_pose: t_k = " + std::to_string(t_k.ns) +
                            " ns is outside the pose history");
  }
  return *pose;
}

}  // namespace qlio::host
