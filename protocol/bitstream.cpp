#include "protocol/bitstream.hpp"

#include <bit>
#include <stdexcept>
#include <string>

namespace qlio::protocol {

void BitWriter::write_bits(uint64_t value, int n) {
  if (n < 0 || n > 64) {
    throw std::invalid_argument("BitWriter::write_bits: width " + std::to_string(n) +
                                " outside [0, 64]");
  }
  if (n < 64 && (value >> n) != 0) {
    throw std::invalid_argument("BitWriter::write_bits: value " + std::to_string(value) +
                                " does not fit in " + std::to_string(n) + " bits");
  }
  int left = n;
  while (left > 0) {
    const int used = static_cast<int>(bit_count_ % 8);
    if (used == 0) bytes_.push_back(0);
    const int free_bits = 8 - used;
    const int take = left < free_bits ? left : free_bits;
    // The `take` most significant of the remaining `left` bits.
    const uint64_t chunk = (value >> (left - take)) & ((uint64_t{1} << take) - 1);
    bytes_.back() = static_cast<uint8_t>(bytes_.back() | (chunk << (free_bits - take)));
    left -= take;
    bit_count_ += static_cast<std::size_t>(take);
  }
}

void BitWriter::write_i64(int64_t v) { write_u64(static_cast<uint64_t>(v)); }
void BitWriter::write_f32(float v) { write_u32(std::bit_cast<uint32_t>(v)); }
void BitWriter::write_f64(double v) { write_u64(std::bit_cast<uint64_t>(v)); }

void BitWriter::write_bytes(std::span<const uint8_t> bytes) {
  if (bit_count_ % 8 == 0) {
    bytes_.insert(bytes_.end(), bytes.begin(), bytes.end());
    bit_count_ += 8 * bytes.size();
    return;
  }
  for (uint8_t b : bytes) write_u8(b);
}

void BitWriter::write_elias_gamma(uint64_t value) {
  if (value == 0) throw std::invalid_argument("BitWriter::write_elias_gamma: value must be >= 1");
  const int n = std::bit_width(value) - 1;  // floor(log2 value)
  write_bits(0, n);
  write_bits(value, n + 1);
}

void BitWriter::align_to_byte() {
  const int used = static_cast<int>(bit_count_ % 8);
  if (used != 0) write_bits(0, 8 - used);
}

bool BitReader::read_bits(int n, uint64_t& out) {
  if (!ok_ || n < 0 || n > 64 || static_cast<std::size_t>(n) > bits_remaining()) {
    ok_ = false;
    return false;
  }
  uint64_t v = 0;
  int left = n;
  while (left > 0) {
    const int used = static_cast<int>(bit_pos_ % 8);
    const int avail = 8 - used;
    const int take = left < avail ? left : avail;
    const uint8_t byte = bytes_[bit_pos_ / 8];
    const uint64_t chunk = (static_cast<uint64_t>(byte) >> (avail - take)) & ((1u << take) - 1);
    v = (v << take) | chunk;  // take <= 8
    left -= take;
    bit_pos_ += static_cast<std::size_t>(take);
  }
  out = v;
  return true;
}

std::optional<uint64_t> BitReader::read_bits(int n) {
  uint64_t v = 0;
  if (!read_bits(n, v)) return std::nullopt;
  return v;
}

std::optional<uint8_t> BitReader::read_u8() {
  auto v = read_bits(8);
  if (!v) return std::nullopt;
  return static_cast<uint8_t>(*v);
}

std::optional<uint16_t> BitReader::read_u16() {
  auto v = read_bits(16);
  if (!v) return std::nullopt;
  return static_cast<uint16_t>(*v);
}

std::optional<uint32_t> BitReader::read_u32() {
  auto v = read_bits(32);
  if (!v) return std::nullopt;
  return static_cast<uint32_t>(*v);
}

std::optional<uint64_t> BitReader::read_u64() { return read_bits(64); }

std::optional<int64_t> BitReader::read_i64() {
  auto v = read_bits(64);
  if (!v) return std::nullopt;
  return static_cast<int64_t>(*v);
}

std::optional<float> BitReader::read_f32() {
  auto v = read_u32();
  if (!v) return std::nullopt;
  return std::bit_cast<float>(*v);
}

std::optional<double> BitReader::read_f64() {
  auto v = read_u64();
  if (!v) return std::nullopt;
  return std::bit_cast<double>(*v);
}

std::optional<std::span<const uint8_t>> BitReader::read_bytes(std::size_t n) {
  if (!ok_ || !aligned() || n > bytes_remaining()) {
    ok_ = false;
    return std::nullopt;
  }
  auto view = bytes_.subspan(bit_pos_ / 8, n);
  bit_pos_ += 8 * n;
  return view;
}

bool BitReader::skip_zero_padding() {
  const int used = static_cast<int>(bit_pos_ % 8);
  if (used == 0) return ok_;
  uint64_t pad = 0;
  if (!read_bits(8 - used, pad)) return false;
  return pad == 0;
}

}  // namespace qlio::protocol
