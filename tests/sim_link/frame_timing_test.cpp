#include "sim_link/frame_timing.hpp"

#include <gtest/gtest.h>

#include <cstdint>
#include <random>
#include <stdexcept>
#include <string>
#include <vector>

namespace qlio::sim_link {
namespace {

// ---- classic CAN ------------------------------------------------------------------------------

TEST(CanFrameBits, EightByteFrameWithStandardId) {
  // 135 bits = 135 us at 1 Mbit/s (links.md); without stuffing 47 + 64 = 111.
  EXPECT_EQ(can_frame_bits(8, false, Stuffing::kWorstCase), 135u);
  EXPECT_EQ(can_frame_bits(8, false, Stuffing::kNone), 111u);
}

TEST(CanFrameBits, ClosedFormsForEveryLength) {
  // Davis et al.: worst case 55 + 10n (11-bit) and 80 + 10n (29-bit); no stuffing 47 + 8n and
  // 67 + 8n.
  for (std::size_t n = 0; n <= 8; ++n) {
    SCOPED_TRACE(n);
    EXPECT_EQ(can_frame_bits(n, false, Stuffing::kWorstCase), 55 + 10 * n);
    EXPECT_EQ(can_frame_bits(n, true, Stuffing::kWorstCase), 80 + 10 * n);
    EXPECT_EQ(can_frame_bits(n, false, Stuffing::kNone), 47 + 8 * n);
    EXPECT_EQ(can_frame_bits(n, true, Stuffing::kNone), 67 + 8 * n);
  }
  EXPECT_THROW(can_frame_bits(9, false, Stuffing::kWorstCase), std::invalid_argument);
}

std::vector<std::uint8_t> ascii_bits(std::string_view text) {
  std::vector<std::uint8_t> bits;
  for (const char c : text) {
    for (int i = 7; i >= 0; --i) bits.push_back((static_cast<unsigned char>(c) >> i) & 1U);
  }
  return bits;
}

TEST(CanCrc15, CheckValue) {
  // CRC-15/CAN check value (CRC catalogue): "123456789" -> 0x059E.
  EXPECT_EQ(can_crc15(ascii_bits("123456789")), 0x059E);
  EXPECT_EQ(can_crc15({}), 0);
}

TEST(CanFrameBitsExact, AllDominantFrame) {
  // id 0, no data: SOF..DLC are 19 zeros and the CRC of zeros is 0, so 34 zeros, stuffed after
  // every 5th: 6 stuff bits; + 13 = 53.
  EXPECT_EQ(can_frame_bits_exact(0, false, {}), 34u + 6u + 13u);
}

TEST(CanFrameBitsExact, LiesBetweenTheBounds) {
  std::mt19937 rng(7);
  for (int trial = 0; trial < 2000; ++trial) {
    const bool extended = trial % 2 == 1;
    const std::uint32_t id = rng() & (extended ? 0x1FFFFFFFU : 0x7FFU);
    std::vector<std::uint8_t> data(rng() % 9);
    for (auto& byte : data) {
      // Mix random bytes with runs of 0x00 / 0xFF that stuff a lot.
      const unsigned kind = rng() % 3;
      byte = kind == 0 ? 0x00 : kind == 1 ? 0xFF : static_cast<std::uint8_t>(rng());
    }
    const std::size_t bits = can_frame_bits_exact(id, extended, data);
    EXPECT_GE(bits, can_frame_bits(data.size(), extended, Stuffing::kNone));
    EXPECT_LE(bits, can_frame_bits(data.size(), extended, Stuffing::kWorstCase));
  }
  const std::vector<std::uint8_t> nine(9);
  EXPECT_THROW(can_frame_bits_exact(0, false, nine), std::invalid_argument);
  EXPECT_THROW(can_frame_bits_exact(0x800, false, {}), std::invalid_argument);
  EXPECT_NO_THROW(can_frame_bits_exact(0x800, true, {}));
}

// ---- CAN FD -----------------------------------------------------------------------------------

TEST(CanFdLengths, ValidAndRoundedUp) {
  for (std::size_t n : {0, 1, 7, 8, 12, 16, 20, 24, 32, 48, 64})
    EXPECT_TRUE(is_valid_can_fd_length(n));
  for (std::size_t n : {9, 11, 13, 25, 33, 63, 65}) EXPECT_FALSE(is_valid_can_fd_length(n));
  EXPECT_EQ(can_fd_round_up_length(5), 5u);
  EXPECT_EQ(can_fd_round_up_length(9), 12u);
  EXPECT_EQ(can_fd_round_up_length(13), 16u);
  EXPECT_EQ(can_fd_round_up_length(21), 24u);
  EXPECT_EQ(can_fd_round_up_length(25), 32u);
  EXPECT_EQ(can_fd_round_up_length(33), 48u);
  EXPECT_EQ(can_fd_round_up_length(49), 64u);
  EXPECT_EQ(can_fd_round_up_length(64), 64u);
  EXPECT_THROW(can_fd_round_up_length(65), std::invalid_argument);
}

TEST(CanFdFrameBits, SixtyFourBytesStandardId) {
  // By hand from links.md: L = 22 + 8*64 = 534, stuffed 534 + floor(533/4) = 667, CRC-21 field
  // 33, footer 9, intermission 3: 712. Arbitration rate: SOF..BRS 17 bits stuffed 17 + 4 = 21,
  // CRC delimiter 1, footer 9, intermission 3 = 34; the other 678 at the data rate.
  const CanFdFrameBits bits = can_fd_frame_bits(64, false, Stuffing::kWorstCase);
  EXPECT_EQ(bits.total_bits(), 712u);
  EXPECT_EQ(bits.arbitration_bits, 34u);
  EXPECT_EQ(bits.data_bits, 678u);
  // 34 / 500k + 678 / 2M = 68 us + 339 us.
  EXPECT_NEAR(can_fd_frame_duration_s(bits, 500e3, 2e6), 407e-6, 1e-12);
  EXPECT_NEAR(can_fd_frame_duration_s(bits, 1e6, 1e6), 712e-6, 1e-12);
}

TEST(CanFdFrameBits, OtherLengthsAndIds) {
  // 29-bit id, 64 B: L = 41 + 512 = 553, stuffed 553 + 138 = 691, + 33 + 12 = 736; arbitration
  // SOF..BRS 36 bits stuffed 36 + 8 = 44, + 1 + 9 + 3 = 57.
  const CanFdFrameBits ext = can_fd_frame_bits(64, true, Stuffing::kWorstCase);
  EXPECT_EQ(ext.total_bits(), 736u);
  EXPECT_EQ(ext.arbitration_bits, 57u);
  // 8 B: L = 86, stuffed 86 + 21 = 107, CRC-17 field 28, + 12 = 147.
  EXPECT_EQ(can_fd_frame_bits(8, false, Stuffing::kWorstCase).total_bits(), 147u);
  // 16 B still CRC-17: L = 150, 150 + 37 = 187, + 28 + 12 = 227.
  EXPECT_EQ(can_fd_frame_bits(16, false, Stuffing::kWorstCase).total_bits(), 227u);
  // 20 B CRC-21: L = 182, 182 + 45 = 227, + 33 + 12 = 272.
  EXPECT_EQ(can_fd_frame_bits(20, false, Stuffing::kWorstCase).total_bits(), 272u);
  // No dynamic stuffing: 534 + 33 + 12 = 579 (the fixed stuff bits stay in the CRC field).
  const CanFdFrameBits plain = can_fd_frame_bits(64, false, Stuffing::kNone);
  EXPECT_EQ(plain.total_bits(), 579u);
  EXPECT_EQ(plain.arbitration_bits, 17u + 1u + 9u + 3u);
  EXPECT_THROW(can_fd_frame_bits(9, false, Stuffing::kWorstCase), std::invalid_argument);
  EXPECT_THROW(can_fd_frame_bits(72, false, Stuffing::kWorstCase), std::invalid_argument);
}

// ---- ISO-TP -----------------------------------------------------------------------------------

std::size_t count(const IsoTpPlan& plan, IsoTpFrameType type) {
  std::size_t n = 0;
  for (const IsoTpFrame& frame : plan.frames) n += frame.type == type ? 1 : 0;
  return n;
}

std::size_t payload_sum(const IsoTpPlan& plan) {
  std::size_t n = 0;
  for (const IsoTpFrame& frame : plan.frames) n += frame.payload_bytes;
  return n;
}

TEST(PlanIsoTp, SingleFrames) {
  const IsoTpPlan seven = plan_isotp(7, 8, true);
  ASSERT_EQ(seven.frames.size(), 1u);
  EXPECT_EQ(seven.frames[0].type, IsoTpFrameType::kSingle);
  EXPECT_EQ(seven.frames[0].pci_bytes, 1u);
  EXPECT_EQ(seven.frames[0].payload_bytes, 7u);
  EXPECT_EQ(seven.frames[0].frame_bytes, 8u);
  EXPECT_EQ(seven.fc_frames(), 0u);

  EXPECT_EQ(plan_isotp(1, 8, true).frames[0].frame_bytes, 8u);
  EXPECT_EQ(plan_isotp(1, 8, false).frames[0].frame_bytes, 2u);
  // CAN FD, up to 7 bytes: the 1-byte PCI, no length extension.
  EXPECT_EQ(plan_isotp(7, 64, true).frames[0].pci_bytes, 1u);
  EXPECT_EQ(plan_isotp(7, 64, true).frames[0].frame_bytes, 8u);
}

TEST(PlanIsoTp, CanFdSingleFrameEscape) {
  const IsoTpPlan fd62 = plan_isotp(62, 64, true);
  ASSERT_EQ(fd62.frames.size(), 1u);
  EXPECT_EQ(fd62.frames[0].type, IsoTpFrameType::kSingle);
  EXPECT_EQ(fd62.frames[0].pci_bytes, 2u);
  EXPECT_EQ(fd62.frames[0].frame_bytes, 64u);
  // 8 bytes: 0x00 0x08 + 8 = 10 -> CAN FD length 12, padded or not.
  EXPECT_EQ(plan_isotp(8, 64, true).frames[0].frame_bytes, 12u);
  EXPECT_EQ(plan_isotp(8, 64, false).frames[0].frame_bytes, 12u);
  EXPECT_EQ(plan_isotp(8, 64, true).frames[0].pci_bytes, 2u);
  // 63 bytes no longer fit.
  EXPECT_EQ(plan_isotp(63, 64, true).frames[0].type, IsoTpFrameType::kFirst);
}

TEST(PlanIsoTp, EightBytesClassic) {
  const IsoTpPlan plan = plan_isotp(8, 8, true);
  ASSERT_EQ(plan.frames.size(), 3u);
  EXPECT_EQ(plan.frames[0].type, IsoTpFrameType::kFirst);
  EXPECT_EQ(plan.frames[0].payload_bytes, 6u);
  EXPECT_EQ(plan.frames[0].frame_bytes, 8u);
  EXPECT_EQ(plan.frames[1].type, IsoTpFrameType::kFlowControl);
  EXPECT_EQ(plan.frames[1].frame_bytes, 8u);
  EXPECT_EQ(plan.frames[2].type, IsoTpFrameType::kConsecutive);
  EXPECT_EQ(plan.frames[2].payload_bytes, 2u);
  EXPECT_EQ(plan.frames[2].frame_bytes, 8u);
  EXPECT_EQ(plan.data_frames(), 2u);
  EXPECT_EQ(plan.fc_frames(), 1u);

  const IsoTpPlan unpadded = plan_isotp(8, 8, false);
  EXPECT_EQ(unpadded.frames[1].frame_bytes, 3u);  // FC: 0x30 BS STmin
  EXPECT_EQ(unpadded.frames[2].frame_bytes, 3u);  // CF: 0x21 + 2 bytes
}

TEST(PlanIsoTp, FifteenHundredBytesClassic) {
  // FF carries 6, then ceil(1494 / 7) = 214 CFs, the last with 1494 - 213 * 7 = 3 bytes.
  const IsoTpPlan plan = plan_isotp(1500, 8, true);
  EXPECT_EQ(count(plan, IsoTpFrameType::kFirst), 1u);
  EXPECT_EQ(count(plan, IsoTpFrameType::kConsecutive), 214u);
  EXPECT_EQ(plan.fc_frames(), 1u);
  EXPECT_EQ(plan.data_frames(), 215u);
  EXPECT_EQ(plan.frames.back().payload_bytes, 3u);
  EXPECT_EQ(plan.frames[0].pci_bytes, 2u);
  EXPECT_EQ(payload_sum(plan), 1500u);
  for (const IsoTpFrame& frame : plan.frames) EXPECT_EQ(frame.frame_bytes, 8u);
}

TEST(PlanIsoTp, FifteenHundredBytesFd) {
  // FF 62 B, then ceil(1438 / 63) = 23 CFs, the last 52 + 1 -> padded to 64.
  const IsoTpPlan plan = plan_isotp(1500, 64, true);
  EXPECT_EQ(plan.frames[0].type, IsoTpFrameType::kFirst);
  EXPECT_EQ(plan.frames[0].payload_bytes, 62u);
  EXPECT_EQ(count(plan, IsoTpFrameType::kConsecutive), 23u);
  EXPECT_EQ(plan.data_frames(), 24u);
  EXPECT_EQ(plan.fc_frames(), 1u);
  EXPECT_EQ(plan.frames.back().payload_bytes, 52u);
  EXPECT_EQ(plan.frames.back().frame_bytes, 64u);
  EXPECT_EQ(plan.frames[1].frame_bytes, 8u);  // the FC
  EXPECT_EQ(payload_sum(plan), 1500u);
}

TEST(PlanIsoTp, FirstFrameEscapeAbove4095) {
  const IsoTpPlan at_limit = plan_isotp(4095, 8, true);
  EXPECT_EQ(at_limit.frames[0].pci_bytes, 2u);

  // Classic: the escape FF carries 8 - 6 = 2 bytes, then 4998 / 7 = 714 full CFs.
  const IsoTpPlan classic = plan_isotp(5000, 8, true);
  EXPECT_EQ(classic.frames[0].pci_bytes, 6u);
  EXPECT_EQ(classic.frames[0].payload_bytes, 2u);
  EXPECT_EQ(count(classic, IsoTpFrameType::kConsecutive), 714u);
  EXPECT_EQ(classic.frames.back().payload_bytes, 7u);
  EXPECT_EQ(payload_sum(classic), 5000u);

  // FD: 58 bytes in the FF, ceil(4942 / 63) = 79 CFs, the last 4942 - 78 * 63 = 28 B -> 32.
  const IsoTpPlan fd = plan_isotp(5000, 64, true);
  EXPECT_EQ(fd.frames[0].payload_bytes, 58u);
  EXPECT_EQ(count(fd, IsoTpFrameType::kConsecutive), 79u);
  EXPECT_EQ(fd.frames.back().payload_bytes, 28u);
  EXPECT_EQ(fd.frames.back().frame_bytes, 32u);
  EXPECT_EQ(plan_isotp(4096, 8, true).frames[0].pci_bytes, 6u);
}

TEST(PlanIsoTp, BlockSizeAddsFlowControls) {
  // 214 CFs in blocks of 8: an FC after the FF and after CF 8, 16, ..., 208: 1 + 26 = 27.
  const IsoTpPlan plan = plan_isotp(1500, 8, true, 8);
  EXPECT_EQ(plan.fc_frames(), 27u);
  EXPECT_EQ(plan.data_frames(), 215u);
  // Exactly one block: no FC after the last CF.
  EXPECT_EQ(plan_isotp(6 + 8 * 7, 8, true, 8).fc_frames(), 1u);
  EXPECT_EQ(plan_isotp(6 + 8 * 7 + 1, 8, true, 8).fc_frames(), 2u);
  // Order: FF, FC, 8 CFs, FC, ...
  EXPECT_EQ(plan.frames[1].type, IsoTpFrameType::kFlowControl);
  EXPECT_EQ(plan.frames[9].type, IsoTpFrameType::kConsecutive);
  EXPECT_EQ(plan.frames[10].type, IsoTpFrameType::kFlowControl);
}

TEST(PlanIsoTp, RejectsImpossibleMessages) {
  EXPECT_THROW(plan_isotp(0, 8, true), std::invalid_argument);
  EXPECT_THROW(plan_isotp(10, 10, true), std::invalid_argument);
  EXPECT_THROW(plan_isotp(10, 72, true), std::invalid_argument);
  EXPECT_THROW(plan_isotp(std::size_t{1} << 32, 64, true), std::invalid_argument);
}

// ---- UART and SPI -----------------------------------------------------------------------------

TEST(Uart, CobsAndCrcOverhead) {
  EXPECT_EQ(cobs_overhead_bytes(0), 1u);
  EXPECT_EQ(cobs_overhead_bytes(1), 1u);
  EXPECT_EQ(cobs_overhead_bytes(254), 1u);
  EXPECT_EQ(cobs_overhead_bytes(255), 2u);
  EXPECT_EQ(cobs_overhead_bytes(1504), 6u);
  // 1500 + 4 CRC + ceil(1504 / 254) = 6 COBS + 1 delimiter.
  EXPECT_EQ(uart_frame_bytes(1500), 1511u);
  EXPECT_EQ(uart_frame_bytes(0), 4u + 1u + 1u);
}

TEST(Spi, TransfersAndTheirDuration) {
  // The default: the project's 8-byte segment header on every 256-byte transfer, 248 payload
  // bytes each; an empty message still takes one transfer.
  EXPECT_EQ(spi_transfer_count(0), 1u);
  EXPECT_EQ(spi_transfer_count(248), 1u);
  EXPECT_EQ(spi_transfer_count(249), 2u);
  EXPECT_EQ(spi_transfer_count(1500), 7u);  // ceil(1500 / 248)
  // A 1-byte status header with the 4-byte length in the first transfer: 255 bytes each.
  const SpiConfig status_and_length{.header_bytes = 1, .length_header_bytes = 4};
  EXPECT_EQ(spi_transfer_count(0, status_and_length), 1u);
  EXPECT_EQ(spi_transfer_count(251, status_and_length), 1u);
  EXPECT_EQ(spi_transfer_count(252, status_and_length), 2u);
  EXPECT_EQ(spi_transfer_count(1500, status_and_length), 6u);  // ceil(1504 / 255)
  // 1 us + 8 * 256 / 10 MHz + 1 us.
  EXPECT_NEAR(spi_transfer_duration_s(SpiConfig{}, 10e6), 206.8e-6, 1e-12);
}

// ---- whole messages ---------------------------------------------------------------------------

constexpr double kSizingTolerance = 0.05;

TEST(MessageTiming, FifteenHundredBytesClassicCan) {
  const MessageTiming t500 = message_timing(parse_link_spec("can:500k"), 1500);
  EXPECT_EQ(t500.frames, 215u);
  EXPECT_EQ(t500.fc_frames, 1u);
  EXPECT_EQ(t500.wire_bits, 216u * 135u);  // ~29.2 kbit
  EXPECT_EQ(t500.data_bytes, 216u * 8u);
  EXPECT_NEAR(t500.delivery_s, 216 * 135 / 500e3, 1e-12);
  EXPECT_NEAR(t500.delivery_s, 58e-3, 58e-3 * kSizingTolerance);
  EXPECT_DOUBLE_EQ(t500.occupancy_s, t500.delivery_s);
  EXPECT_DOUBLE_EQ(t500.wire_time_s, t500.delivery_s);

  const MessageTiming t1m = message_timing(parse_link_spec("can:1M"), 1500);
  EXPECT_NEAR(t1m.delivery_s, 29e-3, 29e-3 * kSizingTolerance);

  LinkConfig plain = parse_link_spec("can:500k");
  plain.stuffing = Stuffing::kNone;
  EXPECT_EQ(message_timing(plain, 1500).wire_bits, 216u * 111u);
  plain.isotp.fc_on_bus = false;
  EXPECT_EQ(message_timing(plain, 1500).fc_frames, 0u);
  EXPECT_EQ(message_timing(plain, 1500).wire_bits, 215u * 111u);
}

TEST(MessageTiming, FifteenHundredBytesCanFd) {
  // 24 frames of 64 B (407 us each at 500k/2M) + the 8-byte FC (34 / 500k + 113 / 2M).
  const MessageTiming t2m = message_timing(parse_link_spec("canfd:500k/2M"), 1500);
  EXPECT_EQ(t2m.frames, 24u);
  EXPECT_EQ(t2m.fc_frames, 1u);
  EXPECT_EQ(t2m.wire_bits, 24u * 712u + 147u);
  EXPECT_NEAR(t2m.delivery_s, 24 * 407e-6 + 68e-6 + 56.5e-6, 1e-12);
  EXPECT_NEAR(t2m.delivery_s, 9.9e-3, 9.9e-3 * kSizingTolerance);

  const MessageTiming t5m = message_timing(parse_link_spec("canfd:500k/5M"), 1500);
  EXPECT_NEAR(t5m.delivery_s, 5.0e-3, 5.0e-3 * kSizingTolerance);
}

TEST(MessageTiming, FifteenHundredBytesUartAndSpi) {
  const MessageTiming uart = message_timing(parse_link_spec("uart:921600"), 1500);
  EXPECT_EQ(uart.frames, 1u);
  EXPECT_EQ(uart.data_bytes, 1511u);
  EXPECT_EQ(uart.wire_bits, 15110u);
  EXPECT_NEAR(uart.delivery_s, 15110 / 921600.0, 1e-12);
  EXPECT_NEAR(uart.delivery_s, 17e-3, 17e-3 * kSizingTolerance);

  // 7 transfers: 8 * 1792 / 10 MHz = 1.4336 ms of clock, + 7 * 2 us CS, + 6 * 2 us gaps.
  const MessageTiming spi = message_timing(parse_link_spec("spi:10M"), 1500);
  EXPECT_EQ(spi.frames, 7u);
  EXPECT_EQ(spi.wire_bits, 8u * 1792u);
  EXPECT_NEAR(spi.wire_time_s, 1.4336e-3 + 14e-6, 1e-12);
  EXPECT_NEAR(spi.delivery_s, 1.4336e-3 + 14e-6 + 12e-6, 1e-12);
  EXPECT_NEAR(spi.occupancy_s, spi.delivery_s + 2e-6, 1e-12);
}

TEST(MessageTiming, GapsAndStmin) {
  // 8 B classic: FF, FC, CF with 10 us after each frame; STmin only between two CFs.
  LinkConfig can = parse_link_spec("can:1M");
  can.frame_gap_s = 10e-6;
  const MessageTiming eight = message_timing(can, 8);
  EXPECT_NEAR(eight.delivery_s, 3 * 135e-6 + 2 * 10e-6, 1e-12);
  EXPECT_NEAR(eight.occupancy_s, eight.delivery_s + 10e-6, 1e-12);
  can.isotp.stmin_s = 1e-3;
  EXPECT_NEAR(message_timing(can, 8).delivery_s, eight.delivery_s, 1e-12);
  // 15 B: FF(6) FC CF(7) CF(2): one CF -> CF separation of 1 ms.
  EXPECT_NEAR(message_timing(can, 15).delivery_s, 4 * 135e-6 + 2 * 10e-6 + 1e-3, 1e-12);

  LinkConfig uart = parse_link_spec("uart:921600");
  uart.frame_gap_s = 5e-6;
  const MessageTiming u = message_timing(uart, 100);
  EXPECT_NEAR(u.occupancy_s - u.delivery_s, 5e-6, 1e-15);
}

TEST(MessageTiming, IdealIsInstantaneous) {
  const MessageTiming ideal = message_timing(parse_link_spec("ideal"), 1500);
  EXPECT_EQ(ideal.frames, 1u);
  EXPECT_EQ(ideal.wire_bits, 12000u);
  EXPECT_EQ(ideal.delivery_s, 0.0);
  EXPECT_EQ(ideal.occupancy_s, 0.0);
  EXPECT_THROW(message_timing(parse_link_spec("can:1M"), 0), std::invalid_argument);
}

}  // namespace
}  // namespace qlio::sim_link
