#pragma once
// Little-endian fields of the links' own framings (the UART frame's CRC, the SPI segment header)
// and of the pcapng captures.
// The callers have checked that the span holds the field.

#include <cstddef>
#include <cstdint>
#include <span>
#include <vector>

namespace qlio::link {

inline uint16_t read_le16(std::span<const uint8_t> bytes) {
  return static_cast<uint16_t>(bytes[0] | (bytes[1] << 8));
}

inline uint32_t read_le32(std::span<const uint8_t> bytes) {
  uint32_t value = 0;
  for (std::size_t i = 0; i < 4; ++i) value |= static_cast<uint32_t>(bytes[i]) << (8 * i);
  return value;
}

inline void write_le32(uint32_t value, std::span<uint8_t> out) {
  for (std::size_t i = 0; i < 4; ++i) out[i] = static_cast<uint8_t>(value >> (8 * i));
}

inline void append_le16(std::vector<uint8_t>& out, uint16_t value) {
  out.push_back(static_cast<uint8_t>(value));
  out.push_back(static_cast<uint8_t>(value >> 8));
}

inline void append_le32(std::vector<uint8_t>& out, uint32_t value) {
  for (std::size_t i = 0; i < 4; ++i) out.push_back(static_cast<uint8_t>(value >> (8 * i)));
}

}  // namespace qlio::link
