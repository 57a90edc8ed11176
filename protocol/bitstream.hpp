#pragma once

#include <cstddef>
#include <cstdint>
#include <optional>
#include <span>
#include <vector>

namespace qlio::protocol {

/// Appends bit fields MSB-first (the first bit written is the most significant bit of byte 0).
/// Multi-byte helpers write big-endian (network order); floats are written as their IEEE-754 bits.
class BitWriter {
 public:
  /// Appends the low `n` bits of `value`, most significant first. Requires 0 <= n <= 64 and
  /// value < 2^n (throws std::invalid_argument otherwise: a field that does not fit is a bug).
  void write_bits(uint64_t value, int n);

  void write_u8(uint8_t v) { write_bits(v, 8); }
  void write_u16(uint16_t v) { write_bits(v, 16); }
  void write_u32(uint32_t v) { write_bits(v, 32); }
  void write_u64(uint64_t v) { write_bits(v, 64); }
  void write_i64(int64_t v);
  void write_f32(float v);
  void write_f64(double v);
  void write_bytes(std::span<const uint8_t> bytes);

  /// Elias-gamma code of `value` >= 1: floor(log2 value) zeros, then value in binary (which
  /// starts with a 1). Throws std::invalid_argument for 0.
  void write_elias_gamma(uint64_t value);

  /// Pads with zero bits up to the next byte boundary (no-op when aligned).
  void align_to_byte();

  std::size_t bit_count() const { return bit_count_; }
  /// The bytes written so far; a partial last byte has its unused low bits zero.
  const std::vector<uint8_t>& bytes() const { return bytes_; }
  std::vector<uint8_t> take_bytes() { return std::move(bytes_); }

 private:
  std::vector<uint8_t> bytes_;
  std::size_t bit_count_ = 0;
};

/// Reads bit fields MSB-first from a byte span. Never reads out of bounds: a read that needs more
/// bits than remain returns false / std::nullopt, consumes nothing, and sets the sticky error
/// flag (ok() == false), after which every read fails.
class BitReader {
 public:
  explicit BitReader(std::span<const uint8_t> bytes) : bytes_(bytes) {}

  /// Reads `n` (0..64) bits into `out`. False (and `out` untouched) when fewer than n remain or
  /// after an earlier failure.
  bool read_bits(int n, uint64_t& out);
  std::optional<uint64_t> read_bits(int n);

  std::optional<uint8_t> read_u8();
  std::optional<uint16_t> read_u16();
  std::optional<uint32_t> read_u32();
  std::optional<uint64_t> read_u64();
  std::optional<int64_t> read_i64();
  std::optional<float> read_f32();
  std::optional<double> read_f64();
  /// Returns a view of the next `n` bytes; requires byte alignment (fails otherwise).
  std::optional<std::span<const uint8_t>> read_bytes(std::size_t n);

  /// Reads the zero bits up to the next byte boundary; false when any of them is 1 (non-canonical
  /// padding). The reader is left aligned either way.
  bool skip_zero_padding();

  bool ok() const { return ok_; }
  bool aligned() const { return bit_pos_ % 8 == 0; }
  std::size_t bit_position() const { return bit_pos_; }
  std::size_t bits_remaining() const { return bytes_.size() * 8 - bit_pos_; }
  std::size_t bytes_remaining() const { return bits_remaining() / 8; }

 private:
  std::span<const uint8_t> bytes_;
  std::size_t bit_pos_ = 0;
  bool ok_ = true;
};

}  // namespace qlio::protocol
