#pragma once

#include <cstdint>
#include <deque>
#include <span>
#include <string>
#include <vector>

#include "pipeline/central_odometry.hpp"
#include "protocol/messages.hpp"

namespace qlio::pipeline {

using Bytes = std::vector<uint8_t>;

/// A scan the central host received and fused.
struct CentralHostReport {
  uint32_t scan_id = 0;
  std::size_t message_bytes = 0;
  std::size_t points = 0;  ///< decoded points
  double decode_ms = 0.0;
  ScanReport scan;
};

/// The host of the centralized baselines (central float, INT8, Draco): it receives whole scans
/// (SCAN_DATA), decodes them and runs the float LIO (CentralOdometry) on them. IMU samples are
/// buffered and fed up to each scan as it arrives, so a scan delayed by the link is fused at its
/// own time, exactly as if it had arrived on time. It acknowledges the handshake at once.
class CentralHost {
 public:
  /// `config.preprocess` is applied by the co-processor; the host's copy is made pass-through.
  CentralHost(const CentralConfig& config, StageClock clock = {});

  std::vector<Bytes> on_imu(const common::ImuSample& sample);
  std::vector<Bytes> on_message(std::span<const uint8_t> bytes);
  /// Fuses what is still waiting (end of data).
  void finish();

  std::vector<CentralHostReport> take_reports();
  const CentralOdometry& odometry() const { return odometry_; }
  int64_t rejected_messages() const { return rejected_messages_; }
  const std::string& last_error() const { return last_error_; }

 private:
  /// This host's id in its acknowledgement (in-process only: one host, so a fixed one).
  static constexpr uint32_t kSession = 1;

  void feed_until(common::Stamp t);
  void collect(std::vector<ScanReport> reports);

  StageClock clock_;
  Eigen::Isometry3d T_body_lidar_;
  CentralOdometry odometry_;
  protocol::QuantizerParams params_;
  uint16_t seq_ = 0;
  std::deque<common::ImuSample> imu_;        ///< received, not yet fed
  std::deque<CentralHostReport> in_flight_;  ///< fed, waiting for the IMU after their end
  std::vector<CentralHostReport> reports_;
  int64_t rejected_messages_ = 0;
  std::string last_error_;
};

}  // namespace qlio::pipeline
