#pragma once

#include <Eigen/Geometry>
#include <cstdint>
#include <deque>
#include <functional>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include "common/sensor_data.hpp"
#include "host/host_filter.hpp"
#include "host/quantized_update.hpp"
#include "protocol/messages.hpp"

namespace qlio::host {

using Bytes = std::vector<uint8_t>;

struct HostNodeConfig {
  EstimatorConfig estimator;
  /// The estimator for quantized measurements (float measurements always use the Gaussian one).
  QuantizedUpdateConfig update;
  /// LiDAR -> body (IMU) extrinsic, fixed: p_body = T_body_lidar * p_lidar.
  Eigen::Isometry3d T_body_lidar = Eigen::Isometry3d::Identity();
  /// How long past a scan's end t_k, in IMU data time (the host's live IMU stamp), the host waits
  /// for that scan's MEASUREMENTS before it gives up on the scan and answers the next request
  /// [s]. Below the filter's re-propagation window (1 s, HostFilter max_delay_s), beyond which
  /// the update could not be applied anyway. Must be > 0.
  double measurement_timeout_s = 0.5;
  /// IMU motion samples per POSE_RESPONSE, evenly spaced inside (t_prev, t_k), at most
  /// protocol::kMaxMotionSamples; 0: none (the co-processor interpolates dT_k at constant
  /// velocity, as in the paper).
  int motion_samples = 0;
  /// Send the prior's pose covariance (its Cholesky factor) in every POSE_RESPONSE, so that the
  /// co-processor's re-association is regularized by the filter's own prior (an extension).
  bool send_prior_spread = false;
  /// This host's id in its acknowledgement, nonzero (0 marks a co-processor's HANDSHAKE; the
  /// daemon draws it at random, so that a second host on the link shows).
  uint32_t session = 1;
  /// The replayed data's fingerprint (dataset::FingerprintedSource) in the acknowledgement, so
  /// that a co-processor replaying other data shows; 0: none (in-process runs).
  uint64_t data_fingerprint = 0;
};

/// The lower Cholesky factor of belief.P's pose block [dp, dtheta], as POSE_RESPONSE carries it;
/// nullopt if that block is not positive definite in f32.
std::optional<protocol::Matrix6f> pose_sqrt_cov(const Belief& belief);

/// What happened to one scan on the host.
struct HostScanReport {
  uint32_t scan_id = 0;
  common::Stamp t_k;
  std::size_t measurements = 0, groups = 0, message_bytes = 0;
  bool applied = false;  ///< the update ran with measurements
  int iterations = 0;
  double decode_ms = 0.0, update_ms = 0.0;
  common::StampedPose pose;  ///< posterior body pose at t_k
};

/// Turns one decoded MEASUREMENTS message into the estimator's interval residuals: each member's
/// dequantized LiDAR point in the body frame, its bucket's normal, and its residual interval
/// (with params.dither, the cell less the dither of scan `scan_id`'s member, in stream order;
/// the scan id is the MEASUREMENTS header's).
std::vector<QuantizedResidual> dequantize_measurements(const protocol::Measurements& measurements,
                                                       const protocol::QuantizerParams& params,
                                                       const Eigen::Isometry3d& T_body_lidar,
                                                       uint32_t scan_id);

/// The host of the paper's Sec. III-A, sans-IO: IMU samples and message bytes in, bytes out.
/// It acknowledges the co-processor's HANDSHAKE once its IMU is initialized; answers
/// POSE_REQUEST(t_k) in order as soon as its IMU has passed t_k and the previous scan's update is
/// applied; applies MEASUREMENTS at t_k with the quantized MAP update and re-propagates the IMU
/// received since (HostFilter), then sends STATE_UPDATE. IMU handling never waits on the link.
///
/// Loss recovery (in data time, no clock): while it awaits scan k's MEASUREMENTS, once its live
/// IMU stamp is past t_k + config.measurement_timeout_s it gives scan k up (the POSE_RESPONSE or
/// the MEASUREMENTS was lost, or they come too late), counts it (scans_timed_out()) and answers
/// the next request; a request whose deadline has already passed when its turn comes is given up
/// the same way, unanswered. MEASUREMENTS that still arrive for a given-up scan are rejected and
/// counted. The co-processor learns it from the next POSE_RESPONSE (Coprocessor: the host is done
/// with every scan before the one it answers).
class HostNode {
 public:
  using Clock = std::function<double()>;
  explicit HostNode(const HostNodeConfig& config, Clock clock = {});

  std::vector<Bytes> on_imu(const common::ImuSample& sample);
  /// A message from the co-processor. Malformed or unexpected ones are counted and ignored.
  std::vector<Bytes> on_message(std::span<const uint8_t> bytes);

  std::vector<HostScanReport> take_reports();

  const HostFilter& filter() const { return filter_; }
  bool linked() const { return acked_; }
  /// Why this link cannot run, once a HANDSHAKE showed it (another co-processor session or
  /// another host's acknowledgement on the link, or a co-processor whose LiDAR extrinsic or
  /// replayed data differs); empty while none did. The first finding stays; the node answers
  /// nothing more (but the acknowledgement that tells the co-processor of a different set-up),
  /// and the driver ends the run on it.
  const std::string& conflict() const { return conflict_; }
  int64_t rejected_messages() const { return rejected_messages_; }
  const std::string& last_error() const { return last_error_; }
  /// Scans given up for their MEASUREMENTS (each once), and what the last one was.
  int64_t scans_timed_out() const { return scans_timed_out_; }
  const std::string& last_timeout() const { return last_timeout_; }

 private:
  struct Request {
    uint32_t scan_id = 0;
    common::Stamp t_k;
    Eigen::Isometry3d T_world_body_prior = Eigen::Isometry3d::Identity();  ///< as answered
  };

  Bytes encode(protocol::Body body, uint32_t scan_id);
  std::vector<Bytes> answer_ready();
  std::vector<Bytes> on_handshake(const protocol::Handshake& handshake);
  /// The acknowledgement of the co-processor's HANDSHAKE: its parameters and session, ours, and
  /// this host's LiDAR extrinsic and data fingerprint.
  Bytes acknowledgement();
  /// config_.motion_samples poses from the pose database, evenly spaced inside the response's
  /// (t_prev, t_k), relative to the prior T_world_body_k; fewer when the database lacks them.
  std::vector<protocol::MotionSample> motion_samples(const protocol::PoseResponse& response,
                                                     const Eigen::Isometry3d& T_world_body_k) const;
  Bytes apply_measurements(const protocol::Message& message, std::size_t bytes, double decode_s);
  void reject(std::string error);
  /// Whether the measurement deadline of a scan ending at t_k has passed (live IMU stamp).
  bool past_deadline(common::Stamp t_k) const;
  void time_out(const Request& request, bool answered);
  double now() const { return clock_ ? clock_() : 0.0; }

  HostNodeConfig config_;
  Clock clock_;
  HostFilter filter_;
  /// The co-processor's HANDSHAKE (quantizer parameters, session), once one came.
  std::optional<protocol::Handshake> handshake_;
  bool acked_ = false;
  std::string conflict_;
  uint16_t seq_ = 0;
  std::deque<Request> requests_;
  std::optional<Request> awaiting_;  ///< answered, measurements not yet applied
  std::optional<common::StampedPose> last_posterior_;
  std::vector<HostScanReport> reports_;
  int64_t rejected_messages_ = 0;
  std::string last_error_;
  int64_t scans_timed_out_ = 0;
  std::string last_timeout_;
  std::optional<uint32_t> last_timed_out_id_;
};

}  // namespace qlio::host
