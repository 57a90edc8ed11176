#include "sim_link/virtual_link.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <iostream>
#include <limits>
#include <optional>
#include <stdexcept>
#include <string>
#include <vector>

namespace qlio::sim_link {
namespace {

constexpr double kEps = 1e-12;

/// Runs the link event by event until everything submitted is delivered.
std::vector<Delivery> drain(VirtualLink& link) {
  std::vector<Delivery> all;
  while (const std::optional<double> next_s = link.next_event_s()) {
    for (const Delivery& d : link.advance_to(*next_s)) all.push_back(d);
  }
  EXPECT_TRUE(link.idle());
  return all;
}

/// The delivery with this tag.
const Delivery& tagged(const std::vector<Delivery>& all, std::uint64_t tag) {
  const auto it =
      std::find_if(all.begin(), all.end(), [&](const Delivery& d) { return d.tag == tag; });
  if (it == all.end()) throw std::runtime_error("no delivery tagged " + std::to_string(tag));
  return *it;
}

TEST(VirtualLink, BackToBackMessagesDeliverInOrder) {
  VirtualLink link(parse_link_spec("can:1M"));
  // 8 B: FF + FC + CF, 3 * 135 bits at 1 Mbit/s.
  const double d = 3 * 135e-6;
  link.submit(End::kCoprocessor, 8, 0.0, 1);
  link.submit(End::kCoprocessor, 8, 0.0, 2);
  const std::vector<Delivery> all = drain(link);
  ASSERT_EQ(all.size(), 2u);
  const Delivery& first = all[0];
  const Delivery& second = all[1];
  EXPECT_EQ(first.tag, 1u);
  EXPECT_EQ(second.tag, 2u);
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
  link.submit(End::kCoprocessor, 1500, 0.0, 1);
  link.submit(End::kHost, 7, 0.0, 2);
  const std::vector<Delivery> all = drain(link);
  const Delivery& up = tagged(all, 1);
  const Delivery& down = tagged(all, 2);
  // The SF waits for the co-processor's FF (0x7E0 wins the arbitration at 0), then goes first.
  EXPECT_NEAR(down.t_start_s, 135 / 500e3, kEps);
  EXPECT_NEAR(down.t_delivered_s - down.t_start_s, 135 / 500e3, kEps);
  EXPECT_NEAR(up.t_delivered_s, (215 + 1 + 1) * 135 / 500e3, 1e-9);  // every frame, no idle
  EXPECT_DOUBLE_EQ(link.medium_free_at_s(End::kCoprocessor), link.medium_free_at_s(End::kHost));
  EXPECT_TRUE(link.shared_medium());
}

TEST(VirtualLink, SpiDirectionsShareTheTransfers) {
  VirtualLink link(parse_link_spec("spi:10M"));
  link.submit(End::kCoprocessor, 100, 0.0, 1);
  link.submit(End::kHost, 100, 0.0, 2);
  const std::vector<Delivery> all = drain(link);
  // One 206.8 us full-duplex transfer carries both (MOSI and MISO at once).
  EXPECT_NEAR(tagged(all, 1).t_delivered_s, 206.8e-6, kEps);
  EXPECT_NEAR(tagged(all, 2).t_start_s, 0.0, kEps);
  EXPECT_NEAR(tagged(all, 2).t_delivered_s, 206.8e-6, kEps);
  EXPECT_NEAR(link.utilization(206.8e-6), 1.0, kEps);  // the shared transfer counts once
  EXPECT_NEAR(link.utilization(End::kHost, 206.8e-6), 1.0, kEps);
}

TEST(VirtualLink, UartDirectionsAreIndependent) {
  VirtualLink link(parse_link_spec("uart:921600"));
  link.submit(End::kCoprocessor, 1500, 0.0, 1);
  link.submit(End::kHost, 1500, 0.0, 2);
  link.submit(End::kCoprocessor, 1500, 0.0, 3);
  const std::vector<Delivery> all = drain(link);
  const Delivery& up = tagged(all, 1);
  const Delivery& down = tagged(all, 2);
  EXPECT_DOUBLE_EQ(down.t_start_s, 0.0);
  EXPECT_DOUBLE_EQ(down.t_delivered_s, up.t_delivered_s);
  EXPECT_FALSE(link.shared_medium());
  // The same direction still queues.
  EXPECT_DOUBLE_EQ(tagged(all, 3).t_start_s, up.t_delivered_s);
}

TEST(VirtualLink, LatencyDelaysDeliveryNotTheMedium) {
  LinkConfig config = parse_link_spec("can:1M");
  config.latency_s = 1e-3;
  VirtualLink link(config);
  link.submit(End::kCoprocessor, 7, 0.0, 1);
  link.submit(End::kCoprocessor, 7, 0.0, 2);
  const std::vector<Delivery> all = drain(link);
  EXPECT_NEAR(tagged(all, 1).t_delivered_s, 135e-6 + 1e-3, kEps);
  EXPECT_NEAR(tagged(all, 2).t_start_s, 135e-6, kEps);
}

TEST(VirtualLink, FrameGapReservesTheMedium) {
  LinkConfig config = parse_link_spec("uart:921600");
  config.frame_gap_s = 50e-6;
  VirtualLink link(config);
  link.submit(End::kCoprocessor, 10, 0.0, 1);
  link.submit(End::kCoprocessor, 10, 0.0, 2);
  const std::vector<Delivery> all = drain(link);
  EXPECT_NEAR(tagged(all, 1).t_delivered_s, 160 / 921600.0, kEps);
  EXPECT_NEAR(tagged(all, 2).t_start_s, tagged(all, 1).t_delivered_s + 50e-6, kEps);
}

TEST(VirtualLink, IdealDeliversAtOnce) {
  LinkConfig config = parse_link_spec("ideal");
  config.latency_s = 2e-3;
  VirtualLink link(config);
  link.submit(End::kCoprocessor, 1 << 20, 5.0, 1);
  link.submit(End::kCoprocessor, 1 << 20, 5.0, 2);
  const std::vector<Delivery> all = drain(link);
  const Delivery& a = tagged(all, 1);
  const Delivery& b = tagged(all, 2);
  EXPECT_DOUBLE_EQ(a.t_start_s, 5.0);
  EXPECT_DOUBLE_EQ(a.t_delivered_s, 5.002);
  EXPECT_DOUBLE_EQ(b.t_start_s, 5.0);
  EXPECT_EQ(a.wire_bits, 8u << 20);
  EXPECT_DOUBLE_EQ(link.utilization(1.0), 0.0);
}

TEST(VirtualLink, StatisticsPerDirectionAndTotal) {
  VirtualLink link(parse_link_spec("can:500k"));
  link.submit(End::kCoprocessor, 1500, 0.0);
  link.submit(End::kCoprocessor, 7, 0.0);
  link.submit(End::kHost, 8, 0.0);
  drain(link);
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
  // Everything was back to back from 0 (interleaved): the bus was busy until the last delivery.
  EXPECT_NEAR(link.medium_free_at_s(End::kHost), total.busy_s, kEps);

  link.reset();
  EXPECT_EQ(link.total_stats().messages, 0u);
  EXPECT_EQ(link.medium_free_at_s(End::kHost), 0.0);
  EXPECT_EQ(link.now_s(), 0.0);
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
  EXPECT_THROW(link.submit(End::kHost, 0, 0.0), std::invalid_argument);
  EXPECT_TRUE(link.idle());
  EXPECT_EQ(link.total_stats().messages, 0u);
  // Submissions before the link's current time are refused, naming both times.
  link.advance_to(1.25);
  try {
    link.submit(End::kHost, 10, 0.5);
    ADD_FAILURE() << "a submission in the past was accepted";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("0.5"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("1.25"), std::string::npos) << e.what();
  }
  EXPECT_THROW(link.advance_to(1.0), std::invalid_argument);
  // send() is for a lone message: not while others are in flight.
  link.submit(End::kHost, 10, 2.0);
  EXPECT_THROW(link.send(End::kCoprocessor, 10, 2.0), std::logic_error);
  LinkConfig bad = parse_link_spec("can:1M");
  bad.bitrate_bps = 0;
  EXPECT_THROW(VirtualLink{bad}, std::invalid_argument);
  EXPECT_EQ(other(End::kHost), End::kCoprocessor);
  EXPECT_EQ(other(End::kCoprocessor), End::kHost);
}

TEST(VirtualLink, IsDeterministic) {
  const auto run = [] {
    VirtualLink link(parse_link_spec("canfd:1M/5M"));
    for (int i = 0; i < 100; ++i) {
      link.submit(i % 3 == 0 ? End::kHost : End::kCoprocessor, 17 + 97 * i, 1e-4 * i, i);
    }
    std::vector<double> times;
    for (const Delivery& d : drain(link)) times.push_back(d.t_delivered_s);
    return times;
  };
  const std::vector<double> a = run();
  EXPECT_EQ(a.size(), 100u);
  EXPECT_EQ(a, run());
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

TEST(VirtualLinkCanBus, ALostFirstFrameHoldsTheSenderForNBs) {
  // Every frame lost: the FF of the first 1500 B message never reaches the receiver, so no FC
  // comes; its sender gives it up N_Bs after the FF crossed and only then starts the next
  // message. A lost SF awaits no FC: the next message follows at once.
  LinkConfig config = parse_link_spec("can:500k");
  config.impairments = parse_impairment_spec("loss=1");
  config.isotp.n_bs_timeout_s = 0.25;
  const double frame_s =
      static_cast<double>(can_frame_bits(8, false, Stuffing::kWorstCase)) / 500e3;
  {
    VirtualLink link(config);
    link.submit(End::kCoprocessor, 1500, 0.0, 1);
    link.submit(End::kCoprocessor, 1500, 0.0, 2);
    const std::vector<Delivery> all = drain(link);
    ASSERT_EQ(all.size(), 2u);
    EXPECT_TRUE(tagged(all, 1).lost);
    EXPECT_EQ(tagged(all, 1).frames, 1u);  // the FF only
    EXPECT_NEAR(tagged(all, 2).t_start_s, frame_s + 0.25, 1e-9);
  }
  {
    VirtualLink link(config);
    link.submit(End::kCoprocessor, 7, 0.0, 1);
    link.submit(End::kCoprocessor, 7, 0.0, 2);
    const std::vector<Delivery> all = drain(link);
    ASSERT_EQ(all.size(), 2u);
    EXPECT_NEAR(tagged(all, 2).t_start_s, frame_s, 1e-9);
  }
}

TEST(VirtualLinkImpairments, WhatALinkCannotHaveIsRefusedByName) {
  const auto message = [](LinkConfig config) {
    try {
      VirtualLink link(config);
    } catch (const std::invalid_argument& e) {
      return std::string(e.what());
    }
    return std::string("accepted");
  };
  LinkConfig config = parse_link_spec("uart:921600");
  config.impairments = parse_impairment_spec("ber=1e-4,loss=0.01,delay=1ms,jitter=200us");
  EXPECT_EQ(message(config), "accepted");
  config = parse_link_spec("spi:10M");
  config.impairments = parse_impairment_spec("ber=1e-4,loss=0.01");
  EXPECT_EQ(message(config), "accepted");
  config.impairments = parse_impairment_spec("loss=0.01,jitter=200us");
  EXPECT_NE(message(config).find("delay/jitter impairments are not modelled on SPI"),
            std::string::npos)
      << message(config);
  config = parse_link_spec("ideal");
  config.impairments = parse_impairment_spec("loss=0.01");
  EXPECT_NE(message(config).find("ideal link has no impairments"), std::string::npos);
  for (const char* spec : {"spi:10M", "uart:921600"}) {
    config = parse_link_spec(spec);
    config.can_background = parse_can_background_spec("0x100:10:8");
    EXPECT_NE(message(config).find("background traffic is modelled on CAN"), std::string::npos)
        << spec;
  }
}

/// The link's deliveries of `n` messages of `bytes`, each sent alone when the medium is free,
/// alternately from the co-processor and the host.
std::vector<Delivery> send_alone(VirtualLink& link, int n, std::size_t bytes) {
  std::vector<Delivery> all;
  double t_s = 0.0;
  for (int i = 0; i < n; ++i) {
    const End from = i % 2 == 0 ? End::kCoprocessor : End::kHost;
    all.push_back(link.send(from, bytes, t_s));
    t_s = std::max(all.back().t_delivered_s, link.medium_free_at_s(from));
  }
  return all;
}

/// |observed - expected| of a binomial rate over n trials, in standard deviations.
double sigmas(std::size_t hits, std::size_t n, double p) {
  return std::abs(static_cast<double>(hits) / static_cast<double>(n) - p) /
         std::sqrt(p * (1.0 - p) / static_cast<double>(n));
}

TEST(VirtualLinkImpairments, UartLosesAFrameAtTheLossRateOrItsBitErrorRate) {
  // One UART frame per message: COBS(1500 B + CRC) + delimiter bytes, each exposing 8 data bits.
  // Lost with P = 1 - (1 - p)(1 - ber)^(8 bytes), analytically; the timing stays the model's.
  LinkConfig config = parse_link_spec("uart:921600");
  config.impairments = parse_impairment_spec("loss=0.03,ber=4e-6,seed=11");
  const MessageTiming timing = message_timing(config, 1500);
  const double p = 1.0 - (1.0 - 0.03) * std::pow(1.0 - 4e-6, 8.0 * timing.data_bytes);
  constexpr int kMessages = 6000;
  VirtualLink link(config);
  const std::vector<Delivery> all = send_alone(link, kMessages, 1500);
  std::size_t lost = 0;
  std::array<std::size_t, 2> lost_from{};
  for (const Delivery& d : all) {
    EXPECT_NEAR(d.t_delivered_s - d.t_start_s, timing.delivery_s, 1e-9);
    EXPECT_EQ(d.wire_bits, timing.wire_bits);
    lost += d.lost;
    lost_from[d.from == End::kCoprocessor ? 0 : 1] += d.lost;
  }
  EXPECT_LT(sigmas(lost, kMessages, p), 4.0) << lost << " of " << kMessages << ", p " << p;
  EXPECT_EQ(link.total_stats().messages_lost, lost);
  // Each direction draws from its own generator (seed, seed + 1): both lose at the rate.
  for (const std::size_t l : lost_from) EXPECT_LT(sigmas(l, kMessages / 2, p), 4.0) << l;
  // The same seed gives the same losses.
  VirtualLink again(config);
  const std::vector<Delivery> repeat = send_alone(again, kMessages, 1500);
  for (int i = 0; i < kMessages; ++i) ASSERT_EQ(repeat[i].lost, all[i].lost) << i;
  std::cout << "[ measured ] uart:921600 loss=0.03,ber=4e-6, 1500 B: " << lost << " of "
            << kMessages << " lost (analytic " << p * kMessages << ")\n";
}

TEST(VirtualLinkImpairments, UartDelayAndJitterDelayTheDeliveryInOrderNotTheMedium) {
  LinkConfig config = parse_link_spec("uart:921600");
  config.impairments = parse_impairment_spec("delay=2ms,jitter=1ms,seed=3");
  // 1500 B take 16 ms on the wire, longer than the jitter's 2 ms span: the uniform delay
  // U(1 ms, 3 ms) is seen whole (mean 2 ms, sd 1/sqrt(3) ms).
  {
    const MessageTiming timing = message_timing(config, 1500);
    VirtualLink link(config);
    double sum_s = 0.0, min_s = 1.0, max_s = 0.0;
    double t_s = 0.0;
    constexpr int kMessages = 400;
    for (int i = 0; i < kMessages; ++i) {
      link.submit(End::kCoprocessor, 1500, t_s, i);
      t_s += timing.occupancy_s;
    }
    const std::vector<Delivery> all = drain(link);
    ASSERT_EQ(all.size(), static_cast<std::size_t>(kMessages));
    for (std::size_t i = 0; i < all.size(); ++i) {
      EXPECT_EQ(all[i].tag, i);  // in order
      // Back to back: the delay held no medium.
      EXPECT_NEAR(all[i].t_start_s, static_cast<double>(i) * timing.occupancy_s, 1e-9);
      const double extra_s = all[i].t_delivered_s - all[i].t_start_s - timing.delivery_s;
      EXPECT_FALSE(all[i].lost);
      sum_s += extra_s;
      min_s = std::min(min_s, extra_s);
      max_s = std::max(max_s, extra_s);
    }
    EXPECT_NEAR(sum_s / kMessages, 2e-3, 4 * 0.577e-3 / std::sqrt(kMessages));
    EXPECT_GE(min_s, 1e-3 - 1e-12);
    EXPECT_LE(max_s, 3e-3 + 1e-12);
    EXPECT_LT(min_s, 1.1e-3);
    EXPECT_GT(max_s, 2.9e-3);
  }
  // 10 B take 0.2 ms, less than the span: a frame never overtakes the one before it (each
  // delivered at max(its own delay, the previous delivery), as link::UartBridge writes them).
  {
    config.impairments = parse_impairment_spec("delay=2ms,jitter=1ms,seed=3");
    VirtualLink link(config);
    for (int i = 0; i < 200; ++i) link.submit(End::kHost, 10, 0.0, i);
    const std::vector<Delivery> all = drain(link);
    std::size_t held = 0;
    for (std::size_t i = 0; i < all.size(); ++i) {
      EXPECT_EQ(all[i].tag, i);
      if (i > 0) {
        EXPECT_GE(all[i].t_delivered_s, all[i - 1].t_delivered_s);
        held += all[i].t_delivered_s == all[i - 1].t_delivered_s;
      }
    }
    EXPECT_GT(held, 20u);  // many would have overtaken
  }
}

TEST(VirtualLinkImpairments, SpiLosesAMessageWhenATransferOfItIsLostOrHit) {
  // 1500 B: 7 transfers of 256 B (248 B payload each). A message is lost when any of its
  // transfers is: P = 1 - ((1 - p)(1 - ber)^(8 x 256))^7, analytically. A lost message still
  // takes its transfers (the sender does not know), so the timing stays the model's.
  LinkConfig config = parse_link_spec("spi:10M");
  config.impairments = parse_impairment_spec("loss=0.005,ber=2e-6,seed=9");
  const MessageTiming timing = message_timing(config, 1500);
  ASSERT_EQ(timing.frames, 7u);
  const double transfer_ok = (1.0 - 0.005) * std::pow(1.0 - 2e-6, 8.0 * 256);
  const double p = 1.0 - std::pow(transfer_ok, 7.0);
  constexpr int kMessages = 4000;
  VirtualLink link(config);
  const std::vector<Delivery> all = send_alone(link, kMessages, 1500);
  std::size_t lost = 0;
  for (const Delivery& d : all) {
    EXPECT_NEAR(d.t_delivered_s - d.t_start_s, timing.delivery_s, 1e-9);
    EXPECT_EQ(d.frames, 7u);
    lost += d.lost;
  }
  EXPECT_LT(sigmas(lost, kMessages, p), 4.0) << lost << " of " << kMessages << ", p " << p;
  EXPECT_EQ(link.total_stats().messages_lost, lost);
  // A one-transfer message is lost at the per-transfer rate.
  VirtualLink small(config);
  std::size_t small_lost = 0;
  for (const Delivery& d : send_alone(small, kMessages, 100)) small_lost += d.lost;
  EXPECT_LT(sigmas(small_lost, kMessages, 1.0 - transfer_ok), 4.0) << small_lost;
  std::cout << "[ measured ] spi:10M loss=0.005,ber=2e-6: 1500 B " << lost << " of " << kMessages
            << " lost (analytic " << p * kMessages << "), 100 B " << small_lost << " (analytic "
            << (1.0 - transfer_ok) * kMessages << ")\n";
}

TEST(VirtualLinkImpairments, SpiDirectionsSharingATransferAreHitIndependently) {
  // Both ends' messages ride the same transfers, MOSI and MISO each with its own loss draws: a
  // transfer lost for one direction is not lost for the other, so the two directions' losses
  // are uncorrelated (here: the joint loss rate is the product of the two).
  LinkConfig config = parse_link_spec("spi:10M");
  config.impairments = parse_impairment_spec("loss=0.2,seed=2");
  VirtualLink link(config);
  constexpr int kPairs = 4000;
  double t_s = 0.0;
  for (int i = 0; i < kPairs; ++i) {
    link.submit(End::kCoprocessor, 100, t_s, 2 * i);
    link.submit(End::kHost, 100, t_s, 2 * i + 1);
    t_s += 1e-3;
  }
  const std::vector<Delivery> all = drain(link);
  ASSERT_EQ(all.size(), 2u * kPairs);
  std::vector<bool> lost(2 * kPairs);
  for (const Delivery& d : all) {
    lost[d.tag] = d.lost;
    EXPECT_EQ(d.frames, 1u);
  }
  std::size_t up = 0, down = 0, both = 0;
  for (int i = 0; i < kPairs; ++i) {
    up += lost[2 * i];
    down += lost[2 * i + 1];
    both += lost[2 * i] && lost[2 * i + 1];
  }
  EXPECT_LT(sigmas(up, kPairs, 0.2), 4.0) << up;
  EXPECT_LT(sigmas(down, kPairs, 0.2), 4.0) << down;
  EXPECT_LT(sigmas(both, kPairs, 0.04), 4.0) << both;
}

// ---- event-driven: messages interleave, out-of-order submissions ------------------------------

// A POSE_RESPONSE: the 8-byte protocol header and its 128-byte body (protocol/messages.hpp).
constexpr std::size_t kPoseResponseBytes = 8 + 128;

/// A 1500 B co-processor message and a POSE_RESPONSE-sized host message submitted at once
/// (tags 1 and 2), run to the end: the deliveries and every frame on the bus.
struct Crossing {
  std::vector<Delivery> deliveries;
  std::vector<CanTransmission> frames;
};

Crossing cross_at_once(const LinkConfig& config) {
  VirtualLink link(config);
  link.record_can_frames(true);
  link.submit(End::kCoprocessor, 1500, 0.0, 1);
  link.submit(End::kHost, kPoseResponseBytes, 0.0, 2);
  Crossing c;
  c.deliveries = drain(link);
  c.frames = link.take_can_frames();
  return c;
}

TEST(VirtualLinkEvents, OppositeMessagesInterleaveFrameByFrameOnCan) {
  // A transmit window of 1: each end hands the bus one frame at a time, the next once it has
  // seen the previous one cross.
  LinkConfig config = parse_link_spec("can:500k");
  config.isotp.tx_window_frames = 1;
  const MessageTiming up_alone = message_timing(config, 1500);
  const MessageTiming down_alone = message_timing(config, kPoseResponseBytes);
  VirtualLink link(config);
  link.record_can_frames(true);
  link.submit(End::kCoprocessor, 1500, 0.0, 1);
  link.submit(End::kHost, kPoseResponseBytes, 0.0, 2);
  const std::vector<Delivery> all = drain(link);
  ASSERT_EQ(all.size(), 2u);
  const Delivery& up = tagged(all, 1);
  const Delivery& down = tagged(all, 2);
  // The framing is the lone message's.
  for (const auto& [d, alone] : {std::pair{up, up_alone}, std::pair{down, down_alone}}) {
    EXPECT_EQ(d.frames, alone.frames);
    EXPECT_EQ(d.fc_frames, alone.fc_frames);
    EXPECT_EQ(d.wire_bits, alone.wire_bits);
    EXPECT_EQ(d.data_bytes, alone.data_bytes);
  }
  // The host's message shares the bus instead of waiting for the whole 1500 bytes: each of its
  // frames waits for at most one co-processor frame.
  EXPECT_EQ(all[0].tag, 2u);
  EXPECT_LT(down.t_delivered_s, up_alone.delivery_s / 4);
  EXPECT_LE(down.t_delivered_s,
            down_alone.delivery_s + up_alone.delivery_s / static_cast<double>(up.frames) *
                                        static_cast<double>(down.frames + down.fc_frames + 1));
  // The bus never idles: the last delivery is the sum of every frame's time (frame-time model).
  EXPECT_NEAR(up.t_delivered_s, up_alone.wire_time_s + down_alone.wire_time_s, 1e-9);

  const std::vector<CanTransmission> frames = link.take_can_frames();
  ASSERT_EQ(frames.size(), up.frames + up.fc_frames + down.frames + down.fc_frames);
  const CanBusConfig bus = can_bus_config(config);
  double wire_s = 0.0;
  std::size_t cop_id_frames = 0, host_between = 0;
  for (std::size_t i = 0; i < frames.size(); ++i) {
    const CanTransmission& tx = frames[i];
    wire_s += can_bus_frame_duration_s(bus, tx.frame);
    cop_id_frames += tx.frame.id == config.isotp.coprocessor_tx_id;
    if (i > 0) {
      EXPECT_NEAR(tx.t_start_s, frames[i - 1].t_end_s, 1e-9) << "frame " << i;
    }
    // Arbitration: a frame already waiting when this one started (an end hands its next frame
    // to the bus when it has seen its previous one cross, so not before) has a higher id.
    for (std::size_t j = i + 1; j < frames.size(); ++j) {
      if (frames[j].t_ready_s < tx.t_start_s && frames[j].node != tx.node) {
        EXPECT_GT(frames[j].frame.id, tx.frame.id) << "frames " << i << ", " << j;
      }
    }
    host_between += tx.frame.id == config.isotp.host_tx_id && i > 0 && i + 1 < frames.size();
  }
  EXPECT_NEAR(wire_s, up.t_delivered_s, 1e-9);
  // 0x7E0: the co-processor's data frames and its FC for the host's message; 0x7E8 the rest.
  EXPECT_EQ(cop_id_frames, up_alone.frames + down_alone.fc_frames);
  // Both FFs were ready at 0: the lower id (the co-processor's 0x7E0) went first.
  ASSERT_GE(frames.size(), 2u);
  EXPECT_EQ(frames[0].t_ready_s, 0.0);
  EXPECT_EQ(frames[1].t_ready_s, 0.0);
  EXPECT_EQ(frames[0].frame.id, config.isotp.coprocessor_tx_id);
  EXPECT_EQ(frames[1].frame.id, config.isotp.host_tx_id);
  // Every host-id frame went between the co-processor's first and last.
  EXPECT_EQ(host_between, down_alone.frames + up_alone.fc_frames);
  EXPECT_NEAR(link.total_stats().busy_s, up.t_delivered_s, 1e-9);
}

TEST(VirtualLinkEvents, WithTheWindowTheLowerIdQueuesItsConsecutiveFramesAhead) {
  // The default window of 32 frames (the real-time client's), can:500k, both messages submitted
  // at 0: the co-processor's 1500 bytes (0x7E0: FF + 214 CFs) and the host's 136 (0x7E8: FF + 19
  // CFs). The oracle, from the frame-time model and the bus rules (a FIFO per node, only heads
  // arbitrate, the lower id wins, a write completes once fewer than 32 of the node's frames wait):
  // every frame is 8 bytes (padding), d = can_bus_frame_duration_s, the bus never idles, so
  // frame i starts at i d, in this order:
  //   0 C FF  (both FFs ready at 0: 0x7E0 wins)
  //   1 H FF  (H writes its FC for C's message at d, when C's FF was delivered: behind its FF)
  //   2 H FC  (queued since d; C's FC for H's message is written at 2 d, when H's FF crossed)
  //   3 C FC  (C writes its CFs at 3 d, when H's FC was delivered: 31 of them, its FC being
  //            the 32nd frame waiting, the 32nd CF at 4 d when the FC crossed, then one per
  //            crossing)
  //   4 .. 217   C's 214 CFs (H's CFs, written at 4 d, lose every arbitration: C's head is
  //              always a CF until its window drains at the last one)
  //   218 .. 236 H's 19 CFs
  LinkConfig config = parse_link_spec("can:500k");
  ASSERT_EQ(config.isotp.tx_window_frames, 32u);
  const CanBusConfig bus = can_bus_config(config);
  CanBusFrame eight;
  eight.len = 8;
  eight.id = config.isotp.coprocessor_tx_id;
  const double d = can_bus_frame_duration_s(bus, eight);
  const std::size_t up_cfs = plan_isotp(1500, 8, true).data_frames() - 1;
  const std::size_t down_cfs = plan_isotp(kPoseResponseBytes, 8, true).data_frames() - 1;
  ASSERT_EQ(up_cfs, 214u);   // ceil((1500 - 6) / 7)
  ASSERT_EQ(down_cfs, 19u);  // ceil((136 - 6) / 7)
  struct Expected {
    std::size_t node;
    std::uint32_t id;
    double t_ready_s;
  };
  const std::uint32_t c_id = config.isotp.coprocessor_tx_id, h_id = config.isotp.host_tx_id;
  std::vector<Expected> expected = {{0, c_id, 0.0}, {1, h_id, 0.0}, {1, h_id, d}, {0, c_id, 2 * d}};
  for (std::size_t k = 1; k <= up_cfs; ++k) {
    // CF k (from 1) is written at 3 d while the window has room, else when the frame 32 places
    // ahead of it in the node's FIFO (the FC is place 0, CF j place j) crossed: at (k - 28) d.
    expected.push_back({0, c_id, k <= 31 ? 3 * d : static_cast<double>(k - 28) * d});
  }
  for (std::size_t k = 1; k <= down_cfs; ++k) expected.push_back({1, h_id, 4 * d});

  const auto [all, frames] = cross_at_once(config);
  ASSERT_EQ(frames.size(), expected.size());
  for (std::size_t i = 0; i < frames.size(); ++i) {
    SCOPED_TRACE("frame " + std::to_string(i));
    EXPECT_EQ(frames[i].node, expected[i].node);
    EXPECT_EQ(frames[i].frame.id, expected[i].id);
    EXPECT_NEAR(frames[i].t_ready_s, expected[i].t_ready_s, 1e-9);
    EXPECT_NEAR(frames[i].t_start_s, static_cast<double>(i) * d, 1e-9);
    EXPECT_NEAR(frames[i].t_end_s, static_cast<double>(i + 1) * d, 1e-9);
  }
  // The window: never more than 32 of a node's frames written and not yet crossed, and the
  // co-processor reaches it.
  std::size_t most = 0;
  for (const CanTransmission& at : frames) {
    std::size_t waiting = 0;
    for (const CanTransmission& tx : frames) {
      waiting += tx.node == 0 && tx.t_ready_s <= at.t_start_s && tx.t_end_s > at.t_start_s;
    }
    most = std::max(most, waiting);
  }
  EXPECT_EQ(most, 32u);
  const Delivery& up = tagged(all, 1);
  const Delivery& down = tagged(all, 2);
  EXPECT_NEAR(up.t_delivered_s, static_cast<double>(4 + up_cfs) * d, 1e-9);
  EXPECT_NEAR(down.t_delivered_s, static_cast<double>(expected.size()) * d, 1e-9);
  EXPECT_EQ(all[0].tag, 1u);  // the host's message now waits for the whole 1500 bytes
  const double waited_s =
      down.t_delivered_s - message_timing(config, kPoseResponseBytes).delivery_s;
  std::cout << "[ measured ] can:500k, window 32: the host's 136 B delivered at "
            << down.t_delivered_s * 1e3 << " ms, " << waited_s * 1e3
            << " ms behind the co-processor's 1500 B (delivered at " << up.t_delivered_s * 1e3
            << " ms)\n";

  // The window must hold at least one frame.
  config.isotp.tx_window_frames = 0;
  EXPECT_THROW(VirtualLink{config}, std::invalid_argument);
}

TEST(VirtualLinkEvents, TheLowerIdWinsTheArbitration) {
  // The same two messages with the host's id below the co-processor's: the host's FF goes first.
  LinkConfig config = parse_link_spec("can:500k");
  config.isotp.host_tx_id = 0x700;
  const auto [all, frames] = cross_at_once(config);
  ASSERT_GE(frames.size(), 2u);
  EXPECT_EQ(frames[0].frame.id, 0x700u);
  EXPECT_EQ(frames[0].node, 1u);  // the host's node
  EXPECT_EQ(frames[1].frame.id, config.isotp.coprocessor_tx_id);
  EXPECT_EQ(tagged(all, 2).t_start_s, 0.0);
  EXPECT_NEAR(tagged(all, 1).t_start_s, frames[0].t_end_s, kEps);

  // Background frames (0x100 every ms) hold the bus while both ends have a frame waiting: when
  // it frees, the waiting frames go by id, whichever end or node they come from.
  LinkConfig busy = parse_link_spec("can:500k");
  busy.can_background = parse_can_background_spec("0x100:1:8");
  VirtualLink loaded(busy);
  loaded.record_can_frames(true);
  loaded.submit(End::kCoprocessor, 1500, 0.0, 1);
  loaded.submit(End::kHost, kPoseResponseBytes, 0.0, 2);
  drain(loaded);
  const std::vector<CanTransmission> trace = loaded.take_can_frames();
  std::size_t contests = 0;
  for (std::size_t i = 0; i < trace.size(); ++i) {
    for (std::size_t j = i + 1; j < trace.size(); ++j) {
      // Only the head of each node's FIFO competes: frames of other nodes.
      if (trace[j].t_ready_s < trace[i].t_start_s && trace[j].node != trace[i].node) {
        ++contests;
        EXPECT_GT(trace[j].frame.id, trace[i].frame.id) << "frames " << i << ", " << j;
      }
    }
  }
  EXPECT_GT(contests, 10u);
}

TEST(VirtualLinkEvents, SpiOppositeMessagesShareTheTransfers) {
  const LinkConfig config = parse_link_spec("spi:10M");
  const MessageTiming alone = message_timing(config, 1500);
  for (const End from : {End::kCoprocessor, End::kHost}) {
    VirtualLink link(config);
    const Delivery d = link.send(from, 1500, 0.25);
    EXPECT_EQ(d.t_start_s, 0.25);
    EXPECT_EQ(d.t_delivered_s, 0.25 + alone.delivery_s);
    EXPECT_EQ(link.medium_free_at_s(from), 0.25 + alone.occupancy_s);
    EXPECT_EQ(d.frames, alone.frames);
    EXPECT_EQ(d.wire_bits, alone.wire_bits);
    EXPECT_EQ(d.data_bytes, alone.data_bytes);
    EXPECT_EQ(link.stats(from).busy_s, alone.wire_time_s);
  }
  VirtualLink link(config);
  link.submit(End::kCoprocessor, 1500, 0.0, 1);
  link.submit(End::kHost, 1500, 0.0, 2);
  const std::vector<Delivery> all = drain(link);
  // Both ride the same transfers: together they take the time of one.
  EXPECT_EQ(tagged(all, 1).t_delivered_s, alone.delivery_s);
  EXPECT_EQ(tagged(all, 2).t_delivered_s, alone.delivery_s);
  EXPECT_EQ(link.total_stats().wire_bits, 2 * alone.wire_bits);  // MOSI and MISO
  EXPECT_NEAR(link.utilization(alone.delivery_s), alone.wire_time_s / alone.delivery_s, kEps);

  // A short message in the other direction rides the first transfer; one ready later joins the
  // burst at the next transfer.
  const double transfer_s = spi_transfer_duration_s(config.spi, config.bitrate_bps);
  link.reset();
  link.submit(End::kCoprocessor, 1500, 0.0, 1);
  link.submit(End::kHost, 100, 0.0, 2);
  link.submit(End::kHost, 100, transfer_s / 2, 3);
  const std::vector<Delivery> mixed = drain(link);
  EXPECT_EQ(mixed[0].tag, 2u);
  EXPECT_NEAR(tagged(mixed, 2).t_delivered_s, transfer_s, kEps);
  EXPECT_NEAR(tagged(mixed, 3).t_start_s, transfer_s + config.spi.gap_s, kEps);
  EXPECT_NEAR(tagged(mixed, 3).t_delivered_s, 2 * transfer_s + config.spi.gap_s, kEps);
  EXPECT_EQ(tagged(mixed, 1).t_delivered_s, alone.delivery_s);
}

TEST(VirtualLinkEvents, OutOfOrderSubmissionsAreServedInTimeOrder) {
  for (const char* spec : {"can:1M", "canfd:1M/5M", "uart:921600", "spi:10M", "ideal"}) {
    SCOPED_TRACE(spec);
    const LinkConfig config = parse_link_spec(spec);
    const MessageTiming timing = message_timing(config, 200);
    VirtualLink link(config);
    // Call order: late, then early, on the same end; then the other end, earliest of all.
    link.submit(End::kCoprocessor, 200, 0.5, 1);
    link.submit(End::kCoprocessor, 200, 0.2, 2);
    link.submit(End::kHost, 200, 0.1, 3);
    const std::vector<Delivery> all = drain(link);
    ASSERT_EQ(all.size(), 3u);
    EXPECT_EQ(all[0].tag, 3u);
    EXPECT_EQ(all[1].tag, 2u);
    EXPECT_EQ(all[2].tag, 1u);
    for (const Delivery& d : all) {
      // Each started when ready (the link was idle then) and took its lone time.
      EXPECT_EQ(d.t_start_s, d.t_ready_s);
      EXPECT_NEAR(d.t_delivered_s - d.t_start_s, timing.delivery_s, 1e-12);
    }
    EXPECT_EQ(tagged(all, 1).t_ready_s, 0.5);

    // Submitted while the link is running, for the future: it waits for its time.
    link.reset();
    link.submit(End::kHost, 200, 0.0, 4);
    ASSERT_TRUE(link.advance_to(1e-6).empty() || config.kind == LinkKind::kIdeal);
    link.submit(End::kHost, 200, 0.3, 5);
    link.submit(End::kHost, 200, 1e-6, 6);
    const std::vector<Delivery> later = drain(link);
    const Delivery& early = tagged(later, 6);
    EXPECT_GE(early.t_start_s, 1e-6);
    EXPECT_LT(early.t_delivered_s, tagged(later, 5).t_start_s);
    EXPECT_EQ(tagged(later, 5).t_start_s, 0.3);
  }
}

TEST(VirtualLinkEvents, NextEventWalksTheFramesAndDeliveriesComeAtTheirTime) {
  // can:1M, 8 bytes: FF, FC, CF of 135 us each. next_event_s steps through the frames; the
  // delivery comes back only from the advance that reaches its time.
  VirtualLink link(parse_link_spec("can:1M"));
  EXPECT_FALSE(link.next_event_s().has_value());
  link.submit(End::kCoprocessor, 8, 1.0, 7);
  std::vector<double> events;
  std::vector<Delivery> got;
  while (const std::optional<double> next_s = link.next_event_s()) {
    events.push_back(*next_s);
    const std::vector<Delivery> d = link.advance_to(*next_s);
    got.insert(got.end(), d.begin(), d.end());
    if (got.empty()) {
      EXPECT_LT(*next_s, 1.0 + 3 * 135e-6 - kEps);
    }
  }
  ASSERT_EQ(got.size(), 1u);
  EXPECT_EQ(got[0].tag, 7u);
  EXPECT_NEAR(got[0].t_delivered_s, 1.0 + 3 * 135e-6, kEps);
  EXPECT_EQ(events.front(), 1.0);
  EXPECT_TRUE(std::is_sorted(events.begin(), events.end()));
  EXPECT_GE(events.size(), 4u);  // the message start and at least each frame's end
  EXPECT_EQ(link.now_s(), got[0].t_delivered_s);
}

}  // namespace
}  // namespace qlio::sim_link
