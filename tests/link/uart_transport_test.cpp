#include "link/uart_transport.hpp"

#include <gtest/gtest.h>
#include <poll.h>
#include <unistd.h>

#include <boost/asio/io_context.hpp>
#include <chrono>
#include <cstdio>
#include <stdexcept>
#include <string>
#include <system_error>
#include <vector>

#include "link/errors.hpp"
#include "link/pty_pair.hpp"
#include "link/uart_framing.hpp"
#include "sim_link/frame_timing.hpp"
#include "sim_link/link_config.hpp"
#include "tests/link/transport_test_util.hpp"

namespace qlio::link {
namespace {

using namespace std::chrono_literals;
using Clock = std::chrono::steady_clock;
using test::run_until;
using test::zero_free;

void write_all(int fd, const Bytes& bytes) {
  std::size_t done = 0;
  while (done < bytes.size()) {
    const ssize_t n = ::write(fd, bytes.data() + done, bytes.size() - done);
    ASSERT_GT(n, 0) << "write to the pty master failed";
    done += static_cast<std::size_t>(n);
  }
}

/// Reads what is available on fd within timeout (until `want` bytes or silence).
Bytes read_available(int fd, std::size_t want, std::chrono::milliseconds timeout) {
  Bytes out;
  const auto deadline = Clock::now() + timeout;
  while (out.size() < want && Clock::now() < deadline) {
    pollfd p{fd, POLLIN, 0};
    if (::poll(&p, 1, 20) <= 0) continue;
    uint8_t buffer[4096];
    const ssize_t n = ::read(fd, buffer, sizeof buffer);
    if (n <= 0) break;
    out.insert(out.end(), buffer, buffer + n);
  }
  return out;
}

TEST(UartTransport, RejectsANonStandardBaudRateNamingIt) {
  boost::asio::io_context io;
  PtyPair pty;
  try {
    UartTransport uart(io, {.device_path = pty.slave_path(), .baud_bps = 100000});
    FAIL() << "100000 baud was accepted";
  } catch (const std::invalid_argument& error) {
    EXPECT_NE(std::string(error.what()).find("100000"), std::string::npos) << error.what();
  }
  EXPECT_TRUE(is_standard_baud(115200));
  EXPECT_TRUE(is_standard_baud(921600));
  EXPECT_TRUE(is_standard_baud(4000000));
  EXPECT_FALSE(is_standard_baud(0));
  EXPECT_FALSE(is_standard_baud(921601));
  EXPECT_FALSE(is_standard_baud(250000));
}

TEST(UartTransport, OpeningAMissingDeviceNamesIt) {
  boost::asio::io_context io;
  const std::string path = "/dev/qlio-no-such-tty";
  try {
    UartTransport uart(io, {.device_path = path});
    FAIL() << "opened " << path;
  } catch (const std::system_error& error) {
    EXPECT_EQ(error.code(), LinkErrc::kDeviceError);
    EXPECT_NE(std::string(error.what()).find(path), std::string::npos) << error.what();
    EXPECT_NE(std::string(error.what()).find("No such file"), std::string::npos) << error.what();
  }
}

TEST(UartTransport, WireTimeMatchesTheSimLinkModel) {
  // sim_link::message_timing is the independent model: 10 bits per framed byte at the baud.
  for (const uint32_t baud : {115200U, 921600U}) {
    sim_link::LinkConfig model;
    model.kind = sim_link::LinkKind::kUart;
    model.bitrate_bps = baud;
    for (const std::size_t n : {1U, 62U, 1500U, 5000U}) {
      const double expected_s = sim_link::message_timing(model, n).wire_time_s;
      EXPECT_DOUBLE_EQ(uart_wire_time_s(sim_link::uart_frame_bytes(n), baud), expected_s);
    }
  }
  // docs/links.md: 1.5 kB takes ~132 ms at 115200 and ~17 ms at 921600.
  EXPECT_NEAR(uart_wire_time_s(sim_link::uart_frame_bytes(1500), 115200), 0.132, 0.001);
  EXPECT_NEAR(uart_wire_time_s(sim_link::uart_frame_bytes(1500), 921600), 0.0165, 0.0005);
}

TEST(UartTransport, PutsExactlyTheFrameOnTheWire) {
  boost::asio::io_context io;
  PtyPair pty;
  UartTransport uart(io, {.device_path = pty.slave_path(), .baud_bps = 921600});
  EXPECT_EQ(uart.describe(), "uart:" + pty.slave_path() + "@921600");
  bool sent = false;
  uart.async_send(Bytes{'1', '2', '3', '4', '5', '6', '7', '8', '9'},
                  [&](std::error_code ec) { sent = !ec; });
  ASSERT_TRUE(run_until(io, [&] { return sent; }));
  // CRC-32C 0xE3069283 little-endian after the payload, one COBS block (code 0x0E), delimiter.
  const Bytes expected = {0x0E, '1', '2',  '3',  '4',  '5',  '6', '7',
                          '8',  '9', 0x83, 0x92, 0x06, 0xE3, 0x00};
  EXPECT_EQ(read_available(pty.master_fd(), expected.size(), 500ms), expected);
  EXPECT_TRUE(read_available(pty.master_fd(), 1, 30ms).empty());  // nothing after the frame
  EXPECT_EQ(uart.stats().wire_bytes_sent, sim_link::uart_frame_bytes(9));
  EXPECT_EQ(uart.stats().frames_sent, 1U);
}

TEST(UartTransport, GarbageOnTheRawPtyIsDroppedAndCountedWhileTheFramesAroundItArrive) {
  boost::asio::io_context io;
  PtyPair pty;
  UartTransport uart(io, {.device_path = pty.slave_path(), .baud_bps = 921600});
  const Bytes a = zero_free(100), b = test::pattern(700, 5), c = {0x00, 0x01};
  Bytes line_noise(300);
  for (std::size_t i = 0; i < line_noise.size(); ++i) line_noise[i] = 0x80 | (i * 37 % 128);
  line_noise.push_back(0x00);  // the glitch ends, the line idles low... then a delimiter
  const std::vector<Bytes> writes = {
      {0x5A, 0xC3, 0x11, 0x00},  // before the first frame: code 0x5A runs past the end
      encode_uart_frame(a),     {0x00, 0x00},  // two empty frames
      encode_uart_frame(b),     line_noise,   encode_uart_frame(c),
  };
  std::size_t written = 0;
  for (const Bytes& w : writes) {
    write_all(pty.master_fd(), w);
    written += w.size();
  }
  std::vector<Bytes> received;
  std::vector<std::error_code> errors;
  test::receive_n(uart, 3, received, errors);
  ASSERT_TRUE(run_until(io, [&] { return received.size() == 3; })) << received.size();
  EXPECT_EQ(received, (std::vector<Bytes>{a, b, c}));
  EXPECT_TRUE(errors.empty());
  const TransportStats stats = uart.stats();
  EXPECT_EQ(stats.messages_received, 3U);
  EXPECT_EQ(stats.frames_received, 3U);
  EXPECT_EQ(stats.frames_dropped, 4U);  // malformed, 2 empty, line noise
  EXPECT_EQ(uart.deframer_stats().empty, 2U);
  EXPECT_EQ(uart.deframer_stats().malformed + uart.deframer_stats().crc_mismatch, 2U);
  EXPECT_EQ(stats.wire_bytes_received, written);
}

struct UartPacingRun {
  double send_elapsed_s = 0.0;     ///< first send queued -> last send handler
  double receive_elapsed_s = 0.0;  ///< first send queued -> last message received
  uint64_t wire_bytes = 0;
};

/// Sends `messages` zero-free messages of `bytes` bytes from one pty end to the other.
UartPacingRun run_uart_pacing(uint32_t baud, bool pacing, std::size_t messages, std::size_t bytes) {
  boost::asio::io_context io;
  auto [tx, rx] = make_pty_uart_pair(io, {.baud_bps = baud, .pacing = pacing});
  std::vector<Bytes> received;
  std::vector<std::error_code> errors;
  std::size_t sent = 0;
  UartPacingRun run;
  const auto start = Clock::now();
  for (std::size_t i = 0; i < messages; ++i) {
    tx->async_send(zero_free(bytes), [&](std::error_code ec) {
      EXPECT_FALSE(ec);
      if (++sent == messages) {
        run.send_elapsed_s = std::chrono::duration<double>(Clock::now() - start).count();
      }
    });
  }
  test::receive_n(*rx, messages, received, errors);
  const auto all_received = [&] { return received.size() == messages; };
  EXPECT_TRUE(run_until(io, all_received, 4s));
  run.receive_elapsed_s = std::chrono::duration<double>(Clock::now() - start).count();
  EXPECT_TRUE(run_until(
      io, [&] { return sent == messages; }, 1s));
  EXPECT_TRUE(errors.empty());
  run.wire_bytes = tx->stats().wire_bytes_sent;
  EXPECT_EQ(run.wire_bytes, messages * sim_link::uart_frame_bytes(bytes));
  EXPECT_EQ(rx->stats().wire_bytes_received, run.wire_bytes);
  return run;
}

void expect_paced_at(uint32_t baud) {
  // 20 messages of 1000 bytes: 20 * 1009 framed bytes = 20180 bytes.
  const UartPacingRun run = run_uart_pacing(baud, true, 20, 1000);
  const double theory_s = uart_wire_time_s(run.wire_bytes, baud);
  const double send_bps =
      kUartBitsPerByte * static_cast<double>(run.wire_bytes) / run.send_elapsed_s;
  const double receive_bps =
      kUartBitsPerByte * static_cast<double>(run.wire_bytes) / run.receive_elapsed_s;
  std::printf(
      "pacing at %u baud: %llu bytes, theory %.4f s, sender %.4f s (%.0f bit/s, %+.2f%%), "
      "receiver %.4f s (%.0f bit/s, %+.2f%%)\n",
      baud, static_cast<unsigned long long>(run.wire_bytes), theory_s, run.send_elapsed_s, send_bps,
      100.0 * (send_bps / baud - 1.0), run.receive_elapsed_s, receive_bps,
      100.0 * (receive_bps / baud - 1.0));
  EXPECT_NEAR(send_bps / baud, 1.0, 0.02);
  EXPECT_NEAR(receive_bps / baud, 1.0, 0.02);
}

TEST(UartTransportPacing, TwentyKilobytesAt921600BaudTakeTheirWireTime) { expect_paced_at(921600); }

TEST(UartTransportPacing, TwentyKilobytesAt115200BaudTakeTheirWireTime) { expect_paced_at(115200); }

TEST(UartTransportPacing, WithoutPacingAPtyIsFarFasterThanTheBaudRate) {
  // The pty itself does not pace: the rate above comes from the software pacing alone.
  const UartPacingRun run = run_uart_pacing(115200, false, 20, 1000);
  EXPECT_LT(run.receive_elapsed_s, 0.25 * uart_wire_time_s(run.wire_bytes, 115200));
}

TEST(UartTransport, SendHandlerRunsWhenTheLastByteLeft) {
  boost::asio::io_context io;
  auto [tx, rx] = make_pty_uart_pair(io, {.baud_bps = 115200});
  double elapsed_s = 0.0;
  const auto start = Clock::now();
  tx->async_send(zero_free(1500), [&](std::error_code) {
    elapsed_s = std::chrono::duration<double>(Clock::now() - start).count();
  });
  ASSERT_TRUE(run_until(io, [&] { return elapsed_s > 0.0; }));
  const double wire_s = uart_wire_time_s(sim_link::uart_frame_bytes(1500), 115200);  // 131 ms
  EXPECT_GE(elapsed_s, wire_s);
  EXPECT_LT(elapsed_s, wire_s * 1.02);
}

TEST(UartTransport, CloseCancelsTheFrameBeingWrittenWithClosed) {
  boost::asio::io_context io;
  auto [tx, rx] = make_pty_uart_pair(io, {.baud_bps = 115200});
  std::vector<std::error_code> results;
  tx->async_send(zero_free(5000), [&](std::error_code ec) { results.push_back(ec); });  // 436 ms
  tx->async_send(Bytes{1}, [&](std::error_code ec) { results.push_back(ec); });
  bool received = false;
  rx->async_receive([&](std::error_code, Bytes) { received = true; });
  io.run_for(50ms);
  EXPECT_TRUE(results.empty());
  tx->close();
  ASSERT_TRUE(run_until(io, [&] { return results.size() == 2; }));
  EXPECT_EQ(results[0], LinkErrc::kClosed);
  EXPECT_EQ(results[1], LinkErrc::kClosed);
  EXPECT_EQ(tx->stats().messages_failed, 2U);
  EXPECT_EQ(tx->stats().messages_sent, 0U);
  EXPECT_LT(tx->stats().wire_bytes_sent, sim_link::uart_frame_bytes(5000));
  EXPECT_GT(tx->stats().wire_bytes_sent, 0U);
  rx->close();
  ASSERT_TRUE(run_until(io, [&] { return received; }));
  EXPECT_EQ(rx->stats().messages_received, 0U);  // the partial frame was never handed up
}

TEST(UartTransport, DestroyingAnEndWithAFrameInFlightCancelsItSafely) {
  boost::asio::io_context io;
  auto [tx, rx] = make_pty_uart_pair(io, {.baud_bps = 115200});
  std::vector<std::error_code> results;
  tx->async_send(zero_free(5000), [&](std::error_code ec) { results.push_back(ec); });
  io.run_for(20ms);  // a read, a paced write and its timer are outstanding
  tx.reset();
  ASSERT_TRUE(run_until(io, [&] { return !results.empty(); }));
  EXPECT_EQ(results[0], LinkErrc::kClosed);
  io.restart();
  io.run_for(20ms);  // the aborted operations' handlers run after the end is gone
  EXPECT_EQ(results.size(), 1U);
  EXPECT_EQ(rx->stats().messages_received, 0U);
}

TEST(UartTransport, PeerCloseEndsThePendingReceive) {
  for (const bool close_first : {true, false}) {
    boost::asio::io_context io;
    auto [first, second] = make_pty_uart_pair(io, {});
    UartTransport& closing = close_first ? *first : *second;
    UartTransport& waiting = close_first ? *second : *first;
    std::vector<std::error_code> results;
    waiting.async_receive([&](std::error_code ec, Bytes) { results.push_back(ec); });
    io.run_for(10ms);
    closing.close();
    ASSERT_TRUE(run_until(
        io, [&] { return !results.empty(); }, 1s))
        << "close_first " << close_first;
    EXPECT_EQ(results[0], LinkErrc::kClosed) << results[0].message();
    waiting.async_send(Bytes{1, 2}, [&](std::error_code ec) { results.push_back(ec); });
    ASSERT_TRUE(run_until(
        io, [&] { return results.size() == 2; }, 1s));
    EXPECT_EQ(results[1], LinkErrc::kClosed)
        << "close_first " << close_first << ": " << results[1].message();
  }
}

}  // namespace
}  // namespace qlio::link
