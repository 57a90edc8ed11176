#include "link/spi_transport.hpp"

#include <gtest/gtest.h>

#include <boost/asio/io_context.hpp>
#include <boost/asio/steady_timer.hpp>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <limits>
#include <stdexcept>
#include <string>
#include <system_error>
#include <vector>

#include "link/errors.hpp"
#include "link/socket_lock.hpp"
#include "link/spi_framing.hpp"
#include "sim_link/frame_timing.hpp"
#include "sim_link/link_config.hpp"
#include "tests/link/spi_test_util.hpp"
#include "tests/link/transport_test_util.hpp"

namespace qlio::link {
namespace {

using namespace std::chrono_literals;
using Clock = std::chrono::steady_clock;
using test::pattern;
using test::receive_n;
using test::run_until;
using test::spi_socket_path;

struct CapturedTransfer {
  double t_s = 0.0;
  Bytes mosi, miso;
};

/// A capture callback appending to out.
SpiTransferCallback capture_into(std::vector<CapturedTransfer>& out) {
  return [&out](double t_s, std::span<const uint8_t> mosi, std::span<const uint8_t> miso) {
    out.push_back({t_s, Bytes(mosi.begin(), mosi.end()), Bytes(miso.begin(), miso.end())});
  };
}

/// The link model of a config: sim_link's SPI timing with the transport's transfer layout.
sim_link::LinkConfig model_of(const SpiTransportConfig& config) {
  sim_link::LinkConfig model;
  model.kind = sim_link::LinkKind::kSpi;
  model.bitrate_bps = config.sck_hz;
  model.spi = spi_timing_model(config);
  return model;
}

TEST(SpiTransport, TransferTimesAreTheSimLinkModels) {
  // Hand-computed: 1 us + 8 * 256 / 10 MHz (204.8 us) + 1 us, then the 2 us gap.
  const SpiTransportConfig config{.sck_hz = 10e6};
  EXPECT_NEAR(spi_transfer_time_s(config), 206.8e-6, 1e-12);
  EXPECT_NEAR(spi_transfer_period_s(config), 208.8e-6, 1e-12);
  const SpiTransportConfig slow{.sck_hz = 1e6, .transfer_bytes = 64};
  EXPECT_NEAR(spi_transfer_period_s(slow), 1e-6 + 512e-6 + 1e-6 + 2e-6, 1e-12);
  // A 1500-byte message: 7 transfers of 248 bytes, back to back.
  const sim_link::MessageTiming timing = sim_link::message_timing(model_of(config), 1500);
  EXPECT_EQ(timing.frames, 7U);
  EXPECT_NEAR(timing.delivery_s, 7 * 206.8e-6 + 6 * 2e-6, 1e-12);
}

TEST(SpiTransport, TheCaptureHoldsTheHandComputedTransfersOnBothEnds) {
  boost::asio::io_context io;
  std::vector<CapturedTransfer> at_master, at_slave;
  SpiTransportConfig config{.socket_path = spi_socket_path("bytes"), .transfer_bytes = 16};
  config.on_transfer = capture_into(at_master);
  SpiTransportConfig slave_config = config;
  slave_config.on_transfer = capture_into(at_slave);
  SpiSlaveTransport slave(io, slave_config);
  SpiMasterTransport master(io, config);
  EXPECT_EQ(master.describe(), "spi-master:" + config.socket_path + "@10M");
  EXPECT_EQ(slave.describe(), "spi-slave:" + config.socket_path);

  bool sent = false;
  std::vector<Bytes> received;
  std::vector<std::error_code> errors;
  master.async_send(Bytes{'1', '2', '3', '4', '5', '6', '7', '8', '9'},
                    [&](std::error_code ec) { sent = !ec; });
  receive_n(slave, 1, received, errors);
  ASSERT_TRUE(run_until(io, [&] { return sent && received.size() == 1; }));
  io.run_for(20ms);  // no further transfer: nothing left to move
  ASSERT_EQ(at_master.size(), 2U);
  ASSERT_EQ(at_slave.size(), 2U);
  const Bytes first = {0x0B, 0x00, 0x08, 0x00, 0x62, 0xC7, 0xE5, 0x5C,
                       '1',  '2',  '3',  '4',  '5',  '6',  '7',  '8'};
  const Bytes second = {0x05, 0x01, 0x01, 0x00, 0x92, 0x0D, 0x73, 0xAD, '9', 0, 0, 0, 0, 0, 0, 0};
  for (const auto* capture : {&at_master, &at_slave}) {
    EXPECT_EQ((*capture)[0].mosi, first);
    EXPECT_EQ((*capture)[1].mosi, second);
    EXPECT_EQ((*capture)[0].miso, Bytes(16, 0x00));  // the slave had nothing armed: idle
    EXPECT_EQ((*capture)[1].miso, Bytes(16, 0x00));
  }
  // Back to back on the running deadline: the second starts one period after the first.
  EXPECT_NEAR(at_master[1].t_s - at_master[0].t_s, spi_transfer_period_s(config), 2e-9);
  EXPECT_GE(at_slave[1].t_s, at_slave[0].t_s);
  EXPECT_EQ(received[0], (Bytes{'1', '2', '3', '4', '5', '6', '7', '8', '9'}));
  EXPECT_EQ(master.transfers(), 2U);
  EXPECT_EQ(slave.transfers(), 2U);
  EXPECT_EQ(master.stats().wire_bytes_sent, 32U);
  EXPECT_EQ(master.stats().wire_bytes_received, 32U);
  EXPECT_EQ(master.stats().frames_sent, 2U);
  EXPECT_EQ(slave.stats().frames_received, 2U);
  EXPECT_EQ(slave.stats().frames_sent, 0U);
}

TEST(SpiTransport, TheSlaveAnswersWithWhatItHadArmedWhenTheTransferStarted) {
  // 1 MHz, 1024-byte transfers: 8.2 ms each. The slave queues a message 4 ms into the master's
  // first transfer: that transfer's MISO is still idle, the next one carries it, and the
  // data-ready line makes the master run it although it has nothing more to send.
  boost::asio::io_context io;
  std::vector<CapturedTransfer> captured;
  SpiTransportConfig config{
      .socket_path = spi_socket_path("armed"), .sck_hz = 1e6, .transfer_bytes = 1024};
  SpiTransportConfig master_config = config;
  master_config.on_transfer = capture_into(captured);
  SpiSlaveTransport slave(io, config);
  SpiMasterTransport master(io, master_config);
  ASSERT_TRUE(run_until(io, [&] { return slave.connected(); }));

  const Bytes from_master = pattern(100, 1), from_slave = pattern(300, 2);
  int sends = 0;
  master.async_send(from_master, [&](std::error_code ec) { sends += !ec; });
  boost::asio::steady_timer later(io, 4ms);
  later.async_wait([&](boost::system::error_code) {
    slave.async_send(from_slave, [&](std::error_code ec) { sends += !ec; });
  });
  std::vector<Bytes> at_master, at_slave;
  std::vector<std::error_code> errors;
  receive_n(master, 1, at_master, errors);
  receive_n(slave, 1, at_slave, errors);
  ASSERT_TRUE(run_until(io, [&] { return sends == 2 && at_master.size() + at_slave.size() == 2; }));
  io.run_for(30ms);
  ASSERT_EQ(captured.size(), 2U);
  EXPECT_EQ(captured[0].miso, Bytes(1024, 0x00));
  EXPECT_EQ(captured[1].miso[0], kSpiStatusValid | kSpiStatusStart | kSpiStatusEnd);
  EXPECT_EQ(captured[0].mosi[0], kSpiStatusValid | kSpiStatusStart | kSpiStatusEnd);
  EXPECT_EQ(captured[1].mosi, Bytes(1024, 0x00));
  EXPECT_NEAR(captured[1].t_s - captured[0].t_s, spi_transfer_period_s(config), 2e-9);
  EXPECT_EQ(at_master, std::vector<Bytes>{from_slave});
  EXPECT_EQ(at_slave, std::vector<Bytes>{from_master});
}

TEST(SpiTransport, TheMasterClocksOnlyWhileThereIsSomethingToMove) {
  boost::asio::io_context io;
  auto [master, slave] = make_spi_socket_pair(io, {.socket_path = spi_socket_path("quiet")});
  io.run_for(30ms);
  EXPECT_EQ(master->transfers(), 0U);
  std::vector<Bytes> received;
  std::vector<std::error_code> errors;
  slave->async_send(pattern(1000, 3), [](std::error_code) {});  // 5 transfers, by data ready
  receive_n(*master, 1, received, errors);
  ASSERT_TRUE(run_until(io, [&] { return received.size() == 1; }));
  io.run_for(30ms);
  EXPECT_EQ(master->transfers(), 5U);
  EXPECT_EQ(slave->transfers(), 5U);
  EXPECT_EQ(received[0], pattern(1000, 3));
  EXPECT_EQ(slave->stats().wire_bytes_sent, 5U * 256);
  EXPECT_EQ(master->stats().wire_bytes_received, 5U * 256);
}

TEST(SpiTransport, TheSendHandlerRunsWhenTheLastTransferEnded) {
  boost::asio::io_context io;
  const SpiTransportConfig config{.socket_path = spi_socket_path("done"), .sck_hz = 1e6};
  auto [master, slave] = make_spi_socket_pair(io, config);
  ASSERT_TRUE(run_until(io, [&] { return slave->connected(); }));
  double elapsed_s = 0.0;
  const auto start = Clock::now();
  master->async_send(pattern(1500, 4), [&](std::error_code) {
    elapsed_s = std::chrono::duration<double>(Clock::now() - start).count();
  });
  ASSERT_TRUE(run_until(io, [&] { return elapsed_s > 0.0; }));
  const double model_s = sim_link::message_timing(model_of(config), 1500).delivery_s;  // 14.4 ms
  EXPECT_GE(elapsed_s, model_s);
  EXPECT_LT(elapsed_s, model_s * 1.05);
  EXPECT_EQ(master->transfers(), 7U);
}

struct SpiPacingRun {
  double send_s = 0.0;     ///< first send queued -> last send handler
  double receive_s = 0.0;  ///< first send queued -> last message received
  uint64_t transfers = 0;
};

/// Sends `messages` messages of `bytes` bytes one way, back to back.
SpiPacingRun run_spi_pacing(const SpiTransportConfig& config, bool from_master,
                            std::size_t messages, std::size_t bytes) {
  boost::asio::io_context io;
  auto [master, slave] = make_spi_socket_pair(io, config);
  EXPECT_TRUE(run_until(io, [&] { return slave->connected(); }));
  Transport& tx = from_master ? static_cast<Transport&>(*master) : *slave;
  Transport& rx = from_master ? static_cast<Transport&>(*slave) : *master;
  std::vector<Bytes> received;
  std::vector<std::error_code> errors;
  std::size_t sent = 0;
  std::vector<Bytes> to_send;
  for (std::size_t i = 0; i < messages; ++i)
    to_send.push_back(pattern(bytes, static_cast<uint32_t>(i)));
  SpiPacingRun run;
  const auto start = Clock::now();
  for (std::size_t i = 0; i < messages; ++i) {
    tx.async_send(to_send[i], [&](std::error_code ec) {
      EXPECT_FALSE(ec);
      if (++sent == messages) {
        run.send_s = std::chrono::duration<double>(Clock::now() - start).count();
      }
    });
  }
  receive_n(rx, messages, received, errors);
  EXPECT_TRUE(run_until(
      io, [&] { return received.size() == messages; }, 4s));
  run.receive_s = std::chrono::duration<double>(Clock::now() - start).count();
  EXPECT_TRUE(run_until(
      io, [&] { return sent == messages; }, 1s));
  EXPECT_TRUE(errors.empty());
  EXPECT_EQ(received, to_send);
  run.transfers = master->transfers();
  return run;
}

/// Messages of 5000 bytes (21 transfers of 256 bytes each) one way, against the model's rate.
/// About 0.87 s at either rate (10 MHz: 1 MB, 1 MHz: 100 kB): the last transfer's timer can wake
/// late by a scheduler slice on a loaded 2-core machine (10-20 ms measured), which 50 kB at 10 MHz
/// (44 ms) could not absorb within 2%.
void expect_paced_at(double sck_hz, bool from_master, std::size_t messages) {
  constexpr std::size_t kBytes = 5000;
  const SpiTransportConfig config{.socket_path = spi_socket_path("pace"), .sck_hz = sck_hz};
  const SpiPacingRun run = run_spi_pacing(config, from_master, messages, kBytes);
  const sim_link::MessageTiming one = sim_link::message_timing(model_of(config), kBytes);
  EXPECT_EQ(run.transfers, messages * one.frames);
  // Back to back: every message occupies the bus, the last one until its delivery.
  const double model_s = static_cast<double>(messages - 1) * one.occupancy_s + one.delivery_s;
  const double payload = static_cast<double>(messages * kBytes);
  const double model_rate = payload / model_s;
  const double send_rate = payload / run.send_s, receive_rate = payload / run.receive_s;
  std::printf(
      "spi %s at %.0f Hz: %zu B in %llu transfers, model %.5f s (%.0f B/s), sender %.5f s "
      "(%+.2f%%), receiver %.5f s (%+.2f%%)\n",
      from_master ? "master->slave" : "slave->master", sck_hz, messages * kBytes,
      static_cast<unsigned long long>(run.transfers), model_s, model_rate, run.send_s,
      100.0 * (send_rate / model_rate - 1.0), run.receive_s,
      100.0 * (receive_rate / model_rate - 1.0));
  EXPECT_NEAR(send_rate / model_rate, 1.0, 0.02);
  EXPECT_NEAR(receive_rate / model_rate, 1.0, 0.02);
}

TEST(SpiTransportPacing, OneMegabyteAt10MHzMasterToSlave) { expect_paced_at(10e6, true, 200); }
TEST(SpiTransportPacing, OneMegabyteAt10MHzSlaveToMaster) { expect_paced_at(10e6, false, 200); }
TEST(SpiTransportPacing, HundredKilobytesAt1MHzMasterToSlave) { expect_paced_at(1e6, true, 20); }
TEST(SpiTransportPacing, HundredKilobytesAt1MHzSlaveToMaster) { expect_paced_at(1e6, false, 20); }

TEST(SpiTransport, ConnectingToAMissingSocketNamesThePath) {
  boost::asio::io_context io;
  const std::string path = spi_socket_path("missing");
  try {
    SpiMasterTransport master(io, {.socket_path = path});
    FAIL() << "connected to " << path;
  } catch (const std::system_error& error) {
    EXPECT_EQ(error.code(), LinkErrc::kDeviceError);
    EXPECT_NE(std::string(error.what()).find(path), std::string::npos) << error.what();
    EXPECT_NE(std::string(error.what()).find("No such file"), std::string::npos) << error.what();
  }
}

TEST(SpiTransport, ListeningOnAnExistingPathNamesIt) {
  boost::asio::io_context io;
  const std::string path = spi_socket_path("taken");
  std::ofstream(path) << "x";
  try {
    SpiSlaveTransport slave(io, {.socket_path = path});
    FAIL() << "listened on " << path;
  } catch (const std::system_error& error) {
    EXPECT_EQ(error.code(), LinkErrc::kDeviceError);
    EXPECT_NE(std::string(error.what()).find(path), std::string::npos) << error.what();
    EXPECT_NE(std::string(error.what()).find("the path exists and is not a socket"),
              std::string::npos)
        << error.what();
  }
  EXPECT_TRUE(std::filesystem::exists(path));  // not the slave's file: left alone
  std::filesystem::remove(path);
  EXPECT_FALSE(std::filesystem::exists(SocketPathLock::lock_path(path))) << "released";
}

TEST(SpiTransport, ASecondSlaveOnALivePathIsRefusedByName) {
  boost::asio::io_context io;
  const std::string path = spi_socket_path("live");
  SpiSlaveTransport slave(io, {.socket_path = path});
  try {
    SpiSlaveTransport second(io, {.socket_path = path});
    FAIL() << "a second slave listened on " << path;
  } catch (const std::system_error& error) {
    EXPECT_EQ(error.code(), LinkErrc::kDeviceError);
    EXPECT_NE(std::string(error.what())
                  .find("spi slave: cannot listen on '" + path +
                        "': another process listens there (it holds '" + path + ".lock')"),
              std::string::npos)
        << error.what();
  }
  EXPECT_TRUE(std::filesystem::is_socket(path)) << "the live slave's socket is left alone";
  EXPECT_TRUE(std::filesystem::exists(SocketPathLock::lock_path(path))) << "still the live one's";
}

TEST(SpiTransport, ASocketLeftByAKilledSlaveIsReplaced) {
  // A socket file nobody holds the lock of, as a SIGKILLed slave leaves it: bind() would fail
  // with "Address already in use" (checked first, so that the test shows the case).
  const std::string path = spi_socket_path("stale");
  {
    boost::asio::io_context io;
    boost::asio::local::stream_protocol::acceptor left(io);
    left.open();
    left.bind(boost::asio::local::stream_protocol::endpoint(path));
    left.close();  // no unlink: the file stays
  }
  ASSERT_TRUE(std::filesystem::is_socket(path));
  {
    boost::asio::io_context io;
    boost::asio::local::stream_protocol::acceptor probe(io);
    probe.open();
    boost::system::error_code ec;
    probe.bind(boost::asio::local::stream_protocol::endpoint(path), ec);
    ASSERT_EQ(ec, boost::asio::error::address_in_use) << ec.message();
  }
  boost::asio::io_context io;
  auto [master, slave] = make_spi_socket_pair(io, {.socket_path = path});
  std::vector<Bytes> received;
  std::vector<std::error_code> errors;
  master->async_send(pattern(300, 7), [](std::error_code) {});
  receive_n(*slave, 1, received, errors);
  ASSERT_TRUE(run_until(io, [&] { return received.size() == 1; })) << errors.size();
  EXPECT_EQ(received[0], pattern(300, 7));
}

TEST(SpiTransport, ASocketPathTooLongForSunPathIsNamed) {
  boost::asio::io_context io;
  const std::string path = "/tmp/" + std::string(200, 'p') + ".sock";
  try {
    SpiSlaveTransport slave(io, {.socket_path = path});
    FAIL() << "accepted a 210-byte path";
  } catch (const std::system_error& error) {
    EXPECT_EQ(error.code(), LinkErrc::kDeviceError);
    EXPECT_NE(std::string(error.what()).find(path), std::string::npos) << error.what();
  }
}

TEST(SpiTransport, TheSlaveRemovesItsSocketAtClose) {
  boost::asio::io_context io;
  const std::string path = spi_socket_path("remove");
  {
    SpiSlaveTransport slave(io, {.socket_path = path});
    EXPECT_TRUE(std::filesystem::exists(path));
  }
  EXPECT_FALSE(std::filesystem::exists(path));
  SpiSlaveTransport again(io, {.socket_path = path});  // the path is free again
}

TEST(SpiTransport, BadConfigsNameTheField) {
  boost::asio::io_context io;
  // Each config gets a fresh path, except the one that sets a path: it gets none.
  const auto message_of = [&](SpiTransportConfig config) -> std::string {
    config.socket_path = config.socket_path.empty() ? spi_socket_path("config") : "";
    try {
      SpiSlaveTransport slave(io, config);
    } catch (const std::invalid_argument& error) {
      return error.what();
    }
    return "accepted";
  };
  EXPECT_NE(message_of({.sck_hz = 0}).find("sck_hz"), std::string::npos);
  EXPECT_NE(message_of({.cs_hold_us = -1}).find("cs_hold_us"), std::string::npos);
  EXPECT_NE(message_of({.inter_transfer_gap_us = std::numeric_limits<double>::infinity()})
                .find("inter_transfer_gap_us"),
            std::string::npos);
  EXPECT_NE(message_of({.transfer_bytes = 8}).find("transfer_bytes"), std::string::npos);
  EXPECT_NE(message_of({.socket_path = "unused"}).find("socket_path"), std::string::npos);
}

TEST(SpiTransport, EndsThatDisagreeOnTheTransferSizeFailWithMalformedFrame) {
  boost::asio::io_context io;
  const std::string path = spi_socket_path("mismatch");
  SpiSlaveTransport slave(io, {.socket_path = path, .transfer_bytes = 128});
  SpiMasterTransport master(io, {.socket_path = path, .transfer_bytes = 256});
  std::vector<std::error_code> results;
  master.async_send(Bytes{1, 2, 3}, [&](std::error_code ec) { results.push_back(ec); });
  master.async_receive([&](std::error_code ec, Bytes) { results.push_back(ec); });
  slave.async_receive([&](std::error_code ec, Bytes) { results.push_back(ec); });
  ASSERT_TRUE(run_until(io, [&] { return results.size() == 3; }));
  EXPECT_EQ(results[0], LinkErrc::kMalformedFrame);  // MISO of 128 bytes where 256 were due
  EXPECT_EQ(results[1], LinkErrc::kMalformedFrame);
  EXPECT_EQ(results[2], LinkErrc::kClosed);  // the master hung up
  EXPECT_EQ(slave.stats().messages_received, 0U);
}

TEST(SpiTransport, PeerCloseEndsThePendingReceiveAndLaterSends) {
  for (const bool master_closes : {true, false}) {
    boost::asio::io_context io;
    auto [master, slave] = make_spi_socket_pair(io, {.socket_path = spi_socket_path("peer")});
    ASSERT_TRUE(run_until(io, [&] { return slave->connected(); }));
    Transport& closing = master_closes ? static_cast<Transport&>(*master) : *slave;
    Transport& waiting = master_closes ? static_cast<Transport&>(*slave) : *master;
    std::vector<std::error_code> results;
    waiting.async_receive([&](std::error_code ec, Bytes) { results.push_back(ec); });
    io.run_for(10ms);
    closing.close();
    ASSERT_TRUE(run_until(
        io, [&] { return !results.empty(); }, 1s));
    EXPECT_EQ(results[0], LinkErrc::kClosed) << "master closes " << master_closes;
    waiting.async_send(Bytes{1, 2}, [&](std::error_code ec) { results.push_back(ec); });
    ASSERT_TRUE(run_until(
        io, [&] { return results.size() == 2; }, 1s));
    EXPECT_EQ(results[1], LinkErrc::kClosed) << "master closes " << master_closes;
  }
}

TEST(SpiTransport, ClosingMidMessageNeverDeliversAPartialMessage) {
  boost::asio::io_context io;
  auto [master, slave] =
      make_spi_socket_pair(io, {.socket_path = spi_socket_path("partial"), .sck_hz = 1e6});
  std::vector<std::error_code> results;
  master->async_send(pattern(5000, 5),
                     [&](std::error_code ec) { results.push_back(ec); });  // 43 ms
  bool received = false;
  slave->async_receive([&](std::error_code ec, Bytes) { received = !ec; });
  io.run_for(15ms);
  EXPECT_TRUE(results.empty());
  master->close();
  ASSERT_TRUE(run_until(io, [&] { return results.size() == 1; }));
  EXPECT_EQ(results[0], LinkErrc::kClosed);
  io.run_for(20ms);
  EXPECT_FALSE(received);
  EXPECT_EQ(slave->stats().messages_received, 0U);
  EXPECT_GT(slave->stats().frames_received, 0U);  // segments came in, the message did not
  EXPECT_LT(master->transfers(), 21U);
}

TEST(SpiTransport, DestroyingTheMasterMidTransferIsSafe) {
  boost::asio::io_context io;
  auto [master, slave] =
      make_spi_socket_pair(io, {.socket_path = spi_socket_path("destroy"), .sck_hz = 1e6});
  std::vector<std::error_code> results;
  master->async_send(pattern(5000, 6), [&](std::error_code ec) { results.push_back(ec); });
  io.run_for(5ms);  // a read, a write and the transfer timer are outstanding
  master.reset();
  ASSERT_TRUE(run_until(io, [&] { return !results.empty(); }));
  EXPECT_EQ(results[0], LinkErrc::kClosed);
  io.restart();
  io.run_for(20ms);
  EXPECT_EQ(results.size(), 1U);
  EXPECT_EQ(slave->stats().messages_received, 0U);
}

}  // namespace
}  // namespace qlio::link
