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
};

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
/// dequantized LiDAR point in the body frame, its bucket's normal, and its residual interval.
std::vector<QuantizedResidual> dequantize_measurements(const protocol::Measurements& measurements,
                                                       const protocol::QuantizerParams& params,
                                                       const Eigen::Isometry3d& T_body_lidar);

/// The host of the paper's Sec. III-A, sans-IO: IMU samples and message bytes in, bytes out.
/// It acknowledges the co-processor's HANDSHAKE once its IMU is initialized; answers
/// POSE_REQUEST(t_k) in order as soon as its IMU has passed t_k and the previous scan's update is
/// applied; applies MEASUREMENTS at t_k with the quantized MAP update and re-propagates the IMU
/// received since (HostFilter), then sends STATE_UPDATE. IMU handling never waits on the link.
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
  int64_t rejected_messages() const { return rejected_messages_; }
  const std::string& last_error() const { return last_error_; }

 private:
  struct Request {
    uint32_t scan_id = 0;
    common::Stamp t_k;
    Eigen::Isometry3d T_world_body_prior = Eigen::Isometry3d::Identity();  ///< as answered
  };

  Bytes encode(protocol::Body body, uint32_t scan_id);
  std::vector<Bytes> answer_ready();
  Bytes apply_measurements(const protocol::Message& message, std::size_t bytes, double decode_s);
  void reject(std::string error);
  double now() const { return clock_ ? clock_() : 0.0; }

  HostNodeConfig config_;
  Clock clock_;
  HostFilter filter_;
  std::optional<protocol::QuantizerParams> params_;
  bool acked_ = false;
  uint16_t seq_ = 0;
  std::deque<Request> requests_;
  std::optional<Request> awaiting_;  ///< answered, measurements not yet applied
  std::optional<common::StampedPose> last_posterior_;
  std::vector<HostScanReport> reports_;
  int64_t rejected_messages_ = 0;
  std::string last_error_;
};

}  // namespace qlio::host
