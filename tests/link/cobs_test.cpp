#include "link/cobs.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <cstdint>
#include <random>
#include <vector>

#include "sim_link/frame_timing.hpp"
#include "tests/link/bytes_test_util.hpp"

namespace qlio::link {
namespace {

using Bytes = std::vector<uint8_t>;

Bytes range_bytes(int first, int last) {  // first..last inclusive, wrapping mod 256
  Bytes out;
  for (int v = first; v <= last; ++v) out.push_back(static_cast<uint8_t>(v));
  return out;
}

using test::concat;

struct CobsExample {
  Bytes data;
  Bytes encoded;  // without the 0x00 delimiter the tables show at the end
};

// The encoding examples of the COBS article (Wikipedia, "Encoding examples"), each derivable by
// hand from the rule "code = 1 + non-zero bytes up to the next zero (or 0xFF after 254 bytes)".
std::vector<CobsExample> table_examples() {
  return {
      {{0x00}, {0x01, 0x01}},
      {{0x00, 0x00}, {0x01, 0x01, 0x01}},
      {{0x00, 0x11, 0x00}, {0x01, 0x02, 0x11, 0x01}},
      {{0x11, 0x22, 0x00, 0x33}, {0x03, 0x11, 0x22, 0x02, 0x33}},
      {{0x11, 0x22, 0x33, 0x44}, {0x05, 0x11, 0x22, 0x33, 0x44}},
      {{0x11, 0x00, 0x00, 0x00}, {0x02, 0x11, 0x01, 0x01, 0x01}},
      // 254 non-zero bytes 01..FE: one full block, no empty block after it.
      {range_bytes(0x01, 0xFE), concat({{0xFF}, range_bytes(0x01, 0xFE)})},
      // 00 01..FE (255 bytes).
      {range_bytes(0x00, 0xFE), concat({{0x01, 0xFF}, range_bytes(0x01, 0xFE)})},
      // 01..FF (255 bytes): the 255th byte starts a second block.
      {range_bytes(0x01, 0xFF), concat({{0xFF}, range_bytes(0x01, 0xFE), {0x02, 0xFF}})},
      // 02..FF 00 (255 bytes).
      {concat({range_bytes(0x02, 0xFF), {0x00}}),
       concat({{0xFF}, range_bytes(0x02, 0xFF), {0x01, 0x01}})},
      // 03..FF 00 01 (255 bytes).
      {concat({range_bytes(0x03, 0xFF), {0x00, 0x01}}),
       concat({{0xFE}, range_bytes(0x03, 0xFF), {0x02, 0x01}})},
  };
}

TEST(Cobs, EncodesTheTableExamples) {
  for (const CobsExample& example : table_examples()) {
    EXPECT_EQ(cobs_encode(example.data), example.encoded) << "data of " << example.data.size();
  }
}

TEST(Cobs, DecodesTheTableExamples) {
  for (const CobsExample& example : table_examples()) {
    const auto decoded = cobs_decode(example.encoded);
    ASSERT_TRUE(decoded.has_value()) << "data of " << example.data.size();
    EXPECT_EQ(*decoded, example.data);
  }
}

TEST(Cobs, EmptyDataIsOneCodeByte) { EXPECT_EQ(cobs_encode({}), (Bytes{0x01})); }

TEST(Cobs, AcceptsTheEmptyBlockAfterAFullBlockAtTheEnd) {
  // The paper's encoder ends 254 non-zero bytes with an extra (empty) block: same data.
  const Bytes encoded = concat({{0xFF}, range_bytes(0x01, 0xFE), {0x01}});
  const auto decoded = cobs_decode(encoded);
  ASSERT_TRUE(decoded.has_value());
  EXPECT_EQ(*decoded, range_bytes(0x01, 0xFE));
}

TEST(Cobs, RejectsMalformedInput) {
  EXPECT_FALSE(cobs_decode(Bytes{}).has_value());                        // no code byte
  EXPECT_FALSE(cobs_decode(Bytes{0x00}).has_value());                    // a zero code
  EXPECT_FALSE(cobs_decode(Bytes{0x05, 0x11, 0x22}).has_value());        // code past the end
  EXPECT_FALSE(cobs_decode(Bytes{0x03, 0x11, 0x00}).has_value());        // zero in a block
  EXPECT_FALSE(cobs_decode(Bytes{0x02, 0x11, 0x00, 0x01}).has_value());  // zero as a code
  EXPECT_FALSE(cobs_decode(Bytes{0x02, 0x11, 0x03, 0x22}).has_value());  // second block short
  EXPECT_FALSE(cobs_decode(Bytes{0xFF}).has_value());                    // full block missing
}

TEST(Cobs, RoundTripsRandomData) {
  std::mt19937 rng(20240501);
  for (int trial = 0; trial < 400; ++trial) {
    const std::size_t n = std::uniform_int_distribution<std::size_t>(0, 2000)(rng);
    // Vary the zero density: none, sparse, dense.
    const int zero_percent = std::array{0, 1, 30}[trial % 3];
    Bytes data(n);
    for (auto& byte : data) {
      const bool zero = std::uniform_int_distribution<int>(0, 99)(rng) < zero_percent;
      byte = zero ? 0 : static_cast<uint8_t>(std::uniform_int_distribution<int>(1, 255)(rng));
    }
    const Bytes encoded = cobs_encode(data);
    EXPECT_EQ(std::count(encoded.begin(), encoded.end(), uint8_t{0}), 0);
    EXPECT_LE(encoded.size(), n + sim_link::cobs_overhead_bytes(n));
    const auto decoded = cobs_decode(encoded);
    ASSERT_TRUE(decoded.has_value()) << "n = " << n;
    EXPECT_EQ(*decoded, data);
  }
}

TEST(Cobs, ZeroFreeDataReachesTheWorstCaseOfTheSimLinkModel) {
  for (std::size_t n = 0; n <= 1100; ++n) {
    Bytes data(n);
    for (std::size_t i = 0; i < n; ++i) data[i] = static_cast<uint8_t>(i % 255 + 1);
    EXPECT_EQ(cobs_encode(data).size(), n + sim_link::cobs_overhead_bytes(n)) << "n = " << n;
    EXPECT_EQ(cobs_max_encoded_bytes(n), n + sim_link::cobs_overhead_bytes(n));
  }
}

TEST(Cobs, DecodingArbitraryBytesEitherFailsOrRoundTrips) {
  // Random inputs, also truncated valid encodings: the decoder must stay within its input
  // (checked under ASan) and anything it accepts must re-encode to an equivalent encoding.
  std::mt19937 rng(7);
  for (int trial = 0; trial < 2000; ++trial) {
    Bytes input(std::uniform_int_distribution<std::size_t>(0, 600)(rng));
    for (auto& byte : input) byte = static_cast<uint8_t>(rng());
    if (trial % 2 == 1) {  // a valid encoding cut short
      Bytes data(input.size());
      for (auto& byte : data) byte = static_cast<uint8_t>(rng() % 4 == 0 ? 0 : rng() | 1U);
      input = cobs_encode(data);
      input.resize(std::uniform_int_distribution<std::size_t>(0, input.size())(rng));
    }
    const auto decoded = cobs_decode(input);
    if (decoded) {
      EXPECT_EQ(cobs_decode(cobs_encode(*decoded)), decoded);
      EXPECT_EQ(std::count(input.begin(), input.end(), uint8_t{0}), 0);
    }
  }
}

}  // namespace
}  // namespace qlio::link
