#include "protocol/bitstream.hpp"

#include <gtest/gtest.h>

#include <random>
#include <stdexcept>
#include <vector>

namespace qlio::protocol {
namespace {

using Bytes = std::vector<uint8_t>;

TEST(BitWriter, PacksMsbFirstAcrossBytes) {
  BitWriter w;
  w.write_bits(0b101, 3);
  w.write_bits(0b1, 1);
  w.write_bits(0xABC, 12);  // 101 1 1010 1011 1100 -> 1011 1010 | 1011 1100
  EXPECT_EQ(w.bit_count(), 16u);
  EXPECT_EQ(w.bytes(), (Bytes{0xBA, 0xBC}));
}

TEST(BitWriter, PartialByteHasZeroLowBits) {
  BitWriter w;
  w.write_bits(1, 1);
  EXPECT_EQ(w.bit_count(), 1u);
  EXPECT_EQ(w.bytes(), (Bytes{0x80}));
  w.align_to_byte();
  EXPECT_EQ(w.bit_count(), 8u);
  w.align_to_byte();  // already aligned: no-op
  EXPECT_EQ(w.bit_count(), 8u);
}

TEST(BitWriter, BigEndianIntegersAndIeeeFloats) {
  BitWriter w;
  w.write_u16(0x1234);
  w.write_u32(0xDEADBEEF);
  w.write_i64(-2);
  w.write_f32(1.0f);   // 0x3F800000
  w.write_f64(200.0);  // 0x4069000000000000
  EXPECT_EQ(w.bytes(),
            (Bytes{0x12, 0x34, 0xDE, 0xAD, 0xBE, 0xEF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF,
                   0xFE, 0x3F, 0x80, 0x00, 0x00, 0x40, 0x69, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00}));
  BitReader r(w.bytes());
  EXPECT_EQ(r.read_u16(), 0x1234);
  EXPECT_EQ(r.read_u32(), 0xDEADBEEFu);
  EXPECT_EQ(r.read_i64(), -2);
  EXPECT_EQ(r.read_f32(), 1.0f);
  EXPECT_EQ(r.read_f64(), 200.0);
  EXPECT_EQ(r.bits_remaining(), 0u);
}

TEST(BitWriter, EliasGammaCodes) {
  BitWriter w;
  w.write_elias_gamma(1);  // 1
  w.write_elias_gamma(2);  // 010
  w.write_elias_gamma(5);  // 00101   -> 1010 0010 | 1
  EXPECT_EQ(w.bit_count(), 9u);
  EXPECT_EQ(w.bytes(), (Bytes{0xA2, 0x80}));
  EXPECT_THROW(w.write_elias_gamma(0), std::invalid_argument);
}

TEST(BitWriter, RejectsValuesWiderThanTheField) {
  BitWriter w;
  EXPECT_THROW(w.write_bits(8, 3), std::invalid_argument);
  EXPECT_THROW(w.write_bits(0, 65), std::invalid_argument);
  w.write_bits(~uint64_t{0}, 64);
  EXPECT_EQ(w.bytes(), Bytes(8, 0xFF));
}

TEST(BitReader, FailsWithoutReadingPastTheEndAndStaysFailed) {
  const Bytes bytes{0xBA, 0xBC};
  BitReader r(bytes);
  EXPECT_EQ(r.read_bits(12), 0xBABu);
  EXPECT_EQ(r.bits_remaining(), 4u);
  EXPECT_EQ(r.read_bits(5), std::nullopt);
  EXPECT_FALSE(r.ok());
  EXPECT_EQ(r.read_bits(1), std::nullopt);  // sticky, although 4 bits remain
  EXPECT_EQ(r.bit_position(), 12u);
}

TEST(BitReader, EmptySpanAndZeroWidth) {
  BitReader r(std::span<const uint8_t>{});
  EXPECT_EQ(r.read_bits(0), 0u);
  EXPECT_EQ(r.read_u8(), std::nullopt);
  EXPECT_FALSE(r.ok());
}

TEST(BitReader, ReadBytesNeedsAlignmentAndBounds) {
  const Bytes bytes{1, 2, 3};
  BitReader r(bytes);
  auto two = r.read_bytes(2);
  ASSERT_TRUE(two);
  EXPECT_EQ(Bytes(two->begin(), two->end()), (Bytes{1, 2}));
  EXPECT_EQ(r.read_bytes(2), std::nullopt);
  BitReader unaligned(bytes);
  unaligned.read_bits(1);
  EXPECT_EQ(unaligned.read_bytes(1), std::nullopt);
}

TEST(BitReader, PaddingMustBeZero) {
  const Bytes good{0x80};  // 1 then seven zero bits
  BitReader r(good);
  EXPECT_EQ(r.read_bits(1), 1u);
  EXPECT_TRUE(r.skip_zero_padding());
  EXPECT_EQ(r.bits_remaining(), 0u);
  const Bytes bad{0x81};  // 1 0000001
  BitReader s(bad);
  EXPECT_EQ(s.read_bits(1), 1u);
  EXPECT_FALSE(s.skip_zero_padding());
}

TEST(BitStream, RandomWidthsRoundTrip) {
  std::mt19937_64 rng(12345);
  std::uniform_int_distribution<int> width(0, 64);
  std::vector<std::pair<uint64_t, int>> fields;
  BitWriter w;
  std::size_t total = 0;
  for (int i = 0; i < 20000; ++i) {
    const int n = width(rng);
    const uint64_t v = n == 0 ? 0 : (n == 64 ? rng() : rng() & ((uint64_t{1} << n) - 1));
    fields.emplace_back(v, n);
    w.write_bits(v, n);
    total += static_cast<std::size_t>(n);
  }
  EXPECT_EQ(w.bit_count(), total);
  EXPECT_EQ(w.bytes().size(), (total + 7) / 8);
  BitReader r(w.bytes());
  for (const auto& [v, n] : fields) {
    uint64_t got = ~uint64_t{0};
    ASSERT_TRUE(r.read_bits(n, got));
    ASSERT_EQ(got, v) << "width " << n;
  }
  EXPECT_LT(r.bits_remaining(), 8u);
  EXPECT_TRUE(r.skip_zero_padding());
}

}  // namespace
}  // namespace qlio::protocol
