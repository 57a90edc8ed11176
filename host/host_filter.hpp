#pragma once

#include <Eigen/Geometry>
#include <deque>
#include <functional>
#include <optional>
#include <utility>

#include "common/sensor_data.hpp"
#include "host/estimator.hpp"

namespace qlio::host {

/// The host's filter with delayed updates (paper Sec. III-A: the host never waits on the link).
/// IMU samples propagate the live estimate at IMU rate. The measurements of scan k (stamp t_k)
/// arrive later; update_at(t_k, ...) applies them to the prior at t_k — the anchor (the last
/// posterior) propagated through the buffered IMU, the input interpolated at t_k exactly as
/// Estimator::propagate_to(t_k, next) does — makes the result the new anchor and re-propagates
/// the IMU received after t_k to the present. The result equals an Estimator that stopped at t_k,
/// updated and went on (the same calls in the same order).
///
/// Valid update times t_k: anchor_stamp() <= t_k <= live_stamp(). The lower bound is the last
/// update (an equal stamp is allowed: a second update at the same time) or, when no update came
/// for max_delay_s, the oldest time still re-propagatable (older IMU is folded into the anchor so
/// the buffer stays bounded). The upper bound needs the IMU to have reached t_k: t_k equal to a
/// sample's stamp needs no later sample, t_k between samples needs the next one.
class HostFilter {
 public:
  using Update = std::function<UpdateResult(Belief&)>;

  /// max_delay_s: how far behind the newest IMU sample an update may still come [s].
  explicit HostFilter(const EstimatorConfig& config = {}, double max_delay_s = 1.0);

  /// Propagates the live estimate to the sample (static initialization first) and buffers it for
  /// re-propagation. Returns false (ignoring it) when it is not after the live stamp.
  bool add_imu(const common::ImuSample& sample);

  /// Whether update_at(t_k, ...) would be accepted now.
  bool can_update_at(common::Stamp t_k) const;

  /// The belief at t_k (prior of a scan at t_k); nullopt unless can_update_at(t_k).
  std::optional<Belief> prior_at(common::Stamp t_k) const;

  /// Applies `update` to the prior at t_k, records its result in the pose history at t_k, makes it
  /// the new anchor and re-propagates the later IMU. The filter is rebased at t_k even when the
  /// update reports applied = false (as an in-order Estimator that propagated to t_k), so later
  /// updates must not be older than t_k. Throws std::invalid_argument unless can_update_at(t_k)
  /// (not initialized, t_k before the anchor, or the IMU not yet at t_k); the filter is unchanged
  /// when it throws (also when `update` throws).
  UpdateResult update_at(common::Stamp t_k, const Update& update);

  bool initialized() const { return live_.initialized(); }
  /// The belief at live_stamp(), the latest IMU stamp.
  const Belief& live() const { return live_.belief(); }
  common::Stamp live_stamp() const { return live_.stamp(); }
  /// The pose database: posteriors at update times, propagated poses in between.
  const PoseHistory& history() const { return live_.history(); }
  /// The pose at t_k from the history (the posterior after update_at(t_k, ...)). Throws
  /// std::out_of_range when t_k is outside the history.
  Eigen::Isometry3d posterior_pose(common::Stamp t_k) const;

  /// The anchor: the last posterior (or the initial / folded belief) and its stamp.
  const Belief& anchor() const { return anchor_.belief(); }
  common::Stamp anchor_stamp() const { return anchor_.stamp(); }
  std::optional<common::Stamp> last_update_stamp() const { return last_update_; }
  /// IMU samples after the anchor, kept for re-propagation.
  std::size_t buffered_imu() const { return pending_.size(); }
  const Estimator& estimator() const { return live_; }

 private:
  /// The anchor replayed to t (anchor_stamp() <= t <= live_stamp()), and how many buffered
  /// samples (those with stamp <= t) it consumed.
  std::pair<Estimator, std::size_t> replay_to(common::Stamp t) const;
  void fold_old_imu();

  double max_delay_s_;
  Estimator anchor_;  ///< at the last posterior; pending_ holds the IMU after it
  Estimator live_;    ///< anchor_ propagated through pending_
  std::deque<common::ImuSample> pending_;
  std::optional<common::Stamp> last_update_;
};

}  // namespace qlio::host
