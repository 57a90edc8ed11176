#include "link/can_bus_wire.hpp"

#include <algorithm>
#include <stdexcept>
#include <string>

#include "link/errors.hpp"

namespace qlio::link {
namespace {

constexpr std::size_t kLenOffset = 4;
constexpr std::size_t kFlagsOffset = 5;
constexpr std::size_t kReservedOffset = 6;
constexpr std::size_t kDataOffset = 8;
constexpr uint8_t kKnownFlags = kCanBusBrsFlag | kCanBusEsiFlag | kCanBusFdfFlag;

void put_le(uint8_t* out, uint64_t value, std::size_t bytes) {
  for (std::size_t i = 0; i < bytes; ++i) out[i] = static_cast<uint8_t>(value >> (8 * i));
}

uint64_t get_le(const uint8_t* in, std::size_t bytes) {
  uint64_t value = 0;
  for (std::size_t i = 0; i < bytes; ++i) value |= static_cast<uint64_t>(in[i]) << (8 * i);
  return value;
}

void write_record(const CanFrame& frame, uint8_t* out) {
  if (!is_valid(frame)) {
    throw std::invalid_argument("CAN bus record of an invalid frame (id " +
                                std::to_string(frame.id) + ", len " + std::to_string(frame.len) +
                                ")");
  }
  put_le(out, frame.id | (frame.extended ? kCanBusEffFlag : 0U), 4);
  out[kLenOffset] = frame.len;
  out[kFlagsOffset] =
      static_cast<uint8_t>((frame.fd ? kCanBusFdfFlag : 0) | (frame.brs ? kCanBusBrsFlag : 0));
  std::copy(frame.data.begin(), frame.data.begin() + frame.len, out + kDataOffset);
}

std::error_code read_record(const uint8_t* in, CanFrame& out) {
  const uint32_t can_id = static_cast<uint32_t>(get_le(in, 4));
  const uint8_t flags = in[kFlagsOffset];
  if ((can_id & (kCanBusRtrFlag | kCanBusErrFlag)) != 0 || (flags & ~kKnownFlags) != 0 ||
      in[kReservedOffset] != 0 || in[kReservedOffset + 1] != 0) {
    return LinkErrc::kMalformedFrame;
  }
  CanFrame frame;
  frame.extended = (can_id & kCanBusEffFlag) != 0;
  frame.id = can_id & ~kCanBusEffFlag;
  frame.fd = (flags & kCanBusFdfFlag) != 0;
  frame.brs = (flags & kCanBusBrsFlag) != 0;
  frame.len = in[kLenOffset];
  if (!is_valid(frame)) return LinkErrc::kMalformedFrame;
  std::copy(in + kDataOffset, in + kDataOffset + frame.len, frame.data.begin());
  out = frame;
  return {};
}

}  // namespace

CanBusFrameRecord encode_can_bus_record(const CanFrame& frame) {
  CanBusFrameRecord record{};
  write_record(frame, record.data());
  return record;
}

CanBusDeliveryRecord encode_can_bus_delivery(const CanFrame& frame, uint64_t t_end_ns,
                                             bool tx_confirm) {
  CanBusDeliveryRecord record{};
  write_record(frame, record.data());
  record[kReservedOffset] = tx_confirm ? kCanBusTxConfirmFlag : 0;
  put_le(record.data() + kCanBusFrameRecordBytes, t_end_ns, 8);
  return record;
}

std::error_code decode_can_bus_record(std::span<const uint8_t, kCanBusFrameRecordBytes> bytes,
                                      CanFrame& frame) {
  return read_record(bytes.data(), frame);
}

std::error_code decode_can_bus_delivery(std::span<const uint8_t, kCanBusDeliveryRecordBytes> bytes,
                                        CanFrame& frame, uint64_t& t_end_ns, bool& tx_confirm) {
  const uint8_t marker = bytes[kReservedOffset];
  if (marker != 0 && marker != kCanBusTxConfirmFlag) return LinkErrc::kMalformedFrame;
  CanBusFrameRecord record;
  std::copy(bytes.begin(), bytes.begin() + kCanBusFrameRecordBytes, record.begin());
  record[kReservedOffset] = 0;
  CanFrame decoded;
  if (const std::error_code ec = read_record(record.data(), decoded)) return ec;
  frame = decoded;
  t_end_ns = get_le(bytes.data() + kCanBusFrameRecordBytes, 8);
  tx_confirm = marker == kCanBusTxConfirmFlag;
  return {};
}

sim_link::CanBusFrame to_bus_frame(const CanFrame& frame) {
  sim_link::CanBusFrame out;
  out.id = frame.id;
  out.extended = frame.extended;
  out.fd = frame.fd;
  out.brs = frame.brs;
  out.len = frame.len;
  out.data = frame.data;
  return out;
}

CanFrame from_bus_frame(const sim_link::CanBusFrame& frame) {
  CanFrame out;
  out.id = frame.id;
  out.extended = frame.extended;
  out.fd = frame.fd;
  out.brs = frame.brs;
  out.len = frame.len;
  out.data = frame.data;
  return out;
}

}  // namespace qlio::link
