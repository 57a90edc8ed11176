#include "sim_link/virtual_link.hpp"

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <string>

namespace qlio::sim_link {

End other(End end) { return end == End::kCoprocessor ? End::kHost : End::kCoprocessor; }

namespace {

bool is_can(LinkKind kind) { return kind == LinkKind::kCan || kind == LinkKind::kCanFd; }

/// Runs the bus until the frame `node` has queued (its only one) has crossed.
CanTransmission run_until_sent(CanBusModel& bus, std::size_t node) {
  while (true) {
    const std::optional<double> next_s = bus.next_event_s();  // the frame is queued or on the wire
    for (const CanTransmission& tx : bus.advance_to(*next_s)) {
      if (tx.node == node) return tx;
    }
  }
}

}  // namespace

VirtualLink::VirtualLink(const LinkConfig& config) : config_(config) {
  validate(config_);
  if (is_can(config_.kind)) bus_.emplace(can_bus_config(config_));
}

void VirtualLink::send_can(End from, std::size_t message_bytes, double t_start_s,
                           Delivery& delivery, double& busy_s) {
  // Throws for 0 bytes before anything changes.
  const IsoTpPlan plan = plan_isotp(message_bytes, effective_tx_dl(config_), config_.isotp.padding,
                                    config_.isotp.block_size);
  CanBusModel& bus = *bus_;
  if (config_.can_background.empty()) {
    // The bus is idle between messages: restart its clock at the message, so the times are the
    // message-relative sums message_timing makes (exact for any t_start_s).
    bus.advance_to(std::max(bus.now_s(), t_start_s - bus_origin_s_));
    bus.reset_time_origin();
    bus_origin_s_ = t_start_s;
  }
  const bool fd = config_.kind == LinkKind::kCanFd;
  const std::size_t sender = index(from), receiver = index(other(from));
  const bool from_coprocessor = from == End::kCoprocessor;
  const std::uint32_t tx_id =
      from_coprocessor ? config_.isotp.coprocessor_tx_id : config_.isotp.host_tx_id;
  const std::uint32_t rx_id =
      from_coprocessor ? config_.isotp.host_tx_id : config_.isotp.coprocessor_tx_id;

  double t_submit_s = t_start_s - bus_origin_s_;
  const IsoTpFrame* previous = nullptr;
  CanTransmission last;
  for (const IsoTpFrame& frame : plan.frames) {
    const bool fc = frame.type == IsoTpFrameType::kFlowControl;
    if (fc && !config_.isotp.fc_on_bus) continue;
    if (fc && delivery.lost) break;  // the receiver dropped the message: no FC, the sender waits
    if (previous != nullptr) {
      const bool same_sender = (previous->type == IsoTpFrameType::kFlowControl) == fc;
      // Its sender knows its own previous frame at the end, the other end's at the delivery.
      t_submit_s = (same_sender ? last.t_end_s : last.t_deliver_s) +
                   isotp_gap_s(config_, previous->type, frame.type);
    }
    CanBusFrame can;
    can.id = fc ? rx_id : tx_id;
    can.extended = config_.extended_id;
    can.fd = fd;
    can.brs = fd;
    can.len = static_cast<std::uint8_t>(frame.frame_bytes);
    const std::size_t node = fc ? receiver : sender;
    bus.submit(node, can, t_submit_s);
    last = run_until_sent(bus, node);
    if (previous == nullptr) delivery.t_start_s = bus_origin_s_ + last.t_first_start_s;
    previous = &frame;
    (fc ? delivery.fc_frames : delivery.frames) += 1;
    delivery.wire_bits += last.bits;
    delivery.data_bytes += frame.frame_bytes;
    delivery.error_frames += last.attempts - 1;
    delivery.error_bits += last.error_bits;
    busy_s += can_bus_frame_duration_s(bus.config(), can) + last.error_s;
    if (last.lost) {
      delivery.lost = true;
      // A lost SF/FF or FC ends the message (no FC follows, or the sender waits for one); after
      // a lost CF the sender goes on, the receiver drops the rest (sequence gap).
      if (frame.type != IsoTpFrameType::kConsecutive) break;
    }
  }
  delivery.t_delivered_s = bus_origin_s_ + last.t_deliver_s + config_.latency_s;
  free_at_s_[medium_index(from)] = bus_origin_s_ + (last.t_end_s + config_.frame_gap_s);
}

bool VirtualLink::shared_medium() const {
  return config_.kind == LinkKind::kCan || config_.kind == LinkKind::kCanFd ||
         config_.kind == LinkKind::kSpi;
}

Delivery VirtualLink::send(End from, std::size_t message_bytes, double t_ready_s) {
  if (!(t_ready_s >= 0.0) || !std::isfinite(t_ready_s)) {
    throw std::invalid_argument("VirtualLink::send: t_ready_s " + std::to_string(t_ready_s) +
                                " is not a finite time >= 0");
  }
  double& free_at_s = free_at_s_[medium_index(from)];
  Delivery delivery;
  delivery.from = from;
  delivery.message_bytes = message_bytes;
  double busy_s = 0.0;
  if (is_can(config_.kind)) {
    send_can(from, message_bytes, std::max(t_ready_s, free_at_s), delivery, busy_s);
  } else {
    const MessageTiming timing = message_timing(config_, message_bytes);
    delivery.t_start_s =
        config_.kind == LinkKind::kIdeal ? t_ready_s : std::max(t_ready_s, free_at_s);
    delivery.t_delivered_s = delivery.t_start_s + timing.delivery_s + config_.latency_s;
    delivery.frames = timing.frames;
    delivery.fc_frames = timing.fc_frames;
    delivery.wire_bits = timing.wire_bits;
    delivery.data_bytes = timing.data_bytes;
    if (config_.kind != LinkKind::kIdeal) free_at_s = delivery.t_start_s + timing.occupancy_s;
    busy_s = timing.wire_time_s;
  }

  LinkStats& stats = stats_[index(from)];
  stats.messages += 1;
  stats.message_bytes += message_bytes;
  stats.frames += delivery.frames;
  stats.fc_frames += delivery.fc_frames;
  stats.wire_bits += delivery.wire_bits;
  stats.data_bytes += delivery.data_bytes;
  stats.busy_s += busy_s;
  stats.messages_lost += delivery.lost ? 1 : 0;
  stats.error_frames += delivery.error_frames;
  return delivery;
}

double VirtualLink::medium_free_at_s(End from) const { return free_at_s_[medium_index(from)]; }

const LinkStats& VirtualLink::stats(End from) const { return stats_[index(from)]; }

LinkStats VirtualLink::total_stats() const {
  LinkStats total;
  for (const LinkStats& s : stats_) {
    total.messages += s.messages;
    total.message_bytes += s.message_bytes;
    total.frames += s.frames;
    total.fc_frames += s.fc_frames;
    total.wire_bits += s.wire_bits;
    total.data_bytes += s.data_bytes;
    total.busy_s += s.busy_s;
    total.messages_lost += s.messages_lost;
    total.error_frames += s.error_frames;
  }
  return total;
}

double VirtualLink::utilization(End from, double t_span_s) const {
  if (!(t_span_s > 0.0)) throw std::invalid_argument("utilization: t_span_s must be > 0");
  return stats(from).busy_s / t_span_s;
}

double VirtualLink::utilization(double t_span_s) const {
  if (!(t_span_s > 0.0)) throw std::invalid_argument("utilization: t_span_s must be > 0");
  const double busy_s = total_stats().busy_s;
  return shared_medium() ? busy_s / t_span_s : busy_s / (2.0 * t_span_s);
}

const CanBusStats* VirtualLink::can_bus_stats() const { return bus_ ? &bus_->stats() : nullptr; }

void VirtualLink::reset() {
  free_at_s_ = {};
  stats_ = {};
  bus_origin_s_ = 0.0;
  if (bus_) bus_.emplace(can_bus_config(config_));
}

}  // namespace qlio::sim_link
