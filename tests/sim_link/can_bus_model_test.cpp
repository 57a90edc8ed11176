#include "sim_link/can_bus_model.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <cstdint>
#include <limits>
#include <stdexcept>
#include <vector>

#include "sim_link/frame_timing.hpp"
#include "sim_link/impairments.hpp"
#include "sim_link/link_config.hpp"

namespace qlio::sim_link {
namespace {

constexpr double kUs = 1e-6;
// Durations are sums of a few doubles: 1 ps is far below any difference a bug would make.
constexpr double kTimeTol = 1e-12;

CanBusFrame frame(std::uint32_t id, std::uint8_t len = 8, bool extended = false) {
  CanBusFrame f;
  f.id = id;
  f.extended = extended;
  f.len = len;
  for (std::uint8_t i = 0; i < len; ++i) f.data[i] = static_cast<std::uint8_t>(0xA5 ^ (i * 17));
  return f;
}

CanBusFrame fd_frame(std::uint32_t id, std::uint8_t len, bool brs) {
  CanBusFrame f = frame(id, 0);
  f.fd = true;
  f.brs = brs;
  f.len = len;
  return f;
}

CanBusConfig classic(double bitrate_bps, CanBusStuffing stuffing = CanBusStuffing::kWorstCase) {
  CanBusConfig config;
  config.bitrate_bps = bitrate_bps;
  config.stuffing = stuffing;
  return config;
}

CanBusConfig fd_bus(double arbitration_bps, double data_bps) {
  CanBusConfig config;
  config.bitrate_bps = arbitration_bps;
  config.data_bitrate_bps = data_bps;
  config.fd = true;
  return config;
}

std::vector<std::uint32_t> ids(const std::vector<CanTransmission>& txs) {
  std::vector<std::uint32_t> out;
  for (const CanTransmission& tx : txs) out.push_back(tx.frame.id);
  return out;
}

// ---- frame durations ------------------------------------------------------------------------

TEST(CanBusFrameDuration, ClassicWorstCaseMatchesDavis) {
  // 8 bytes, 11-bit id: 135 bits (55 + 10n) -> 135 us at 1 Mbit/s, 270 us at 500 kbit/s.
  EXPECT_EQ(can_bus_frame_bits(classic(1e6), frame(0x123)), 135u);
  EXPECT_NEAR(can_bus_frame_duration_s(classic(1e6), frame(0x123)), 135 * kUs, kTimeTol);
  EXPECT_NEAR(can_bus_frame_duration_s(classic(500e3), frame(0x123)), 270 * kUs, kTimeTol);
  // 29-bit id: 80 + 10n = 160 bits; 3 bytes 11-bit: 85 bits.
  EXPECT_EQ(can_bus_frame_bits(classic(1e6), frame(0x123, 8, true)), 160u);
  EXPECT_EQ(can_bus_frame_bits(classic(1e6), frame(0x123, 3)), 85u);
}

TEST(CanBusFrameDuration, ClassicWithoutStuffingAndExact) {
  EXPECT_EQ(can_bus_frame_bits(classic(1e6, CanBusStuffing::kNone), frame(0x123)), 111u);
  // Id 0, no data: SOF..CRC are 34 dominant bits (the CRC of zeros is 0), a stuff bit after every
  // 5 of them: 6 stuff bits, + 13 = 53 bits (the worst case says 55).
  const CanBusConfig exact = classic(1e6, CanBusStuffing::kExact);
  EXPECT_EQ(can_bus_frame_bits(exact, frame(0, 0)), 53u);
  EXPECT_NEAR(can_bus_frame_duration_s(exact, frame(0, 0)), 53 * kUs, kTimeTol);
  const CanBusFrame f = frame(0x5A1, 8);
  EXPECT_EQ(can_bus_frame_bits(exact, f), can_frame_bits_exact(0x5A1, false, f.payload()));
}

TEST(CanBusFrameDuration, FdWithAndWithoutBitRateSwitch) {
  // links.md: 64 bytes, 11-bit id: 34 arbitration bits + 678 data bits; at 500k/2M 68 + 339 us.
  const CanBusConfig bus = fd_bus(500e3, 2e6);
  EXPECT_NEAR(can_bus_frame_duration_s(bus, fd_frame(0x10, 64, true)), 407 * kUs, kTimeTol);
  EXPECT_NEAR(
      can_bus_frame_duration_s(bus, fd_frame(0x10, 12, true)),
      can_fd_frame_duration_s(can_fd_frame_bits(12, false, Stuffing::kWorstCase), 500e3, 2e6),
      kTimeTol);
  // Without BRS every one of the 712 bits is at the arbitration rate.
  EXPECT_EQ(can_bus_frame_bits(bus, fd_frame(0x10, 64, false)), 712u);
  EXPECT_NEAR(can_bus_frame_duration_s(bus, fd_frame(0x10, 64, false)), 1424 * kUs, kTimeTol);
  // Classic frames on an FD bus keep the classic length.
  EXPECT_NEAR(can_bus_frame_duration_s(bus, frame(0x10)), 270 * kUs, kTimeTol);
}

TEST(CanBusFrameDuration, RefusesFramesTheBusCannotCarry) {
  EXPECT_THROW(can_bus_frame_bits(classic(1e6), frame(0x800)), std::invalid_argument);
  EXPECT_THROW(can_bus_frame_bits(classic(1e6), frame(1U << 29, 8, true)), std::invalid_argument);
  EXPECT_THROW(can_bus_frame_bits(classic(1e6), frame(1, 9)), std::invalid_argument);
  EXPECT_THROW(can_bus_frame_bits(classic(1e6), fd_frame(1, 8, false)), std::invalid_argument);
  CanBusFrame brs = frame(1);
  brs.brs = true;
  EXPECT_THROW(can_bus_frame_bits(classic(1e6), brs), std::invalid_argument);
  EXPECT_THROW(can_bus_frame_bits(fd_bus(1e6, 2e6), fd_frame(1, 13, true)), std::invalid_argument);
  EXPECT_NO_THROW(can_bus_frame_bits(classic(1e6), frame(0x7FF)));
  EXPECT_NO_THROW(can_bus_frame_bits(classic(1e6), frame(0x1FFFFFFF, 8, true)));
}

TEST(CanBusConfigTest, FromLinkSpecs) {
  const CanBusConfig can = can_bus_config(parse_link_spec("can:250k"));
  EXPECT_DOUBLE_EQ(can.bitrate_bps, 250e3);
  EXPECT_FALSE(can.fd);
  EXPECT_EQ(can.stuffing, CanBusStuffing::kWorstCase);
  const CanBusConfig fd = can_bus_config(parse_link_spec("canfd:1M/5M"));
  EXPECT_DOUBLE_EQ(fd.bitrate_bps, 1e6);
  EXPECT_DOUBLE_EQ(fd.data_bitrate_bps, 5e6);
  EXPECT_TRUE(fd.fd);
  EXPECT_THROW(can_bus_config(parse_link_spec("uart:921600")), std::invalid_argument);
  CanBusConfig bad;
  bad.bitrate_bps = 0.0;
  EXPECT_THROW(CanBusModel{bad}, std::invalid_argument);
  bad = CanBusConfig{};
  bad.data_bitrate_bps = std::numeric_limits<double>::infinity();
  EXPECT_THROW(CanBusModel{bad}, std::invalid_argument);
}

// ---- arbitration ----------------------------------------------------------------------------

TEST(CanBusModelTest, SimultaneousSubmissionsGoOutByPriority) {
  CanBusModel bus(classic(500e3));
  bus.submit(0, frame(0x300), 0.0);
  bus.submit(1, frame(0x100), 0.0);
  bus.submit(2, frame(0x200), 0.0);
  const std::vector<CanTransmission> txs = bus.advance_to(1.0);
  ASSERT_EQ(txs.size(), 3u);
  EXPECT_EQ(ids(txs), (std::vector<std::uint32_t>{0x100, 0x200, 0x300}));
  EXPECT_EQ(txs[0].node, 1u);
  EXPECT_EQ(txs[1].node, 2u);
  EXPECT_EQ(txs[2].node, 0u);
  // Back to back, 270 us each at 500 kbit/s; every frame was ready at 0.
  for (std::size_t i = 0; i < 3; ++i) {
    EXPECT_NEAR(txs[i].t_start_s, 270 * kUs * static_cast<double>(i), kTimeTol);
    EXPECT_NEAR(txs[i].t_end_s, 270 * kUs * static_cast<double>(i + 1), kTimeTol);
    EXPECT_EQ(txs[i].t_ready_s, 0.0);
    EXPECT_EQ(txs[i].bits, 135u);
  }
}

TEST(CanBusModelTest, StandardBeforeExtendedWithTheSameBaseId) {
  CanBusModel bus(classic(1e6));
  bus.submit(0, frame(0x123u << 18, 8, true), 0.0);              // base 0x123, extension 0
  bus.submit(1, frame(0x123), 0.0);                              // standard 0x123: wins
  bus.submit(2, frame((0x122u << 18) | 0x3FFFF, 8, true), 0.0);  // lower base: first
  bus.submit(3, frame((0x123u << 18) | 1, 8, true), 0.0);        // higher extension than node 0
  bus.submit(4, frame(0x124), 0.0);                              // higher base than all
  const std::vector<CanTransmission> txs = bus.advance_to(1.0);
  ASSERT_EQ(txs.size(), 5u);
  std::vector<std::size_t> nodes;
  for (const CanTransmission& tx : txs) nodes.push_back(tx.node);
  EXPECT_EQ(nodes, (std::vector<std::size_t>{2, 1, 0, 3, 4}));
}

TEST(CanBusModelTest, ClassicBeforeFdThenSubmissionOrderForEqualIds) {
  CanBusModel bus(fd_bus(500e3, 2e6));
  bus.submit(0, fd_frame(0x50, 8, true), 0.0);
  bus.submit(1, frame(0x50), 0.0);
  bus.submit(2, frame(0x60, 1), 0.0);
  bus.submit(3, frame(0x60, 2), 0.0);
  const std::vector<CanTransmission> txs = bus.advance_to(1.0);
  ASSERT_EQ(txs.size(), 4u);
  std::vector<std::size_t> nodes;
  for (const CanTransmission& tx : txs) nodes.push_back(tx.node);
  EXPECT_EQ(nodes, (std::vector<std::size_t>{1, 0, 2, 3}));
}

TEST(CanBusModelTest, EachNodeSendsInSubmissionOrder) {
  // Only a queue's head competes: node 0's 0x100 waits behind its own 0x300.
  CanBusModel bus(classic(1e6));
  bus.submit(0, frame(0x300), 0.0);
  bus.submit(0, frame(0x100), 0.0);
  bus.submit(1, frame(0x200), 0.0);
  EXPECT_EQ(ids(bus.advance_to(1.0)), (std::vector<std::uint32_t>{0x200, 0x300, 0x100}));
}

// ---- timing ---------------------------------------------------------------------------------

TEST(CanBusModelTest, BackToBackFramesTakeTheSumOfTheirDurations) {
  CanBusModel bus(classic(1e6));
  const std::vector<std::uint8_t> lengths = {8, 0, 3, 8, 5, 1, 8, 7};
  double expected_end_s = 0.0;
  std::vector<double> expected_ends;
  for (const std::uint8_t len : lengths) {
    bus.submit(0, frame(0x10, len), 0.0);
    expected_end_s += static_cast<double>(can_frame_bits(len, false, Stuffing::kWorstCase)) / 1e6;
    expected_ends.push_back(expected_end_s);
  }
  const std::vector<CanTransmission> txs = bus.advance_to(1.0);
  ASSERT_EQ(txs.size(), lengths.size());
  for (std::size_t i = 0; i < txs.size(); ++i) {
    SCOPED_TRACE(i);
    EXPECT_NEAR(txs[i].t_end_s, expected_ends[i], kTimeTol);
    if (i > 0) {
      EXPECT_EQ(txs[i].t_start_s, txs[i - 1].t_end_s);
    }
  }
  // 55 + 10n per frame: 8 frames, 40 bytes -> 440 + 400 = 840 bits = 840 us.
  EXPECT_NEAR(expected_end_s, 840 * kUs, kTimeTol);
  EXPECT_EQ(bus.stats().frames, 8u);
  EXPECT_EQ(bus.stats().bits, 840u);
  EXPECT_NEAR(bus.stats().busy_s, 840 * kUs, kTimeTol);
  EXPECT_NEAR(bus.stats().utilization(1.68e-3), 0.5, 1e-9);
  EXPECT_THROW(bus.stats().utilization(0.0), std::invalid_argument);
}

TEST(CanBusModelTest, AFrameOnTheWireIsNeverPreempted) {
  CanBusModel bus(classic(1e6));
  bus.submit(0, frame(0x200), 0.0);
  EXPECT_TRUE(bus.advance_to(50 * kUs).empty());
  ASSERT_TRUE(bus.on_wire().has_value());
  EXPECT_EQ(bus.on_wire()->frame.id, 0x200u);
  // A higher-priority frame arrives mid-frame: it waits for the end (135 us).
  bus.submit(1, frame(0x001), 50 * kUs);
  EXPECT_NEAR(*bus.next_event_s(), 135 * kUs, kTimeTol);
  std::vector<CanTransmission> txs = bus.advance_to(135 * kUs);
  ASSERT_EQ(txs.size(), 1u);
  EXPECT_EQ(txs[0].frame.id, 0x200u);
  ASSERT_TRUE(bus.on_wire().has_value());  // started right at the end of the first
  EXPECT_NEAR(bus.on_wire()->t_start_s, 135 * kUs, kTimeTol);
  EXPECT_NEAR(bus.on_wire()->t_ready_s, 50 * kUs, kTimeTol);
  txs = bus.advance_to(1e-3);
  ASSERT_EQ(txs.size(), 1u);
  EXPECT_EQ(txs[0].node, 1u);
  EXPECT_NEAR(txs[0].t_end_s, 270 * kUs, kTimeTol);
  EXPECT_FALSE(bus.next_event_s().has_value());
}

TEST(CanBusModelTest, AnIdleBusStartsAFrameWhenItIsReady) {
  CanBusModel bus(classic(500e3));
  EXPECT_FALSE(bus.next_event_s().has_value());
  bus.submit(0, frame(0x7FF), 2e-3);
  EXPECT_DOUBLE_EQ(*bus.next_event_s(), 2e-3);
  EXPECT_TRUE(bus.advance_to(1.9e-3).empty());
  EXPECT_FALSE(bus.on_wire().has_value());
  EXPECT_EQ(bus.pending(), 1u);
  const std::vector<CanTransmission> txs = bus.advance_to(10e-3);
  ASSERT_EQ(txs.size(), 1u);
  EXPECT_DOUBLE_EQ(txs[0].t_start_s, 2e-3);
  EXPECT_NEAR(txs[0].t_end_s, 2e-3 + 270 * kUs, kTimeTol);
  EXPECT_EQ(bus.pending(), 0u);
}

TEST(CanBusModelTest, ALaterReadyFrameDoesNotCompeteEarly) {
  // Node 1's 0x001 is ready only at 100 us: node 0's 0x400, ready at 0, takes the idle bus.
  CanBusModel bus(classic(1e6));
  bus.submit(1, frame(0x001), 100 * kUs);
  bus.submit(0, frame(0x400), 0.0);
  const std::vector<CanTransmission> txs = bus.advance_to(1.0);
  EXPECT_EQ(ids(txs), (std::vector<std::uint32_t>{0x400, 0x001}));
  ASSERT_EQ(txs.size(), 2u);
  EXPECT_NEAR(txs[1].t_start_s, 135 * kUs, kTimeTol);
}

TEST(CanBusModelTest, FdFramesUseTheFdDurations) {
  const CanBusConfig config = fd_bus(500e3, 2e6);
  CanBusModel bus(config);
  for (int i = 0; i < 4; ++i) bus.submit(0, fd_frame(0x10, 64, true), 0.0);
  bus.submit(1, frame(0x20), 0.0);  // classic, lower priority: last
  const std::vector<CanTransmission> txs = bus.advance_to(1.0);
  ASSERT_EQ(txs.size(), 5u);
  const double fd_s =
      can_fd_frame_duration_s(can_fd_frame_bits(64, false, Stuffing::kWorstCase), 500e3, 2e6);
  EXPECT_NEAR(txs[3].t_end_s, 4 * fd_s, kTimeTol);
  EXPECT_NEAR(txs[3].t_end_s, 4 * 407 * kUs, kTimeTol);
  EXPECT_NEAR(txs[4].t_end_s, 4 * 407 * kUs + 270 * kUs, kTimeTol);
  EXPECT_EQ(bus.stats().bits, 4 * 712u + 135u);
}

// ---- nodes, errors ----------------------------------------------------------------------------

TEST(CanBusModelTest, RemovingANodeDropsItsQueueButNotTheFrameOnTheWire) {
  CanBusModel bus(classic(1e6));
  bus.submit(0, frame(0x100), 0.0);
  bus.submit(0, frame(0x100), 0.0);
  bus.submit(0, frame(0x100), 0.0);
  bus.submit(1, frame(0x200), 0.0);
  EXPECT_TRUE(bus.advance_to(10 * kUs).empty());
  EXPECT_EQ(bus.remove_node(0), 2u);
  EXPECT_EQ(bus.remove_node(7), 0u);
  const std::vector<CanTransmission> txs = bus.advance_to(1.0);
  ASSERT_EQ(txs.size(), 2u);
  EXPECT_EQ(txs[0].node, 0u);  // was on the wire
  EXPECT_EQ(txs[1].node, 1u);
  EXPECT_NEAR(txs[1].t_end_s, 270 * kUs, kTimeTol);
  EXPECT_EQ(bus.stats().frames_dropped, 2u);
  EXPECT_EQ(bus.stats().frames, 2u);
}

TEST(CanBusModelTest, RefusesThePastAndInvalidFrames) {
  CanBusModel bus(classic(1e6));
  bus.advance_to(1.0);
  EXPECT_THROW(bus.submit(0, frame(0x1), 0.5), std::invalid_argument);
  EXPECT_THROW(bus.advance_to(0.5), std::invalid_argument);
  EXPECT_THROW(bus.advance_to(std::numeric_limits<double>::quiet_NaN()), std::invalid_argument);
  EXPECT_THROW(bus.submit(0, fd_frame(0x1, 8, false), 1.0), std::invalid_argument);
  EXPECT_THROW(bus.submit(0, frame(0x1, 9), 1.0), std::invalid_argument);
  EXPECT_EQ(bus.pending(), 0u);
  EXPECT_NO_THROW(bus.submit(0, frame(0x1), 1.0));
  EXPECT_EQ(bus.pending(), 1u);
}

// ---- impairments ------------------------------------------------------------------------------

CanBusConfig impaired(double bitrate_bps, const char* spec,
                      CanErrorPosition position = CanErrorPosition::kFirstErrorBit) {
  CanBusConfig config = classic(bitrate_bps);
  config.impairments = parse_impairment_spec(spec);
  config.error_position = position;
  return config;
}

TEST(CanBusModelImpairments, ErrorFrameAndRetransmissionTakeTheirBits) {
  // An 8-byte frame, 11-bit id, worst-case stuffing: 135 bits at 500 kbit/s (270 us). A CRC
  // error is signalled after the ACK delimiter: the frame but EOF (7) and intermission (3) was
  // sent, 125 bits, then 6 flag + 6 echo + 8 delimiter + 3 intermission = 23 bits: 148 bits,
  // 296 us per failed attempt, and the frame re-arbitrates.
  CanBusModel bus(impaired(500e3, "ber=2e-3,seed=3", CanErrorPosition::kEndOfFrame));
  EXPECT_EQ(can_error_frame_bits(bus.config()), 23u);
  constexpr int kFrames = 300;
  for (int i = 0; i < kFrames; ++i) bus.submit(0, frame(0x123), 0.0);
  const std::vector<CanTransmission> txs = bus.advance_to(10.0);
  ASSERT_EQ(txs.size(), static_cast<std::size_t>(kFrames));  // every frame got through
  std::uint64_t failed = 0;
  double t_s = 0.0;
  for (const CanTransmission& tx : txs) {
    const std::uint32_t retries = tx.attempts - 1;
    failed += retries;
    EXPECT_NEAR(tx.t_first_start_s, t_s, kTimeTol);
    EXPECT_NEAR(tx.t_start_s - tx.t_first_start_s, retries * 296 * kUs, kTimeTol);
    EXPECT_NEAR(tx.t_end_s - tx.t_start_s, 270 * kUs, kTimeTol);
    EXPECT_NEAR(tx.error_s, retries * 296 * kUs, kTimeTol);
    EXPECT_EQ(tx.error_bits, retries * 148u);
    EXPECT_FALSE(tx.lost);
    t_s = tx.t_end_s;
  }
  // P(hit) = 1 - (1 - 2e-3)^132 = 0.23: about 90 of the 300 frames fail at least once.
  EXPECT_GT(failed, 40u);
  EXPECT_LT(failed, 160u);
  const CanBusStats& stats = bus.stats();
  EXPECT_EQ(stats.error_frames, failed);
  EXPECT_EQ(stats.retransmissions, failed);
  EXPECT_EQ(stats.frames, static_cast<std::uint64_t>(kFrames));
  EXPECT_EQ(stats.bits, kFrames * 135u);
  EXPECT_EQ(stats.error_bits, failed * 148u);
  EXPECT_NEAR(stats.error_s, failed * 296 * kUs, 1e-9);
  EXPECT_NEAR(stats.busy_s, kFrames * 270 * kUs + failed * 296 * kUs, 1e-9);
  EXPECT_NEAR(t_s, stats.busy_s, 1e-9);  // back to back: no idle time
}

TEST(CanBusModelImpairments, AnErrorAtTheFirstFlippedBitCostsThatPrefix) {
  // At BER 1e-4 a 135-bit frame fails with 1 - (1 - 1e-4)^132 = 1.3 %; each failed attempt lasts
  // (k + 1) bits up to the flipped bit k (0 <= k < 132) plus the 23-bit error frame.
  CanBusModel bus(impaired(1e6, "ber=1e-4,seed=11"));
  constexpr int kFrames = 5000;
  for (int i = 0; i < kFrames; ++i) bus.submit(i % 2, frame(0x100 + i % 2), 0.0);
  const std::vector<CanTransmission> txs = bus.advance_to(100.0);
  ASSERT_EQ(txs.size(), static_cast<std::size_t>(kFrames));
  std::uint64_t failed = 0, error_bits = 0;
  for (const CanTransmission& tx : txs) {
    failed += tx.attempts - 1;
    error_bits += tx.error_bits;
    if (tx.attempts > 1) {
      // Every failed attempt has between 1 + 23 and 132 + 23 bits.
      EXPECT_GE(tx.error_bits, (tx.attempts - 1) * 24u);
      EXPECT_LE(tx.error_bits, (tx.attempts - 1) * 155u);
      EXPECT_NEAR(tx.error_s, static_cast<double>(tx.error_bits) / 1e6, kTimeTol);
    }
  }
  const double expected = kFrames * frame_error_probability(1e-4, 132);  // 66
  EXPECT_GT(static_cast<double>(failed), expected - 4 * std::sqrt(expected));
  EXPECT_LT(static_cast<double>(failed), expected + 4 * std::sqrt(expected));
  EXPECT_EQ(bus.stats().error_frames, failed);
  EXPECT_EQ(bus.stats().error_bits, error_bits);
  EXPECT_NEAR(bus.stats().busy_s, (kFrames * 135.0 + static_cast<double>(error_bits)) / 1e6, 1e-9);
}

TEST(CanBusModelImpairments, FdPrefixesRunAtBothRates) {
  const CanBusConfig config = fd_bus(500e3, 2e6);
  const CanBusFrame f = fd_frame(0x10, 64, true);
  // 64 bytes, 11-bit id, worst case: 712 bits, 17 + 4 (stuffing) + 13 at 500k, 678 at 2M.
  const CanFdFrameBits bits = can_fd_frame_bits(64, false, Stuffing::kWorstCase);
  ASSERT_EQ(bits.arbitration_bits, 34u);
  EXPECT_NEAR(can_bus_frame_prefix_s(config, f, 712), can_bus_frame_duration_s(config, f),
              kTimeTol);
  EXPECT_NEAR(can_bus_frame_prefix_s(config, f, 21), 21 / 500e3, kTimeTol);
  EXPECT_NEAR(can_bus_frame_prefix_s(config, f, 121), 21 / 500e3 + 100 / 2e6, kTimeTol);
  EXPECT_NEAR(can_bus_frame_prefix_s(config, f, 700), 21 / 500e3 + 678 / 2e6 + 1 / 500e3, kTimeTol);
  EXPECT_THROW(can_bus_frame_prefix_s(config, f, 713), std::invalid_argument);
  EXPECT_NEAR(can_bus_frame_prefix_s(config, fd_frame(0x10, 64, false), 100), 100 / 500e3,
              kTimeTol);
}

TEST(CanBusModelImpairments, LostFramesAreFlaggedAndCounted) {
  CanBusModel bus(impaired(1e6, "loss=0.1,seed=5"));
  constexpr int kFrames = 2000;
  for (int i = 0; i < kFrames; ++i) bus.submit(0, frame(0x100), 0.0);
  const std::vector<CanTransmission> txs = bus.advance_to(10.0);
  ASSERT_EQ(txs.size(), static_cast<std::size_t>(kFrames));  // the bus carried every one
  std::uint64_t lost = 0;
  for (const CanTransmission& tx : txs) lost += tx.lost ? 1 : 0;
  EXPECT_EQ(bus.stats().frames_lost, lost);
  // Binomial(2000, 0.1): 200 +- 13.4; 5 sigma.
  EXPECT_GT(lost, 133u);
  EXPECT_LT(lost, 267u);
  EXPECT_EQ(bus.stats().error_frames, 0u);
}

TEST(CanBusModelImpairments, DelayIsAddedToTheDeliveryInBusOrder) {
  CanBusModel bus(impaired(1e6, "delay=1ms,jitter=800us,seed=9"));
  constexpr int kFrames = 2000;
  for (int i = 0; i < kFrames; ++i) bus.submit(0, frame(0x100), 0.0);
  const std::vector<CanTransmission> txs = bus.advance_to(10.0);
  ASSERT_EQ(txs.size(), static_cast<std::size_t>(kFrames));
  double sum_s = 0.0, previous_s = 0.0;
  for (std::size_t i = 0; i < txs.size(); ++i) {
    EXPECT_NEAR(txs[i].t_end_s, (i + 1) * 135 * kUs, 1e-9);  // bus time is unchanged
    EXPECT_GE(txs[i].t_deliver_s, txs[i].t_end_s);
    EXPECT_GE(txs[i].t_deliver_s, previous_s);  // never overtakes
    previous_s = txs[i].t_deliver_s;
    sum_s += txs[i].t_deliver_s - txs[i].t_end_s;
  }
  // U(0.2 ms, 1.8 ms), then held back behind earlier frames: the mean is at least 1 ms.
  EXPECT_GT(sum_s / kFrames, 1e-3);
  EXPECT_LT(sum_s / kFrames, 1.8e-3);
}

// ---- background traffic -----------------------------------------------------------------------

TEST(CanBusModelBackground, ALowerPriorityFrameWaitsForTheReleasedBackgroundFrames) {
  // Two streams released together every 10 ms (ids 0x100 and 0x101, 8 bytes: 270 us each at 500
  // kbit/s). A frame of id 0x200 ready at a release instant waits for both: the worst-case
  // queuing delay w = C_0x100 + C_0x101 = 540 us; a frame of id 0x080 waits for neither.
  CanBusConfig config = classic(500e3);
  config.background = parse_can_background_spec("0x100:10:8,0x101:10:8");
  CanBusModel bus(config);
  bus.advance_to(5e-3);
  bus.submit(0, frame(0x200), 10e-3);
  std::vector<CanTransmission> txs = bus.advance_to(15e-3);
  ASSERT_EQ(ids(txs), (std::vector<std::uint32_t>{0x100, 0x101, 0x200}));
  EXPECT_NEAR(txs[2].t_start_s - txs[2].t_ready_s, 540 * kUs, kTimeTol);
  EXPECT_TRUE(CanBusModel::is_background_node(txs[0].node));
  EXPECT_EQ(txs[0].node, CanBusModel::background_node(0));
  bus.submit(0, frame(0x080), 20e-3);
  txs = bus.advance_to(25e-3);
  ASSERT_EQ(ids(txs), (std::vector<std::uint32_t>{0x080, 0x100, 0x101}));
  EXPECT_NEAR(txs[0].t_start_s - txs[0].t_ready_s, 0.0, kTimeTol);
  // The background frames lost the arbitration to it: they start after its 270 us.
  EXPECT_NEAR(txs[1].t_start_s, 20e-3 + 270 * kUs, kTimeTol);
}

TEST(CanBusModelBackground, BusLoadIsTheSumOfCOverT) {
  // 0x100 every 10 ms and 0x200 every 2 ms, 8 bytes at 500 kbit/s: 270/10000 + 270/2000 = 16.2 %.
  CanBusConfig config = classic(500e3);
  config.background = parse_can_background_spec("0x100:10:8,0x200:2:8");
  CanBusModel bus(config);
  std::size_t n = 0;
  for (double t_s = 0.05; t_s <= 1.0 + 1e-9; t_s += 0.05) n += bus.advance_to(t_s).size();
  // Releases at 0..0.99 (100) and 0..0.998 (500), the ones at 1.0 still on the wire / queued.
  EXPECT_EQ(n, 600u);
  EXPECT_EQ(bus.stats().background_frames, 600u);
  EXPECT_NEAR(bus.stats().utilization(1.0), 0.162, 1e-9);
  EXPECT_NEAR(bus.stats().background_busy_s, bus.stats().busy_s, kTimeTol);
}

TEST(CanBusModelBackground, SpecsAndRefusals) {
  const auto streams = parse_can_background_spec("0x100:10:8,1000:0.5:0,0x1234567:20:64");
  ASSERT_EQ(streams.size(), 3u);
  EXPECT_EQ(streams[1].id, 1000u);
  EXPECT_FALSE(streams[1].extended);
  EXPECT_DOUBLE_EQ(streams[1].period_s, 0.5e-3);
  EXPECT_EQ(streams[1].len, 0u);
  EXPECT_TRUE(streams[2].extended);
  EXPECT_EQ(streams[2].len, 64u);
  EXPECT_EQ(to_string(streams), "0x100:10:8,0x3E8:0.5:0,0x1234567:20:64");
  EXPECT_TRUE(parse_can_background_spec("none").empty());
  for (const char* bad : {"0x100:10", "0x100:0:8", "0x100:-1:8", "x:10:8", "0x100:10:65",
                          "0x20000000:10:8", "0x100:10:8:1", "0x100:10:8,"}) {
    SCOPED_TRACE(bad);
    EXPECT_THROW(parse_can_background_spec(bad), std::invalid_argument);
  }
  CanBusConfig config = classic(500e3);
  config.background = parse_can_background_spec("0x100:10:12");  // CAN FD on a classic bus
  EXPECT_THROW(CanBusModel{config}, std::invalid_argument);
  config = fd_bus(500e3, 2e6);
  config.background = parse_can_background_spec("0x100:10:12");  // 12: a valid FD length
  EXPECT_NO_THROW(CanBusModel{config});
  config.background = parse_can_background_spec("0x100:10:13");
  EXPECT_THROW(CanBusModel{config}, std::invalid_argument);
}

TEST(CanBusModelBackground, TheTimeOriginMovesOnlyOnAQuietBus) {
  CanBusModel quiet(classic(1e6));
  quiet.submit(0, frame(0x1), 1.0);
  EXPECT_THROW(quiet.reset_time_origin(), std::logic_error);
  quiet.advance_to(2.0);
  quiet.reset_time_origin();
  EXPECT_EQ(quiet.now_s(), 0.0);
  quiet.submit(0, frame(0x1), 0.0);
  const auto txs = quiet.advance_to(1.0);
  ASSERT_EQ(txs.size(), 1u);
  EXPECT_EQ(txs[0].t_start_s, 0.0);
  CanBusConfig config = classic(1e6);
  config.background = parse_can_background_spec("0x100:10:8");
  CanBusModel busy(config);
  EXPECT_THROW(busy.reset_time_origin(), std::logic_error);
}

}  // namespace
}  // namespace qlio::sim_link
