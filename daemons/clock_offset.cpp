#include "daemons/clock_offset.hpp"

#include <variant>

#include "protocol/codec.hpp"

namespace qlio::daemons {

bool ClockOffsetEstimator::add(const ClockSample& sample) {
  const double rtt_s = sample.t_receive_s - sample.t_send_s;
  if (!(rtt_s >= 0.0)) return false;
  ++samples_;
  if (!best_ || rtt_s < best_->t_receive_s - best_->t_send_s) best_ = sample;
  return true;
}

std::optional<ClockOffsetEstimate> ClockOffsetEstimator::estimate() const {
  if (!best_) return std::nullopt;
  ClockOffsetEstimate e;
  e.samples = samples_;
  e.rtt_s = best_->t_receive_s - best_->t_send_s;
  e.offset_s = best_->t_remote_s - 0.5 * (best_->t_send_s + best_->t_receive_s);
  e.uncertainty_s = 0.5 * e.rtt_s;
  return e;
}

std::vector<uint8_t> encode_heartbeat(uint16_t seq, double t_s) {
  return protocol::encode(
      protocol::make_message(protocol::Heartbeat{common::Stamp::from_sec(t_s)}, seq, 0), {});
}

std::optional<HeartbeatStamp> decode_heartbeat(std::span<const uint8_t> bytes) {
  const std::optional<protocol::Header> header = protocol::decode_header(bytes);
  if (!header || header->type != protocol::MessageType::kHeartbeat) return std::nullopt;
  const protocol::DecodeResult decoded = protocol::decode(bytes, {});
  if (!decoded.message) return std::nullopt;
  const auto* beat = std::get_if<protocol::Heartbeat>(&decoded.message->body);
  if (beat == nullptr) return std::nullopt;
  return HeartbeatStamp{decoded.message->header.seq, beat->t.sec()};
}

nlohmann::json to_json(const ClockOffsetEstimate& e) {
  return {{"samples", e.samples},
          {"offset_ms", 1e3 * e.offset_s},
          {"rtt_ms", 1e3 * e.rtt_s},
          {"uncertainty_ms", 1e3 * e.uncertainty_s}};
}

}  // namespace qlio::daemons
