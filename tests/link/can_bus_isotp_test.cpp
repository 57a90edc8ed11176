// ISO-TP over the userspace CAN bus: a 1500-byte message takes the bus time the sim_link model
// predicts (plan_isotp frames x their frame times), in real time.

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
#include "link/errors.hpp"
#include "link/isotp_transport.hpp"
#include "sim_link/can_bus_model.hpp"
#include "sim_link/frame_timing.hpp"
#include "sim_link/link_config.hpp"
#include "tests/link/can_bus_test_util.hpp"
#include "tests/link/transport_test_util.hpp"

namespace qlio::link {
namespace {

using namespace std::chrono_literals;

constexpr std::size_t kMessageBytes = 1500;

struct IsoTpBusCase {
  const char* spec;
  bool fd;
};

IsoTpConfig endpoint(bool fd, bool swap) {
  IsoTpConfig config;
  config.tx_id = swap ? 0x7E8 : 0x7E0;
  config.rx_id = swap ? 0x7E0 : 0x7E8;
  config.padding = 0xCC;
  if (fd) {
    config.fd = true;
    config.brs = true;
    config.tx_dl = 64;
  }
  return config;
}

/// The oracle: the frames plan_isotp lists (FC included), each for its frame time, back to back.
double model_bus_time_s(const sim_link::LinkConfig& link, bool fd) {
  const sim_link::IsoTpPlan plan = sim_link::plan_isotp(kMessageBytes, fd ? 64 : 8, true);
  double total_s = 0.0;
  for (const sim_link::IsoTpFrame& frame : plan.frames) {
    if (fd) {
      total_s += sim_link::can_fd_frame_duration_s(
          sim_link::can_fd_frame_bits(frame.frame_bytes, false, sim_link::Stuffing::kWorstCase),
          link.bitrate_bps, link.data_bitrate_bps);
    } else {
      total_s += static_cast<double>(sim_link::can_frame_bits(frame.frame_bytes, false,
                                                              sim_link::Stuffing::kWorstCase)) /
                 link.bitrate_bps;
    }
  }
  return total_s;
}

class CanBusIsoTp : public ::testing::TestWithParam<IsoTpBusCase> {};

TEST_P(CanBusIsoTp, A1500ByteMessageTakesTheModelTime) {
  const IsoTpBusCase& param = GetParam();
  const sim_link::LinkConfig link = sim_link::parse_link_spec(param.spec);
  const double model_s = model_bus_time_s(link, param.fd);
  // The same figure from the whole-message model (docs/links.md sizing table).
  EXPECT_NEAR(model_s, sim_link::message_timing(link, kMessageBytes).delivery_s, 1e-9);

  // The server shares the nodes' thread: on a separate thread every frame that finds the bus
  // queue empty (the first CFs after the FC) waits for that thread to wake up, which on a loaded
  // machine adds milliseconds of idle bus (a separate server process behaves like the thread).
  boost::asio::io_context io;
  CanBusServerConfig server_config;
  server_config.socket_path = test::unique_socket_path();
  server_config.bus = sim_link::can_bus_config(link);
  CanBusServer server(io, server_config);
  std::vector<CanBusServerRecord> records;
  server.set_capture_hook([&](const CanBusServerRecord& r) { records.push_back(r); });
  CanBusClientConfig config;
  config.socket_path = server.socket_path();
  config.fd_capable = param.fd;
  CanBusClientChannel channel_a(io, config);
  CanBusClientChannel channel_b(io, config);
  IsoTpTransport a(io, channel_a, endpoint(param.fd, false));
  IsoTpTransport b(io, channel_b, endpoint(param.fd, true));

  // Messages one after the other: each takes at least the model time (the bus cannot be
  // faster), the quickest within 5% of it. A loaded machine delays single turnarounds by ms, so
  // it sends at least 5 and up to 15, until one is that quick.
  constexpr std::size_t kMinMessages = 5, kMaxMessages = 15;
  std::vector<Bytes> received;
  std::vector<std::error_code> errors;
  std::vector<double> measured_s;
  for (std::size_t m = 0; m < kMaxMessages; ++m) {
    SCOPED_TRACE(m);
    test::receive_n(b, m + 1, received, errors);
    const Bytes message = test::pattern(kMessageBytes, static_cast<uint32_t>(m + 7));
    std::error_code send_result = make_error_code(std::errc::operation_in_progress);
    const double t_send_s = test::steady_now_s();
    a.async_send(message, [&](std::error_code ec) { send_result = ec; });
    ASSERT_TRUE(test::run_until(
        io, [&] { return received.size() + errors.size() >= m + 1; }, 5s));
    measured_s.push_back(test::steady_now_s() - t_send_s);
    ASSERT_TRUE(errors.empty()) << errors[0].message();
    EXPECT_EQ(received[m], message);
    ASSERT_TRUE(
        test::run_until(io, [&] { return send_result != std::errc::operation_in_progress; }));
    EXPECT_FALSE(send_result);
    EXPECT_GE(measured_s.back(), model_s);
    const double best_s = *std::min_element(measured_s.begin(), measured_s.end());
    if (m + 1 >= kMinMessages && best_s <= 1.05 * model_s) break;
  }
  const std::size_t n_messages = measured_s.size();
  std::vector<double> sorted_s = measured_s;
  std::sort(sorted_s.begin(), sorted_s.end());
  EXPECT_NEAR(sorted_s.front(), model_s, 0.05 * model_s);

  // Per message, the frames on the bus are plan_isotp's, in its order (FF, FC from the
  // receiver, CFs); the bus idles only between frames (turnarounds, late nodes), each frame
  // takes exactly its model time.
  const sim_link::IsoTpPlan plan = sim_link::plan_isotp(kMessageBytes, param.fd ? 64 : 8, true);
  const std::size_t n = plan.frames.size();
  ASSERT_EQ(records.size(), n_messages * n);
  for (std::size_t i = 0; i < records.size(); ++i) {
    EXPECT_EQ(records[i].frame.len, plan.frames[i % n].frame_bytes) << i;
    EXPECT_EQ(records[i].node, i % n == 1 ? 1u : 0u) << i;
  }
  std::vector<double> idle_s(n_messages, 0.0);
  for (std::size_t m = 0; m < n_messages; ++m) {
    for (std::size_t i = m * n + 1; i < (m + 1) * n; ++i) {
      EXPECT_GE(records[i].t_start_s, records[i - 1].t_end_s - 1e-12);
      idle_s[m] += records[i].t_start_s - records[i - 1].t_end_s;
    }
    const double bus_span_s = records[(m + 1) * n - 1].t_end_s - records[m * n].t_start_s;
    EXPECT_NEAR(bus_span_s, model_s + idle_s[m], 1e-9) << m;
    EXPECT_GE(measured_s[m], bus_span_s) << m;  // complete only after its last frame
  }
  EXPECT_NEAR(server.stats().bus.busy_s, n_messages * model_s, 1e-9);
  std::sort(idle_s.begin(), idle_s.end());
  std::cout << "[ measured ] 1500 B ISO-TP on " << param.spec << ", " << n_messages
            << " messages: send->receive min " << sorted_s.front() * 1e3 << " ms, median "
            << sorted_s[n_messages / 2] * 1e3 << " ms, max " << sorted_s.back() * 1e3
            << " ms (model " << model_s * 1e3 << " ms, " << n << " frames); bus idle min "
            << idle_s.front() * 1e6 << " us, median " << idle_s[n_messages / 2] * 1e6 << " us\n";
}

/// Two ISO-TP ends on the userspace bus with short N_Bs / N_Cr; the server on the nodes' thread.
struct ShortTimerBus {
  explicit ShortTimerBus(const char* spec, double timeout_s, bool with_receiver = true)
      : server(io,
               [&] {
                 CanBusServerConfig config;
                 config.socket_path = test::unique_socket_path();
                 config.bus = sim_link::can_bus_config(sim_link::parse_link_spec(spec));
                 return config;
               }()),
        channel_a(io, CanBusClientConfig{.socket_path = server.socket_path()}),
        channel_b(io, CanBusClientConfig{.socket_path = server.socket_path()}) {
    IsoTpConfig config_a = endpoint(false, false), config_b = endpoint(false, true);
    for (IsoTpConfig* c : {&config_a, &config_b}) c->n_bs_timeout_s = c->n_cr_timeout_s = timeout_s;
    a.emplace(io, channel_a, config_a);
    if (with_receiver) b.emplace(io, channel_b, config_b);
    server.set_capture_hook([this](const CanBusServerRecord& r) { records.push_back(r); });
  }

  boost::asio::io_context io;
  CanBusServer server;
  CanBusClientChannel channel_a, channel_b;
  std::optional<IsoTpTransport> a, b;
  std::vector<CanBusServerRecord> records;
};

TEST(CanBusIsoTpTimers, NBsRunsFromTheFramesTimeOnTheWireNotFromItsQueueing) {
  // Four 1500-byte messages sent at once on can:500k take 58 ms each, N_Bs is 30 ms: every FF
  // after the first waits in the bus queue behind the previous message's CFs for longer than
  // N_Bs. The timer must start when the FF is on the wire (the bus's transmit confirmation),
  // as ISO 15765-2 counts it, so all four arrive.
  constexpr double kTimeoutS = 0.03;
  ShortTimerBus t("can:500k", kTimeoutS);
  constexpr std::size_t kMessages = 4;
  std::vector<Bytes> received;
  std::vector<std::error_code> errors, send_results;
  test::receive_n(*t.b, kMessages, received, errors);
  std::vector<Bytes> sent;
  for (std::size_t m = 0; m < kMessages; ++m) {
    sent.push_back(test::pattern(kMessageBytes, static_cast<uint32_t>(m + 3)));
    t.a->async_send(sent.back(), [&](std::error_code ec) { send_results.push_back(ec); });
  }
  EXPECT_TRUE(test::run_until(
      t.io,
      [&] {
        return send_results.size() == kMessages && received.size() + errors.size() >= kMessages;
      },
      2s));
  for (const std::error_code& ec : send_results) EXPECT_FALSE(ec) << ec.message();
  EXPECT_TRUE(errors.empty()) << errors.size() << " " << send_results.size() << " "
                              << received.size() << " " << t.records.size();
  EXPECT_EQ(received, sent);
  // The FFs did wait longer than N_Bs in the queue: the bus was busy with the previous message.
  const double model_s = model_bus_time_s(sim_link::parse_link_spec("can:500k"), false);
  ASSERT_FALSE(t.records.empty());
  EXPECT_GT(t.records.back().t_end_s - t.records.front().t_start_s, kMessages * model_s);
  EXPECT_GT(model_s, kTimeoutS);
  EXPECT_EQ(t.a->engine_stats().send_failures, 0u);
}

TEST(CanBusIsoTpTimers, AMissingFlowControlStillTimesOutNBsAfterTheFirstFrameLeft) {
  // Nobody answers on 0x7E8: each FF waits N_Bs for its FC from the end of its transmission.
  constexpr double kTimeoutS = 0.03;
  ShortTimerBus t("can:500k", kTimeoutS, false);
  std::vector<std::pair<std::error_code, double>> results;
  for (int m = 0; m < 2; ++m) {
    t.a->async_send(test::pattern(kMessageBytes, 9),
                    [&](std::error_code ec) { results.emplace_back(ec, t.server.now_s()); });
  }
  ASSERT_TRUE(test::run_until(
      t.io, [&] { return results.size() == 2; }, 5s));
  ASSERT_EQ(t.records.size(), 2u);  // the two FFs, nothing else
  for (std::size_t m = 0; m < 2; ++m) {
    SCOPED_TRACE(m);
    EXPECT_EQ(results[m].first, make_error_code(LinkErrc::kTimeoutBs));
    const double waited_s = results[m].second - t.records[m].t_end_s;
    EXPECT_GE(waited_s, kTimeoutS - 1e-3);
    EXPECT_LT(waited_s, kTimeoutS + 0.02);  // a loaded machine fires timers late
  }
  EXPECT_GE(t.records[1].t_start_s, results[0].second - 1e-3);  // the second FF after the failure
}

INSTANTIATE_TEST_SUITE_P(Buses, CanBusIsoTp,
                         ::testing::Values(IsoTpBusCase{"can:500k", false},
                                           IsoTpBusCase{"canfd:500k/2M", true}),
                         [](const ::testing::TestParamInfo<IsoTpBusCase>& info) {
                           return std::string(info.param.fd ? "canfd_500k_2M" : "can_500k");
                         });

}  // namespace
}  // namespace qlio::link
