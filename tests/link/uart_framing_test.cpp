#include "link/uart_framing.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <cstdint>
#include <random>
#include <vector>

#include "link/errors.hpp"
#include "sim_link/frame_timing.hpp"
#include "tests/link/bytes_test_util.hpp"

namespace qlio::link {
namespace {

using Bytes = std::vector<uint8_t>;
using Payloads = std::vector<Bytes>;

Bytes random_payload(std::mt19937& rng, std::size_t n) {
  Bytes out(n);
  for (auto& byte : out) byte = static_cast<uint8_t>(rng());
  return out;
}

Bytes zero_free_payload(std::size_t n) {
  Bytes out(n);
  for (std::size_t i = 0; i < n; ++i) out[i] = static_cast<uint8_t>(i % 255 + 1);
  return out;
}

using test::concat;

Payloads feed_all(UartDeframer& deframer, const Bytes& stream, std::size_t chunk) {
  Payloads out;
  for (std::size_t pos = 0; pos < stream.size(); pos += chunk) {
    const std::size_t n = std::min(chunk, stream.size() - pos);
    for (Bytes& payload : deframer.feed(std::span(stream).subspan(pos, n))) {
      out.push_back(std::move(payload));
    }
  }
  return out;
}

TEST(UartFraming, FrameOf123456789ByHand) {
  // CRC-32C("123456789") = 0xE3069283, appended little-endian: 83 92 06 E3. No zero in the 13
  // bytes: one COBS block, code 13 + 1 = 0x0E; then the delimiter.
  const Bytes payload = {'1', '2', '3', '4', '5', '6', '7', '8', '9'};
  const Bytes expected = {0x0E, '1', '2',  '3',  '4',  '5',  '6', '7',
                          '8',  '9', 0x83, 0x92, 0x06, 0xE3, 0x00};
  EXPECT_EQ(encode_uart_frame(payload), expected);
}

TEST(UartFraming, EmptyPayloadByHand) {
  // CRC-32C of nothing is 0: the four CRC bytes are zeros -> COBS 01 01 01 01 01, then 00.
  EXPECT_EQ(encode_uart_frame({}), (Bytes{0x01, 0x01, 0x01, 0x01, 0x01, 0x00}));
  UartDeframer deframer;
  const Payloads out = deframer.feed(encode_uart_frame({}));
  ASSERT_EQ(out.size(), 1U);
  EXPECT_TRUE(out[0].empty());
}

TEST(UartFraming, LengthEqualsTheSimLinkModelWhereTheModelIsExact) {
  // sim_link::uart_frame_bytes counts COBS at its worst case, which a frame reaches whenever no
  // zero shortens a 254-byte block split: always up to 250 payload bytes (<= 254 COBS input
  // bytes), and for zero-free payloads unless the CRC's own bytes decide a split (payload mod 254
  // in 251..253).
  for (std::size_t n = 0; n <= 5100; ++n) {
    if (n % 254 >= 251) continue;
    EXPECT_EQ(encode_uart_frame(zero_free_payload(n)).size(), sim_link::uart_frame_bytes(n))
        << "n = " << n;
  }
  std::mt19937 rng(11);
  for (std::size_t n = 0; n <= 250; ++n) {
    EXPECT_EQ(encode_uart_frame(random_payload(rng, n)).size(), sim_link::uart_frame_bytes(n));
  }
}

TEST(UartFraming, LengthNeverExceedsTheSimLinkModel) {
  std::mt19937 rng(12);
  for (int trial = 0; trial < 300; ++trial) {
    const std::size_t n = std::uniform_int_distribution<std::size_t>(0, 6000)(rng);
    const std::size_t framed = encode_uart_frame(random_payload(rng, n)).size();
    EXPECT_LE(framed, sim_link::uart_frame_bytes(n)) << "n = " << n;
    EXPECT_GE(framed, n + kUartCrcBytes + 2) << "n = " << n;  // a code byte and the delimiter
    EXPECT_EQ(uart_max_frame_bytes(n), sim_link::uart_frame_bytes(n));
  }
}

TEST(UartFraming, FramesContainNoZeroButTheDelimiter) {
  std::mt19937 rng(13);
  const Bytes frame = encode_uart_frame(random_payload(rng, 3000));
  EXPECT_EQ(std::count(frame.begin(), frame.end(), uint8_t{0}), 1);
  EXPECT_EQ(frame.back(), 0x00);
}

TEST(UartFraming, DecodeReportsEachError) {
  const Bytes payload = {1, 2, 3};
  Bytes frame = encode_uart_frame(payload);
  frame.pop_back();  // delimiter
  Bytes out;
  EXPECT_FALSE(decode_uart_frame(frame, 3, out));
  EXPECT_EQ(out, payload);
  EXPECT_EQ(decode_uart_frame(frame, 2, out), LinkErrc::kMessageTooLarge);
  Bytes flipped = frame;
  flipped[2] ^= 0x10;
  EXPECT_EQ(decode_uart_frame(flipped, 3, out), LinkErrc::kCrcMismatch);
  EXPECT_EQ(decode_uart_frame(Bytes{0x04, 1, 2, 3}, 3, out), LinkErrc::kMalformedFrame);  // short
  EXPECT_EQ(decode_uart_frame(Bytes{0x09, 1, 2}, 3, out), LinkErrc::kMalformedFrame);     // COBS
}

TEST(UartDeframer, RoundTripsRandomPayloadsInRandomChunks) {
  std::mt19937 rng(21);
  Payloads sent;
  Bytes stream;
  for (int i = 0; i < 60; ++i) {
    sent.push_back(random_payload(rng, std::uniform_int_distribution<std::size_t>(0, 3000)(rng)));
    append_uart_frame(sent.back(), stream);
  }
  UartDeframer deframer;
  Payloads received;
  for (std::size_t pos = 0; pos < stream.size();) {
    const std::size_t n = std::min<std::size_t>(rng() % 700 + 1, stream.size() - pos);
    for (Bytes& p : deframer.feed(std::span(stream).subspan(pos, n))) received.push_back(p);
    pos += n;
  }
  EXPECT_EQ(received, sent);
  EXPECT_EQ(deframer.stats().frames_accepted, sent.size());
  EXPECT_EQ(deframer.stats().dropped(), 0U);
  EXPECT_EQ(deframer.stats().bytes_fed, stream.size());
  EXPECT_EQ(deframer.pending_bytes(), 0U);
}

TEST(UartDeframer, ByteAtATime) {
  const Payloads sent = {{0x00}, {0x11, 0x00, 0x22}, zero_free_payload(600), {}};
  Bytes stream;
  for (const Bytes& p : sent) append_uart_frame(p, stream);
  UartDeframer deframer;
  EXPECT_EQ(feed_all(deframer, stream, 1), sent);
  EXPECT_EQ(deframer.stats().frames_accepted, 4U);
}

TEST(UartDeframer, PartialFrameWaitsForItsDelimiter) {
  const Bytes frame = encode_uart_frame(zero_free_payload(40));
  UartDeframer deframer;
  EXPECT_TRUE(deframer.feed(std::span(frame).first(frame.size() - 1)).empty());
  EXPECT_EQ(deframer.pending_bytes(), frame.size() - 1);
  EXPECT_EQ(deframer.stats().dropped(), 0U);
  const Payloads out = deframer.feed(std::span(frame).last(1));
  ASSERT_EQ(out.size(), 1U);
  EXPECT_EQ(out[0], zero_free_payload(40));
}

TEST(UartDeframer, GarbageEndedByADelimiterIsDroppedBeforeAndBetweenFrames) {
  const Bytes a = {1, 2, 3, 4, 5}, b = {9, 0, 8, 0, 7};
  const Bytes noise = {0x5A, 0xC3, 0x11, 0x00};  // a line glitch that ends in a zero
  const Bytes stream = concat({noise, encode_uart_frame(a), noise, noise, encode_uart_frame(b)});
  UartDeframer deframer;
  EXPECT_EQ(feed_all(deframer, stream, 3), (Payloads{a, b}));
  // 5A C3 11: code 0x5A points past the end -> malformed, three times.
  EXPECT_EQ(deframer.stats().malformed, 3U);
  EXPECT_EQ(deframer.stats().dropped(), 3U);
}

TEST(UartDeframer, GarbageWithoutADelimiterCostsOnlyTheFrameItRunsInto) {
  const Bytes a = {1, 2, 3}, b = {4, 5, 6}, c = {7, 8, 9};
  const Bytes noise = {0x02, 0x77, 0x03};  // no zero: merges with the start of b's frame
  const Bytes stream =
      concat({encode_uart_frame(a), noise, encode_uart_frame(b), encode_uart_frame(c)});
  UartDeframer deframer;
  EXPECT_EQ(feed_all(deframer, stream, stream.size()), (Payloads{a, c}));
  EXPECT_EQ(deframer.stats().dropped(), 1U);
}

TEST(UartDeframer, AcceptedFramesAreHandedUpEvenWhenGarbageFollowsInTheSameChunk) {
  const Bytes a = {1, 2, 3};
  const Bytes stream = concat({encode_uart_frame(a), {0x44, 0x55, 0x66, 0x77}});
  UartDeframer deframer;
  EXPECT_EQ(deframer.feed(stream), (Payloads{a}));
  EXPECT_EQ(deframer.pending_bytes(), 4U);
}

TEST(UartDeframer, EveryFlippedBitIsDroppedAndTheNextFrameArrives) {
  const Bytes corrupted_payload = {0x10, 0x00, 0x20, 0x30, 0x00, 0x40, 0x50, 0x60};
  const Bytes next = {0xAB, 0xCD};
  const Bytes frame = encode_uart_frame(corrupted_payload);
  for (std::size_t byte = 0; byte + 1 < frame.size(); ++byte) {
    for (int bit = 0; bit < 8; ++bit) {
      Bytes bad = frame;
      bad[byte] ^= static_cast<uint8_t>(1U << bit);
      UartDeframer deframer;
      const Payloads out = deframer.feed(concat({bad, encode_uart_frame(next)}));
      EXPECT_EQ(out, (Payloads{next})) << "byte " << byte << " bit " << bit;
      EXPECT_GE(deframer.stats().dropped(), 1U);
      EXPECT_EQ(deframer.stats().frames_accepted, 1U);
    }
  }
}

TEST(UartDeframer, AFlippedDataBitIsACrcMismatch) {
  const Bytes payload = {0x10, 0x20, 0x30, 0x40};
  Bytes frame = encode_uart_frame(payload);
  frame[2] ^= 0x01;  // 0x20 -> 0x21: still a valid COBS data byte
  UartDeframer deframer;
  EXPECT_EQ(deframer.feed(concat({frame, encode_uart_frame(payload)})), (Payloads{payload}));
  EXPECT_EQ(deframer.stats().crc_mismatch, 1U);
  EXPECT_EQ(deframer.stats().dropped(), 1U);
}

TEST(UartDeframer, TruncatedFramesAreDroppedAndTheNextFrameArrives) {
  const Bytes payload = zero_free_payload(300);
  const Bytes frame = encode_uart_frame(payload);
  const Bytes next = {0x42};
  for (std::size_t keep = 0; keep + 1 < frame.size(); ++keep) {
    Bytes truncated(frame.begin(), frame.begin() + static_cast<std::ptrdiff_t>(keep));
    truncated.push_back(kUartDelimiter);  // the tail was lost, the delimiter arrived
    UartDeframer deframer;
    EXPECT_EQ(deframer.feed(concat({truncated, encode_uart_frame(next)})), (Payloads{next}))
        << "kept " << keep;
    EXPECT_EQ(deframer.stats().dropped(), 1U);
    if (keep == 0) {
      EXPECT_EQ(deframer.stats().empty, 1U);
    }
  }
}

TEST(UartDeframer, OversizeFramesAreDroppedWithoutUnboundedBuffering) {
  UartDeframer deframer(UartDeframerConfig{.max_payload_bytes = 100});
  const Bytes fits = zero_free_payload(100), too_big = zero_free_payload(101);
  EXPECT_EQ(deframer.feed(concat({encode_uart_frame(too_big), encode_uart_frame(fits)})),
            (Payloads{fits}));
  EXPECT_EQ(deframer.stats().oversize, 1U);
  // 100 kB without a delimiter: one oversize drop, at most one frame's worth buffered.
  const Bytes flood(100000, 0x33);
  EXPECT_TRUE(feed_all(deframer, flood, 4096).empty());
  EXPECT_EQ(deframer.pending_bytes(), 0U);
  EXPECT_EQ(deframer.stats().oversize, 2U);
  EXPECT_EQ(deframer.feed(concat({{0x00}, encode_uart_frame(fits)})), (Payloads{fits}));
  EXPECT_EQ(deframer.stats().dropped(), 2U);
}

TEST(UartDeframer, OversizePayloadInsideTheEncodedLimitIsDropped) {
  // 1001 zeros encode to 1006 COBS bytes, within the 1008 allowed for 1000-byte payloads, so only
  // the decoded length reveals the oversize.
  UartDeframer deframer(UartDeframerConfig{.max_payload_bytes = 1000});
  const Bytes zeros(1001, 0x00);
  const Bytes frame = encode_uart_frame(zeros);
  ASSERT_LE(frame.size() - 1, uart_max_frame_bytes(1000) - 1);
  EXPECT_TRUE(deframer.feed(frame).empty());
  EXPECT_EQ(deframer.stats().oversize, 1U);
}

TEST(UartDeframer, EmptyFramesAreCounted) {
  const Bytes a = {5};
  UartDeframer deframer;
  EXPECT_EQ(deframer.feed(concat({{0x00}, encode_uart_frame(a), {0x00, 0x00}})), (Payloads{a}));
  EXPECT_EQ(deframer.stats().empty, 3U);
  EXPECT_EQ(deframer.stats().dropped(), 3U);
}

}  // namespace
}  // namespace qlio::link
