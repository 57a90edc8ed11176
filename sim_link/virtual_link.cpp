#include "sim_link/virtual_link.hpp"

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <string>

namespace qlio::sim_link {

End other(End end) { return end == End::kCoprocessor ? End::kHost : End::kCoprocessor; }

namespace {

constexpr std::size_t kEnds = 2;

void consider(std::optional<double>& earliest, std::optional<double> t_s) {
  if (t_s && (!earliest || *t_s < *earliest)) earliest = t_s;
}

void add(LinkStats& stats, const Delivery& d, double busy_s) {
  stats.messages += 1;
  stats.message_bytes += d.message_bytes;
  stats.frames += d.frames;
  stats.fc_frames += d.fc_frames;
  stats.wire_bits += d.wire_bits;
  stats.data_bytes += d.data_bytes;
  stats.busy_s += busy_s;
  stats.messages_lost += d.lost ? 1 : 0;
  stats.error_frames += d.error_frames;
}

}  // namespace

VirtualLink::VirtualLink(const LinkConfig& config) : config_(config) {
  validate(config_);
  if (config_.kind == LinkKind::kCan || config_.kind == LinkKind::kCanFd) {
    bus_.emplace(can_bus_config(config_));
  }
  make_impairments();
}

void VirtualLink::make_impairments() {
  impairments_ = {};
  if (is_can() || !Impairments(config_.impairments).active()) return;
  for (std::size_t end = 0; end < kEnds; ++end) {
    // As the bridges seed their directions: UART end 0 (co-processor) -> 1 with the seed;
    // SPI MOSI (the host's, master) with the seed, MISO (the co-processor's) with seed + 1.
    const bool seed_plus_one =
        config_.kind == LinkKind::kSpi ? end == index(End::kCoprocessor) : end == index(End::kHost);
    ImpairmentConfig seeded = config_.impairments;
    seeded.seed += seed_plus_one ? 1 : 0;
    impairments_[end].emplace(seeded);
  }
}

double VirtualLink::uart_impair(std::size_t end, std::size_t frame_bytes, Delivery& delivery) {
  if (!impairments_[end]) return 0.0;
  // link::UartBridge::on_frame's draws: loss, else bit errors over the frame's bytes and a delay.
  const FrameFate fate = impairments_[end]->pass_frame(frame_bytes, true);
  delivery.lost = fate.lost || fate.bits_flipped > 0;
  return fate.delay_s;
}

bool VirtualLink::spi_transfer_hit(std::size_t end, bool carries) {
  if (!impairments_[end]) return false;
  // link::SpiBridge::impair's draws, for every transfer of the line (idle ones too).
  const FrameFate fate = impairments_[end]->pass_frame(config_.spi.transfer_bytes, false);
  return carries && (fate.lost || fate.bits_flipped > 0);
}

bool VirtualLink::is_can() const { return bus_.has_value(); }

bool VirtualLink::shared_medium() const {
  return config_.kind == LinkKind::kCan || config_.kind == LinkKind::kCanFd ||
         config_.kind == LinkKind::kSpi;
}

// ---- submissions and events -------------------------------------------------------------------

void VirtualLink::submit(End from, std::size_t message_bytes, double t_ready_s, std::uint64_t tag) {
  if (!(t_ready_s >= 0.0) || !std::isfinite(t_ready_s)) {
    throw std::invalid_argument("VirtualLink::submit: t_ready_s " + std::to_string(t_ready_s) +
                                " is not a finite time >= 0");
  }
  if (t_ready_s < now_s_) {
    throw std::invalid_argument("VirtualLink::submit: t_ready_s " + std::to_string(t_ready_s) +
                                " s is before the link's current time " + std::to_string(now_s_) +
                                " s");
  }
  if (is_can()) {  // throws for 0 bytes before anything changes
    plan_isotp(message_bytes, effective_tx_dl(config_), config_.isotp.padding,
               config_.isotp.block_size);
  }
  std::deque<Message>& queue = queued_[index(from)];
  // Ready-time order; a later submission with the same ready time goes after.
  const auto it =
      std::upper_bound(queue.begin(), queue.end(), t_ready_s,
                       [](double t_s, const Message& queued) { return t_s < queued.t_ready_s; });
  queue.insert(it, Message{from, message_bytes, t_ready_s, tag, next_seq_++});
}

bool VirtualLink::idle() const {
  for (std::size_t end = 0; end < kEnds; ++end) {
    if (!queued_[end].empty() || flows_[end] || spi_[end]) return false;
  }
  return completed_.empty();
}

std::optional<double> VirtualLink::next_event_s() const {
  std::optional<double> earliest = next_internal_s();
  if (!completed_.empty()) consider(earliest, completed_.begin()->first.first);
  return earliest;
}

std::optional<double> VirtualLink::next_internal_s() const {
  std::optional<double> earliest;
  for (std::size_t end = 0; end < kEnds; ++end) consider(earliest, start_s(end));
  if (is_can()) {
    for (std::size_t node = 0; node < kEnds; ++node) {
      if (const std::optional<double> write_s = can_write_s(node)) {
        consider(earliest, to_link_s(*write_s));
      }
    }
    if (const std::optional<double> bus_s = can_bus_event_s()) {
      consider(earliest, to_link_s(*bus_s));
    }
  }
  if (config_.kind == LinkKind::kSpi) consider(earliest, spi_transfer_s());
  // Never in the past (a time converted from the bus model's origin may round below now).
  if (earliest) earliest = std::max(*earliest, now_s_);
  return earliest;
}

std::vector<Delivery> VirtualLink::advance_to(double t_s) {
  if (!std::isfinite(t_s) || t_s < now_s_) {
    throw std::invalid_argument("VirtualLink::advance_to: time " + std::to_string(t_s) +
                                " s is before the link's current time " + std::to_string(now_s_) +
                                " s or not finite");
  }
  while (const std::optional<double> next_s = next_internal_s()) {
    if (*next_s > t_s) break;
    process_at(*next_s);
  }
  now_s_ = t_s;
  std::vector<Delivery> done;
  while (!completed_.empty() && completed_.begin()->first.first <= t_s) {
    done.push_back(completed_.begin()->second);
    completed_.erase(completed_.begin());
  }
  return done;
}

void VirtualLink::process_at(double t_s) {
  now_s_ = std::max(now_s_, t_s);
  for (std::size_t end = 0; end < kEnds; ++end) {
    while (const std::optional<double> start = start_s(end)) {
      if (*start > t_s) break;
      start_message(end, *start);
    }
  }
  if (is_can()) can_step(t_s);
  if (config_.kind == LinkKind::kSpi) {
    while (const std::optional<double> transfer = spi_transfer_s()) {
      if (*transfer > t_s) break;
      spi_transfer(*transfer);
    }
  }
}

std::optional<double> VirtualLink::start_s(std::size_t end) const {
  const std::deque<Message>& queue = queued_[end];
  if (queue.empty()) return std::nullopt;
  const double t_ready_s = queue.front().t_ready_s;
  switch (config_.kind) {
    case LinkKind::kIdeal:
      return t_ready_s;
    case LinkKind::kUart:
      return std::max(t_ready_s, free_at_s_[end]);
    case LinkKind::kCan:
    case LinkKind::kCanFd:
      if (flows_[end]) return std::nullopt;  // one message at a time per sender
      return std::max(t_ready_s, sender_free_at_s_[end]);
    case LinkKind::kSpi:
      return std::nullopt;  // the master's transfers pick it up (spi_transfer_s)
  }
  return std::nullopt;
}

void VirtualLink::start_message(std::size_t end, double t_s) {
  const Message message = queued_[end].front();
  queued_[end].pop_front();
  Delivery delivery;
  delivery.from = message.from;
  delivery.tag = message.tag;
  delivery.t_ready_s = message.t_ready_s;
  delivery.message_bytes = message.bytes;

  if (is_can()) {
    CanFlow flow;
    flow.message = message;
    flow.plan = plan_isotp(message.bytes, effective_tx_dl(config_), config_.isotp.padding,
                           config_.isotp.block_size);
    flow.delivery = delivery;
    CanBusModel& bus = *bus_;
    const bool quiet = !flows_[0] && !flows_[1] && nodes_[0].frames.empty() &&
                       nodes_[1].frames.empty() && !bus.on_wire() && bus.pending() == 0 &&
                       config_.can_background.empty();
    if (quiet) {
      // Nothing on the bus: restart its clock at the message, so the times are the
      // message-relative sums message_timing makes (exact for any start time).
      bus.advance_to(std::max(bus.now_s(), t_s - bus_origin_s_));
      bus.reset_time_origin();
      bus_origin_s_ = t_s;
      flow.start_bus_s = 0.0;
      for (CanNode& node : nodes_) node.write_done_bus_s = 0.0;  // done before the new origin
    } else {
      flow.start_bus_s = std::max(bus.now_s(), t_s - bus_origin_s_);
    }
    can_skip_off_bus(flow);
    flows_[end] = std::move(flow);
    return;
  }

  // Ideal and UART: the whole message at once (SPI messages start in spi_transfer).
  const MessageTiming timing = message_timing(config_, message.bytes);
  delivery.t_start_s = t_s;
  const double delay_s = uart_impair(end, timing.data_bytes, delivery);
  delivery.t_delivered_s =
      std::max(uart_last_delivered_s_[end],
               delivery.t_start_s + timing.delivery_s + delay_s + config_.latency_s);
  uart_last_delivered_s_[end] = delivery.t_delivered_s;
  delivery.frames = timing.frames;
  delivery.fc_frames = timing.fc_frames;
  delivery.wire_bits = timing.wire_bits;
  delivery.data_bytes = timing.data_bytes;
  if (config_.kind != LinkKind::kIdeal) free_at_s_[end] = delivery.t_start_s + timing.occupancy_s;
  finish(delivery, timing.wire_time_s);
}

void VirtualLink::finish(const Delivery& delivery, double busy_s) {
  add(stats_[index(delivery.from)], delivery, busy_s);
  completed_.emplace(std::make_pair(delivery.t_delivered_s, next_seq_++), delivery);
}

Delivery VirtualLink::send(End from, std::size_t message_bytes, double t_ready_s) {
  if (!idle()) {
    throw std::logic_error(
        "VirtualLink::send: the link still carries messages (use submit and advance_to)");
  }
  submit(from, message_bytes, t_ready_s);
  while (const std::optional<double> next_s = next_event_s()) {
    const std::vector<Delivery> done = advance_to(*next_s);
    if (!done.empty()) return done.front();
  }
  throw std::logic_error("VirtualLink::send: the message was never delivered");
}

// ---- CAN --------------------------------------------------------------------------------------

std::optional<double> VirtualLink::can_bus_event_s() const {
  // Only while frames of the messages are on the bus: the background traffic alone is caught up
  // when the next message starts.
  if (nodes_[0].frames.empty() && nodes_[1].frames.empty()) return std::nullopt;
  return bus_->next_event_s();
}

void VirtualLink::can_skip_off_bus(CanFlow& flow) const {
  while (flow.next < flow.plan.frames.size() && !config_.isotp.fc_on_bus &&
         flow.plan.frames[flow.next].type == IsoTpFrameType::kFlowControl) {
    ++flow.next;
  }
}

bool VirtualLink::can_has_more(const CanFlow& flow) const {
  if (flow.ended || flow.next >= flow.plan.frames.size()) return false;
  // The receiver dropped the message (a lost CF): it sends no more FC.
  return !(flow.plan.frames[flow.next].type == IsoTpFrameType::kFlowControl && flow.delivery.lost);
}

std::optional<double> VirtualLink::can_frame_ready_s(std::size_t f) const {
  const CanFlow& flow = *flows_[f];
  if (!can_has_more(flow)) return std::nullopt;
  const IsoTpFrameType type = flow.plan.frames[flow.next].type;
  if (!flow.previous) return flow.start_bus_s;
  const bool fc = type == IsoTpFrameType::kFlowControl;
  const bool same_sender = flow.previous_fc == fc;
  const double gap_s = isotp_gap_s(config_, *flow.previous, type);
  // A CF right after the previous one (gap 0): written behind it, the window permitting.
  if (same_sender && gap_s == 0.0) return flow.previous_write_bus_s;
  if (!flow.in_flight.empty()) return std::nullopt;  // waits for its previous frame to cross
  // Its sender knows its own previous frame at the end, the other end's at the delivery.
  return (same_sender ? flow.last.t_end_s : flow.last.t_deliver_s) + gap_s;
}

std::optional<double> VirtualLink::can_write_s(std::size_t node, std::size_t* flow_out) const {
  const CanNode& n = nodes_[node];
  if (n.write_waits) return std::nullopt;
  const auto next_is_fc = [&](std::size_t f) {
    const CanFlow& flow = *flows_[f];
    return flow.next < flow.plan.frames.size() &&
           flow.plan.frames[flow.next].type == IsoTpFrameType::kFlowControl;
  };
  // The node's FC for the other end's message, and its own message's next data frame.
  const std::size_t other_f = 1 - node;
  std::optional<double> fc_s, data_s;
  if (flows_[other_f] && next_is_fc(other_f)) fc_s = can_frame_ready_s(other_f);
  if (flows_[node] && !next_is_fc(node)) data_s = can_frame_ready_s(node);
  std::optional<double> ready_s;
  consider(ready_s, fc_s);
  consider(ready_s, data_s);
  if (!ready_s) return std::nullopt;
  const double write_s = std::max(*ready_s, n.write_done_bus_s);
  // An FC due by then goes first (IsoTpEngine::pop_frame).
  if (flow_out) *flow_out = fc_s && *fc_s <= write_s ? other_f : node;
  return write_s;
}

void VirtualLink::can_write(std::size_t node, std::size_t f, double bus_s) {
  CanBusModel& bus = *bus_;
  CanFlow& flow = *flows_[f];
  const IsoTpFrame& frame = flow.plan.frames[flow.next];
  const bool fc = frame.type == IsoTpFrameType::kFlowControl;
  const bool from_coprocessor = flow.message.from == End::kCoprocessor;
  CanBusFrame can;
  // The sender's frames carry its id, the receiver's FC the receiver's.
  can.id = from_coprocessor == fc ? config_.isotp.host_tx_id : config_.isotp.coprocessor_tx_id;
  can.extended = config_.extended_id;
  can.fd = config_.kind == LinkKind::kCanFd;
  can.brs = can.fd;
  can.len = static_cast<std::uint8_t>(frame.frame_bytes);
  const double write_s = std::max(bus_s, bus.now_s());
  bus.submit(node, can, write_s);
  CanNode& n = nodes_[node];
  n.frames.push_back(f);
  // The write completes once fewer than the window of the node's frames wait, itself included.
  if (n.frames.size() < config_.isotp.tx_window_frames) {
    n.write_done_bus_s = write_s;
  } else {
    n.write_waits = true;
  }
  flow.in_flight.push_back(flow.next);
  flow.previous = frame.type;
  flow.previous_fc = fc;
  flow.previous_write_bus_s = write_s;
  ++flow.next;
  can_skip_off_bus(flow);
}

void VirtualLink::can_step(double t_s) {
  while (true) {
    std::optional<double> next_bus_s;
    for (std::size_t node = 0; node < kEnds; ++node) consider(next_bus_s, can_write_s(node));
    const std::optional<double> bus_event_s = can_bus_event_s();
    consider(next_bus_s, bus_event_s);
    if (!next_bus_s || to_link_s(*next_bus_s) > t_s) return;
    // Write the frames due now before the bus runs to now: they compete from their time. A write
    // that completes at once lets its node write its next frame at the same time.
    for (bool wrote = true; wrote;) {
      wrote = false;
      for (std::size_t node = 0; node < kEnds; ++node) {
        std::size_t f = 0;
        const std::optional<double> write_s = can_write_s(node, &f);
        if (write_s && *write_s <= *next_bus_s) {
          can_write(node, f, *write_s);
          wrote = true;
        }
      }
    }
    if (bus_event_s && *bus_event_s <= *next_bus_s) {
      for (const CanTransmission& tx : bus_->advance_to(*bus_event_s)) can_on_transmission(tx);
    }
  }
}

void VirtualLink::can_on_transmission(const CanTransmission& tx) {
  if (record_can_frames_) {
    CanTransmission copy = tx;
    copy.t_ready_s = to_link_s(tx.t_ready_s);
    copy.t_first_start_s = to_link_s(tx.t_first_start_s);
    copy.t_start_s = to_link_s(tx.t_start_s);
    copy.t_end_s = to_link_s(tx.t_end_s);
    copy.t_deliver_s = to_link_s(tx.t_deliver_s);
    can_frames_.push_back(copy);
  }
  if (CanBusModel::is_background_node(tx.node)) return;
  CanNode& node = nodes_[tx.node];
  const std::size_t f = node.frames.front();  // a node's frames cross in write order
  node.frames.pop_front();
  if (node.write_waits && node.frames.size() < config_.isotp.tx_window_frames) {
    node.write_waits = false;  // its confirmation made room: the waiting write completes
    node.write_done_bus_s = tx.t_end_s;
  }
  CanFlow& flow = *flows_[f];
  const std::size_t in_plan = flow.in_flight.front();
  const IsoTpFrame& frame = flow.plan.frames[in_plan];
  flow.in_flight.pop_front();
  // The sender's N_Bs runs from the end of a frame an FC answers (the FF, a block's last CF).
  if (in_plan + 1 < flow.plan.frames.size() &&
      flow.plan.frames[in_plan + 1].type == IsoTpFrameType::kFlowControl) {
    flow.n_bs_from_bus_s = tx.t_end_s;
  }
  const bool fc = frame.type == IsoTpFrameType::kFlowControl;
  Delivery& delivery = flow.delivery;
  if (delivery.frames + delivery.fc_frames == 0) {
    delivery.t_start_s = to_link_s(tx.t_first_start_s);
  }
  flow.last = tx;
  (fc ? delivery.fc_frames : delivery.frames) += 1;
  delivery.wire_bits += tx.bits;
  delivery.data_bytes += frame.frame_bytes;
  delivery.error_frames += tx.attempts - 1;
  delivery.error_bits += tx.error_bits;
  flow.busy_s += can_bus_frame_duration_s(bus_->config(), tx.frame) + tx.error_s;
  if (tx.lost) {
    delivery.lost = true;
    // A lost SF/FF or FC ends the message (no FC follows, or the sender waits for one); after a
    // lost CF the sender goes on, the receiver drops the rest (sequence gap).
    if (frame.type != IsoTpFrameType::kConsecutive) flow.ended = true;
  }
  if (flow.in_flight.empty() && !can_has_more(flow)) can_finish(f);
}

void VirtualLink::can_finish(std::size_t f) {
  CanFlow& flow = *flows_[f];
  flow.delivery.t_delivered_s = bus_origin_s_ + flow.last.t_deliver_s + config_.latency_s;
  const double free_s = bus_origin_s_ + (flow.last.t_end_s + config_.frame_gap_s);
  // A lost FF or FC (ended, with an FC awaited; a lost SF awaits none): the sender gives the
  // message up when its N_Bs expires, and only then starts the next.
  const bool awaits_fc = flow.ended && flow.n_bs_from_bus_s.has_value();
  sender_free_at_s_[f] =
      awaits_fc
          ? std::max(free_s, bus_origin_s_ + (*flow.n_bs_from_bus_s + config_.isotp.n_bs_timeout_s))
          : free_s;
  free_at_s_[0] = std::max(free_at_s_[0], free_s);
  finish(flow.delivery, flow.busy_s);
  flows_[f].reset();
}

std::vector<CanTransmission> VirtualLink::take_can_frames() {
  std::vector<CanTransmission> frames;
  frames.swap(can_frames_);
  return frames;
}

// ---- SPI --------------------------------------------------------------------------------------

std::optional<double> VirtualLink::spi_transfer_s() const {
  std::optional<double> earliest;
  for (std::size_t end = 0; end < kEnds; ++end) {
    if (spi_[end]) {
      consider(earliest, free_at_s_[0]);
    } else if (!queued_[end].empty()) {
      consider(earliest, std::max(queued_[end].front().t_ready_s, free_at_s_[0]));
    }
  }
  return earliest;
}

void VirtualLink::spi_transfer(double t_s) {
  const double transfer_s = spi_transfer_duration_s(config_.spi, config_.bitrate_bps);
  const double gap_s = config_.spi.gap_s + config_.frame_gap_s;
  if (spi_burst_transfers_ == 0 || t_s != free_at_s_[0]) {  // the master was idle: a new burst
    spi_burst_origin_s_ = t_s;
    spi_burst_transfers_ = 0;
  }
  // The burst's k-th transfer ends after k + 1 transfers and k gaps (message_timing's sums).
  const auto k = static_cast<double>(spi_burst_transfers_);
  const double end_rel_s = (k + 1.0) * transfer_s + k * gap_s;
  const double t_end_s = spi_burst_origin_s_ + end_rel_s;
  free_at_s_[0] = spi_burst_origin_s_ + (end_rel_s + gap_s);
  ++spi_burst_transfers_;
  spi_busy_s_ += transfer_s;
  for (std::size_t end = 0; end < kEnds; ++end) {
    if (!spi_[end] && !queued_[end].empty() && queued_[end].front().t_ready_s <= t_s) {
      const Message message = queued_[end].front();
      queued_[end].pop_front();
      SpiMessage m;
      m.message = message;
      m.segments_left = spi_transfer_count(message.bytes, config_.spi);
      m.delivery.from = message.from;
      m.delivery.tag = message.tag;
      m.delivery.t_ready_s = message.t_ready_s;
      m.delivery.message_bytes = message.bytes;
      m.delivery.t_start_s = t_s;
      spi_[end] = m;
    }
    const bool hit = spi_transfer_hit(end, spi_[end].has_value());
    if (!spi_[end]) continue;  // this direction clocks an idle transfer
    SpiMessage& m = *spi_[end];
    m.delivery.lost = m.delivery.lost || hit;
    m.delivery.frames += 1;
    m.delivery.data_bytes += config_.spi.transfer_bytes;
    m.delivery.wire_bits += 8 * static_cast<std::uint64_t>(config_.spi.transfer_bytes);
    if (--m.segments_left == 0) {
      m.delivery.t_delivered_s = t_end_s + config_.latency_s;
      finish(m.delivery, static_cast<double>(m.delivery.frames) * transfer_s);
      spi_[end].reset();
    }
  }
}

// ---- statistics -------------------------------------------------------------------------------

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
  if (config_.kind == LinkKind::kSpi) return spi_busy_s_ / t_span_s;
  const double busy_s = total_stats().busy_s;
  return shared_medium() ? busy_s / t_span_s : busy_s / (2.0 * t_span_s);
}

const CanBusStats* VirtualLink::can_bus_stats() const { return bus_ ? &bus_->stats() : nullptr; }

void VirtualLink::reset() {
  now_s_ = 0.0;
  next_seq_ = 0;
  queued_ = {};
  completed_.clear();
  free_at_s_ = {};
  stats_ = {};
  bus_origin_s_ = 0.0;
  if (bus_) bus_.emplace(can_bus_config(config_));
  flows_ = {};
  sender_free_at_s_ = {};
  nodes_ = {};
  can_frames_.clear();
  make_impairments();
  uart_last_delivered_s_ = {};
  spi_ = {};
  spi_burst_origin_s_ = 0.0;
  spi_burst_transfers_ = 0;
  spi_busy_s_ = 0.0;
}

}  // namespace qlio::sim_link
