#pragma once
// Bit-exact frame sizes and durations of the link models (formulas and sources: docs/links.md).

#include <cstddef>
#include <cstdint>
#include <span>
#include <vector>

#include "sim_link/link_config.hpp"

namespace qlio::sim_link {

// ---- classic CAN ------------------------------------------------------------------------------

inline constexpr std::size_t kCanMaxDataBytes = 8;
inline constexpr std::size_t kCanIntermissionBits = 3;

/// Bits of a classic CAN data frame from SOF through the 3-bit intermission (Davis et al. 2007):
/// g + 8n + 13 + floor((g + 8n - 1) / 4) worst case, g + 8n + 13 without stuffing; g = 34 (11-bit
/// id) or 54 (29-bit id). Throws std::invalid_argument if data_bytes > 8.
std::size_t can_frame_bits(std::size_t data_bytes, bool extended_id, Stuffing stuffing);

/// CRC-15/CAN (polynomial 0x4599, init 0, no reflection) over `bits` (each 0 or 1), MSB first.
std::uint16_t can_crc15(std::span<const std::uint8_t> bits);

/// Exact bits of a classic CAN data frame with this identifier and data (SOF..intermission): the
/// stuff bits are counted on the real SOF..CRC bit pattern, CRC-15 included. Throws
/// std::invalid_argument if data has more than 8 bytes or the id does not fit in 11 / 29 bits.
std::size_t can_frame_bits_exact(std::uint32_t id, bool extended_id,
                                 std::span<const std::uint8_t> data);

// ---- CAN FD -----------------------------------------------------------------------------------

inline constexpr std::size_t kCanFdMaxDataBytes = 64;

/// True for the CAN FD data lengths 0..8, 12, 16, 20, 24, 32, 48, 64.
bool is_valid_can_fd_length(std::size_t data_bytes);

/// The smallest valid CAN FD data length >= data_bytes (0..8 are valid as they are). Throws
/// std::invalid_argument above 64.
std::size_t can_fd_round_up_length(std::size_t data_bytes);

/// A CAN FD frame's bits split by the rate that clocks them.
struct CanFdFrameBits {
  /// SOF..BRS and CRC delimiter..intermission, with their stuff bits: at the arbitration rate.
  std::size_t arbitration_bits = 0;
  /// ESI, DLC, data, stuff count, CRC and their (dynamic and fixed) stuff bits: at the data rate.
  std::size_t data_bits = 0;
  std::size_t total_bits() const { return arbitration_bits + data_bits; }
};

/// Bits of a CAN FD data frame with bit-rate switch (Linux include/linux/can/length.h): the header
/// (22 / 41 bits) and data dynamically stuffed as L + floor((L - 1) / 4), CRC field 28 bits
/// (n <= 16) or 33 bits (n >= 20), ACK + delimiter + EOF 9 bits, intermission 3 bits. Throws
/// std::invalid_argument unless data_bytes is a valid CAN FD length.
CanFdFrameBits can_fd_frame_bits(std::size_t data_bytes, bool extended_id, Stuffing stuffing);

/// The arbitration-rate bits at the end of a CAN FD frame: CRC delimiter, ACK slot, ACK
/// delimiter, EOF 7, intermission 3 (CanFdFrameBits::arbitration_bits minus the header).
inline constexpr std::size_t kCanFdTailBits = 13;

/// Duration of a CAN FD frame: arbitration bits at arbitration_bps, data bits at data_bps.
double can_fd_frame_duration_s(const CanFdFrameBits& bits, double arbitration_bps, double data_bps);

// ---- ISO-TP -----------------------------------------------------------------------------------

enum class IsoTpFrameType { kSingle, kFirst, kConsecutive, kFlowControl };

struct IsoTpFrame {
  IsoTpFrameType type = IsoTpFrameType::kSingle;
  std::size_t payload_bytes = 0;  ///< message bytes carried
  std::size_t pci_bytes = 0;      ///< protocol control information bytes
  std::size_t frame_bytes = 0;    ///< CAN data length: PCI + payload + padding
};

/// The frames of one message in bus order, the receiver's flow-control frames included.
struct IsoTpPlan {
  std::vector<IsoTpFrame> frames;
  std::size_t data_frames() const;  ///< SF, or FF + CFs (the sender's frames)
  std::size_t fc_frames() const;    ///< the receiver's FC frames
};

/// ISO 15765-2 segmentation (normal addressing) of a message of message_bytes bytes:
/// - SF when it fits: <= 7 bytes with a 1-byte PCI, or on tx_dl > 8 up to tx_dl - 2 bytes with
///   the 2-byte escape PCI (0x00, length);
/// - otherwise FF (2-byte PCI, or the 6-byte escape PCI above 4095 bytes) filling tx_dl, then CFs
///   of tx_dl - 1 bytes each (the last shorter), one FC (3 bytes) after the FF, and with
///   block_size > 0 one more after every block_size CFs when CFs remain.
/// Frame lengths: with padding at least 8 and rounded up to a valid CAN FD length; without, the
/// content length (frames above 8 bytes still rounded up, as CAN FD requires).
/// Throws std::invalid_argument for 0 bytes, more than 0xFFFFFFFF bytes, or an invalid tx_dl.
IsoTpPlan plan_isotp(std::size_t message_bytes, std::size_t tx_dl, bool padding,
                     std::uint8_t block_size = 0);

/// The gap between two frames of a message: frame_gap_s, and at least isotp.stmin_s between two
/// CFs (message_timing and VirtualLink's bus-model path).
double isotp_gap_s(const LinkConfig& config, IsoTpFrameType previous, IsoTpFrameType next);

// ---- UART -------------------------------------------------------------------------------------

/// COBS worst-case overhead for n bytes: max(1, ceil(n / 254)).
std::size_t cobs_overhead_bytes(std::size_t n);

/// Bytes on the wire for one message: message + CRC, COBS encoded (worst case), + delimiter.
std::size_t uart_frame_bytes(std::size_t message_bytes, const UartConfig& uart = {});

// ---- SPI --------------------------------------------------------------------------------------

/// Fixed-size transfers for one message: every transfer starts with header_bytes, the first also
/// carries length_header_bytes; ceil((message + length header) / (transfer - header)), at least 1.
std::size_t spi_transfer_count(std::size_t message_bytes, const SpiConfig& spi = {});

/// Chip select asserted to released for one transfer: cs_setup + 8 * transfer_bytes / f_sck +
/// cs_hold (the gap after it is not included).
double spi_transfer_duration_s(const SpiConfig& spi, double sck_hz);

// ---- whole messages ---------------------------------------------------------------------------

/// One message on a link, from the start of its first frame.
struct MessageTiming {
  std::size_t frames = 0;        ///< the sender's frames (CAN frames, UART frames, SPI transfers)
  std::size_t fc_frames = 0;     ///< ISO-TP flow-control frames sent back on the same bus
  std::uint64_t wire_bits = 0;   ///< every bit on the wire: stuffing, framing, intermission, FC
  std::uint64_t data_bytes = 0;  ///< link-level data bytes: PCI, padding, COBS, CRC, SPI headers
  double wire_time_s = 0.0;      ///< time the medium carries bits (sum of the frame durations)
  double delivery_s = 0.0;       ///< start of the first frame to the end of the last frame
  double occupancy_s = 0.0;      ///< delivery_s + the gap after the last frame (medium reserved)
};

/// Frames, bits and times of one message of message_bytes bytes on the link (latency_s not
/// included). Gaps: frame_gap_s after every frame, at least isotp.stmin_s between two CFs, SPI
/// gap_s (+ frame_gap_s) after every transfer. Ideal: 1 frame, 8 bits per byte, zero time.
/// Throws std::invalid_argument for an invalid config (see validate) or an impossible message.
MessageTiming message_timing(const LinkConfig& config, std::size_t message_bytes);

}  // namespace qlio::sim_link
