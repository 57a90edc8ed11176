#include "sim_link/link_config.hpp"

#include <gtest/gtest.h>

#include <stdexcept>
#include <string>

namespace qlio::sim_link {
namespace {

// The message of the std::invalid_argument thrown by parse_link_spec(spec), or "" if none.
std::string parse_error(std::string_view spec) {
  try {
    parse_link_spec(spec);
  } catch (const std::invalid_argument& e) {
    return e.what();
  }
  return "";
}

TEST(ParseLinkSpec, AcceptsEveryKind) {
  const LinkConfig ideal = parse_link_spec("ideal");
  EXPECT_EQ(ideal.kind, LinkKind::kIdeal);

  const LinkConfig can1m = parse_link_spec("can:1M");
  EXPECT_EQ(can1m.kind, LinkKind::kCan);
  EXPECT_EQ(can1m.bitrate_bps, 1000000.0);

  const LinkConfig can500k = parse_link_spec("can:500k");
  EXPECT_EQ(can500k.kind, LinkKind::kCan);
  EXPECT_EQ(can500k.bitrate_bps, 500000.0);

  const LinkConfig fd = parse_link_spec("canfd:1M/5M");
  EXPECT_EQ(fd.kind, LinkKind::kCanFd);
  EXPECT_EQ(fd.bitrate_bps, 1000000.0);
  EXPECT_EQ(fd.data_bitrate_bps, 5000000.0);

  const LinkConfig fd2 = parse_link_spec("canfd:500k/2M");
  EXPECT_EQ(fd2.bitrate_bps, 500000.0);
  EXPECT_EQ(fd2.data_bitrate_bps, 2000000.0);

  const LinkConfig uart = parse_link_spec("uart:921600");
  EXPECT_EQ(uart.kind, LinkKind::kUart);
  EXPECT_EQ(uart.bitrate_bps, 921600.0);

  const LinkConfig spi = parse_link_spec("spi:10M");
  EXPECT_EQ(spi.kind, LinkKind::kSpi);
  EXPECT_EQ(spi.bitrate_bps, 10000000.0);
}

TEST(ParseLinkSpec, DecimalRatesAndDefaultsOfTheOtherFields) {
  EXPECT_EQ(parse_link_spec("canfd:500k/2.5M").data_bitrate_bps, 2500000.0);
  EXPECT_EQ(parse_link_spec("uart:115.2k").bitrate_bps, 115200.0);
  const LinkConfig can = parse_link_spec("can:250k");
  EXPECT_FALSE(can.extended_id);
  EXPECT_EQ(can.stuffing, Stuffing::kWorstCase);
  EXPECT_EQ(effective_tx_dl(can), 8u);
  EXPECT_TRUE(can.isotp.padding);
  EXPECT_TRUE(can.isotp.fc_on_bus);
  EXPECT_EQ(can.isotp.block_size, 0);
  EXPECT_EQ(can.latency_s, 0.0);
  EXPECT_EQ(can.frame_gap_s, 0.0);
  EXPECT_EQ(effective_tx_dl(parse_link_spec("canfd:1M/5M")), 64u);
  const LinkConfig spi = parse_link_spec("spi:10M");
  EXPECT_EQ(spi.spi.transfer_bytes, 256u);
  EXPECT_EQ(spi.spi.cs_setup_s, 1e-6);
  EXPECT_EQ(spi.spi.cs_hold_s, 1e-6);
  EXPECT_EQ(spi.spi.gap_s, 2e-6);
  EXPECT_EQ(parse_link_spec("uart:921600").uart.crc_bytes, 4u);
}

TEST(ParseLinkSpec, RoundTripsThroughTheCanonicalSpec) {
  for (const char* spec : {"ideal", "can:1M", "can:500k", "canfd:1M/5M", "canfd:500k/2M",
                           "uart:921600", "uart:115200", "spi:10M", "spi:1500k"}) {
    EXPECT_EQ(to_string(parse_link_spec(spec)), spec);
  }
  EXPECT_EQ(to_string(parse_link_spec("can:1000k")), "can:1M");
  EXPECT_EQ(to_string(parse_link_spec("can:1000000")), "can:1M");
  EXPECT_EQ(to_string(parse_link_spec("canfd:500k/2.5M")), "canfd:500k/2500k");
  EXPECT_EQ(to_string(parse_link_spec("uart:115.2k")), "uart:115200");
}

TEST(ParseLinkSpec, NamesTheBadPart) {
  const std::string kRateHint = " (bit/s, with an optional k or M suffix: 500k, 1M, 2.5M, 921600)";
  EXPECT_EQ(parse_error("can:fast"), "link 'can:fast': bitrate 'fast' is not a number" + kRateHint);
  EXPECT_EQ(parse_error("can:"), "link 'can:': bitrate '' is not a number" + kRateHint);
  EXPECT_EQ(parse_error("can:k"), "link 'can:k': bitrate 'k' is not a number" + kRateHint);
  EXPECT_EQ(parse_error("can:-5"), "link 'can:-5': bitrate '-5' is not a number" + kRateHint);
  EXPECT_EQ(parse_error("can:1..5M"),
            "link 'can:1..5M': bitrate '1..5M' is not a number" + kRateHint);
  EXPECT_EQ(parse_error("can:0"), "link 'can:0': bitrate '0' must be positive");
  EXPECT_EQ(parse_error("can:1.5"), "link 'can:1.5': bitrate '1.5' is not a whole number of bit/s");
  EXPECT_EQ(parse_error("can:5G"), "link 'can:5G': bitrate '5G' is not a number" + kRateHint);
  EXPECT_EQ(parse_error("can:2000000M"),
            "link 'can:2000000M': bitrate '2000000M' is out of range (at most 1e12 bit/s)");
  EXPECT_EQ(parse_error("can:99999999999999999999"),
            "link 'can:99999999999999999999': bitrate '99999999999999999999' is out of range "
            "(at most 1e12 bit/s)");
  EXPECT_EQ(parse_error("can"), "link 'can': missing rate (e.g. 'can:500k')");
  EXPECT_EQ(parse_error("canfd:1M"),
            "link 'canfd:1M': expected '<arbitration bitrate>/<data bitrate>' (e.g. "
            "'canfd:1M/5M')");
  EXPECT_EQ(parse_error("canfd:1M/x"),
            "link 'canfd:1M/x': data bitrate 'x' is not a number" + kRateHint);
  EXPECT_EQ(parse_error("canfd:/5M"),
            "link 'canfd:/5M': arbitration bitrate '' is not a number" + kRateHint);
  EXPECT_EQ(parse_error("uart:fast"),
            "link 'uart:fast': baud rate 'fast' is not a number" + kRateHint);
  EXPECT_EQ(parse_error("spi:"), "link 'spi:': clock rate '' is not a number" + kRateHint);
  EXPECT_EQ(parse_error("ideal:1M"), "link 'ideal:1M': 'ideal' takes no rate");
  EXPECT_EQ(parse_error("lin:19200"),
            "link 'lin:19200': unknown kind 'lin' (expected ideal, can, canfd, uart or spi)");
  EXPECT_EQ(parse_error("CAN:1M"),
            "link 'CAN:1M': unknown kind 'CAN' (expected ideal, can, canfd, uart or spi)");
  EXPECT_EQ(parse_error(""), "link '': unknown kind '' (expected ideal, can, canfd, uart or spi)");
}

TEST(ParseLinkSpec, CanRatesWithinIso11898) {
  EXPECT_NO_THROW(parse_link_spec("can:1M"));
  EXPECT_NO_THROW(parse_link_spec("canfd:1M/1M"));
  EXPECT_EQ(parse_error("can:2M"),
            "link 'can:2M': bitrate 2M exceeds 1 Mbit/s, the most classic CAN runs at (ISO "
            "11898-1); for a faster link use canfd:ARB/DATA");
  EXPECT_EQ(parse_error("canfd:2M/5M"),
            "link 'canfd:2M/5M': arbitration bitrate 2M exceeds 1 Mbit/s, the most CAN FD's "
            "arbitration phase runs at (ISO 11898-1)");
  EXPECT_EQ(parse_error("canfd:1M/500k"),
            "link 'canfd:1M/500k': data bitrate 500k is below the arbitration bitrate 1M");
  LinkConfig can = parse_link_spec("can:1M");
  can.bitrate_bps = 1.5e6;
  EXPECT_THROW(validate(can), std::invalid_argument);
}

TEST(Validate, RejectsInconsistentConfigs) {
  LinkConfig can = parse_link_spec("can:500k");
  EXPECT_NO_THROW(validate(can));
  can.isotp.tx_dl = 64;
  EXPECT_THROW(validate(can), std::invalid_argument);

  LinkConfig fd = parse_link_spec("canfd:1M/5M");
  fd.isotp.tx_dl = 32;
  EXPECT_NO_THROW(validate(fd));
  fd.isotp.tx_dl = 40;
  EXPECT_THROW(validate(fd), std::invalid_argument);
  fd.isotp.tx_dl = 0;
  fd.data_bitrate_bps = 0;
  EXPECT_THROW(validate(fd), std::invalid_argument);

  LinkConfig spi = parse_link_spec("spi:10M");
  spi.spi.transfer_bytes = 5;
  EXPECT_THROW(validate(spi), std::invalid_argument);

  LinkConfig uart = parse_link_spec("uart:921600");
  uart.latency_s = -1.0;
  EXPECT_THROW(validate(uart), std::invalid_argument);
}

TEST(FormatRate, UsesTheLargestWholeSuffix) {
  EXPECT_EQ(format_rate(500e3), "500k");
  EXPECT_EQ(format_rate(2e6), "2M");
  EXPECT_EQ(format_rate(921600), "921600");
  EXPECT_EQ(format_rate(1500), "1500");
  EXPECT_EQ(format_rate(12.5), "12.5");
}

}  // namespace
}  // namespace qlio::sim_link
