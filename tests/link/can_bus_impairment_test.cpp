// CAN impairments and background traffic on the real-time userspace CAN bus (the server runs
// sim_link::CanBusModel on the steady clock), and the real-time bus against the virtual-time link
// that runs the same model: one model, two clocks.

#include <fmt/format.h>
#include <gtest/gtest.h>

#include <algorithm>
#include <boost/asio/io_context.hpp>
#include <chrono>
#include <cstddef>
#include <cstdint>
#include <iostream>
#include <optional>
#include <string>
#include <system_error>
#include <utility>
#include <vector>

#include "link/can_bus_client.hpp"
#include "link/can_bus_server.hpp"
#include "link/isotp_transport.hpp"
#include "sim_link/can_bus_model.hpp"
#include "sim_link/frame_timing.hpp"
#include "sim_link/impairments.hpp"
#include "sim_link/link_config.hpp"
#include "sim_link/virtual_link.hpp"
#include "tests/link/can_bus_test_util.hpp"
#include "tests/link/transport_test_util.hpp"

namespace qlio::link {
namespace {

using namespace std::chrono_literals;

IsoTpConfig endpoint(bool swap, double timeout_s = 0.05, bool fd = false) {
  IsoTpConfig config = test::daemon_isotp_config(!swap, fd);
  config.n_bs_timeout_s = timeout_s;  // a lost FF or FC: the sender gives up (short: quickly)
  config.n_cr_timeout_s = timeout_s;  // a lost last CF: so does the receiver
  return config;
}

/// A bus server and two ISO-TP ends (a: the co-processor's ids, b: the host's; CAN FD on an FD
/// bus) on one io_context (the server shares the nodes' thread, as
/// in can_bus_isotp_test: no thread wake-ups between the frames of a message).
struct IsoTpBus {
  explicit IsoTpBus(const sim_link::CanBusConfig& bus, double timeout_s = 0.05)
      : server(io,
               [&] {
                 CanBusServerConfig config;
                 config.socket_path = test::unique_socket_path();
                 config.bus = bus;
                 return config;
               }()),
        channel_a(io,
                  CanBusClientConfig{.socket_path = server.socket_path(), .fd_capable = bus.fd}),
        channel_b(io,
                  CanBusClientConfig{.socket_path = server.socket_path(), .fd_capable = bus.fd}),
        a(io, channel_a, endpoint(false, timeout_s, bus.fd)),
        b(io, channel_b, endpoint(true, timeout_s, bus.fd)) {
    server.set_capture_hook([this](const CanBusServerRecord& r) { records.push_back(r); });
  }

  boost::asio::io_context io;
  CanBusServer server;
  CanBusClientChannel channel_a, channel_b;
  IsoTpTransport a, b;
  std::vector<CanBusServerRecord> records;
};

sim_link::CanBusConfig bus_with(const char* link_spec, const char* impair,
                                const char* background = "none") {
  sim_link::CanBusConfig bus = sim_link::can_bus_config(sim_link::parse_link_spec(link_spec));
  bus.impairments = sim_link::parse_impairment_spec(impair);
  bus.background = sim_link::parse_can_background_spec(background);
  return bus;
}

TEST(CanBusImpairments, AtBer1e4NothingCorruptedIsDeliveredAndEveryErrorFrameIsCounted) {
  // 12 messages of 1500 bytes (216 frames each with the FC) at BER 1e-4: each 135-bit frame is hit
  // with 1.3 %, about 34 error frames, each followed by a retransmission.
  IsoTpBus t(bus_with("can:500k", "ber=1e-4,seed=17"), 1.0);
  constexpr std::size_t kMessages = 12, kBytes = 1500;
  std::vector<Bytes> sent, received;
  std::vector<std::error_code> errors, send_errors;
  test::receive_n(t.b, kMessages, received, errors);
  for (std::size_t m = 0; m < kMessages; ++m) {  // one at a time, as the daemons send
    sent.push_back(test::pattern(kBytes, static_cast<uint32_t>(m + 3)));
    bool done = false;
    t.a.async_send(sent.back(), [&](std::error_code ec) {
      done = true;
      if (ec) send_errors.push_back(ec);
    });
    ASSERT_TRUE(test::run_until(
        t.io, [&] { return done; }, 5s));
  }
  ASSERT_TRUE(test::run_until(
      t.io, [&] { return received.size() + errors.size() >= kMessages; }, 5s));
  ASSERT_TRUE(test::run_until(t.io, [&] { return t.a.stats().messages_sent == kMessages; }));
  EXPECT_TRUE(errors.empty());
  EXPECT_TRUE(send_errors.empty()) << send_errors[0].message();
  ASSERT_EQ(received.size(), kMessages)
      << "error frames " << t.server.stats().bus.error_frames << " frames "
      << t.server.stats().bus.frames << " a sent " << t.a.engine_stats().frames_sent
      << " b received " << t.b.engine_stats().frames_received << " b failures "
      << t.b.engine_stats().receive_failures;
  for (std::size_t m = 0; m < kMessages; ++m) EXPECT_EQ(received[m], sent[m]) << m;

  const CanBusServerStats stats = t.server.stats();
  const IsoTpStats a = t.a.engine_stats(), b = t.b.engine_stats();
  const sim_link::IsoTpPlan plan = sim_link::plan_isotp(kBytes, 8, true);
  // Both sides' counters agree with the bus: every frame sent was received once, none dropped.
  EXPECT_EQ(a.frames_sent, kMessages * plan.data_frames());
  EXPECT_EQ(b.frames_sent, kMessages * plan.fc_frames());
  EXPECT_EQ(b.frames_received, a.frames_sent);
  EXPECT_EQ(a.frames_received, b.frames_sent);
  EXPECT_EQ(a.frames_dropped + b.frames_dropped, 0u);
  EXPECT_EQ(a.receive_failures + b.receive_failures + a.send_failures, 0u);
  EXPECT_EQ(stats.bus.frames, a.frames_sent + b.frames_sent);
  EXPECT_EQ(t.records.size(), stats.bus.frames);  // the capture: the frames received, once each
  // The error frames: some at this rate (about 34), each one retransmission; the bus time is
  // the frames' model time plus the counted error time.
  EXPECT_GT(stats.bus.error_frames, 5u);
  EXPECT_EQ(stats.bus.retransmissions, stats.bus.error_frames);
  EXPECT_EQ(stats.bus.frames_lost, 0u);
  double frames_s = 0.0;
  for (const CanBusServerRecord& r : t.records) frames_s += r.t_end_s - r.t_start_s;
  EXPECT_NEAR(
      frames_s,
      kMessages *
          sim_link::message_timing(sim_link::parse_link_spec("can:500k"), kBytes).wire_time_s,
      1e-6);
  EXPECT_NEAR(stats.bus.busy_s, frames_s + stats.bus.error_s, 1e-6);
  std::cout << "[ measured ] BER 1e-4, can:500k, " << kMessages << " x " << kBytes
            << " B ISO-TP: " << stats.bus.frames << " frames, " << stats.bus.error_frames
            << " error frames, " << stats.bus.retransmissions << " retransmissions ("
            << stats.bus.error_bits << " bits, " << stats.bus.error_s * 1e3
            << " ms), corrupted delivered 0 of " << received.size() << " messages\n";
}

TEST(CanBusImpairments, EveryLostFrameIsDetectedByTheIsoTpEnds) {
  // 62-byte messages (FF, FC, 8 CFs) one at a time with loss=0.03: a message with a lost frame
  // never arrives, and one of the ends reports it (sequence gap, N_Cr or N_Bs timeout); every
  // other message arrives intact.
  IsoTpBus t(bus_with("can:1M", "loss=0.03,seed=8"));
  constexpr std::size_t kMessages = 40, kBytes = 62;
  std::size_t lost_messages = 0, detected = 0;
  std::vector<Bytes> received;
  std::vector<std::error_code> errors;
  test::receive_n(t.b, kMessages, received, errors);  // failed receptions are skipped, counted
  for (std::size_t m = 0; m < kMessages; ++m) {
    SCOPED_TRACE(m);
    const std::size_t records_before = t.records.size(), received_before = received.size();
    const IsoTpStats a0 = t.a.engine_stats(), b0 = t.b.engine_stats();
    const Bytes message = test::pattern(kBytes, static_cast<uint32_t>(m + 100));
    std::error_code send_result = make_error_code(std::errc::operation_in_progress);
    t.a.async_send(message, [&](std::error_code ec) { send_result = ec; });
    ASSERT_TRUE(test::run_until(
        t.io, [&] { return send_result != std::errc::operation_in_progress; }, 5s));
    // The receiver's verdict: the message, or its failure (N_Cr runs 50 ms after the last CF).
    test::run_until(
        t.io,
        [&] {
          return received.size() > received_before ||
                 t.b.engine_stats().receive_failures > b0.receive_failures;
        },
        200ms);
    std::size_t lost_frames = 0;
    for (std::size_t i = records_before; i < t.records.size(); ++i) {
      lost_frames += t.records[i].lost ? 1 : 0;
    }
    const IsoTpStats a1 = t.a.engine_stats(), b1 = t.b.engine_stats();
    if (lost_frames == 0) {
      EXPECT_FALSE(send_result);
      ASSERT_EQ(received.size(), received_before + 1);
      EXPECT_EQ(received.back(), message);
    } else {
      ++lost_messages;
      EXPECT_EQ(received.size(), received_before);  // nothing partial or corrupted is handed up
      const bool sender_saw_it = a1.send_failures > a0.send_failures;
      const bool receiver_saw_it = b1.receive_failures > b0.receive_failures;
      EXPECT_TRUE(sender_saw_it || receiver_saw_it);
      detected += sender_saw_it || receiver_saw_it ? 1 : 0;
    }
  }
  EXPECT_TRUE(errors.empty());
  const CanBusServerStats stats = t.server.stats();
  std::size_t lost_records = 0;
  for (const CanBusServerRecord& r : t.records) lost_records += r.lost ? 1 : 0;
  EXPECT_EQ(stats.bus.frames_lost, lost_records);
  EXPECT_GT(lost_messages, 2u);  // 10 frames at 3 %: about 26 % of the messages
  EXPECT_EQ(detected, lost_messages);
  std::cout << "[ measured ] loss=0.03, can:1M, " << kMessages << " x " << kBytes
            << " B: " << stats.bus.frames << " frames, " << stats.bus.frames_lost << " lost, "
            << lost_messages << " messages lost, all " << detected << " detected\n";
}

TEST(CanBusImpairments, DelayHoldsDeliveriesBackInBusOrder) {
  // delay=3ms,jitter=1ms: each frame reaches the other client at least 2 ms after its end on the
  // wire (the record's time stays the wire time), never before an earlier frame.
  test::BusServerThread server(bus_with("can:500k", "delay=3ms,jitter=1ms,seed=2"));
  boost::asio::io_context io;
  CanBusClientChannel sender(io, {.socket_path = server.path()});
  CanBusClientChannel receiver(io, {.socket_path = server.path()});
  test::FrameCollector collected(receiver);
  constexpr std::size_t kFrames = 50;
  test::WriteTally tally;
  for (std::size_t i = 0; i < kFrames; ++i) {
    sender.async_write(test::test_frame(0x123, 8, static_cast<uint8_t>(i)),
                       [&](std::error_code ec) {
                         ++tally.done;
                         if (ec) tally.errors.push_back(ec);
                       });
  }
  ASSERT_TRUE(test::run_until(
      io, [&] { return collected.frames.size() >= kFrames; }, 5s));
  server.stop();
  for (std::size_t i = 0; i < kFrames; ++i) {
    SCOPED_TRACE(i);
    EXPECT_EQ(collected.frames[i].frame.data[0],
              test::test_frame(0x123, 8, static_cast<uint8_t>(i)).data[0]);
    EXPECT_GE(collected.frames[i].t_recv_s - collected.frames[i].t_s, 2e-3);
    if (i > 0) {
      EXPECT_GE(collected.frames[i].t_s, collected.frames[i - 1].t_s);
    }
  }
  // The bus time is untouched: back to back, 270 us each.
  ASSERT_EQ(server.records().size(), kFrames);
  EXPECT_NEAR(server.records().back().t_end_s - server.records().front().t_start_s,
              kFrames * 270e-6, 1e-3);
}

TEST(CanBusBackground, PeriodicFramesReachTheClientsAndLoadTheBus) {
  // 0x100 every 5 ms, 8 bytes at 500 kbit/s: 270 us each, a load of 270 / 5000 = 5.4 %; a
  // listening client gets them 5 ms apart (on-wire times) when nothing else is on the bus.
  test::BusServerThread server(bus_with("can:500k", "none", "0x100:5:8"));
  boost::asio::io_context io;
  CanBusClientChannel listener(io, {.socket_path = server.path()});
  test::FrameCollector collected(listener);
  ASSERT_TRUE(test::run_until(
      io, [&] { return collected.frames.size() >= 40; }, 5s));
  server.stop();
  const std::vector<test::ReceivedFrame>& frames = collected.frames;
  for (std::size_t i = 1; i < frames.size(); ++i) {
    EXPECT_EQ(frames[i].frame.id, 0x100u);
    EXPECT_NEAR(frames[i].t_s - frames[i - 1].t_s, 5e-3, 1e-6) << i;
  }
  const sim_link::CanBusStats& bus = server.stats().bus;
  EXPECT_EQ(bus.background_frames, bus.frames);
  EXPECT_GE(bus.background_frames, frames.size());
  const double span_s = frames.back().t_s - frames.front().t_s;
  const double load = static_cast<double>(frames.size() - 1) * 270e-6 / span_s;
  EXPECT_NEAR(load, 0.054, 1e-4);
  EXPECT_NEAR(bus.background_busy_s, static_cast<double>(bus.background_frames) * 270e-6, 1e-9);
  std::cout << "[ measured ] background 0x100:5:8 on can:500k: " << bus.background_frames
            << " frames, bus load " << load * 100 << " %\n";
}

TEST(CanBusOneModelTwoClocks, ARealTimeMessageTakesTheVirtualTimeDelivery) {
  // The same config in virtual time (VirtualLink on CanBusModel) and on the real-time bus server:
  // a 1500-byte message with background traffic 0x100:10:8 at higher priority. The background
  // phase differs between the two clocks (a message meets 5 or 6 of the frames), so the
  // tolerance is a few background frames plus the turnarounds (as in can_bus_isotp_test).
  sim_link::LinkConfig link = sim_link::parse_link_spec("can:500k");
  link.can_background = sim_link::parse_can_background_spec("0x100:10:8");
  sim_link::VirtualLink virtual_link(link);
  const sim_link::Delivery d = virtual_link.send(sim_link::End::kCoprocessor, 1500, 0.0042);
  const double virtual_s = d.t_delivered_s - 0.0042;
  const double alone_s = sim_link::message_timing(link, 1500).delivery_s;
  EXPECT_GT(virtual_s, alone_s + 4 * 270e-6);  // 58.3 ms: at least 5 background frames

  IsoTpBus t(sim_link::can_bus_config(link));
  std::vector<double> measured_s;
  std::vector<Bytes> received;
  std::vector<std::error_code> errors;
  for (std::size_t m = 0; m < 3; ++m) {
    test::receive_n(t.b, m + 1, received, errors);
    const double t0_s = test::steady_now_s();
    t.a.async_send(test::pattern(1500, static_cast<uint32_t>(m)), [](std::error_code) {});
    ASSERT_TRUE(test::run_until(
        t.io, [&] { return received.size() + errors.size() >= m + 1; }, 5s));
    measured_s.push_back(test::steady_now_s() - t0_s);
  }
  ASSERT_TRUE(errors.empty());
  const double best_s = *std::min_element(measured_s.begin(), measured_s.end());
  EXPECT_NEAR(best_s, virtual_s, 0.03 * virtual_s);
  std::cout << "[ measured ] 1500 B on can:500k with 0x100:10:8: virtual time " << virtual_s * 1e3
            << " ms, real time best of 3 " << best_s * 1e3 << " ms (alone " << alone_s * 1e3
            << " ms)\n";
}

/// A frame order as runs of one node's frames: "0:7E0 x1, 1:7E8 x2, ..." (readable failures).
std::string runs(const std::vector<std::pair<std::size_t, uint32_t>>& order) {
  std::string out;
  for (std::size_t i = 0; i < order.size();) {
    std::size_t j = i;
    while (j < order.size() && order[j] == order[i]) ++j;
    out += (out.empty() ? "" : ", ") + std::to_string(order[i].first) + ":" +
           fmt::format("{:X}", order[i].second) + " x" + std::to_string(j - i);
    i = j;
  }
  return out;
}

TEST(CanBusOneModelTwoClocks, OppositeMessagesSentAtOnceCrossInTheVirtualTimeOrder) {
  // The co-processor's 1500 bytes (0x7E0) and the host's 136 (0x7E8) sent at once, in virtual
  // time (VirtualLink, record_can_frames) and in real time (two IsoTpTransports over
  // CanBusClientChannels with the same 32-frame window on a CanBusServer, its capture hook).
  // The frames cross in the same order, node and id: the FFs, the host's FC, the co-processor's,
  // then the co-processor's CFs (its window keeps them queued, the lower id wins every
  // arbitration), then the host's, in every run where the co-processor kept its queue filled (up
  // to 30 runs until 3 such runs: a loaded machine can hold a process off the CPU for longer than
  // a CAN FD frame's 0.1 ms). The deliveries agree within 5 % (a loaded machine delays single
  // turnarounds by ms, as in can_bus_isotp_test) plus 1 ms (the wake-ups of the first write and
  // of the receiver, which the virtual clock does not have).
  constexpr std::size_t kUpBytes = 1500, kDownBytes = 136;
  for (const char* spec : {"can:500k", "canfd:1M/5M"}) {
    SCOPED_TRACE(spec);
    const sim_link::LinkConfig link = sim_link::parse_link_spec(spec);
    sim_link::VirtualLink virtual_link(link);
    virtual_link.record_can_frames(true);
    virtual_link.submit(sim_link::End::kCoprocessor, kUpBytes, 0.0, 1);
    virtual_link.submit(sim_link::End::kHost, kDownBytes, 0.0, 2);
    double virtual_up_s = 0.0, virtual_down_s = 0.0;
    while (const std::optional<double> next_s = virtual_link.next_event_s()) {
      for (const sim_link::Delivery& d : virtual_link.advance_to(*next_s)) {
        (d.tag == 1 ? virtual_up_s : virtual_down_s) = d.t_delivered_s;
      }
    }
    std::vector<std::pair<std::size_t, uint32_t>> virtual_order;
    for (const sim_link::CanTransmission& tx : virtual_link.take_can_frames()) {
      virtual_order.emplace_back(tx.node, tx.frame.id);
    }
    const sim_link::IsoTpPlan up = sim_link::plan_isotp(kUpBytes, effective_tx_dl(link), true);
    const sim_link::IsoTpPlan down = sim_link::plan_isotp(kDownBytes, effective_tx_dl(link), true);
    ASSERT_EQ(virtual_order.size(), up.frames.size() + down.frames.size());

    IsoTpBus t(sim_link::can_bus_config(link), 1.0);
    double best_up_s = 1e9, best_down_s = 1e9;
    int runs_kept_up = 0, run = 0;
    for (; run < 30 && runs_kept_up < 3; ++run) {
      SCOPED_TRACE("run " + std::to_string(run));
      t.records.clear();
      std::optional<double> up_s, down_s;
      Bytes got_up, got_down;
      const Bytes sent_up = test::pattern(kUpBytes, 11 + run),
                  sent_down = test::pattern(kDownBytes, 7);
      const double t0_s = test::steady_now_s();
      t.b.async_receive([&](std::error_code ec, Bytes m) {
        EXPECT_FALSE(ec);
        up_s = test::steady_now_s() - t0_s;
        got_up = std::move(m);
      });
      t.a.async_receive([&](std::error_code ec, Bytes m) {
        EXPECT_FALSE(ec);
        down_s = test::steady_now_s() - t0_s;
        got_down = std::move(m);
      });
      t.a.async_send(sent_up, [](std::error_code ec) { EXPECT_FALSE(ec); });
      t.b.async_send(sent_down, [](std::error_code ec) { EXPECT_FALSE(ec); });
      ASSERT_TRUE(test::run_until(
          t.io, [&] { return up_s && down_s; }, 5s));
      EXPECT_EQ(got_up, sent_up);
      EXPECT_EQ(got_down, sent_down);
      ASSERT_TRUE(test::run_until(t.io, [&] { return t.records.size() >= virtual_order.size(); }));
      test::run_until(
          t.io, [] { return false; }, 20ms);  // nothing more comes
      ASSERT_EQ(t.records.size(), virtual_order.size());
      // The server numbers nodes in accept order: a (the co-processor's end) connected first.
      std::vector<std::pair<std::size_t, uint32_t>> real_order;
      for (const CanBusServerRecord& r : t.records) real_order.emplace_back(r.node, r.frame.id);
      // Did the co-processor keep its FIFO at the bus filled from its first CF on (each of its
      // frames there before its previous one ended)? A loaded machine can hold the process off
      // the CPU for longer than its queued frames last (the server's model runs on the steady
      // clock meanwhile): then a host frame may cross in between, but only when the
      // co-processor had no frame waiting (the bus rules, checked on the server's record).
      const std::size_t cop = t.records.front().node;
      bool kept_up = true;
      std::optional<std::size_t> previous;
      for (std::size_t i = 0; i < t.records.size(); ++i) {
        const CanBusServerRecord& r = t.records[i];
        if (r.node != cop) {
          for (std::size_t j = i + 1; j < t.records.size(); ++j) {
            if (t.records[j].node == cop) {
              EXPECT_GE(t.records[j].t_ready_s, r.t_start_s) << "host frame " << i;
              break;
            }
          }
          continue;
        }
        if (previous && i > 3 && r.t_ready_s > t.records[*previous].t_end_s) kept_up = false;
        previous = i;
      }
      if (!kept_up) continue;
      ++runs_kept_up;
      EXPECT_EQ(runs(real_order), runs(virtual_order));
      best_up_s = std::min(best_up_s, *up_s);
      best_down_s = std::min(best_down_s, *down_s);
    }
    ASSERT_GE(runs_kept_up, 1) << "the co-processor's queue ran dry in every one of " << run
                               << " runs (a machine too loaded for real time)";
    EXPECT_NEAR(best_up_s, virtual_up_s, 0.05 * virtual_up_s + 1e-3);
    EXPECT_NEAR(best_down_s, virtual_down_s, 0.05 * virtual_down_s + 1e-3);
    const double down_alone_s = sim_link::message_timing(link, kDownBytes).delivery_s;
    std::cout << "[ measured ] " << spec << ", window 32, 1500 B up and 136 B down at once: the "
              << "host's delivered at " << virtual_down_s * 1e3 << " ms virtual, "
              << best_down_s * 1e3 << " ms real (best of 3), waiting "
              << (virtual_down_s - down_alone_s) * 1e3 << " / "
              << (best_down_s - down_alone_s) * 1e3
              << " ms behind the co-processor's, delivered at " << virtual_up_s * 1e3 << " / "
              << best_up_s * 1e3 << " ms (" << runs_kept_up << " of " << run
              << " runs kept the co-processor's queue filled)\n";
  }
}

}  // namespace
}  // namespace qlio::link
