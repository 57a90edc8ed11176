// One behavioural suite for every Transport backend. A backend joins by adding one entry to
// backends(): a name and a factory that creates a connected pair on an io_context.

#include <gtest/gtest.h>

#include <boost/asio/io_context.hpp>
#include <cstdint>
#include <cstdlib>
#include <functional>
#include <memory>
#include <numeric>
#include <string>
#include <vector>

#include "link/errors.hpp"
#include "link/isotp_transport.hpp"
#include "link/kernel_isotp_transport.hpp"
#include "link/loopback_transport.hpp"
#include "link/socketcan_channel.hpp"
#include "link/spi_transport.hpp"
#include "link/transport.hpp"
#include "link/uart_transport.hpp"
#include "tests/link/spi_test_util.hpp"
#include "tests/link/transport_test_util.hpp"

namespace qlio::link {
namespace {

using namespace std::chrono_literals;
using test::pattern;
using test::receive_n;
using test::run_until;

/// Two connected ends; `keep_alive` holds whatever else the backend needs (a bus, a pty).
struct TransportPair {
  std::unique_ptr<Transport> a, b;
  std::shared_ptr<void> keep_alive;
};

struct TransportBackend {
  std::string name;
  std::size_t max_message_bytes = 0;  ///< what the factory configured
  std::function<TransportPair(boost::asio::io_context&)> make;
  /// Why the backend cannot run here (the test skips), empty if it can; unset: always runs.
  std::function<std::string()> unavailable{};
};

constexpr std::size_t kSuiteMaxMessageBytes = 8192;

// ---- SocketCAN backends: ISO-TP on $QLIO_VCAN (default vcan0), skipped without it ----------
using test::vcan_name;

/// The ISO-TP settings of one end (the daemons' ids, CAN FD with BRS, 0xCC padding).
IsoTpConfig suite_isotp(bool a_end, bool fd) {
  IsoTpConfig c = test::daemon_isotp_config(a_end, fd);
  c.max_message_bytes = kSuiteMaxMessageBytes;
  return c;
}

std::unique_ptr<Transport> kernel_end(boost::asio::io_context& io, bool a_end, bool fd) {
  return std::make_unique<KernelIsoTpTransport>(
      io, KernelIsoTpConfig{.interface_name = vcan_name(), .isotp = suite_isotp(a_end, fd)});
}

std::unique_ptr<Transport> qlio_end(boost::asio::io_context& io, bool a_end, bool fd) {
  auto channel = std::make_shared<SocketCanChannel>(
      io, SocketCanConfig{.interface_name = vcan_name(), .fd = fd});
  return std::make_unique<IsoTpTransport>(io, channel, suite_isotp(a_end, fd));
}

/// Empty when a kernel ISO-TP end opens on the interface, else why not.
std::string kernel_isotp_unavailable() {
  try {
    boost::asio::io_context io;
    kernel_end(io, true, true);
    return {};
  } catch (const std::exception& e) {
    return e.what();
  }
}

TransportBackend kernel_isotp_backend(const std::string& name, bool a_kernel, bool b_kernel,
                                      bool fd) {
  return {name, kSuiteMaxMessageBytes,
          [=](boost::asio::io_context& io) {
            auto a = a_kernel ? kernel_end(io, true, fd) : qlio_end(io, true, fd);
            auto b = b_kernel ? kernel_end(io, false, fd) : qlio_end(io, false, fd);
            return TransportPair{std::move(a), std::move(b), nullptr};
          },
          kernel_isotp_unavailable};
}

std::vector<TransportBackend> backends() {
  return {
      {"loopback", kSuiteMaxMessageBytes,
       [](boost::asio::io_context& io) {
         auto [a, b] = make_loopback_pair(io, {.max_message_bytes = kSuiteMaxMessageBytes});
         return TransportPair{std::move(a), std::move(b), nullptr};
       }},
      {"uart_pty_921600", kSuiteMaxMessageBytes,
       [](boost::asio::io_context& io) {
         auto [a, b] = make_pty_uart_pair(
             io, {.baud_bps = 921600, .max_message_bytes = kSuiteMaxMessageBytes});
         return TransportPair{std::move(a), std::move(b), nullptr};
       }},
      {"spi_10mhz", kSuiteMaxMessageBytes,
       [](boost::asio::io_context& io) {
         auto [master, slave] =
             make_spi_socket_pair(io, {.socket_path = test::spi_socket_path("suite"),
                                       .sck_hz = 10e6,
                                       .max_message_bytes = kSuiteMaxMessageBytes});
         return TransportPair{std::move(master), std::move(slave), nullptr};
       }},
      // The kernel's can-isotp at both ends, and against the project's ISO-TP (one end each).
      kernel_isotp_backend("kernel_isotp_socketcan_fd", true, true, true),
      kernel_isotp_backend("kernel_isotp_to_qlio_socketcan_fd", true, false, true),
      kernel_isotp_backend("kernel_isotp_to_qlio_socketcan_classic", true, false, false),
  };
}

const std::vector<std::size_t> kSizes = {1, 7, 62, 1500, 5000};

class TransportSuite : public ::testing::TestWithParam<TransportBackend> {
 protected:
  void SetUp() override {
    if (GetParam().unavailable) {
      const std::string why = GetParam().unavailable();
      if (!why.empty()) GTEST_SKIP() << why;
    }
    pair_ = GetParam().make(io_);
  }
  void TearDown() override {
    if (!pair_.a) return;  // skipped
    pair_.a.reset();
    pair_.b.reset();
    io_.restart();
    io_.poll();  // let posted handlers of the closed ends run
  }

  /// Sends every kSizes message both ways at once and receives them; returns what arrived.
  void exchange(std::vector<Bytes>& a_to_b, std::vector<Bytes>& b_to_a) {
    std::vector<std::error_code> send_results, receive_errors;
    for (std::size_t i = 0; i < kSizes.size(); ++i) {
      sent_ab_.push_back(pattern(kSizes[i], 100 + static_cast<uint32_t>(i)));
      sent_ba_.push_back(pattern(kSizes[i], 200 + static_cast<uint32_t>(i)));
      pair_.a->async_send(sent_ab_.back(), [&](std::error_code ec) { send_results.push_back(ec); });
      pair_.b->async_send(sent_ba_.back(), [&](std::error_code ec) { send_results.push_back(ec); });
    }
    receive_n(*pair_.b, kSizes.size(), a_to_b, receive_errors);
    receive_n(*pair_.a, kSizes.size(), b_to_a, receive_errors);
    const std::size_t n = kSizes.size();
    ASSERT_TRUE(run_until(
        io_,
        [&] { return send_results.size() == 2 * n && a_to_b.size() + b_to_a.size() == 2 * n; }))
        << "sent " << send_results.size() << ", received " << a_to_b.size() << " + "
        << b_to_a.size();
    for (const std::error_code& ec : send_results) EXPECT_FALSE(ec) << ec.message();
    EXPECT_TRUE(receive_errors.empty());
  }

  boost::asio::io_context io_;
  TransportPair pair_;
  std::vector<Bytes> sent_ab_, sent_ba_;
};

TEST_P(TransportSuite, MessagesOfEverySizeArriveIntactAndInOrderBothWays) {
  std::vector<Bytes> a_to_b, b_to_a;
  exchange(a_to_b, b_to_a);
  EXPECT_EQ(a_to_b, sent_ab_);
  EXPECT_EQ(b_to_a, sent_ba_);
}

TEST_P(TransportSuite, StatsCountWhatCrossed) {
  std::vector<Bytes> a_to_b, b_to_a;
  exchange(a_to_b, b_to_a);
  const uint64_t payload = std::accumulate(kSizes.begin(), kSizes.end(), uint64_t{0});
  const TransportStats a = pair_.a->stats(), b = pair_.b->stats();
  for (const TransportStats* s : {&a, &b}) {
    EXPECT_EQ(s->messages_sent, kSizes.size());
    EXPECT_EQ(s->messages_received, kSizes.size());
    EXPECT_EQ(s->payload_bytes_sent, payload);
    EXPECT_EQ(s->payload_bytes_received, payload);
    EXPECT_GE(s->frames_sent, s->messages_sent);
    EXPECT_GE(s->wire_bytes_sent, s->payload_bytes_sent);
    EXPECT_EQ(s->frames_dropped, 0U);
    EXPECT_EQ(s->messages_failed, 0U);
  }
  EXPECT_EQ(b.frames_received, a.frames_sent);
  EXPECT_EQ(a.frames_received, b.frames_sent);
  EXPECT_EQ(b.wire_bytes_received, a.wire_bytes_sent);
  EXPECT_EQ(a.wire_bytes_received, b.wire_bytes_sent);
}

TEST_P(TransportSuite, HandlersNeverRunInsideTheCallThatStartsThem) {
  bool sent = false, received = false;
  pair_.a->async_send(Bytes{1, 2, 3}, [&](std::error_code) { sent = true; });
  pair_.b->async_receive([&](std::error_code, Bytes) { received = true; });
  EXPECT_FALSE(sent);
  EXPECT_FALSE(received);
  ASSERT_TRUE(run_until(io_, [&] { return sent && received; }));
}

TEST_P(TransportSuite, CloseCancelsThePendingReceiveWithClosed) {
  std::vector<std::error_code> results;
  pair_.a->async_receive([&](std::error_code ec, Bytes) { results.push_back(ec); });
  pair_.a->close();
  EXPECT_TRUE(results.empty());  // posted, not inline
  ASSERT_TRUE(run_until(io_, [&] { return !results.empty(); }));
  EXPECT_EQ(results[0], LinkErrc::kClosed);

  pair_.a->close();  // idempotent
  pair_.a->async_send(Bytes{1}, [&](std::error_code ec) { results.push_back(ec); });
  pair_.a->async_receive([&](std::error_code ec, Bytes) { results.push_back(ec); });
  ASSERT_TRUE(run_until(io_, [&] { return results.size() == 3; }));
  EXPECT_EQ(results[1], LinkErrc::kClosed);
  EXPECT_EQ(results[2], LinkErrc::kClosed);
  io_.run_for(20ms);
  EXPECT_EQ(results.size(), 3U);  // each handler ran exactly once
}

TEST_P(TransportSuite, MessageAboveTheMaximumFailsWithMessageTooLarge) {
  std::vector<std::error_code> results;
  const Bytes too_big(GetParam().max_message_bytes + 1, 0x5A);
  pair_.a->async_send(too_big, [&](std::error_code ec) { results.push_back(ec); });
  pair_.a->async_send(Bytes{7}, [&](std::error_code ec) { results.push_back(ec); });
  std::vector<Bytes> received;
  std::vector<std::error_code> receive_errors;
  receive_n(*pair_.b, 1, received, receive_errors);
  ASSERT_TRUE(run_until(io_, [&] { return results.size() == 2 && !received.empty(); }));
  EXPECT_EQ(results[0], LinkErrc::kMessageTooLarge);
  EXPECT_FALSE(results[1]);
  EXPECT_EQ(received[0], (Bytes{7}));  // the link is still usable
  EXPECT_EQ(pair_.a->stats().messages_failed, 1U);
}

INSTANTIATE_TEST_SUITE_P(Backends, TransportSuite, ::testing::ValuesIn(backends()),
                         [](const ::testing::TestParamInfo<TransportBackend>& info) {
                           return info.param.name;
                         });

}  // namespace
}  // namespace qlio::link
