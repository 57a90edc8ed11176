#pragma once
// A fingerprint of the data a daemon replays, so that the two ends of a split run can tell (in
// the HANDSHAKE) that they replay the same data: a bag or sim sequence given to one end and
// another to the other end would otherwise run on, with the host's IMU poses answering another
// trajectory's scans.

#include <cstddef>
#include <cstdint>
#include <deque>
#include <memory>
#include <optional>
#include <string>

#include "common/sensor_source.hpp"

namespace qlio::dataset {

struct ReplayFingerprintConfig {
  std::size_t imu_samples = 16;  ///< IMU samples the fingerprint covers (the first ones)
  double read_limit_s = 1.0;     ///< read at most this much data time ahead for them [s]
};

/// Another source, read ahead far enough to fingerprint its data: FNV-1a 64 over the first
/// `imu_samples` IMU samples' stamps (ns, exact) and readings (rounded to 1e-6 m/s^2 and
/// 1e-6 rad/s, so that a sim sequence computed by another libm almost surely gives the same).
/// Only the IMU samples count: they come first (a scan is available at its end) and are cheap,
/// and two replays of one sequence that differ in its LiDAR would differ in their profiles, which
/// the HANDSHAKE's extrinsic already compares. 0 when no IMU sample comes within `read_limit_s`
/// of the first event: nothing to compare. The events read ahead are handed out first, so the
/// replay sees the source unchanged.
class FingerprintedSource final : public common::SensorSource {
 public:
  explicit FingerprintedSource(std::unique_ptr<common::SensorSource> inner,
                               const ReplayFingerprintConfig& config = {});
  std::optional<common::SensorEvent> next() override;
  std::string describe() const override { return inner_->describe(); }

  uint64_t fingerprint() const { return fingerprint_; }

 private:
  std::unique_ptr<common::SensorSource> inner_;
  std::deque<common::SensorEvent> read_ahead_;
  bool exhausted_ = false;
  uint64_t fingerprint_ = 0;
};

}  // namespace qlio::dataset
