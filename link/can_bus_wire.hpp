#pragma once
// The records exchanged between a CanBusServer and its clients over a Unix stream socket (format:
// docs/links.md, "Userspace CAN bus"), and the conversions between link::CanFrame and the bus
// model's sim_link::CanBusFrame.
//
// Client -> server: one 72-byte frame record per frame, the fields of Linux's struct canfd_frame
// with a fixed byte order:
//   bytes 0..3   can_id, little-endian: the 11-bit or 29-bit id; bit 31 (CAN_EFF_FLAG) marks a
//                29-bit id; bits 30 (RTR) and 29 (ERR) must be 0; an 11-bit id has bits 11..28 0
//   byte  4      len: data bytes (0..8 classic; 0..8, 12, 16, 20, 24, 32, 48, 64 with FDF)
//   byte  5      flags: 0x01 BRS, 0x02 ESI (accepted, ignored), 0x04 FDF (a CAN FD frame); BRS
//                only with FDF; other bits 0
//   bytes 6..7   reserved, 0
//   bytes 8..71  data; bytes from len on are ignored (written as 0)
// Server -> client: one 80-byte delivery record per frame another node sent, and a transmit
// confirmation per frame the client itself sent: the 72-byte frame record, except that byte 6
// is 0x01 in a confirmation (kCanBusTxConfirmFlag; 0 in a delivery), followed by
//   bytes 72..79 t_end_ns, little-endian uint64: the end of the frame on the wire (intermission
//                included) in nanoseconds of the server's steady clock (CLOCK_MONOTONIC, so
//                comparable with std::chrono::steady_clock in any process on the same machine)
// On x86-64 and other little-endian hosts the first 72 bytes are a struct canfd_frame.

#include <array>
#include <cstddef>
#include <cstdint>
#include <span>
#include <system_error>

#include "link/can_frame.hpp"
#include "sim_link/can_bus_model.hpp"

namespace qlio::link {

inline constexpr std::size_t kCanBusFrameRecordBytes = 72;
inline constexpr std::size_t kCanBusDeliveryRecordBytes = 80;
inline constexpr uint32_t kCanBusEffFlag = 0x80000000U;  ///< CAN_EFF_FLAG
inline constexpr uint32_t kCanBusRtrFlag = 0x40000000U;  ///< CAN_RTR_FLAG (refused)
inline constexpr uint32_t kCanBusErrFlag = 0x20000000U;  ///< CAN_ERR_FLAG (refused)
inline constexpr uint8_t kCanBusBrsFlag = 0x01;          ///< CANFD_BRS
inline constexpr uint8_t kCanBusEsiFlag = 0x02;          ///< CANFD_ESI
inline constexpr uint8_t kCanBusFdfFlag = 0x04;          ///< CANFD_FDF
/// Byte 6 of a server -> client record: the client's own frame ended on the wire (like a
/// SocketCAN echo with MSG_CONFIRM).
inline constexpr uint8_t kCanBusTxConfirmFlag = 0x01;

using CanBusFrameRecord = std::array<uint8_t, kCanBusFrameRecordBytes>;
using CanBusDeliveryRecord = std::array<uint8_t, kCanBusDeliveryRecordBytes>;

/// The frame record of a valid frame. Throws std::invalid_argument unless is_valid(frame).
CanBusFrameRecord encode_can_bus_record(const CanFrame& frame);
/// The delivery record: the frame record + t_end_ns; with tx_confirm, the transmit confirmation
/// for the frame's sender. Throws like encode_can_bus_record.
CanBusDeliveryRecord encode_can_bus_delivery(const CanFrame& frame, uint64_t t_end_ns,
                                             bool tx_confirm = false);

/// Decodes a frame record; LinkErrc::kMalformedFrame (frame untouched) unless it holds a valid
/// data frame as described above.
std::error_code decode_can_bus_record(std::span<const uint8_t, kCanBusFrameRecordBytes> bytes,
                                      CanFrame& frame);
/// Decodes a delivery record (or a transmit confirmation: tx_confirm); kMalformedFrame like
/// decode_can_bus_record, also for a byte 6 other than 0 or kCanBusTxConfirmFlag.
std::error_code decode_can_bus_delivery(std::span<const uint8_t, kCanBusDeliveryRecordBytes> bytes,
                                        CanFrame& frame, uint64_t& t_end_ns, bool& tx_confirm);

sim_link::CanBusFrame to_bus_frame(const CanFrame& frame);
CanFrame from_bus_frame(const sim_link::CanBusFrame& frame);

}  // namespace qlio::link
