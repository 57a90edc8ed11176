#pragma once
// A sans-IO model of one shared CAN / CAN FD bus in virtual time: nodes submit frames, the bus
// arbitrates among them and carries one frame at a time, each for the duration the frame-time
// model of frame_timing.hpp gives it, with the impairments of impairments.hpp (bit errors -> error
// frame and automatic retransmission, loss at the receivers, delivery delay) and periodic
// background traffic. Nothing here reads a clock: the caller supplies the times (a simulation
// loop such as VirtualLink, or a real-time driver such as link::CanBusServer): one model, two
// clocks.

#include <array>
#include <cstddef>
#include <cstdint>
#include <deque>
#include <map>
#include <optional>
#include <span>
#include <vector>

#include "sim_link/frame_timing.hpp"
#include "sim_link/impairments.hpp"
#include "sim_link/link_config.hpp"

namespace qlio::sim_link {

/// How the model counts the stuff bits of a frame.
enum class CanBusStuffing {
  kWorstCase,  ///< can_frame_bits / can_fd_frame_bits with Stuffing::kWorstCase
  kExact,      ///< classic frames: can_frame_bits_exact on the real bits; CAN FD: worst case
  kNone,       ///< Stuffing::kNone (CAN FD: the fixed stuff bits of the CRC field remain)
};

/// One data frame on the bus: the fields of link::CanFrame (sim_link cannot see link/, which
/// depends on it; the link/ drivers convert).
struct CanBusFrame {
  std::uint32_t id = 0;   ///< 11-bit or 29-bit identifier
  bool extended = false;  ///< 29-bit identifier
  bool fd = false;        ///< CAN FD frame
  bool brs = false;       ///< CAN FD: data phase at data_bitrate_bps
  std::uint8_t len = 0;   ///< data bytes: 0..8 classic, a valid CAN FD length for FD frames
  std::array<std::uint8_t, kCanFdMaxDataBytes> data{};

  std::span<const std::uint8_t> payload() const { return {data.data(), len}; }
};

/// Error frame (ISO 11898-1, error signalling; docs/links.md): an error flag of 6 dominant bits,
/// the other nodes' flags superposed on it (0..6 more bits), the 8-bit error delimiter, then the
/// 3-bit intermission before the bus can carry the retransmission.
inline constexpr std::size_t kCanErrorFlagBits = 6;
inline constexpr std::size_t kCanErrorFlagEchoMaxBits = 6;
inline constexpr std::size_t kCanErrorDelimiterBits = 8;
/// End of frame: 7 recessive bits (before the intermission).
inline constexpr std::size_t kCanEndOfFrameBits = 7;

/// Where a frame hit by a bit error is aborted by the error flag.
enum class CanErrorPosition {
  /// At the first flipped bit (independent bit errors at bit_error_rate, SOF..EOF): the
  /// transmitter's bit monitoring sees it and the error flag starts with the next bit.
  kFirstErrorBit,
  /// At the end of the frame: the flag starts after the ACK delimiter, where a receiver signals
  /// a CRC error (the frame's bits up to EOF are carried: a fixed, worst-case cost).
  kEndOfFrame,
};

struct CanBusConfig {
  double bitrate_bps = 500e3;     ///< classic frames; CAN FD: the arbitration rate
  double data_bitrate_bps = 2e6;  ///< CAN FD frames with BRS: the data-phase rate
  bool fd = false;                ///< the bus carries CAN FD frames (else they are refused)
  CanBusStuffing stuffing = CanBusStuffing::kWorstCase;
  /// Bit errors (error frame + retransmission), loss at the receivers, delivery delay/jitter.
  ImpairmentConfig impairments{};
  CanErrorPosition error_position = CanErrorPosition::kFirstErrorBit;
  /// Bits of the other nodes' error flags beyond the first 6 (0..6; 6: the worst case).
  std::size_t error_flag_echo_bits = kCanErrorFlagEchoMaxBits;
  /// Periodic frames of other ECUs, competing in the arbitration (CanBusModel::background_node).
  std::vector<CanBackgroundStream> background{};
};

/// The bus of a CAN or CAN FD link spec ("can:500k", "canfd:500k/2M"): its rates, fd for CAN FD,
/// stuffing kWorstCase or kNone as link.stuffing, link.impairments and link.can_background.
/// Throws std::invalid_argument for other kinds.
CanBusConfig can_bus_config(const LinkConfig& link);

/// Bits of an error frame after the aborted frame: flag + echo + delimiter + intermission.
std::size_t can_error_frame_bits(const CanBusConfig& config);

/// Time on the bus of the first `bits` bits of the frame (SOF first): classic and FD frames
/// without BRS at bitrate_bps; with BRS, the bits from ESI through the CRC at data_bitrate_bps.
/// bits = can_bus_frame_bits gives can_bus_frame_duration_s. Throws like validate_frame, and
/// std::invalid_argument for more bits than the frame has.
double can_bus_frame_prefix_s(const CanBusConfig& config, const CanBusFrame& frame,
                              std::size_t bits);

/// Throws std::invalid_argument naming the bad field (non-positive or non-finite rates, more
/// than 6 echo bits, a background stream the bus cannot carry or with a non-positive period).
void validate(const CanBusConfig& config);

/// Throws std::invalid_argument unless the frame can go on this bus: id within 11 / 29 bits,
/// classic len <= 8 without BRS, FD frames only on an FD bus and with a valid CAN FD length.
void validate_frame(const CanBusConfig& config, const CanBusFrame& frame);

/// Bits of the frame, SOF through intermission, by the config's stuffing (FD: both phases).
std::size_t can_bus_frame_bits(const CanBusConfig& config, const CanBusFrame& frame);

/// Time the frame occupies the bus, intermission included: classic and FD frames without BRS at
/// bitrate_bps; FD frames with BRS via can_fd_frame_duration_s. Throws like validate_frame.
double can_bus_frame_duration_s(const CanBusConfig& config, const CanBusFrame& frame);

/// One frame that crossed the bus. Every other node receives it at t_deliver_s (unless lost).
struct CanTransmission {
  std::size_t node = 0;  ///< the sender
  CanBusFrame frame;
  double t_ready_s = 0.0;        ///< submitted (ready to go)
  double t_first_start_s = 0.0;  ///< SOF of its first attempt
  double t_start_s = 0.0;        ///< SOF of the attempt that succeeded: won the arbitration
  double t_end_s = 0.0;          ///< end of the intermission: the bus is idle again
  /// When the receivers get it: t_end_s + the impairments' delay, never before an earlier frame.
  double t_deliver_s = 0.0;
  std::size_t bits = 0;
  std::uint32_t attempts = 1;    ///< 1 + the retransmissions after error frames
  double error_s = 0.0;          ///< bus time of its failed attempts (aborted frame + error frame)
  std::uint64_t error_bits = 0;  ///< their bits
  bool lost = false;             ///< lost at the receivers (impairments' loss model): not delivered
};

struct CanBusStats {
  std::uint64_t frames = 0;             ///< completed transmissions (lost ones included)
  std::uint64_t bits = 0;               ///< their bits (stuffing and intermission included)
  double busy_s = 0.0;                  ///< their durations and the error time below
  std::uint64_t frames_dropped = 0;     ///< pending frames of removed nodes
  std::uint64_t error_frames = 0;       ///< attempts aborted by a bit error
  std::uint64_t retransmissions = 0;    ///< attempts that followed an error frame
  std::uint64_t error_bits = 0;         ///< bits of the aborted frames and their error frames
  double error_s = 0.0;                 ///< their bus time
  std::uint64_t frames_lost = 0;        ///< completed, then lost at the receivers
  std::uint64_t background_frames = 0;  ///< completed background frames
  double background_busy_s = 0.0;       ///< their durations (errors included)

  /// busy_s / span_s. Throws std::invalid_argument unless span_s > 0.
  double utilization(double span_s) const;
};

/// The bus. Each node has a FIFO transmit queue (a node's frames go out in submission order, like
/// a SocketCAN interface's queue); only the head of each queue competes. Whenever the bus is idle
/// and a head is ready, the bus starts, at max(bus idle, earliest ready head), the ready head with
/// the highest priority, i.e. the one that wins the bitwise arbitration:
///   1. the lower base identifier (the 11-bit id, or the top 11 bits of a 29-bit id);
///   2. for equal base ids, the standard frame before the extended one (its RTR bit is dominant
///      where the extended frame sends the recessive SRR);
///   3. extended frames: the lower 18-bit id extension;
///   4. a classic frame before a CAN FD frame (dominant r0 against recessive FDF);
///   5. still equal (two nodes sending the same id, which real buses forbid): the earlier
///      submission.
/// A frame on the wire is never preempted. A frame competes at time t only if it was submitted
/// before the model was advanced to t: the driver submits what arrived up to now, then advances.
///
/// Impairments, drawn in bus order from one Impairments generator (the same seed, the same run):
/// - bit errors: each attempt is hit with 1 - (1 - ber)^N (N: SOF..EOF bits); a hit attempt
///   occupies the bus up to the error (config.error_position), then for an error frame
///   (can_error_frame_bits), and the frame stays at the head of its queue and re-arbitrates: it is
///   never delivered corrupted. No fault confinement (error counters, bus-off).
/// - loss: a completed frame is lost at the receivers with the loss model (receiver overrun);
///   it is returned with lost set, and the driver does not deliver it.
/// - delay/jitter: t_deliver_s = t_end_s + a delay, in bus order (a frame never overtakes).
/// Background streams are nodes background_node(i) whose frames are released at offset_s +
/// k period_s; they compete like any other node and are returned by advance_to as well.
class CanBusModel {
 public:
  /// The node of background stream i (far above any driver's node numbers).
  static constexpr std::size_t background_node(std::size_t i) { return kBackgroundNodeBase + i; }
  static constexpr bool is_background_node(std::size_t node) { return node >= kBackgroundNodeBase; }

  /// Throws std::invalid_argument for an invalid config.
  explicit CanBusModel(CanBusConfig config = {});

  /// Queues a frame of `node`, ready at t_s (not before the node's previous frame). Throws
  /// std::invalid_argument for a frame the bus refuses (validate_frame) or t_s < now_s() (or not
  /// finite).
  void submit(std::size_t node, const CanBusFrame& frame, double t_s);

  /// The next time advance_to has something to do: the end of the frame on the wire, or when the
  /// next frame starts; nullopt when the bus is idle with nothing queued.
  std::optional<double> next_event_s() const;

  /// Runs the bus up to t_s: returns the transmissions that ended at or before t_s, in bus order;
  /// a frame starting at or before t_s is put on the wire. Throws std::invalid_argument if
  /// t_s < now_s() (or not finite).
  std::vector<CanTransmission> advance_to(double t_s);

  /// The node left the bus: its queued frames are dropped (counted), a frame of it already on the
  /// wire still completes. Returns the number dropped.
  std::size_t remove_node(std::size_t node);

  /// Moves the time origin to now: every time the model holds is shifted by -now_s(), now_s()
  /// becomes 0 (a virtual-time driver keeps message-relative times exact). Throws
  /// std::logic_error unless the bus is idle, nothing is queued and there is no background
  /// traffic (whose phase would move).
  void reset_time_origin();

  double now_s() const { return now_s_; }
  /// The frame on the wire (t_end_s > now_s()), if any (t_end_s: the end of this attempt).
  const std::optional<CanTransmission>& on_wire() const { return on_wire_; }
  /// Queued frames, not yet on the wire.
  std::size_t pending() const;
  const CanBusStats& stats() const { return stats_; }
  const CanBusConfig& config() const { return config_; }

 private:
  static constexpr std::size_t kBackgroundNodeBase = std::size_t{1} << 48;

  struct Pending {
    CanBusFrame frame;
    double t_ready_s = 0.0;
    std::uint64_t seq = 0;
    std::uint32_t attempts = 0;  ///< failed attempts so far
    double t_first_start_s = 0.0;
    double error_s = 0.0;
    std::uint64_t error_bits = 0;
  };
  struct Background {
    CanBackgroundStream stream;
    CanBusFrame frame;
    double next_release_s = 0.0;
    std::uint64_t released = 0;
  };

  /// Starts the winner of the arbitration at t_start_s among the heads ready by then.
  void start_next(double t_start_s);
  /// Queues the background frames released at or before t_s.
  void release_background(double t_s);
  /// Ends the attempt on the wire; returns the transmission if it succeeded.
  std::optional<CanTransmission> finish_on_wire();
  /// The earliest ready time of a queue head, if any frame is queued.
  std::optional<double> earliest_ready_s() const;
  std::optional<double> next_start_s() const;

  CanBusConfig config_;
  double now_s_ = 0.0;
  double idle_since_s_ = 0.0;  ///< end of the last transmission
  std::map<std::size_t, std::deque<Pending>> queues_;
  std::optional<CanTransmission> on_wire_;
  bool on_wire_error_ = false;  ///< the attempt on the wire ends in an error frame
  std::uint64_t next_seq_ = 0;
  CanBusStats stats_;
  Impairments impairments_;
  double last_deliver_s_ = 0.0;
  std::vector<Background> background_;
};

}  // namespace qlio::sim_link
