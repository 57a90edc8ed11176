#include "sim_link/virtual_link.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <stdexcept>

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

}  // namespace
}  // namespace qlio::sim_link
