#pragma once
// ISO 15765-2 (ISO-TP) with normal addressing, as a sans-IO engine: no sockets, clocks or Asio.
// The caller (a driver such as IsoTpTransport, or a test loop) feeds received frames and the time,
// and pulls frames to transmit, completed messages and results.

#include <cstddef>
#include <cstdint>
#include <deque>
#include <limits>
#include <optional>
#include <span>
#include <system_error>

#include "link/can_frame.hpp"
#include "link/transport.hpp"
#include "sim_link/frame_timing.hpp"

namespace qlio::link {

/// The largest message the 32-bit FF_DL can announce.
inline constexpr std::size_t kIsoTpMaxMessageBytes = 0xFFFFFFFF;
/// The pad byte of CAN FD frames when IsoTpConfig::padding is unset.
inline constexpr uint8_t kIsoTpDefaultPad = 0xCC;

/// One ISO-TP endpoint: sends on tx_id, receives (data and the peer's flow control) on rx_id.
struct IsoTpConfig {
  uint32_t tx_id = 0x7E0;
  uint32_t rx_id = 0x7E8;
  bool extended_id = false;  ///< 29-bit identifiers for both ids
  bool fd = false;           ///< send CAN FD frames (and accept them; classic frames always)
  uint8_t tx_dl = 8;         ///< link data length: 8 classic; 8, 12, 16, 20, 24, 32, 48 or 64 FD
  bool brs = false;          ///< FD: bit-rate switch on the frames we send
  /// Pad byte. Classic frames are padded to 8 bytes only when set; FD frames are always padded
  /// to a valid length (at least 8 when set), with kIsoTpDefaultPad when unset.
  std::optional<uint8_t> padding;
  uint8_t block_size = 0;  ///< BS we announce as receiver (0: one FC for the whole message)
  /// STmin we announce as receiver, rounded up to what the byte encodes (see encode_st_min).
  uint32_t st_min_us = 0;
  double n_bs_timeout_s = 1.0;  ///< sender: wait for a flow control frame
  double n_cr_timeout_s = 1.0;  ///< receiver: wait for the next consecutive frame
  /// With transmit confirmations (IsoTpEngine::expect_tx_confirmations): the longest a frame of
  /// ours may take to get onto the bus (ISO 15765-2 N_As / N_Ar). N_Bs after an FF or a block's
  /// last CF, and N_Cr after an FC, then run from the frame's confirmation.
  double n_as_timeout_s = 1.0;
  /// The largest message, both ways (Linux's max PDU): start_send refuses larger ones, the
  /// receiver answers a larger FF_DL with FC overflow.
  std::size_t max_message_bytes = 66000;
};

/// Throws std::invalid_argument for an impossible configuration (invalid tx_dl, classic with
/// tx_dl != 8, BRS without FD, ids out of range or equal, non-positive timeouts, a zero or
/// above-32-bit max_message_bytes).
void validate(const IsoTpConfig& config);

/// The STmin byte for a separation time: 0 -> 0x00; up to 900 us in 100 us steps (0xF1..0xF9,
/// rounded up); above, whole milliseconds rounded up, at most 127 ms (0x7F).
uint8_t encode_st_min(uint32_t st_min_us);
/// The separation time an STmin byte asks for: 0x00..0x7F ms, 0xF1..0xF9 100..900 us; reserved
/// values mean 127 ms (ISO 15765-2).
uint32_t decode_st_min_us(uint8_t st_min);

/// What on_frame did with a frame.
enum class IsoTpFrameStatus {
  kNotForUs,  ///< another id (or id width): ignored, not counted as received
  kAccepted,  ///< processed
  kDropped,   ///< for us but discarded; the error says why
};

struct IsoTpFrameResult {
  IsoTpFrameStatus status = IsoTpFrameStatus::kNotForUs;
  std::error_code error;  ///< kDropped: kMalformedFrame, kWrongSequence, kUnexpectedFrame
};

/// A frame the driver should write now.
struct IsoTpTxFrame {
  CanFrame frame;
  sim_link::IsoTpFrameType type = sim_link::IsoTpFrameType::kSingle;
};

struct IsoTpStats {
  uint64_t frames_sent = 0;      ///< frames handed out by pop_frame (FC included)
  uint64_t frames_received = 0;  ///< frames for us (dropped ones included)
  uint64_t fc_sent = 0, fc_received = 0;
  uint64_t fc_wait_received = 0;                ///< FC WAIT frames from the peer
  uint64_t frames_dropped = 0;                  ///< frames for us that were discarded
  uint64_t frames_ignored = 0;                  ///< frames for other ids
  uint64_t bytes_sent = 0, bytes_received = 0;  ///< CAN data bytes (PCI, padding) of those
  uint64_t messages_sent = 0, messages_received = 0;
  uint64_t send_failures = 0, receive_failures = 0;
};

/// ISO-TP endpoint for one id pair; full duplex (one send and one reception at a time, in
/// parallel). Times are seconds on any monotonic clock the caller chooses; they must not go back.
///
/// Driver loop: feed frames with on_frame; call poll when next_deadline_s() is reached; after
/// either, write every frame pop_frame returns (one at a time: pop the next once the previous
/// went out, STmin is counted from the pop), and take messages and results.
class IsoTpEngine {
 public:
  explicit IsoTpEngine(IsoTpConfig config);  ///< throws std::invalid_argument (see validate)

  /// Starts sending a message: std::errc::invalid_argument for an empty message (SF_DL 0 is
  /// reserved), kMessageTooLarge above max_message_bytes, std::errc::device_or_resource_busy
  /// while a send is in progress. On success one send result follows (take_send_result).
  std::error_code start_send(Bytes message, double now_s);
  /// Ends the send in progress with `error` (e.g. the driver could not write its frame).
  void abort_send(std::error_code error);
  /// Processes a received frame (timeouts due at now_s fire first).
  IsoTpFrameResult on_frame(const CanFrame& frame, double now_s);
  /// Fires the N_Bs / N_Cr timeouts due at now_s.
  void poll(double now_s);

  /// The next frame that may go out at now_s (flow control first), or nothing yet. The pop
  /// time counts as the frame's send time (STmin, N_Bs, N_Cr run from it) unless the driver
  /// reports a later one with on_frame_sent.
  std::optional<IsoTpTxFrame> pop_frame(double now_s);
  /// The frame popped last (of this type) left at now_s: re-bases the STmin gap, N_Bs (after a
  /// data frame) or N_Cr (after an FC) on that time when it is later than the pop.
  void on_frame_sent(sim_link::IsoTpFrameType type, double now_s);
  /// The driver will report each frame's transmission with on_frame_confirmed: from now on the
  /// N_Bs and N_Cr timers wait N_As for it and restart at the confirmation.
  void expect_tx_confirmations() { tx_confirmations_ = true; }
  /// The frame popped last (of this type) is on the bus since now_s (the bus's transmit
  /// confirmation): N_Bs after a data frame that ended a block or the FF, and N_Cr after an FC,
  /// run from now_s; otherwise like on_frame_sent.
  void on_frame_confirmed(sim_link::IsoTpFrameType type, double now_s);
  /// Earliest time a frame may be popped (+inf when none is waiting to go out).
  double next_release_s() const;
  /// Earliest N_Bs / N_Cr deadline (+inf when none runs).
  double next_timeout_s() const;
  /// When the driver should act next: min(next_release_s, next_timeout_s).
  double next_deadline_s() const;

  /// Completed received messages, in order.
  std::optional<Bytes> take_message();
  /// One per successful start_send, in order: {} once its last frame was popped, or the error
  /// that ended it (kTimeoutBs, kOverflow, kMalformedFrame for a bad FC, abort_send's error).
  std::optional<std::error_code> take_send_result();
  /// Receptions that were abandoned (kTimeoutCr, kWrongSequence, kMalformedFrame,
  /// kUnexpectedFrame when a new SF/FF replaced them) or refused (kMessageTooLarge: FC overflow).
  std::optional<std::error_code> take_receive_error();

  bool sending() const { return sender_.phase != SendPhase::kIdle; }
  bool receiving() const { return receiver_.active; }
  const IsoTpStats& stats() const { return stats_; }
  const IsoTpConfig& config() const { return config_; }

 private:
  enum class SendPhase { kIdle, kReady, kWaitFc };
  enum class FlowStatus : uint8_t { kContinue = 0, kWait = 1, kOverflow = 2 };

  struct Sender {
    SendPhase phase = SendPhase::kIdle;
    Bytes message;
    std::size_t offset = 0;  ///< message bytes already framed
    uint8_t sequence = 0;    ///< SN of the next CF
    uint8_t block_size = 0;  ///< from the peer's last FC
    double st_min_s = 0.0;   ///< from the peer's last FC
    std::size_t cfs_in_block = 0;
    double release_s = 0.0;   ///< kReady: when the next frame may go
    double deadline_s = 0.0;  ///< kWaitFc: N_Bs
    std::optional<double> last_cf_s;
  };

  struct Receiver {
    bool active = false;
    Bytes message;
    std::size_t total = 0;
    std::size_t rx_dl = 0;  ///< the FF's CAN_DL: every CF but the last has it
    uint8_t sequence = 0;   ///< SN expected next
    std::size_t cfs_in_block = 0;
    double deadline_s = 0.0;  ///< N_Cr
  };

  struct QueuedFc {
    CanFrame frame;
    double release_s = 0.0;
  };

  CanFrame make_frame(std::span<const uint8_t> content) const;
  IsoTpTxFrame pop_data_frame(double now_s);
  IsoTpTxFrame pop_first_frame(double now_s);
  IsoTpTxFrame pop_consecutive_frame(double now_s);
  void finish_send(std::error_code result);

  std::error_code dispatch(const CanFrame& frame, double now_s);
  std::error_code on_single(const CanFrame& frame);
  std::error_code on_first(const CanFrame& frame, double now_s);
  std::error_code on_consecutive(const CanFrame& frame, double now_s);
  std::error_code on_flow_control(const CanFrame& frame, double now_s);
  std::error_code reject(std::error_code error);
  void abandon_reception(std::error_code error);
  void deliver(Bytes message);
  void queue_fc(FlowStatus status, double now_s);

  /// A timeout that runs from a frame's transmission, as armed when the frame is popped: N_As
  /// longer with transmit confirmations (the confirmation restarts it).
  double first_timeout_s(double timeout_s) const;

  IsoTpConfig config_;
  Sender sender_;
  Receiver receiver_;
  std::deque<QueuedFc> fc_queue_;
  std::deque<Bytes> messages_;
  std::deque<std::error_code> send_results_;
  std::deque<std::error_code> receive_errors_;
  IsoTpStats stats_;
  bool tx_confirmations_ = false;
};

}  // namespace qlio::link
