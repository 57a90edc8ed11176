#pragma once
// The link-level clock-offset estimate of the daemons (docs/daemons.md, "Clock offset"): the
// co-processor stamps a HEARTBEAT with its clock, the host answers with a HEARTBEAT stamped with
// its own clock on arrival, and the co-processor stamps the answer's arrival. Sans-IO: the caller
// supplies the three times of each exchange.

#include <cstddef>
#include <cstdint>
#include <nlohmann/json.hpp>
#include <optional>
#include <span>
#include <vector>

namespace qlio::daemons {

/// One ping-pong exchange: the local clock at the ping's send and at the pong's arrival, and the
/// remote clock when the remote end answered.
struct ClockSample {
  double t_send_s = 0.0;
  double t_remote_s = 0.0;
  double t_receive_s = 0.0;
};

struct ClockOffsetEstimate {
  std::size_t samples = 0;
  /// Remote clock minus local clock [s]: t_remote - (t_send + t_receive) / 2 of the sample with
  /// the shortest round trip (the NTP clock filter's choice: its delays are the least queued).
  double offset_s = 0.0;
  double rtt_s = 0.0;  ///< that sample's round trip t_receive - t_send
  /// Bound on the estimate's error: rtt / 2. Whatever the split of the round trip between the
  /// two directions, the remote stamp lies within [t_send, t_receive] in true time, so the true
  /// offset lies within offset_s +- rtt_s / 2.
  double uncertainty_s = 0.0;
};

class ClockOffsetEstimator {
 public:
  /// Adds one exchange; one whose pong arrived before its ping left (t_receive < t_send) cannot
  /// be and is ignored (returns false).
  bool add(const ClockSample& sample);
  std::optional<ClockOffsetEstimate> estimate() const;

 private:
  std::size_t samples_ = 0;
  std::optional<ClockSample> best_;
};

/// The HEARTBEAT of a ping or a pong, stamped with a replay clock (seconds, rounded to ns). A
/// pong carries its ping's seq, so a pong that comes after its ping was given up is told apart.
std::vector<uint8_t> encode_heartbeat(uint16_t seq, double t_s);

struct HeartbeatStamp {
  uint16_t seq = 0;
  double t_s = 0.0;
};
/// The seq and stamp of a HEARTBEAT; unset for any other (or undecodable) message.
std::optional<HeartbeatStamp> decode_heartbeat(std::span<const uint8_t> bytes);

nlohmann::json to_json(const ClockOffsetEstimate& estimate);

}  // namespace qlio::daemons
