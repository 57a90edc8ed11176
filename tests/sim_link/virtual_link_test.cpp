#include "sim_link/virtual_link.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <stdexcept>
#include <string>

namespace qlio::sim_link {
namespace {

constexpr double kEps = 1e-12;

TEST(VirtualLink, BackToBackMessagesDeliverInOrder) {
  VirtualLink link(parse_link_spec("can:1M"));
  // 8 B: FF + FC + CF, 3 * 135 bits at 1 Mbit/s.
  const double d = 3 * 135e-6;
  const Delivery first = link.send(End::kCoprocessor, 8, 0.0);
  const Delivery second = link.send(End::kCoprocessor, 8, 0.0);
  EXPECT_EQ(first.from, End::kCoprocessor);
  EXPECT_DOUBLE_EQ(first.t_start_s, 0.0);
  EXPECT_NEAR(first.t_delivered_s, d, kEps);
  EXPECT_DOUBLE_EQ(second.t_start_s, first.t_delivered_s);
  EXPECT_NEAR(second.t_delivered_s, 2 * d, kEps);
  EXPECT_LT(first.t_delivered_s, second.t_delivered_s);
  EXPECT_EQ(first.frames, 2u);
  EXPECT_EQ(first.fc_frames, 1u);
  EXPECT_EQ(first.wire_bits, 3u * 135u);
  EXPECT_EQ(first.data_bytes, 24u);
  EXPECT_EQ(first.message_bytes, 8u);
}

TEST(VirtualLink, IdleMediumStartsWhenReady) {
  VirtualLink link(parse_link_spec("uart:921600"));
  const Delivery first = link.send(End::kHost, 100, 0.0);
  const Delivery later = link.send(End::kHost, 100, 1.0);
  EXPECT_DOUBLE_EQ(later.t_start_s, 1.0);
  EXPECT_NEAR(later.t_delivered_s - later.t_start_s, first.t_delivered_s - first.t_start_s, kEps);
  // 100 + 4 + 1 + 1 bytes, 10 bits each.
  EXPECT_NEAR(first.t_delivered_s, 1060 / 921600.0, kEps);
}

TEST(VirtualLink, CanDirectionsShareTheBus) {
  VirtualLink link(parse_link_spec("can:500k"));
  const Delivery up = link.send(End::kCoprocessor, 1500, 0.0);
  const Delivery down = link.send(End::kHost, 7, 0.0);
  EXPECT_DOUBLE_EQ(down.t_start_s, up.t_delivered_s);
  EXPECT_NEAR(down.t_delivered_s - down.t_start_s, 135 / 500e3, kEps);
  EXPECT_DOUBLE_EQ(link.medium_free_at_s(End::kCoprocessor), link.medium_free_at_s(End::kHost));
  EXPECT_TRUE(link.shared_medium());
}

TEST(VirtualLink, SpiDirectionsShareTheMediumWithGaps) {
  VirtualLink link(parse_link_spec("spi:10M"));
  const Delivery up = link.send(End::kCoprocessor, 100, 0.0);
  const Delivery down = link.send(End::kHost, 100, 0.0);
  // One 206.8 us transfer each; the second starts after the first's 2 us gap.
  EXPECT_NEAR(up.t_delivered_s, 206.8e-6, kEps);
  EXPECT_NEAR(down.t_start_s, 208.8e-6, kEps);
  EXPECT_NEAR(down.t_delivered_s, 415.6e-6, kEps);
}

TEST(VirtualLink, UartDirectionsAreIndependent) {
  VirtualLink link(parse_link_spec("uart:921600"));
  const Delivery up = link.send(End::kCoprocessor, 1500, 0.0);
  const Delivery down = link.send(End::kHost, 1500, 0.0);
  EXPECT_DOUBLE_EQ(down.t_start_s, 0.0);
  EXPECT_DOUBLE_EQ(down.t_delivered_s, up.t_delivered_s);
  EXPECT_FALSE(link.shared_medium());
  // The same direction still queues.
  const Delivery up2 = link.send(End::kCoprocessor, 1500, 0.0);
  EXPECT_DOUBLE_EQ(up2.t_start_s, up.t_delivered_s);
}

TEST(VirtualLink, LatencyDelaysDeliveryNotTheMedium) {
  LinkConfig config = parse_link_spec("can:1M");
  config.latency_s = 1e-3;
  VirtualLink link(config);
  const Delivery first = link.send(End::kCoprocessor, 7, 0.0);
  EXPECT_NEAR(first.t_delivered_s, 135e-6 + 1e-3, kEps);
  const Delivery second = link.send(End::kCoprocessor, 7, 0.0);
  EXPECT_NEAR(second.t_start_s, 135e-6, kEps);
}

TEST(VirtualLink, FrameGapReservesTheMedium) {
  LinkConfig config = parse_link_spec("uart:921600");
  config.frame_gap_s = 50e-6;
  VirtualLink link(config);
  const Delivery first = link.send(End::kCoprocessor, 10, 0.0);
  const Delivery second = link.send(End::kCoprocessor, 10, 0.0);
  EXPECT_NEAR(first.t_delivered_s, 160 / 921600.0, kEps);
  EXPECT_NEAR(second.t_start_s, first.t_delivered_s + 50e-6, kEps);
}

TEST(VirtualLink, IdealDeliversAtOnce) {
  LinkConfig config = parse_link_spec("ideal");
  config.latency_s = 2e-3;
  VirtualLink link(config);
  const Delivery a = link.send(End::kCoprocessor, 1 << 20, 5.0);
  const Delivery b = link.send(End::kCoprocessor, 1 << 20, 5.0);
  EXPECT_DOUBLE_EQ(a.t_start_s, 5.0);
  EXPECT_DOUBLE_EQ(a.t_delivered_s, 5.002);
  EXPECT_DOUBLE_EQ(b.t_start_s, 5.0);
  EXPECT_EQ(a.wire_bits, 8u << 20);
  EXPECT_DOUBLE_EQ(link.utilization(1.0), 0.0);
}

TEST(VirtualLink, StatisticsPerDirectionAndTotal) {
  VirtualLink link(parse_link_spec("can:500k"));
  link.send(End::kCoprocessor, 1500, 0.0);
  link.send(End::kCoprocessor, 7, 0.0);
  link.send(End::kHost, 8, 0.0);
  const LinkStats& up = link.stats(End::kCoprocessor);
  EXPECT_EQ(up.messages, 2u);
  EXPECT_EQ(up.message_bytes, 1507u);
  EXPECT_EQ(up.frames, 216u);
  EXPECT_EQ(up.fc_frames, 1u);
  EXPECT_EQ(up.wire_bits, 217u * 135u);
  EXPECT_EQ(up.data_bytes, 217u * 8u);
  EXPECT_NEAR(up.busy_s, 217 * 135 / 500e3, kEps);
  const LinkStats& down = link.stats(End::kHost);
  EXPECT_EQ(down.messages, 1u);
  EXPECT_EQ(down.frames, 2u);
  EXPECT_EQ(down.fc_frames, 1u);
  const LinkStats total = link.total_stats();
  EXPECT_EQ(total.messages, 3u);
  EXPECT_EQ(total.message_bytes, 1515u);
  EXPECT_EQ(total.frames, 218u);
  EXPECT_EQ(total.fc_frames, 2u);
  EXPECT_EQ(total.wire_bits, 220u * 135u);
  EXPECT_NEAR(total.busy_s, 220 * 135 / 500e3, kEps);
  // Everything was back to back from 0: the bus was busy until the last delivery.
  EXPECT_NEAR(link.medium_free_at_s(End::kHost), total.busy_s, kEps);

  link.reset();
  EXPECT_EQ(link.total_stats().messages, 0u);
  EXPECT_EQ(link.medium_free_at_s(End::kHost), 0.0);
}

TEST(VirtualLink, UtilizationIsBusyOverSpan) {
  VirtualLink can(parse_link_spec("can:1M"));
  can.send(End::kCoprocessor, 7, 0.0);
  can.send(End::kHost, 7, 0.5);
  EXPECT_NEAR(can.utilization(1.0), 2 * 135e-6, kEps);
  EXPECT_NEAR(can.utilization(End::kCoprocessor, 1e-3), 0.135, kEps);
  EXPECT_NEAR(can.utilization(End::kCoprocessor, 135e-6), 1.0, kEps);
  EXPECT_THROW(can.utilization(0.0), std::invalid_argument);

  VirtualLink uart(parse_link_spec("uart:921600"));
  const Delivery d = uart.send(End::kCoprocessor, 1500, 0.0);
  const double span = d.t_delivered_s;
  EXPECT_NEAR(uart.utilization(End::kCoprocessor, span), 1.0, kEps);
  EXPECT_NEAR(uart.utilization(End::kHost, span), 0.0, kEps);
  EXPECT_NEAR(uart.utilization(span), 0.5, kEps);  // mean of the two directions
}

TEST(VirtualLink, RejectsBadInputs) {
  VirtualLink link(parse_link_spec("can:1M"));
  EXPECT_THROW(link.send(End::kHost, 10, -1.0), std::invalid_argument);
  EXPECT_THROW(link.send(End::kHost, 10, std::numeric_limits<double>::quiet_NaN()),
               std::invalid_argument);
  EXPECT_THROW(link.send(End::kHost, 10, std::numeric_limits<double>::infinity()),
               std::invalid_argument);
  EXPECT_THROW(link.send(End::kHost, 0, 0.0), std::invalid_argument);
  EXPECT_EQ(link.total_stats().messages, 0u);
  LinkConfig bad = parse_link_spec("can:1M");
  bad.bitrate_bps = 0;
  EXPECT_THROW(VirtualLink{bad}, std::invalid_argument);
  EXPECT_EQ(other(End::kHost), End::kCoprocessor);
  EXPECT_EQ(other(End::kCoprocessor), End::kHost);
}

TEST(VirtualLink, IsDeterministic) {
  const auto run = [] {
    VirtualLink link(parse_link_spec("canfd:1M/5M"));
    double t = 0.0;
    for (int i = 0; i < 100; ++i) {
      t = link.send(i % 3 == 0 ? End::kHost : End::kCoprocessor, 17 + 97 * i, 1e-4 * i)
              .t_delivered_s;
    }
    return t;
  };
  EXPECT_EQ(run(), run());
}

// ---- CAN on CanBusModel -----------------------------------------------------------------------

TEST(VirtualLinkCanBus, ALoneMessageTakesExactlyTheMessageTiming) {
  // The oracle: message_timing's closed sums. The bus model gives the same doubles.
  for (const char* spec : {"can:500k", "can:1M", "canfd:500k/2M", "canfd:1M/5M"}) {
    for (const std::size_t bytes : {1, 7, 8, 62, 63, 1500, 5000}) {
      for (const int variant : {0, 1, 2}) {
        LinkConfig config = parse_link_spec(spec);
        if (variant == 1) config.isotp.block_size = 4, config.isotp.stmin_s = 100e-6;
        if (variant == 2) config.frame_gap_s = 30e-6, config.isotp.padding = false;
        SCOPED_TRACE(std::string(spec) + " " + std::to_string(bytes) + " v" +
                     std::to_string(variant));
        const MessageTiming timing = message_timing(config, bytes);
        VirtualLink link(config);
        const double t_ready_s = 3.7;
        const Delivery d = link.send(End::kHost, bytes, t_ready_s);
        EXPECT_EQ(d.t_start_s, t_ready_s);
        EXPECT_EQ(d.t_delivered_s, t_ready_s + timing.delivery_s);
        EXPECT_EQ(link.medium_free_at_s(End::kHost), t_ready_s + timing.occupancy_s);
        EXPECT_EQ(d.frames, timing.frames);
        EXPECT_EQ(d.fc_frames, timing.fc_frames);
        EXPECT_EQ(d.wire_bits, timing.wire_bits);
        EXPECT_EQ(d.data_bytes, timing.data_bytes);
        EXPECT_EQ(link.stats(End::kHost).busy_s, timing.wire_time_s);
        EXPECT_FALSE(d.lost);
        EXPECT_EQ(d.error_frames, 0u);
        ASSERT_NE(link.can_bus_stats(), nullptr);
        EXPECT_EQ(link.can_bus_stats()->frames, timing.frames + timing.fc_frames);
        EXPECT_EQ(link.can_bus_stats()->bits, timing.wire_bits);
      }
    }
  }
}

TEST(VirtualLinkCanBus, BackgroundTrafficDelaysTheMessageByItsFrames) {
  // Background 0x100 every 1 ms, 8 bytes, 270 us at 500 kbit/s, against a 62-byte message from
  // the co-processor (id 0x7E0, lower priority): FF, FC, 8 CFs of 270 us each. Every background
  // release finds the bus busy or idle, never preempts: the message's frames are delayed by the
  // background frames that win an arbitration, so the delivery is the message time plus a whole
  // number of background frames.
  LinkConfig config = parse_link_spec("can:500k");
  const MessageTiming alone = message_timing(config, 62);
  config.can_background = parse_can_background_spec("0x100:1:8");
  VirtualLink link(config);
  const Delivery d = link.send(End::kCoprocessor, 62, 0.0);
  // The first background frame is released at 0 together with the FF: it wins (0x100 < 0x7E0).
  EXPECT_NEAR(d.t_start_s, 270e-6, kEps);
  const double extra_s = d.t_delivered_s - alone.delivery_s;
  const double frames = extra_s / 270e-6;
  EXPECT_NEAR(frames, std::round(frames), 1e-6);
  // The message takes 10 x 270 us = 2.7 ms: releases at 0, 1 and 2 ms (and 3 ms if it has not
  // ended by then) each cost one background frame.
  EXPECT_GE(std::round(frames), 3.0);
  EXPECT_LE(std::round(frames), 4.0);
  const CanBusStats& bus = *link.can_bus_stats();
  EXPECT_EQ(bus.background_frames, static_cast<std::uint64_t>(std::round(frames)));
  EXPECT_EQ(bus.frames, bus.background_frames + alone.frames + alone.fc_frames);
}

TEST(VirtualLinkCanBus, BitErrorsDelayMessagesButNeverLoseThem) {
  LinkConfig config = parse_link_spec("can:500k");
  config.impairments = parse_impairment_spec("ber=1e-4,seed=21");
  const MessageTiming timing = message_timing(config, 1500);
  VirtualLink link(config);
  std::uint64_t error_frames = 0;
  double t_s = 0.0;
  for (int i = 0; i < 40; ++i) {
    const Delivery d = link.send(i % 2 == 0 ? End::kCoprocessor : End::kHost, 1500, t_s);
    EXPECT_FALSE(d.lost);
    EXPECT_EQ(d.frames, timing.frames);
    // Each error costs its bits (aborted frame + error frame) at the bit rate, nothing else.
    EXPECT_NEAR(d.t_delivered_s - d.t_start_s,
                timing.delivery_s + static_cast<double>(d.error_bits) / 500e3, 1e-9);
    error_frames += d.error_frames;
    t_s = d.t_delivered_s;
  }
  // 40 x 216 frames of ~132 exposed bits at 1e-4: about 114 error frames.
  EXPECT_GT(error_frames, 60u);
  EXPECT_EQ(link.total_stats().error_frames, error_frames);
  EXPECT_EQ(link.can_bus_stats()->error_frames, error_frames);
  EXPECT_EQ(link.can_bus_stats()->retransmissions, error_frames);
  EXPECT_EQ(link.total_stats().messages_lost, 0u);
}

TEST(VirtualLinkCanBus, ALostFrameLosesItsMessage) {
  LinkConfig config = parse_link_spec("canfd:1M/5M");
  config.impairments = parse_impairment_spec("loss=0.01,seed=4");
  VirtualLink link(config);
  std::uint64_t lost = 0;
  double t_s = 0.0;
  for (int i = 0; i < 200; ++i) {
    const Delivery d = link.send(End::kCoprocessor, 1500, t_s);
    lost += d.lost ? 1 : 0;
    t_s = link.medium_free_at_s(End::kCoprocessor);
  }
  // 25 frames per message at 1 %: 22 % of the messages lose one (a lost FF or FC ends it early).
  EXPECT_EQ(link.total_stats().messages_lost, lost);
  EXPECT_GT(lost, 20u);
  EXPECT_LT(lost, 70u);
  EXPECT_GE(link.can_bus_stats()->frames_lost, lost);
}

TEST(VirtualLinkCanBus, ImpairmentsOnOtherLinksAreRefused) {
  LinkConfig config = parse_link_spec("uart:921600");
  config.impairments = parse_impairment_spec("ber=1e-4");
  EXPECT_THROW(VirtualLink{config}, std::invalid_argument);
  config = parse_link_spec("spi:10M");
  config.can_background = parse_can_background_spec("0x100:10:8");
  EXPECT_THROW(VirtualLink{config}, std::invalid_argument);
}

}  // namespace
}  // namespace qlio::sim_link
