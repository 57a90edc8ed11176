#include "link/spi_framing.hpp"

#include <algorithm>
#include <stdexcept>
#include <string>
#include <utility>

#include "link/crc32c.hpp"
#include "link/errors.hpp"
#include "link/little_endian.hpp"

namespace qlio::link {
namespace {

constexpr std::size_t kStatusOffset = 0;
constexpr std::size_t kSeqOffset = 1;
constexpr std::size_t kLengthOffset = 2;
constexpr std::size_t kCrcOffset = 4;
constexpr std::size_t kCrcCoveredHeaderBytes = kCrcOffset;  ///< status, seq, length

/// CRC-32C over the header's first four bytes and the payload.
uint32_t segment_crc(std::span<const uint8_t> header, std::span<const uint8_t> payload) {
  return crc32c_extend(crc32c(header.first(kCrcCoveredHeaderBytes)), payload);
}

std::size_t checked_capacity(const SpiFramingConfig& config) {
  validate(config);
  return spi_payload_capacity(config.transfer_bytes);
}

}  // namespace

void validate(const SpiFramingConfig& config) {
  if (config.transfer_bytes <= kSpiHeaderBytes || config.transfer_bytes > kSpiMaxTransferBytes) {
    throw std::invalid_argument(
        "spi framing: transfer_bytes " + std::to_string(config.transfer_bytes) + " outside [" +
        std::to_string(kSpiHeaderBytes + 1) + ", " + std::to_string(kSpiMaxTransferBytes) + "]");
  }
}

std::size_t spi_payload_capacity(std::size_t transfer_bytes) {
  return transfer_bytes - kSpiHeaderBytes;
}

std::size_t spi_segment_count(std::size_t message_bytes, std::size_t transfer_bytes) {
  const std::size_t capacity = spi_payload_capacity(transfer_bytes);
  return std::max<std::size_t>(1, (message_bytes + capacity - 1) / capacity);
}

std::vector<uint8_t> encode_spi_segment(uint8_t flags, uint8_t seq,
                                        std::span<const uint8_t> payload,
                                        std::size_t transfer_bytes) {
  if (transfer_bytes <= kSpiHeaderBytes || payload.size() > spi_payload_capacity(transfer_bytes)) {
    throw std::invalid_argument("spi segment: " + std::to_string(payload.size()) +
                                " payload bytes do not fit a " + std::to_string(transfer_bytes) +
                                "-byte transfer");
  }
  std::vector<uint8_t> out(transfer_bytes, 0);
  out[kStatusOffset] = static_cast<uint8_t>(kSpiStatusValid | (flags & ~kSpiStatusReserved));
  out[kSeqOffset] = seq;
  out[kLengthOffset] = static_cast<uint8_t>(payload.size());
  out[kLengthOffset + 1] = static_cast<uint8_t>(payload.size() >> 8);
  std::copy(payload.begin(), payload.end(), out.begin() + kSpiHeaderBytes);
  write_le32(segment_crc(out, payload), std::span(out).subspan(kCrcOffset, 4));
  return out;
}

std::vector<uint8_t> spi_idle_transfer(std::size_t transfer_bytes, bool pending) {
  std::vector<uint8_t> out(transfer_bytes, 0);
  if (pending && !out.empty()) out[kStatusOffset] = kSpiStatusPending;
  return out;
}

bool spi_data_ready(std::span<const uint8_t> transfer) {
  return !transfer.empty() && (transfer[kStatusOffset] & kSpiStatusPending) != 0;
}

// ---- SpiSegmenter -------------------------------------------------------------------------------

SpiSegmenter::SpiSegmenter(SpiFramingConfig config)
    : config_(config), capacity_(checked_capacity(config)) {}

std::error_code SpiSegmenter::push(std::vector<uint8_t> message) {
  if (message.size() > config_.max_message_bytes) return LinkErrc::kMessageTooLarge;
  queue_.push_back(std::move(message));
  return {};
}

SpiOutgoingTransfer SpiSegmenter::next_transfer() {
  SpiOutgoingTransfer out;
  if (queue_.empty()) {
    out.bytes = spi_idle_transfer(config_.transfer_bytes);
    return out;
  }
  const std::vector<uint8_t>& message = queue_.front();
  const std::size_t n = std::min(capacity_, message.size() - offset_);
  out.carries_segment = true;
  out.ends_message = offset_ + n == message.size();
  out.pending = !out.ends_message || queue_.size() > 1;
  uint8_t flags = 0;
  if (offset_ == 0) flags |= kSpiStatusStart;
  if (out.ends_message) flags |= kSpiStatusEnd;
  if (out.pending) flags |= kSpiStatusPending;
  out.bytes = encode_spi_segment(flags, seq_++, std::span(message).subspan(offset_, n),
                                 config_.transfer_bytes);
  offset_ += n;
  if (out.ends_message) {
    queue_.pop_front();
    offset_ = 0;
  }
  return out;
}

void SpiSegmenter::clear() {
  queue_.clear();
  offset_ = 0;
}

// ---- SpiReassembler -----------------------------------------------------------------------------

SpiReassembler::SpiReassembler(SpiFramingConfig config)
    : config_(config), capacity_(checked_capacity(config)) {}

std::optional<std::vector<uint8_t>> SpiReassembler::feed(std::span<const uint8_t> transfer) {
  ++stats_.transfers;
  if (transfer.size() == config_.transfer_bytes && !(transfer[kStatusOffset] & kSpiStatusValid)) {
    ++stats_.idle;
    return std::nullopt;
  }
  if (!verify(transfer)) {
    abandon();
    return std::nullopt;
  }
  const uint8_t status = transfer[kStatusOffset];
  const std::size_t length = read_le16(transfer.subspan(kLengthOffset));
  check_sequence(transfer[kSeqOffset]);
  const bool end = (status & kSpiStatusEnd) != 0;
  const bool empty_message = (status & kSpiStatusStart) != 0 && end;
  if ((!end && length != capacity_) || (length == 0 && !empty_message)) {
    ++stats_.malformed;  // CRC-valid but not how a sender segments: trust none of it
    abandon();
    return std::nullopt;
  }
  return take(status, transfer.subspan(kSpiHeaderBytes, length));
}

bool SpiReassembler::verify(std::span<const uint8_t> transfer) {
  if (transfer.size() != config_.transfer_bytes ||
      (transfer[kStatusOffset] & kSpiStatusReserved) != 0) {
    ++stats_.malformed;
    return false;
  }
  const std::size_t length = read_le16(transfer.subspan(kLengthOffset));
  if (length > capacity_) {
    ++stats_.malformed;  // checked before any payload byte is read
    return false;
  }
  const std::span<const uint8_t> payload = transfer.subspan(kSpiHeaderBytes, length);
  if (segment_crc(transfer, payload) != read_le32(transfer.subspan(kCrcOffset))) {
    ++stats_.crc_mismatch;
    return false;
  }
  return true;
}

void SpiReassembler::check_sequence(uint8_t seq) {
  if (expected_seq_ && seq != *expected_seq_) {
    ++stats_.sequence_gaps;  // segments were lost (e.g. a VALID bit cleared in transit)
    abandon();
  }
  expected_seq_ = static_cast<uint8_t>(seq + 1);
}

std::optional<std::vector<uint8_t>> SpiReassembler::take(uint8_t status,
                                                         std::span<const uint8_t> payload) {
  if (status & kSpiStatusStart) {
    if (state_ == State::kInMessage) ++stats_.messages_discarded;  // its END never came
    message_.clear();
    state_ = State::kInMessage;
  } else if (state_ == State::kSkipping) {
    ++stats_.skipped;
    return std::nullopt;
  } else if (state_ == State::kBetween) {
    ++stats_.unexpected;
    abandon();
    return std::nullopt;
  }
  if (message_.size() + payload.size() > config_.max_message_bytes) {
    ++stats_.oversize;
    abandon();
    return std::nullopt;
  }
  ++stats_.segments_accepted;
  message_.insert(message_.end(), payload.begin(), payload.end());
  if (!(status & kSpiStatusEnd)) return std::nullopt;
  ++stats_.messages_accepted;
  state_ = State::kBetween;
  return std::exchange(message_, {});
}

void SpiReassembler::abandon() {
  if (state_ != State::kSkipping) ++stats_.messages_discarded;
  state_ = State::kSkipping;
  message_.clear();
}

}  // namespace qlio::link
