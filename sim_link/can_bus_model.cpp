#include "sim_link/can_bus_model.hpp"

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <string>
#include <tuple>
#include <utility>

namespace qlio::sim_link {
namespace {

constexpr std::uint32_t kStandardIdLimit = 1U << 11;
constexpr std::uint32_t kExtendedIdLimit = 1U << 29;
constexpr int kIdExtensionBits = 18;
constexpr std::uint32_t kIdExtensionMask = (1U << kIdExtensionBits) - 1;

void require_time(double t_s, double now_s, const char* what) {
  if (!std::isfinite(t_s) || t_s < now_s) {
    throw std::invalid_argument(std::string("CanBusModel::") + what + ": time " +
                                std::to_string(t_s) + " s is before now (" + std::to_string(now_s) +
                                " s) or not finite");
  }
}

void require_rate(double rate_bps, const char* name) {
  if (!std::isfinite(rate_bps) || rate_bps <= 0.0) {
    throw std::invalid_argument(std::string("CanBusConfig: ") + name + " " +
                                std::to_string(rate_bps) + " must be positive");
  }
}

Stuffing length_stuffing(CanBusStuffing stuffing) {
  return stuffing == CanBusStuffing::kNone ? Stuffing::kNone : Stuffing::kWorstCase;
}

/// The arbitration order: a smaller key wins (see CanBusModel).
std::tuple<std::uint32_t, bool, std::uint32_t, bool, std::uint64_t> priority_key(
    const CanBusFrame& frame, std::uint64_t seq) {
  if (!frame.extended) return {frame.id, false, 0, frame.fd, seq};
  return {frame.id >> kIdExtensionBits, true, frame.id & kIdExtensionMask, frame.fd, seq};
}

}  // namespace

CanBusConfig can_bus_config(const LinkConfig& link) {
  if (link.kind != LinkKind::kCan && link.kind != LinkKind::kCanFd) {
    throw std::invalid_argument("link '" + to_string(link) + "' is not a CAN bus");
  }
  CanBusConfig config;
  config.bitrate_bps = link.bitrate_bps;
  config.data_bitrate_bps = link.data_bitrate_bps;
  config.fd = link.kind == LinkKind::kCanFd;
  config.stuffing =
      link.stuffing == Stuffing::kNone ? CanBusStuffing::kNone : CanBusStuffing::kWorstCase;
  config.impairments = link.impairments;
  config.background = link.can_background;
  return config;
}

namespace {

CanBusFrame background_frame(const CanBackgroundStream& stream) {
  CanBusFrame frame;
  frame.id = stream.id;
  frame.extended = stream.extended;
  frame.fd = stream.len > kCanMaxDataBytes;
  frame.brs = frame.fd;
  frame.len = static_cast<std::uint8_t>(std::min<std::size_t>(stream.len, kCanFdMaxDataBytes));
  return frame;
}

}  // namespace

void validate(const CanBusConfig& config) {
  require_rate(config.bitrate_bps, "bitrate_bps");
  require_rate(config.data_bitrate_bps, "data_bitrate_bps");
  if (config.error_flag_echo_bits > kCanErrorFlagEchoMaxBits) {
    throw std::invalid_argument("CanBusConfig: error_flag_echo_bits " +
                                std::to_string(config.error_flag_echo_bits) + " above 6");
  }
  for (const CanBackgroundStream& stream : config.background) {
    if (!std::isfinite(stream.period_s) || !(stream.period_s > 0.0) ||
        !std::isfinite(stream.offset_s) || stream.offset_s < 0.0) {
      throw std::invalid_argument("CanBusConfig: background id " + std::to_string(stream.id) +
                                  ": period must be > 0 and offset >= 0");
    }
    if (stream.len > kCanFdMaxDataBytes) {
      throw std::invalid_argument("CanBusConfig: background id " + std::to_string(stream.id) +
                                  ": more than 64 data bytes");
    }
    try {
      validate_frame(config, background_frame(stream));
    } catch (const std::invalid_argument& e) {
      throw std::invalid_argument("CanBusConfig: background id " + std::to_string(stream.id) +
                                  ": " + e.what());
    }
  }
}

std::size_t can_error_frame_bits(const CanBusConfig& config) {
  return kCanErrorFlagBits + config.error_flag_echo_bits + kCanErrorDelimiterBits +
         kCanIntermissionBits;
}

void validate_frame(const CanBusConfig& config, const CanBusFrame& frame) {
  if (frame.id >= (frame.extended ? kExtendedIdLimit : kStandardIdLimit)) {
    throw std::invalid_argument("CAN id " + std::to_string(frame.id) + " does not fit in " +
                                (frame.extended ? "29" : "11") + " bits");
  }
  if (!frame.fd) {
    if (frame.len > kCanMaxDataBytes) {
      throw std::invalid_argument("classic CAN frame with " + std::to_string(frame.len) +
                                  " data bytes (at most 8)");
    }
    if (frame.brs) throw std::invalid_argument("classic CAN frame with BRS");
    return;
  }
  if (!config.fd) throw std::invalid_argument("CAN FD frame on a classic CAN bus");
  if (!is_valid_can_fd_length(frame.len)) {
    throw std::invalid_argument("CAN FD frame with " + std::to_string(frame.len) +
                                " data bytes (valid: 0..8, 12, 16, 20, 24, 32, 48, 64)");
  }
}

std::size_t can_bus_frame_bits(const CanBusConfig& config, const CanBusFrame& frame) {
  validate_frame(config, frame);
  if (frame.fd) {
    return can_fd_frame_bits(frame.len, frame.extended, length_stuffing(config.stuffing))
        .total_bits();
  }
  if (config.stuffing == CanBusStuffing::kExact) {
    return can_frame_bits_exact(frame.id, frame.extended, frame.payload());
  }
  return can_frame_bits(frame.len, frame.extended, length_stuffing(config.stuffing));
}

double can_bus_frame_duration_s(const CanBusConfig& config, const CanBusFrame& frame) {
  if (frame.fd && frame.brs) {
    validate_frame(config, frame);
    const CanFdFrameBits bits =
        can_fd_frame_bits(frame.len, frame.extended, length_stuffing(config.stuffing));
    return can_fd_frame_duration_s(bits, config.bitrate_bps, config.data_bitrate_bps);
  }
  return static_cast<double>(can_bus_frame_bits(config, frame)) / config.bitrate_bps;
}

double can_bus_frame_prefix_s(const CanBusConfig& config, const CanBusFrame& frame,
                              std::size_t bits) {
  const std::size_t total = can_bus_frame_bits(config, frame);
  if (bits > total) {
    throw std::invalid_argument("frame prefix of " + std::to_string(bits) + " bits of a " +
                                std::to_string(total) + "-bit frame");
  }
  if (!(frame.fd && frame.brs)) return static_cast<double>(bits) / config.bitrate_bps;
  // Arbitration rate up to BRS and from the CRC delimiter on (kCanFdTailBits), data rate between.
  const CanFdFrameBits split =
      can_fd_frame_bits(frame.len, frame.extended, length_stuffing(config.stuffing));
  const std::size_t header = split.arbitration_bits - kCanFdTailBits;
  const std::size_t in_header = std::min(bits, header);
  const std::size_t in_data = std::min(bits - in_header, split.data_bits);
  const std::size_t in_tail = bits - in_header - in_data;
  return static_cast<double>(in_header + in_tail) / config.bitrate_bps +
         static_cast<double>(in_data) / config.data_bitrate_bps;
}

double CanBusStats::utilization(double span_s) const {
  if (!(span_s > 0.0)) {
    throw std::invalid_argument("utilization over a span of " + std::to_string(span_s) + " s");
  }
  return busy_s / span_s;
}

CanBusModel::CanBusModel(CanBusConfig config)
    : config_(std::move(config)), impairments_(config_.impairments) {
  validate(config_);
  for (const CanBackgroundStream& stream : config_.background) {
    background_.push_back({stream, background_frame(stream), stream.offset_s, 0});
  }
}

void CanBusModel::release_background(double t_s) {
  for (std::size_t i = 0; i < background_.size(); ++i) {
    Background& b = background_[i];
    while (b.next_release_s <= t_s) {
      CanBusFrame frame = b.frame;
      if (frame.len > 0) frame.data[0] = static_cast<std::uint8_t>(b.released);  // a counter
      queues_[background_node(i)].push_back({frame, b.next_release_s, next_seq_++});
      b.released += 1;
      b.next_release_s = b.stream.offset_s + static_cast<double>(b.released) * b.stream.period_s;
    }
  }
}

void CanBusModel::reset_time_origin() {
  if (on_wire_ || pending() != 0 || !background_.empty()) {
    throw std::logic_error(
        "CanBusModel::reset_time_origin: the bus is busy, has queued frames or background "
        "traffic");
  }
  last_deliver_s_ = std::max(0.0, last_deliver_s_ - now_s_);
  idle_since_s_ = std::max(0.0, idle_since_s_ - now_s_);
  now_s_ = 0.0;
}

void CanBusModel::submit(std::size_t node, const CanBusFrame& frame, double t_s) {
  require_time(t_s, now_s_, "submit");
  validate_frame(config_, frame);
  std::deque<Pending>& queue = queues_[node];
  const double t_ready_s = queue.empty() ? t_s : std::max(t_s, queue.back().t_ready_s);
  queue.push_back({frame, t_ready_s, next_seq_++});
}

std::optional<double> CanBusModel::earliest_ready_s() const {
  std::optional<double> earliest;
  for (const Background& b : background_) {
    if (!earliest || b.next_release_s < *earliest) earliest = b.next_release_s;
  }
  for (const auto& [node, queue] : queues_) {
    if (queue.empty()) continue;
    if (!earliest || queue.front().t_ready_s < *earliest) earliest = queue.front().t_ready_s;
  }
  return earliest;
}

std::optional<double> CanBusModel::next_start_s() const {
  const std::optional<double> ready_s = earliest_ready_s();
  if (!ready_s) return std::nullopt;
  return std::max(*ready_s, idle_since_s_);
}

std::optional<double> CanBusModel::next_event_s() const {
  if (on_wire_) return on_wire_->t_end_s;
  return next_start_s();
}

void CanBusModel::start_next(double t_start_s) {
  release_background(t_start_s);
  std::deque<Pending>* winner = nullptr;
  std::size_t winner_node = 0;
  for (auto& [node, queue] : queues_) {
    if (queue.empty() || queue.front().t_ready_s > t_start_s) continue;
    if (winner == nullptr || priority_key(queue.front().frame, queue.front().seq) <
                                 priority_key(winner->front().frame, winner->front().seq)) {
      winner = &queue;
      winner_node = node;
    }
  }
  Pending& head = winner->front();
  if (head.attempts == 0) {
    head.t_first_start_s = t_start_s;
  } else {
    stats_.retransmissions += 1;
  }
  CanTransmission tx;
  tx.node = winner_node;
  tx.frame = head.frame;
  tx.t_ready_s = head.t_ready_s;
  tx.t_first_start_s = head.t_first_start_s;
  tx.t_start_s = t_start_s;
  tx.bits = can_bus_frame_bits(config_, head.frame);
  tx.attempts = head.attempts + 1;
  // Bit errors can hit SOF..EOF; the intermission belongs to no frame.
  const std::size_t exposed_bits = tx.bits - kCanIntermissionBits;
  std::optional<std::size_t> error_bit;
  if (config_.error_position == CanErrorPosition::kFirstErrorBit) {
    error_bit = impairments_.sample_first_error_bit(exposed_bits);
  } else if (impairments_.sample_frame_error(exposed_bits)) {
    // A receiver's CRC error: the flag follows the ACK delimiter (the frame but EOF was sent).
    error_bit = exposed_bits - kCanEndOfFrameBits - 1;
  }
  on_wire_error_ = error_bit.has_value();
  if (on_wire_error_) {
    const std::size_t sent_bits = *error_bit + 1;  // through the erroneous bit
    const std::size_t error_frame_bits = can_error_frame_bits(config_);
    const double error_s = can_bus_frame_prefix_s(config_, head.frame, sent_bits) +
                           static_cast<double>(error_frame_bits) / config_.bitrate_bps;
    tx.t_end_s = t_start_s + error_s;
    head.attempts += 1;
    head.error_s += error_s;
    head.error_bits += sent_bits + error_frame_bits;
    stats_.error_frames += 1;
    stats_.error_bits += sent_bits + error_frame_bits;
    stats_.error_s += error_s;
    if (is_background_node(winner_node)) stats_.background_busy_s += error_s;
  } else {
    tx.t_end_s = t_start_s + can_bus_frame_duration_s(config_, head.frame);
    tx.error_s = head.error_s;
    tx.error_bits = head.error_bits;
    winner->pop_front();
  }
  on_wire_ = tx;
}

std::optional<CanTransmission> CanBusModel::finish_on_wire() {
  CanTransmission tx = *on_wire_;
  const bool error = on_wire_error_;
  on_wire_.reset();
  on_wire_error_ = false;
  idle_since_s_ = tx.t_end_s;
  stats_.busy_s += tx.t_end_s - tx.t_start_s;
  if (error) return std::nullopt;  // the frame stays queued and re-arbitrates
  stats_.frames += 1;
  stats_.bits += tx.bits;
  if (is_background_node(tx.node)) {
    stats_.background_frames += 1;
    stats_.background_busy_s += tx.t_end_s - tx.t_start_s;
  }
  tx.lost = impairments_.sample_loss();
  if (tx.lost) stats_.frames_lost += 1;
  // Receivers get frames in bus order: a delay never lets a frame overtake an earlier one.
  tx.t_deliver_s = std::max(tx.t_end_s + impairments_.sample_delay_s(), last_deliver_s_);
  last_deliver_s_ = tx.t_deliver_s;
  return tx;
}

std::vector<CanTransmission> CanBusModel::advance_to(double t_s) {
  require_time(t_s, now_s_, "advance_to");
  std::vector<CanTransmission> done;
  while (true) {
    if (on_wire_) {
      if (on_wire_->t_end_s > t_s) break;
      if (std::optional<CanTransmission> tx = finish_on_wire()) done.push_back(*tx);
      continue;
    }
    const std::optional<double> start_s = next_start_s();
    if (!start_s || *start_s > t_s) break;
    start_next(*start_s);
  }
  release_background(t_s);
  now_s_ = t_s;
  return done;
}

std::size_t CanBusModel::remove_node(std::size_t node) {
  const auto it = queues_.find(node);
  if (it == queues_.end()) return 0;
  const std::size_t dropped = it->second.size();
  stats_.frames_dropped += dropped;
  queues_.erase(it);
  return dropped;
}

std::size_t CanBusModel::pending() const {
  std::size_t n = 0;
  for (const auto& [node, queue] : queues_) n += queue.size();
  return n;
}

}  // namespace qlio::sim_link
