#include "link/uart_framing.hpp"

#include <algorithm>
#include <optional>
#include <utility>

#include "link/cobs.hpp"
#include "link/crc32c.hpp"
#include "link/errors.hpp"
#include "link/little_endian.hpp"

namespace qlio::link {
namespace {}  // namespace

std::size_t uart_max_frame_bytes(std::size_t payload_bytes) {
  return cobs_max_encoded_bytes(payload_bytes + kUartCrcBytes) + 1;
}

void append_uart_frame(std::span<const uint8_t> payload, std::vector<uint8_t>& out) {
  std::vector<uint8_t> plain(payload.begin(), payload.end());
  append_le32(plain, crc32c(payload));
  cobs_encode_append(plain, out);
  out.push_back(kUartDelimiter);
}

std::vector<uint8_t> encode_uart_frame(std::span<const uint8_t> payload) {
  std::vector<uint8_t> out;
  append_uart_frame(payload, out);
  return out;
}

std::error_code decode_uart_frame(std::span<const uint8_t> encoded, std::size_t max_payload_bytes,
                                  std::vector<uint8_t>& payload) {
  std::optional<std::vector<uint8_t>> plain = cobs_decode(encoded);
  if (!plain || plain->size() < kUartCrcBytes) return LinkErrc::kMalformedFrame;
  const std::size_t payload_bytes = plain->size() - kUartCrcBytes;
  if (payload_bytes > max_payload_bytes) return LinkErrc::kMessageTooLarge;
  const std::span<const uint8_t> body(plain->data(), payload_bytes);
  if (crc32c(body) != read_le32(std::span<const uint8_t>(*plain).subspan(payload_bytes))) {
    return LinkErrc::kCrcMismatch;
  }
  plain->resize(payload_bytes);
  payload = std::move(*plain);
  return {};
}

UartDeframer::UartDeframer(UartDeframerConfig config)
    : config_(config), max_encoded_bytes_(uart_max_frame_bytes(config.max_payload_bytes) - 1) {}

std::vector<std::vector<uint8_t>> UartDeframer::feed(std::span<const uint8_t> bytes) {
  std::vector<std::vector<uint8_t>> out;
  stats_.bytes_fed += bytes.size();
  while (!bytes.empty()) {
    const auto delimiter = std::find(bytes.begin(), bytes.end(), kUartDelimiter);
    const auto run = static_cast<std::size_t>(delimiter - bytes.begin());
    append(bytes.first(run));
    if (delimiter == bytes.end()) break;
    end_frame(out);
    bytes = bytes.subspan(run + 1);
  }
  return out;
}

void UartDeframer::append(std::span<const uint8_t> bytes) {
  if (discarding_ || bytes.empty()) return;
  if (bytes.size() > max_encoded_bytes_ - frame_.size()) {
    ++stats_.oversize;
    discarding_ = true;
    frame_.clear();
    return;
  }
  frame_.insert(frame_.end(), bytes.begin(), bytes.end());
}

void UartDeframer::end_frame(std::vector<std::vector<uint8_t>>& out) {
  if (discarding_) {
    discarding_ = false;  // counted when it overflowed
    return;
  }
  if (frame_.empty()) {
    ++stats_.empty;
    return;
  }
  std::vector<uint8_t> payload;
  const std::error_code error = decode_uart_frame(frame_, config_.max_payload_bytes, payload);
  frame_.clear();
  if (error == LinkErrc::kMalformedFrame) {
    ++stats_.malformed;
  } else if (error == LinkErrc::kMessageTooLarge) {
    ++stats_.oversize;
  } else if (error == LinkErrc::kCrcMismatch) {
    ++stats_.crc_mismatch;
  } else {
    ++stats_.frames_accepted;
    out.push_back(std::move(payload));
  }
}

}  // namespace qlio::link
