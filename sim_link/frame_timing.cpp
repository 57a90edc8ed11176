#include "sim_link/frame_timing.hpp"

#include <algorithm>
#include <stdexcept>
#include <string>

namespace qlio::sim_link {
namespace {

// Classic CAN: SOF..CRC sequence (the stuffed part) without data, and the unstuffed rest: CRC
// delimiter 1, ACK slot + delimiter 2, EOF 7, intermission 3.
constexpr std::size_t kCanStuffedHeaderBits11 = 34;
constexpr std::size_t kCanStuffedHeaderBits29 = 54;
constexpr std::size_t kCanTrailerBits = 13;

// CAN FD (Linux can/length.h): header SOF..DLC, CRC fields with their fixed stuff bits, footer.
constexpr std::size_t kCanFdHeaderBits11 = 22;
constexpr std::size_t kCanFdHeaderBits29 = 41;
constexpr std::size_t kCanFdCrc17FieldBits = 28;  // stuff count 4, CRC 17, delimiter 1, fixed 6
constexpr std::size_t kCanFdCrc21FieldBits = 33;  // stuff count 4, CRC 21, delimiter 1, fixed 7
constexpr std::size_t kCanFooterBits = 9;         // ACK slot, ACK delimiter, EOF 7
// The header bits clocked at the arbitration rate: SOF..BRS (11-bit: SOF, id 11, RRS, IDE, FDF,
// res, BRS; 29-bit: SOF, base id 11, SRR, IDE, id 18, RRS, FDF, res, BRS). ESI and DLC follow.
constexpr std::size_t kCanFdArbitrationHeaderBits11 = 17;
constexpr std::size_t kCanFdArbitrationHeaderBits29 = 36;
constexpr std::size_t kCanFdCrcDelimiterBits = 1;

constexpr std::size_t kIsoTpMax12BitLength = 4095;
constexpr std::size_t kIsoTpFcContentBytes = 3;
constexpr std::size_t kClassicSfMaxBytes = 7;
constexpr std::size_t kCobsBlockBytes = 254;

// Worst-case stuffed length: one stuff bit per 4 bits after the first.
std::size_t stuffed_length(std::size_t bits, Stuffing stuffing) {
  if (stuffing == Stuffing::kNone || bits == 0) return bits;
  return bits + (bits - 1) / 4;
}

std::size_t isotp_frame_length(std::size_t content_bytes, bool padding) {
  if (padding) return std::max<std::size_t>(8, can_fd_round_up_length(content_bytes));
  return content_bytes > 8 ? can_fd_round_up_length(content_bytes) : content_bytes;
}

void append_bits(std::vector<std::uint8_t>& bits, std::uint32_t value, int count) {
  for (int i = count - 1; i >= 0; --i) bits.push_back(static_cast<std::uint8_t>((value >> i) & 1U));
}

}  // namespace

std::size_t can_frame_bits(std::size_t data_bytes, bool extended_id, Stuffing stuffing) {
  if (data_bytes > kCanMaxDataBytes) {
    throw std::invalid_argument("classic CAN frame with " + std::to_string(data_bytes) +
                                " data bytes (at most 8)");
  }
  const std::size_t g = extended_id ? kCanStuffedHeaderBits29 : kCanStuffedHeaderBits11;
  return stuffed_length(g + 8 * data_bytes, stuffing) + kCanTrailerBits;
}

std::uint16_t can_crc15(std::span<const std::uint8_t> bits) {
  std::uint16_t crc = 0;
  for (const std::uint8_t bit : bits) {
    const bool next = ((bit & 1U) != 0) != (((crc >> 14) & 1U) != 0);
    crc = static_cast<std::uint16_t>((crc << 1) & 0x7FFF);
    if (next) crc ^= 0x4599;
  }
  return crc;
}

std::size_t can_frame_bits_exact(std::uint32_t id, bool extended_id,
                                 std::span<const std::uint8_t> data) {
  if (data.size() > kCanMaxDataBytes) {
    throw std::invalid_argument("classic CAN frame with " + std::to_string(data.size()) +
                                " data bytes (at most 8)");
  }
  if (id >= (extended_id ? (1U << 29) : (1U << 11))) {
    throw std::invalid_argument("CAN id " + std::to_string(id) + " does not fit in " +
                                (extended_id ? "29" : "11") + " bits");
  }
  std::vector<std::uint8_t> bits;
  bits.reserve(kCanStuffedHeaderBits29 + 8 * kCanMaxDataBytes);
  bits.push_back(0);  // SOF
  if (extended_id) {
    append_bits(bits, id >> 18, 11);  // base id
    bits.push_back(1);                // SRR
    bits.push_back(1);                // IDE
    append_bits(bits, id & 0x3FFFF, 18);
    bits.push_back(0);  // RTR
    bits.push_back(0);  // r1
    bits.push_back(0);  // r0
  } else {
    append_bits(bits, id, 11);
    bits.push_back(0);  // RTR
    bits.push_back(0);  // IDE
    bits.push_back(0);  // r0
  }
  append_bits(bits, static_cast<std::uint32_t>(data.size()), 4);  // DLC
  for (const std::uint8_t byte : data) append_bits(bits, byte, 8);
  append_bits(bits, can_crc15(bits), 15);

  // A stuff bit of the opposite level follows every 5 equal bits; it starts the next run.
  std::size_t stuff_bits = 0;
  std::size_t run = 0;
  std::uint8_t level = 2;
  for (const std::uint8_t bit : bits) {
    if (bit == level) {
      ++run;
    } else {
      level = bit;
      run = 1;
    }
    if (run == 5) {
      ++stuff_bits;
      level = static_cast<std::uint8_t>(1 - level);
      run = 1;
    }
  }
  return bits.size() + stuff_bits + kCanTrailerBits;
}

bool is_valid_can_fd_length(std::size_t data_bytes) {
  return data_bytes <= 8 || data_bytes == 12 || data_bytes == 16 || data_bytes == 20 ||
         data_bytes == 24 || data_bytes == 32 || data_bytes == 48 || data_bytes == 64;
}

std::size_t can_fd_round_up_length(std::size_t data_bytes) {
  if (data_bytes > kCanFdMaxDataBytes) {
    throw std::invalid_argument("CAN FD frame with " + std::to_string(data_bytes) +
                                " data bytes (at most 64)");
  }
  std::size_t length = data_bytes;
  while (!is_valid_can_fd_length(length)) ++length;
  return length;
}

CanFdFrameBits can_fd_frame_bits(std::size_t data_bytes, bool extended_id, Stuffing stuffing) {
  if (data_bytes > kCanFdMaxDataBytes || !is_valid_can_fd_length(data_bytes)) {
    throw std::invalid_argument("CAN FD frame with " + std::to_string(data_bytes) +
                                " data bytes (valid: 0..8, 12, 16, 20, 24, 32, 48, 64)");
  }
  const std::size_t header = extended_id ? kCanFdHeaderBits29 : kCanFdHeaderBits11;
  const std::size_t arbitration_header =
      extended_id ? kCanFdArbitrationHeaderBits29 : kCanFdArbitrationHeaderBits11;
  const std::size_t crc_field = data_bytes <= 16 ? kCanFdCrc17FieldBits : kCanFdCrc21FieldBits;
  const std::size_t stuffed_all = stuffed_length(header + 8 * data_bytes, stuffing);
  const std::size_t stuffed_arbitration = stuffed_length(arbitration_header, stuffing);
  CanFdFrameBits bits;
  static_assert(kCanFdCrcDelimiterBits + kCanFooterBits + kCanIntermissionBits == kCanFdTailBits);
  bits.arbitration_bits = stuffed_arbitration + kCanFdTailBits;
  bits.data_bits = stuffed_all - stuffed_arbitration + crc_field - kCanFdCrcDelimiterBits;
  return bits;
}

double can_fd_frame_duration_s(const CanFdFrameBits& bits, double arbitration_bps,
                               double data_bps) {
  return static_cast<double>(bits.arbitration_bits) / arbitration_bps +
         static_cast<double>(bits.data_bits) / data_bps;
}

std::size_t IsoTpPlan::data_frames() const { return frames.size() - fc_frames(); }

std::size_t IsoTpPlan::fc_frames() const {
  return static_cast<std::size_t>(std::count_if(
      frames.begin(), frames.end(),
      [](const IsoTpFrame& frame) { return frame.type == IsoTpFrameType::kFlowControl; }));
}

IsoTpPlan plan_isotp(std::size_t message_bytes, std::size_t tx_dl, bool padding,
                     std::uint8_t block_size) {
  if (tx_dl < 8 || tx_dl > kCanFdMaxDataBytes || !is_valid_can_fd_length(tx_dl)) {
    throw std::invalid_argument("ISO-TP tx_dl " + std::to_string(tx_dl) +
                                " (valid: 8, 12, 16, 20, 24, 32, 48, 64)");
  }
  if (message_bytes == 0) throw std::invalid_argument("ISO-TP message of 0 bytes");
  if (message_bytes > 0xFFFFFFFFULL) {
    throw std::invalid_argument("ISO-TP message of " + std::to_string(message_bytes) +
                                " bytes (at most 4294967295)");
  }
  IsoTpPlan plan;
  const auto add = [&](IsoTpFrameType type, std::size_t payload, std::size_t pci) {
    plan.frames.push_back({type, payload, pci, isotp_frame_length(pci + payload, padding)});
  };
  if (message_bytes <= kClassicSfMaxBytes) {
    add(IsoTpFrameType::kSingle, message_bytes, 1);
    return plan;
  }
  if (tx_dl > 8 && message_bytes <= tx_dl - 2) {
    add(IsoTpFrameType::kSingle, message_bytes, 2);  // SF_DL escape: 0x00, length
    return plan;
  }
  const std::size_t ff_pci = message_bytes > kIsoTpMax12BitLength ? 6 : 2;
  const std::size_t cf_capacity = tx_dl - 1;
  add(IsoTpFrameType::kFirst, tx_dl - ff_pci, ff_pci);
  std::size_t remaining = message_bytes - (tx_dl - ff_pci);
  add(IsoTpFrameType::kFlowControl, 0, kIsoTpFcContentBytes);
  plan.frames.reserve(plan.frames.size() + remaining / cf_capacity + 2 +
                      (block_size == 0 ? 0 : remaining / cf_capacity / block_size + 1));
  std::size_t in_block = 0;
  while (remaining > 0) {
    if (block_size != 0 && in_block == block_size) {
      add(IsoTpFrameType::kFlowControl, 0, kIsoTpFcContentBytes);
      in_block = 0;
    }
    const std::size_t payload = std::min(remaining, cf_capacity);
    add(IsoTpFrameType::kConsecutive, payload, 1);
    remaining -= payload;
    ++in_block;
  }
  return plan;
}

std::size_t cobs_overhead_bytes(std::size_t n) {
  return std::max<std::size_t>(1, (n + kCobsBlockBytes - 1) / kCobsBlockBytes);
}

std::size_t uart_frame_bytes(std::size_t message_bytes, const UartConfig& uart) {
  const std::size_t encoded = message_bytes + uart.crc_bytes;
  return encoded + cobs_overhead_bytes(encoded) + uart.delimiter_bytes;
}

std::size_t spi_transfer_count(std::size_t message_bytes, const SpiConfig& spi) {
  if (spi.transfer_bytes <= spi.header_bytes + spi.length_header_bytes) {
    throw std::invalid_argument("SPI transfer of " + std::to_string(spi.transfer_bytes) +
                                " bytes leaves no room after its headers");
  }
  const std::size_t capacity = spi.transfer_bytes - spi.header_bytes;
  const std::size_t payload = message_bytes + spi.length_header_bytes;
  return std::max<std::size_t>(1, (payload + capacity - 1) / capacity);  // an empty message too
}

double spi_transfer_duration_s(const SpiConfig& spi, double sck_hz) {
  return spi.cs_setup_s + 8.0 * static_cast<double>(spi.transfer_bytes) / sck_hz + spi.cs_hold_s;
}

double isotp_gap_s(const LinkConfig& config, IsoTpFrameType previous, IsoTpFrameType next) {
  const bool cf_to_cf =
      previous == IsoTpFrameType::kConsecutive && next == IsoTpFrameType::kConsecutive;
  return cf_to_cf ? std::max(config.frame_gap_s, config.isotp.stmin_s) : config.frame_gap_s;
}

MessageTiming message_timing(const LinkConfig& config, std::size_t message_bytes) {
  validate(config);
  MessageTiming timing;
  switch (config.kind) {
    case LinkKind::kIdeal:
      timing.frames = 1;
      timing.wire_bits = 8 * static_cast<std::uint64_t>(message_bytes);
      timing.data_bytes = message_bytes;
      return timing;
    case LinkKind::kCan:
    case LinkKind::kCanFd: {
      const bool fd = config.kind == LinkKind::kCanFd;
      const IsoTpPlan plan = plan_isotp(message_bytes, effective_tx_dl(config),
                                        config.isotp.padding, config.isotp.block_size);
      const IsoTpFrame* previous = nullptr;
      double t = 0.0;
      for (const IsoTpFrame& frame : plan.frames) {
        const bool fc = frame.type == IsoTpFrameType::kFlowControl;
        if (fc && !config.isotp.fc_on_bus) continue;
        std::size_t bits = 0;
        double duration_s = 0.0;
        if (fd) {
          const CanFdFrameBits fd_bits =
              can_fd_frame_bits(frame.frame_bytes, config.extended_id, config.stuffing);
          bits = fd_bits.total_bits();
          duration_s =
              can_fd_frame_duration_s(fd_bits, config.bitrate_bps, config.data_bitrate_bps);
        } else {
          bits = can_frame_bits(frame.frame_bytes, config.extended_id, config.stuffing);
          duration_s = static_cast<double>(bits) / config.bitrate_bps;
        }
        if (previous != nullptr) t += isotp_gap_s(config, previous->type, frame.type);
        t += duration_s;
        previous = &frame;
        (fc ? timing.fc_frames : timing.frames) += 1;
        timing.wire_bits += bits;
        timing.data_bytes += frame.frame_bytes;
        timing.wire_time_s += duration_s;
      }
      timing.delivery_s = t;
      timing.occupancy_s = t + config.frame_gap_s;
      return timing;
    }
    case LinkKind::kUart: {
      const std::size_t bytes = uart_frame_bytes(message_bytes, config.uart);
      timing.frames = 1;
      timing.data_bytes = bytes;
      timing.wire_bits = static_cast<std::uint64_t>(bytes) * config.uart.bits_per_byte;
      timing.wire_time_s = static_cast<double>(timing.wire_bits) / config.bitrate_bps;
      timing.delivery_s = timing.wire_time_s;
      timing.occupancy_s = timing.delivery_s + config.frame_gap_s;
      return timing;
    }
    case LinkKind::kSpi: {
      const std::size_t transfers = spi_transfer_count(message_bytes, config.spi);
      const double transfer_s = spi_transfer_duration_s(config.spi, config.bitrate_bps);
      const double gap_s = config.spi.gap_s + config.frame_gap_s;
      timing.frames = transfers;
      timing.data_bytes = static_cast<std::uint64_t>(transfers) * config.spi.transfer_bytes;
      timing.wire_bits = 8 * timing.data_bytes;
      timing.wire_time_s = static_cast<double>(transfers) * transfer_s;
      timing.delivery_s = timing.wire_time_s + static_cast<double>(transfers - 1) * gap_s;
      timing.occupancy_s = timing.delivery_s + gap_s;
      return timing;
    }
  }
  throw std::invalid_argument("link config: unknown kind");
}

}  // namespace qlio::sim_link
