#include "link/spi_socket_wire.hpp"

#include <fmt/format.h>

namespace qlio::link {
namespace {

/// The body length a socket message of this type has, or nothing for an unknown type.
std::optional<std::size_t> body_length(uint8_t type, std::size_t transfer_bytes) {
  switch (type) {
    case kSpiSocketSelect:
      return 0;
    case kSpiSocketDeselect:
    case kSpiSocketMiso:
      return transfer_bytes;
    case kSpiSocketReady:
      return 1;
    default:
      return std::nullopt;
  }
}

}  // namespace

std::string spi_socket_type_name(uint8_t type) {
  switch (type) {
    case kSpiSocketSelect:
      return "SELECT";
    case kSpiSocketDeselect:
      return "DESELECT";
    case kSpiSocketMiso:
      return "MISO";
    case kSpiSocketReady:
      return "READY";
    default:
      return fmt::format("type 0x{:02X}", type);
  }
}

std::vector<uint8_t> encode_spi_socket_message(uint8_t type, std::span<const uint8_t> body) {
  std::vector<uint8_t> message(kSpiSocketHeaderBytes);
  message[0] = type;
  for (std::size_t i = 0; i < 4; ++i) message[1 + i] = static_cast<uint8_t>(body.size() >> (8 * i));
  message.insert(message.end(), body.begin(), body.end());
  return message;
}

void SpiSocketDecoder::append(std::span<const uint8_t> bytes) {
  if (failed()) return;
  if (pos_ > 0 && pos_ == rx_.size()) {
    rx_.clear();
    pos_ = 0;
  }
  rx_.insert(rx_.end(), bytes.begin(), bytes.end());
}

std::optional<SpiSocketMessage> SpiSocketDecoder::next() {
  if (failed() || rx_.size() - pos_ < kSpiSocketHeaderBytes) return std::nullopt;
  const uint8_t type = rx_[pos_];
  uint32_t length = 0;
  for (std::size_t i = 0; i < 4; ++i) length |= static_cast<uint32_t>(rx_[pos_ + 1 + i]) << (8 * i);
  const std::optional<std::size_t> expected = body_length(type, transfer_bytes_);
  if (!expected) {
    error_ = fmt::format("unknown message type 0x{:02X}", type);
    return std::nullopt;
  }
  if (length != *expected) {
    error_ =
        fmt::format("{} of {} bytes, expected {}{}", spi_socket_type_name(type), length, *expected,
                    *expected == transfer_bytes_ ? " (the ends' transfer_bytes differ?)" : "");
    return std::nullopt;
  }
  if (rx_.size() - pos_ - kSpiSocketHeaderBytes < length) return std::nullopt;
  const auto body = rx_.begin() + static_cast<std::ptrdiff_t>(pos_ + kSpiSocketHeaderBytes);
  SpiSocketMessage message{type, std::vector<uint8_t>(body, body + length)};
  pos_ += kSpiSocketHeaderBytes + length;
  if (pos_ == rx_.size()) {
    rx_.clear();
    pos_ = 0;
  } else if (pos_ > 4096) {
    rx_.erase(rx_.begin(), rx_.begin() + static_cast<std::ptrdiff_t>(pos_));
    pos_ = 0;
  }
  return message;
}

}  // namespace qlio::link
