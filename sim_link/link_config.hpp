#pragma once
// Link configuration: which medium joins the co-processor and the host, at which rates, with which
// framing parameters (models and formulas: docs/links.md).

#include <cstddef>
#include <cstdint>
#include <string>
#include <string_view>
#include <vector>

#include "sim_link/impairments.hpp"

namespace qlio::sim_link {

enum class LinkKind {
  kIdeal,  ///< zero transfer time (latency_s still applies)
  kCan,    ///< classic CAN 2.0 with ISO-TP, one shared half-duplex bus
  kCanFd,  ///< CAN FD with bit-rate switch and ISO-TP, one shared half-duplex bus
  kUart,   ///< 8N1 UART with COBS framing and CRC-32C, full duplex
  kSpi,    ///< SPI, master-clocked fixed-size transfers on one shared medium
};

std::string_view to_string(LinkKind kind);

/// How CAN bit stuffing is counted when only the frame length is known.
enum class Stuffing {
  kWorstCase,  ///< one stuff bit per 4 bits after the first (Davis et al. 2007, Linux can/length.h)
  kNone,       ///< no stuff bits (the lower bound; CAN FD fixed stuff bits in the CRC field remain)
};

/// Frames one CAN node may have handed to the bus and not yet seen cross (its transmit window):
/// the real-time userspace bus client's default (link::CanBusClientConfig::tx_window_frames) and
/// the virtual-time link's (IsoTpConfig::tx_window_frames), one value for both clocks.
inline constexpr std::size_t kCanTxWindowFrames = 32;

/// N_Bs of the QLIO link's ISO-TP senders [s], the daemons' (daemons::isotp_config) and the
/// virtual-time link's (IsoTpConfig::n_bs_timeout_s). Below ISO 15765-2's 1 s: after a lost FF or
/// FC the sender holds its next message until N_Bs expires, and at 1 s that outlasts the host's
/// 0.5 s measurement timeout, so every scan queued behind the wait would time out too (~10 at
/// 10 Hz). An FC normally crosses within milliseconds of its FF.
inline constexpr double kQlioNBsTimeout_s = 0.25;

/// ISO 15765-2 transport parameters (normal addressing).
struct IsoTpConfig {
  /// Link data length of the data frames: 8 on classic CAN; 8, 12, 16, 20, 24, 32, 48 or 64 on
  /// CAN FD. 0 picks the default: 8 on CAN, 64 on CAN FD.
  std::size_t tx_dl = 0;
  /// Pad frames with fill bytes to 8 bytes (and CAN FD frames to the next valid length). Without
  /// it classic frames are as long as their content; CAN FD frames above 8 bytes are always padded.
  bool padding = true;
  /// Block size sent by the receiver in its flow-control frame; 0 = one FC for the whole message.
  std::uint8_t block_size = 0;
  /// Minimum separation between consecutive frames (STmin), in seconds.
  double stmin_s = 0.0;
  /// Count the receiver's flow-control frames on the bus (they go the other way on the same bus).
  bool fc_on_bus = true;
  /// CAN ids of the two ends' frames (what the daemons use: daemons/daemon_main.hpp); they
  /// decide the arbitration against background traffic.
  std::uint32_t coprocessor_tx_id = 0x7E0;
  std::uint32_t host_tx_id = 0x7E8;
  /// Frames an end may have submitted to the bus and not yet crossed (both its data frames and
  /// its FCs, one FIFO in write order), like the real-time client's transmit window: with STmin 0
  /// an end queues its CFs back to back up to this many; 1: one frame at a time. At least 1.
  std::size_t tx_window_frames = kCanTxWindowFrames;
  /// N_Bs: how long the sender waits for an FC after its FF (or a block's last CF) crossed, as
  /// link::IsoTpConfig::n_bs_timeout_s [s]. After a lost FF or FC the sender's next message
  /// starts only when it has expired.
  double n_bs_timeout_s = kQlioNBsTimeout_s;
};

/// Periodic frames of another ECU on a CAN bus (background traffic): released at offset_s +
/// k period_s, k = 0, 1, ...; a release while the previous one still waits queues behind it.
struct CanBackgroundStream {
  std::uint32_t id = 0x100;  ///< ids above 0x7FF are 29-bit
  bool extended = false;
  double period_s = 0.01;
  double offset_s = 0.0;
  std::size_t len = 8;  ///< data bytes; above 8 a CAN FD frame with BRS (CAN FD bus only)
};

/// Parses "ID:PERIOD_MS:LEN[,...]" (e.g. "0x100:10:8,0x300:5:8"; ID decimal or 0x hex, 29-bit
/// when above 0x7FF; PERIOD_MS > 0; LEN 0..64). "" or "none": no streams. Throws
/// std::invalid_argument naming the bad part.
std::vector<CanBackgroundStream> parse_can_background_spec(std::string_view spec);
std::string to_string(const std::vector<CanBackgroundStream>& streams);

/// UART framing: COBS(message + CRC) + delimiter, each byte 8N1.
struct UartConfig {
  std::size_t crc_bytes = 4;        ///< CRC-32C appended to the message before COBS encoding
  std::size_t delimiter_bytes = 1;  ///< the 0x00 frame delimiter
  std::size_t bits_per_byte = 10;   ///< 8N1: start + 8 data + stop
};

/// SPI transfers: fixed-size, each starting with a status header; the first also carries the
/// message length.
struct SpiConfig {
  std::size_t transfer_bytes = 256;  ///< bytes clocked per transfer (chip-select assertion)
  /// Header at the start of every transfer: the project's segment header (link/spi_framing.hpp:
  /// status, sequence, length, CRC-32C), so virtual time counts what link::SpiMasterTransport
  /// clocks.
  std::size_t header_bytes = 8;
  std::size_t length_header_bytes = 0;  ///< message length in the first transfer only
  double cs_setup_s = 1e-6;             ///< chip select asserted to first clock edge
  double cs_hold_s = 1e-6;              ///< last clock edge to chip select released
  double gap_s = 2e-6;                  ///< chip select released to the next transfer
};

struct LinkConfig {
  LinkKind kind = LinkKind::kIdeal;
  /// CAN: the bit rate (CAN FD: the arbitration rate); UART: the baud rate; SPI: f_sck.
  double bitrate_bps = 500e3;
  /// CAN FD data-phase rate (bit-rate switch); unused by the other kinds.
  double data_bitrate_bps = 2e6;
  /// CAN: 29-bit identifiers instead of 11-bit.
  bool extended_id = false;
  Stuffing stuffing = Stuffing::kWorstCase;
  IsoTpConfig isotp{};
  /// Software gap after every frame (CAN frame, UART frame, SPI transfer), in seconds.
  double frame_gap_s = 0.0;
  UartConfig uart{};
  SpiConfig spi{};
  /// Fixed latency added to every delivery (driver, interrupt, copy), in seconds.
  double latency_s = 0.0;
  /// Bit errors, loss, delay/jitter: per frame on CAN / CAN FD (sim_link::CanBusModel) and UART,
  /// per transfer on SPI (no delay/jitter there); none on an ideal link.
  ImpairmentConfig impairments{};
  /// CAN / CAN FD only: background traffic on the bus.
  std::vector<CanBackgroundStream> can_background{};
};

/// The ISO-TP link data length in effect: isotp.tx_dl, or its default for the kind.
std::size_t effective_tx_dl(const LinkConfig& config);

/// Throws std::invalid_argument naming the first inconsistent field (non-positive rate, invalid
/// tx_dl for the kind, SPI transfer too small for its headers, negative times, ...).
void validate(const LinkConfig& config);

/// Parses "ideal", "can:<rate>", "canfd:<arbitration rate>/<data rate>", "uart:<baud>" or
/// "spi:<f_sck>"; a rate is a positive whole number of bit/s with an optional k (1e3) or M (1e6)
/// suffix, e.g. "500k", "1M", "2.5M", "921600". Other fields keep their defaults. Throws
/// std::invalid_argument naming the bad part, e.g. "link 'can:fast': bitrate 'fast' is not a
/// number".
LinkConfig parse_link_spec(std::string_view spec);

/// The canonical spec of the kind and rates ("can:500k", "canfd:1M/5M", "uart:921600"); rates are
/// written with M when whole megabits, k when whole kilobits. parse_link_spec(to_string(c)) gives
/// back c's kind and rates.
std::string to_string(const LinkConfig& config);

/// A rate in the spec notation: 500000 -> "500k", 2000000 -> "2M", 921600 -> "921600".
std::string format_rate(double rate_bps);

}  // namespace qlio::sim_link
