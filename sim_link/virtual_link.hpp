#pragma once
// A deterministic virtual-time link between the co-processor and the host: every message is
// delayed exactly as the configured medium would delay it, and its bits are counted (sans-IO: the
// caller supplies the times, nothing here reads a clock). CAN and CAN FD run on the CanBusModel
// the real-time bus server runs too (one model, two clocks): ISO-TP frames, arbitration with
// background traffic, impairments.

#include <array>
#include <cstddef>
#include <cstdint>
#include <optional>

#include "sim_link/can_bus_model.hpp"
#include "sim_link/frame_timing.hpp"
#include "sim_link/link_config.hpp"

namespace qlio::sim_link {

enum class End { kCoprocessor, kHost };

/// The other end of the link.
End other(End end);

/// When and how one message crossed the link.
struct Delivery {
  End from = End::kCoprocessor;
  double t_start_s = 0.0;        ///< its first frame starts (the medium was free and it was ready)
  double t_delivered_s = 0.0;    ///< the end of its last frame + latency_s
  std::size_t frames = 0;        ///< the sender's frames (CAN frames, UART frames, SPI transfers)
  std::size_t fc_frames = 0;     ///< ISO-TP flow-control frames the receiver sent on the same bus
  std::uint64_t wire_bits = 0;   ///< every bit on the wire, FC frames included
  std::uint64_t data_bytes = 0;  ///< link-level data bytes (PCI, padding, COBS, CRC, headers)
  std::size_t message_bytes = 0;
  /// CAN: a frame of it (or its FC) was lost at the receiver: the ISO-TP receiver drops the
  /// message (sequence gap, or no FF / FC: N_Cr / N_Bs timeout); it is not delivered.
  bool lost = false;
  std::uint64_t error_frames = 0;  ///< CAN: error frames that hit its frames (FC included)
  std::uint64_t error_bits = 0;    ///< their bits (aborted frames + error frames)
};

/// Counts of the messages sent from one end (or both).
struct LinkStats {
  std::uint64_t messages = 0;
  std::uint64_t message_bytes = 0;
  std::uint64_t frames = 0;
  std::uint64_t fc_frames = 0;
  std::uint64_t wire_bits = 0;
  std::uint64_t data_bytes = 0;
  double busy_s = 0.0;  ///< time the medium carried these messages' frames (gaps excluded)
  std::uint64_t messages_lost = 0;  ///< CAN: not delivered (Delivery::lost)
  std::uint64_t error_frames = 0;   ///< CAN: error frames (each followed by a retransmission)
};

/// The link between the two ends. Messages are served in call order (FIFO): a message starts at
/// max(t_ready_s, the time its medium is free). CAN and CAN FD: one half-duplex bus for both
/// directions, a CanBusModel (can_bus_config of the link: impairments and background traffic
/// included): the message's ISO-TP frames are submitted one after the other as the ISO-TP
/// endpoints would (the receiver's FC when it got the FF, CFs after the FC, gaps and STmin), and
/// arbitrate with the background frames; without impairments and background traffic the
/// timing equals message_timing (the model restarts its time origin at each message, so the
/// times are the same sums). UART: one medium per
/// direction (full duplex); SPI: one master-clocked medium for both directions; ideal: no medium,
/// zero transfer time.
class VirtualLink {
 public:
  /// Throws std::invalid_argument for an invalid config (see validate).
  explicit VirtualLink(const LinkConfig& config);

  /// Schedules a message of message_bytes bytes from `from`, ready to go at t_ready_s. Throws
  /// std::invalid_argument if t_ready_s is negative or not finite, or the message cannot be
  /// carried (0 bytes over ISO-TP).
  Delivery send(End from, std::size_t message_bytes, double t_ready_s);

  /// When the medium a message from `from` would use is free again (frames + trailing gap).
  double medium_free_at_s(End from) const;

  const LinkConfig& config() const { return config_; }
  /// True if both directions share one medium (CAN, CAN FD, SPI).
  bool shared_medium() const;

  const LinkStats& stats(End from) const;
  LinkStats total_stats() const;

  /// Busy time of the messages from `from` over t_span_s.
  double utilization(End from, double t_span_s) const;
  /// Shared medium: total busy time / t_span_s. Full duplex (UART): the mean over the two
  /// directions, total busy / (2 t_span_s). Ideal: 0. Throws std::invalid_argument unless
  /// t_span_s > 0.
  double utilization(double t_span_s) const;

  /// CAN / CAN FD: the bus model's counters (background frames, error frames, losses, busy
  /// time with the background traffic); nullptr for the other kinds.
  const CanBusStats* can_bus_stats() const;

  /// Forgets all messages: media free at 0, statistics zero (the CAN bus model restarts).
  void reset();

 private:
  static std::size_t index(End end) { return end == End::kCoprocessor ? 0 : 1; }
  std::size_t medium_index(End from) const { return shared_medium() ? 0 : index(from); }

  /// Runs a message's ISO-TP frames on bus_ from t_start_s; fills the timing fields of delivery.
  void send_can(End from, std::size_t message_bytes, double t_start_s, Delivery& delivery,
                double& busy_s);

  LinkConfig config_;
  std::optional<CanBusModel> bus_;     ///< CAN, CAN FD
  double bus_origin_s_ = 0.0;          ///< link time of the bus model's time 0
  std::array<double, 2> free_at_s_{};  ///< per medium: [0] shared or coprocessor->host, [1] back
  std::array<LinkStats, 2> stats_{};   ///< per sending end
};

}  // namespace qlio::sim_link
