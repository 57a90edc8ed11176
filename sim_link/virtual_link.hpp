#pragma once
// A deterministic, event-driven virtual-time link between the co-processor and the host: every
// message is delayed exactly as the configured medium would delay it, and its bits are counted
// (sans-IO: the caller supplies the times, nothing here reads a clock). CAN and CAN FD run on the
// CanBusModel the real-time bus server runs too (one model, two clocks): both ends' ISO-TP
// frames arbitrate frame by frame with each other and the background traffic, impairments
// included; SPI shares each full-duplex transfer between the two directions. UART and SPI take
// the impairments qlio-link applies to them (link::UartBridge, link::SpiBridge): per UART frame
// loss, bit errors and delay/jitter, per SPI transfer and direction loss and bit errors.

#include <array>
#include <cstddef>
#include <cstdint>
#include <deque>
#include <map>
#include <optional>
#include <utility>
#include <vector>

#include "sim_link/can_bus_model.hpp"
#include "sim_link/frame_timing.hpp"
#include "sim_link/impairments.hpp"
#include "sim_link/link_config.hpp"

namespace qlio::sim_link {

enum class End { kCoprocessor, kHost };

/// The other end of the link.
End other(End end);

/// When and how one message crossed the link.
struct Delivery {
  End from = End::kCoprocessor;
  std::uint64_t tag = 0;         ///< the caller's tag of the submission
  double t_ready_s = 0.0;        ///< submitted ready at
  double t_start_s = 0.0;        ///< its first frame starts (the medium was free and it was ready)
  double t_delivered_s = 0.0;    ///< the end of its last frame + latency_s
  std::size_t frames = 0;        ///< the sender's frames (CAN frames, UART frames, SPI transfers)
  std::size_t fc_frames = 0;     ///< ISO-TP flow-control frames the receiver sent on the same bus
  std::uint64_t wire_bits = 0;   ///< every bit on the wire, FC frames included
  std::uint64_t data_bytes = 0;  ///< link-level data bytes (PCI, padding, COBS, CRC, headers)
  std::size_t message_bytes = 0;
  /// The receiver drops the message; it is not delivered. CAN: a frame of it (or its FC) was
  /// lost at the receiver (ISO-TP sequence gap, or no FF / FC: N_Cr / N_Bs timeout). UART: its
  /// frame was lost or hit by a bit error (the CRC-32C drops it). SPI: a transfer carrying one of
  /// its segments was lost (the receiver sees a sequence gap) or hit by a bit error (the segment
  /// CRC drops it).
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
  std::uint64_t messages_lost = 0;  ///< not delivered (Delivery::lost)
  std::uint64_t error_frames = 0;   ///< CAN: error frames (each followed by a retransmission)
};

/// The link between the two ends, event driven (sans-IO: the caller supplies every time):
/// submit() messages (each with its ready time and a caller's tag), ask next_event_s(), and
/// advance_to() a time to get the deliveries completed by then. A submission may be ready in the
/// future (it starts when ready); one before now_s() is an error. Each end sends its messages one
/// at a time in ready-time order (FIFO among equal times), whatever the call order.
///
/// - CAN and CAN FD: one bus for both directions, a CanBusModel (can_bus_config of the link:
///   impairments and background traffic included). Each end runs an ISO-TP sender for its
///   messages and a receiver for the other end's: the SF or FF when the message starts, the
///   receiver's FC when it got the FF (and after every block_size CFs), the CFs after the FC,
///   frame_gap_s after every frame and STmin between CFs (plan_isotp, isotp_gap_s). Each end
///   writes its frames (its data frames and its FCs for the other end's message, one FIFO in
///   write order, a due FC first) one write at a time, like link::IsoTpTransport over
///   link::CanBusClientChannel: a frame is handed to the bus at its write, and the write
///   completes once fewer than isotp.tx_window_frames of the end's frames (itself included)
///   have not yet crossed; the next write starts at that completion. A CF follows the previous
///   CF at once when the gap between them is 0 (so with STmin 0 an end queues up to the window
///   of CFs back to back), else the gap after the previous CF crossed; a frame of the other end
///   (the FC after the FF or a block, the CFs after the FC) the gap after it was delivered. So
///   both ends' frames (ids isotp.coprocessor_tx_id / host_tx_id) and the background frames
///   arbitrate on the one bus, only each end's FIFO head competing: among frames ready at once
///   the lower id wins, and with a window of 1 (one frame at a time) a frame the other end
///   already has waiting starts first, so two opposite messages interleave frame by frame,
///   while with a larger window the lower id's queued CFs win every arbitration until its
///   window drains. A lost FF or FC ends the message, and its sender starts its next message
///   only when its N_Bs (isotp.n_bs_timeout_s from the end of the frame the FC answers) expired,
///   as link::IsoTpEngine does. A lone message on an idle bus without background traffic takes
///   exactly message_timing (the model restarts its time origin when the bus is idle, so the times
///   are the same sums).
/// - SPI: one master-clocked full-duplex medium: transfers back to back (transfer + gap) while
///   either end has a message ready; each transfer carries one segment (spi_transfer_count) of
///   each end's current message, so the two directions share the transfers; a message is
///   delivered at the end of the transfer carrying its last segment. A lone message takes
///   exactly message_timing. With impairments every clocked transfer passes each line
///   (Impairments::pass_frame over transfer_bytes: loss, else bit errors; seed + 1 for the
///   co-processor's MISO, seed for the host's MOSI, as link::SpiBridge), idle ones too; a lost
///   or hit transfer carrying a segment loses its message (Delivery::lost), which still takes
///   its transfers. No delay/jitter.
/// - UART: one medium per direction (full duplex), message_timing per message: one frame. With
///   impairments each frame passes Impairments::pass_frame over its data_bytes (loss, else bit
///   errors and the extra delay; seed + 0 for the co-processor's direction, + 1 for the host's,
///   as link::UartBridge); a lost or hit frame loses the message. The delay holds no medium, and
///   deliveries keep their order per direction.
/// - ideal: no medium, zero transfer time.
/// t_delivered_s = the end of the message's last frame + latency_s (the latency does not hold
/// the medium).
class VirtualLink {
 public:
  /// Throws std::invalid_argument for an invalid config (see validate).
  explicit VirtualLink(const LinkConfig& config);

  /// Queues a message of message_bytes bytes from `from`, ready to go at t_ready_s; `tag` comes
  /// back in its Delivery. Throws std::invalid_argument if t_ready_s is not finite, negative or
  /// before now_s() (naming both times), or the message cannot be carried (0 bytes over ISO-TP);
  /// nothing changes then.
  void submit(End from, std::size_t message_bytes, double t_ready_s, std::uint64_t tag = 0);

  /// When advance_to next has something to do (a frame or transfer starts or ends, a message
  /// starts or is delivered); nullopt when every submitted message has been delivered.
  std::optional<double> next_event_s() const;

  /// Runs the link up to t_s; returns the deliveries with t_delivered_s <= t_s, in delivery
  /// order (lost CAN messages included, with lost set). To react to each delivery before the
  /// link goes on (submitting at its time), advance to next_event_s() one event at a time.
  /// Throws std::invalid_argument if t_s is before now_s() or not finite.
  std::vector<Delivery> advance_to(double t_s);

  /// The time the link has been advanced to.
  double now_s() const { return now_s_; }
  /// Every submitted message has been delivered.
  bool idle() const;

  /// A lone message: submit on an idle link, run until it is delivered, return its Delivery.
  /// Throws std::logic_error if the link is not idle, else like submit.
  Delivery send(End from, std::size_t message_bytes, double t_ready_s);

  /// When the medium a message from `from` would use is free again after the frames it has
  /// carried so far (the end of the last message frame or transfer + its trailing gap).
  double medium_free_at_s(End from) const;

  const LinkConfig& config() const { return config_; }
  /// True if both directions share one medium (CAN, CAN FD, SPI).
  bool shared_medium() const;

  /// Counts of the delivered messages (lost ones included) per sending end.
  const LinkStats& stats(End from) const;
  LinkStats total_stats() const;

  /// Busy time of the messages from `from` over t_span_s.
  double utilization(End from, double t_span_s) const;
  /// CAN: total busy time / t_span_s. SPI: the time transfers were clocked / t_span_s (a
  /// transfer carrying both directions counts once). UART: the mean over the two directions,
  /// total busy / (2 t_span_s). Ideal: 0. Throws std::invalid_argument unless t_span_s > 0.
  double utilization(double t_span_s) const;

  /// CAN / CAN FD: the bus model's counters (background frames, error frames, losses, busy
  /// time with the background traffic); nullptr for the other kinds.
  const CanBusStats* can_bus_stats() const;

  /// CAN / CAN FD: record every frame that crosses the bus (messages, FC, background), times in
  /// link time; off by default.
  void record_can_frames(bool on) { record_can_frames_ = on; }
  /// The recorded frames since the last call, in bus order.
  std::vector<CanTransmission> take_can_frames();

  /// Forgets all messages: media free at 0, time 0, statistics zero (the CAN bus model restarts).
  void reset();

 private:
  struct Message {
    End from = End::kCoprocessor;
    std::size_t bytes = 0;
    double t_ready_s = 0.0;
    std::uint64_t tag = 0;
    std::uint64_t seq = 0;  ///< submission order: ties of t_ready_s
  };
  /// A message in progress on CAN: its ISO-TP sender and the other end's receiver.
  struct CanFlow {
    Message message;
    IsoTpPlan plan;
    std::size_t next = 0;  ///< the next frame of plan to write (FCs off the bus skipped)
    /// Its frames written and not yet crossed (indices into plan), in write order.
    std::deque<std::size_t> in_flight;
    std::optional<IsoTpFrameType> previous;  ///< the last frame written
    bool previous_fc = false;
    double previous_write_bus_s = 0.0;  ///< when it was written (bus time)
    CanTransmission last;               ///< the last frame that crossed, bus time
    double start_bus_s = 0.0;           ///< bus time of the message start
    bool ended = false;                 ///< a lost SF, FF or FC ended it: nothing more is written
    /// Bus time the sender's N_Bs started: the end of the last frame that awaits an FC.
    std::optional<double> n_bs_from_bus_s;
    Delivery delivery;
    double busy_s = 0.0;  ///< its frames' bus time, errors included
  };
  /// One end's node on the CAN bus: its transmit FIFO and its one write at a time.
  struct CanNode {
    std::deque<std::size_t> frames;  ///< the flows of its frames on the bus, in write order
    bool write_waits = false;        ///< its last write waits for room in its window
    double write_done_bus_s = 0.0;   ///< when its last write completed (bus time)
  };
  /// SPI: the current message of one end.
  struct SpiMessage {
    Message message;
    std::size_t segments_left = 0;
    Delivery delivery;
  };

  static std::size_t index(End end) { return end == End::kCoprocessor ? 0 : 1; }
  std::size_t medium_index(End from) const { return shared_medium() ? 0 : index(from); }
  bool is_can() const;

  /// The earliest time something is due; processes everything due at exactly that time.
  std::optional<double> next_internal_s() const;
  void process_at(double t_s);
  /// When the queued message of `end` may start (its medium or sender free), if any.
  std::optional<double> start_s(std::size_t end) const;
  void start_message(std::size_t end, double t_s);
  void finish(const Delivery& delivery, double busy_s);

  // CAN
  double to_link_s(double bus_s) const { return bus_origin_s_ + bus_s; }
  std::optional<double> can_bus_event_s() const;  ///< bus time
  /// Bus time the flow's next frame may be written by the ISO-TP rules (nullopt: it waits for a
  /// frame to cross, or has none).
  std::optional<double> can_frame_ready_s(std::size_t flow) const;
  /// Bus time the node writes its next frame, and whose flow's frame; nullopt if nothing is due.
  std::optional<double> can_write_s(std::size_t node, std::size_t* flow = nullptr) const;
  void can_write(std::size_t node, std::size_t flow, double bus_s);
  bool can_has_more(const CanFlow& flow) const;
  void can_skip_off_bus(CanFlow& flow) const;
  void can_on_transmission(const CanTransmission& tx);
  void can_finish(std::size_t flow);
  void can_step(double t_s);

  // UART and SPI impairments
  void make_impairments();
  /// UART: draws the frame's loss / bit error (sets delivery.lost) and returns its extra delay.
  double uart_impair(std::size_t end, std::size_t frame_bytes, Delivery& delivery);
  /// SPI: draws one transfer of `end`'s direction; true when its segment (if it carries one) is
  /// lost or corrupted.
  bool spi_transfer_hit(std::size_t end, bool carries);

  // SPI
  std::optional<double> spi_transfer_s() const;
  void spi_transfer(double t_s);

  LinkConfig config_;
  double now_s_ = 0.0;
  std::uint64_t next_seq_ = 0;
  std::array<std::deque<Message>, 2> queued_;  ///< per sending end, by (t_ready_s, seq)
  std::map<std::pair<double, std::uint64_t>, Delivery> completed_;  ///< by (t_delivered_s, seq)
  std::array<double, 2> free_at_s_{};  ///< per medium: [0] shared or coprocessor->host, [1] back
  std::array<LinkStats, 2> stats_{};   ///< per sending end

  std::optional<CanBusModel> bus_;               ///< CAN, CAN FD
  double bus_origin_s_ = 0.0;                    ///< link time of the bus model's time 0
  std::array<std::optional<CanFlow>, 2> flows_;  ///< per sending end
  std::array<double, 2> sender_free_at_s_{};     ///< per end: its last data frame + frame_gap_s
  std::array<CanNode, 2> nodes_;                 ///< per end's bus node
  bool record_can_frames_ = false;
  std::vector<CanTransmission> can_frames_;

  /// UART, SPI with active impairments: per sending end's direction.
  std::array<std::optional<Impairments>, 2> impairments_;
  std::array<double, 2> uart_last_delivered_s_{};  ///< per direction: order kept under jitter

  std::array<std::optional<SpiMessage>, 2> spi_;  ///< per sending end
  double spi_burst_origin_s_ = 0.0;               ///< start of the first transfer of a burst
  std::size_t spi_burst_transfers_ = 0;           ///< transfers in it so far
  double spi_busy_s_ = 0.0;                       ///< transfers clocked
};

}  // namespace qlio::sim_link
