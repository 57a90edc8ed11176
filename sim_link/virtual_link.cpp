#include "sim_link/virtual_link.hpp"

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <string>

namespace qlio::sim_link {

End other(End end) { return end == End::kCoprocessor ? End::kHost : End::kCoprocessor; }

VirtualLink::VirtualLink(const LinkConfig& config) : config_(config) { validate(config_); }

bool VirtualLink::shared_medium() const {
  return config_.kind == LinkKind::kCan || config_.kind == LinkKind::kCanFd ||
         config_.kind == LinkKind::kSpi;
}

Delivery VirtualLink::send(End from, std::size_t message_bytes, double t_ready_s) {
  if (!(t_ready_s >= 0.0) || !std::isfinite(t_ready_s)) {
    throw std::invalid_argument("VirtualLink::send: t_ready_s " + std::to_string(t_ready_s) +
                                " is not a finite time >= 0");
  }
  const MessageTiming timing = message_timing(config_, message_bytes);
  double& free_at_s = free_at_s_[medium_index(from)];

  Delivery delivery;
  delivery.from = from;
  delivery.t_start_s =
      config_.kind == LinkKind::kIdeal ? t_ready_s : std::max(t_ready_s, free_at_s);
  delivery.t_delivered_s = delivery.t_start_s + timing.delivery_s + config_.latency_s;
  delivery.frames = timing.frames;
  delivery.fc_frames = timing.fc_frames;
  delivery.wire_bits = timing.wire_bits;
  delivery.data_bytes = timing.data_bytes;
  delivery.message_bytes = message_bytes;
  if (config_.kind != LinkKind::kIdeal) free_at_s = delivery.t_start_s + timing.occupancy_s;

  LinkStats& stats = stats_[index(from)];
  stats.messages += 1;
  stats.message_bytes += message_bytes;
  stats.frames += timing.frames;
  stats.fc_frames += timing.fc_frames;
  stats.wire_bits += timing.wire_bits;
  stats.data_bytes += timing.data_bytes;
  stats.busy_s += timing.wire_time_s;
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

void VirtualLink::reset() {
  free_at_s_ = {};
  stats_ = {};
}

}  // namespace qlio::sim_link
