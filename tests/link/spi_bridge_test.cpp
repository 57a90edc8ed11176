#include "link/spi_bridge.hpp"

#include <gtest/gtest.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <unistd.h>

#include <boost/asio/io_context.hpp>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <memory>
#include <stdexcept>
#include <string>
#include <system_error>
#include <vector>

#include "link/errors.hpp"
#include "link/spi_framing.hpp"
#include "link/spi_socket_wire.hpp"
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

/// How a bridge ended: set by its done handler (watch_end).
struct BridgeEnd {
  bool done = false;
  std::string error;
};

void watch_end(SpiBridge& bridge, BridgeEnd& end) {
  bridge.set_done_handler([&end](const std::string& error) {
    end.done = true;
    end.error = error;
  });
}

/// The slave listening, the bridge between, the master connected to the bridge; the bridge's
/// transfers recorded. master_sck_hz: the master's own clock (the bridge's is config's).
struct BridgedSpi {
  BridgedSpi(boost::asio::io_context& io, const std::string& impair = "none",
             double master_sck_hz = 10e6)
      : slave_config{.socket_path = spi_socket_path("bs"), .sck_hz = 10e6},
        slave(std::make_unique<SpiSlaveTransport>(io, slave_config)),
        bridge(io, bridge_config(impair)) {
    bridge.set_transfer_hook([this](const SpiBridgeTransfer& t) { transfers.push_back(t); });
    bridge.set_done_handler([this](const std::string& error) {
      done = true;
      done_error = error;
    });
    bridge.start();
    SpiTransportConfig master_config = slave_config;
    master_config.socket_path = master_path;
    master_config.sck_hz = master_sck_hz;
    master = std::make_unique<SpiMasterTransport>(io, master_config);
    EXPECT_TRUE(run_until(io, [&] { return slave->connected() && bridge.master_connected(); }));
  }
  SpiBridgeConfig bridge_config(const std::string& impair) {
    SpiBridgeConfig config;
    config.master_socket_path = master_path;
    config.link = slave_config;
    config.impairments = sim_link::parse_impairment_spec(impair);
    return config;
  }
  std::string master_path = spi_socket_path("bm");
  SpiTransportConfig slave_config;
  std::unique_ptr<SpiSlaveTransport> slave;
  SpiBridge bridge;
  std::unique_ptr<SpiMasterTransport> master;
  std::vector<SpiBridgeTransfer> transfers;
  bool done = false;
  std::string done_error;
};

/// Sends each message on `tx`; counts the send handlers that ran without error.
void send_all(Transport& tx, const std::vector<Bytes>& messages, std::size_t& sent) {
  for (const Bytes& m : messages) {
    tx.async_send(m, [&sent](std::error_code ec) {
      EXPECT_FALSE(ec) << ec.message();
      ++sent;
    });
  }
}

std::vector<Bytes> patterns(std::size_t count, std::size_t bytes, uint32_t seed) {
  std::vector<Bytes> out;
  for (std::size_t i = 0; i < count; ++i) out.push_back(pattern(bytes, seed + i));
  return out;
}

/// Runs until both ends finished their sends and every transfer clocked went through the bridge.
void settle(boost::asio::io_context& io, BridgedSpi& b, const std::size_t& sent,
            std::size_t expected_sent) {
  ASSERT_TRUE(run_until(
      io, [&] { return sent == expected_sent; }, 10s));
  ASSERT_TRUE(run_until(io, [&] {
    return b.bridge.stats().transfers == b.master->transfers() &&
           b.slave->transfers() == b.master->transfers();
  }));
  run_until(
      io, [] { return false; }, 50ms);  // the master's last transfers (data ready) end
  ASSERT_EQ(b.bridge.stats().transfers, b.master->transfers());
  ASSERT_EQ(b.slave->transfers(), b.master->transfers());
}

struct BothWays {
  std::vector<Bytes> at_slave, at_master;
};

/// Every received message is a sent one, in the order sent (none corrupted, none reordered).
void expect_subsequence(const std::vector<Bytes>& received, const std::vector<Bytes>& sent) {
  std::size_t next = 0;
  for (const Bytes& message : received) {
    while (next < sent.size() && sent[next] != message) ++next;
    ASSERT_LT(next, sent.size()) << "a delivered message matches no sent one (corrupted)";
    ++next;
  }
}

/// Sends down (master -> slave) and up at once, receives what arrives until both ends finished
/// sending and the link settled; checks that nothing failed and that what arrived is intact.
BothWays run_both_ways(boost::asio::io_context& io, BridgedSpi& b, const std::vector<Bytes>& down,
                       const std::vector<Bytes>& up) {
  BothWays r;
  std::size_t sent = 0;
  send_all(*b.master, down, sent);
  send_all(*b.slave, up, sent);
  std::vector<std::error_code> errors;
  receive_n(*b.slave, down.size(), r.at_slave, errors);
  receive_n(*b.master, up.size(), r.at_master, errors);
  settle(io, b, sent, down.size() + up.size());
  EXPECT_TRUE(errors.empty());
  expect_subsequence(r.at_slave, down);
  expect_subsequence(r.at_master, up);
  return r;
}

bool valid(const Bytes& transfer) {
  return !transfer.empty() && (transfer[0] & kSpiStatusValid) != 0;
}

TEST(SpiBridge, MessagesCrossBothWaysIntactAndTheCountsAreTheEnds) {
  boost::asio::io_context io;
  BridgedSpi b(io);
  const std::vector<Bytes> down = {pattern(0, 1), pattern(1, 2), pattern(248, 3), pattern(249, 4),
                                   pattern(5000, 5)};
  const std::vector<Bytes> up = {pattern(5000, 6), pattern(17, 7), pattern(0, 8)};
  std::size_t sent = 0;
  send_all(*b.master, down, sent);
  send_all(*b.slave, up, sent);
  std::vector<Bytes> at_slave, at_master;
  std::vector<std::error_code> errors;
  receive_n(*b.slave, down.size(), at_slave, errors);
  receive_n(*b.master, up.size(), at_master, errors);
  settle(io, b, sent, down.size() + up.size());
  ASSERT_TRUE(run_until(io, [&] { return at_slave.size() == down.size(); }));
  ASSERT_TRUE(run_until(io, [&] { return at_master.size() == up.size(); }));
  EXPECT_TRUE(errors.empty());
  EXPECT_EQ(at_slave, down);
  EXPECT_EQ(at_master, up);
  // The bridge's counts are the ends' own.
  const SpiBridgeStats& s = b.bridge.stats();
  EXPECT_EQ(s.mosi.segments, b.master->stats().frames_sent);
  EXPECT_EQ(s.miso.segments, b.slave->stats().frames_sent);
  EXPECT_EQ(s.mosi.bytes, b.master->stats().wire_bytes_sent);
  EXPECT_EQ(s.miso.bytes, b.slave->stats().wire_bytes_sent);
  EXPECT_EQ(s.mosi.transfers, b.master->transfers());
  EXPECT_EQ(s.mosi.bits_flipped + s.miso.bits_flipped + s.mosi.transfers_lost, 0u);
  EXPECT_NEAR(s.busy_s, static_cast<double>(s.transfers) * b.bridge.transfer_s(), 1e-9);
  // 5 + 3 messages: 1 + 1 + 1 + 2 + 21 segments down, 21 + 1 + 1 up (5000 B = 21 x 248 B).
  EXPECT_EQ(b.master->stats().frames_sent, 26u);
  EXPECT_EQ(b.slave->stats().frames_sent, 23u);
  ASSERT_EQ(b.transfers.size(), s.transfers);
  for (std::size_t i = 0; i < b.transfers.size(); ++i) {
    const SpiBridgeTransfer& t = b.transfers[i];
    EXPECT_EQ(t.index, i);
    EXPECT_EQ(t.mosi, t.mosi_sent);
    EXPECT_EQ(t.miso, t.miso_sent);
    EXPECT_FALSE(t.altered());
    if (i > 0) {
      EXPECT_GE(t.t_select_s - b.transfers[i - 1].t_select_s, b.bridge.period_s() - 1e-9);
    }
  }
  EXPECT_FALSE(b.done);
}

// The bridge enforces the clock: at 10 MHz 1 MB one way (200 x 5000 B, 4200 transfers, ~0.88 s)
// arrives at the model's rate within 2% whether the master paces itself at 10 MHz or clocks at
// 1 GHz, and consecutive transfers of the busy period are spi_transfer_period_s apart on the
// emulator's wire.
class SpiBridgePacing : public ::testing::TestWithParam<double> {};

TEST_P(SpiBridgePacing, ThroughputIsTheModelsRateAt10MHz) {
  boost::asio::io_context io;
  BridgedSpi b(io, "none", GetParam());
  constexpr std::size_t kMessages = 200, kBytes = 5000;
  const std::vector<Bytes> messages = patterns(kMessages, kBytes, 100);
  std::vector<Bytes> received;
  std::vector<std::error_code> errors;
  std::size_t sent = 0;
  const auto start = Clock::now();
  send_all(*b.master, messages, sent);
  receive_n(*b.slave, kMessages, received, errors);
  ASSERT_TRUE(run_until(
      io, [&] { return received.size() == kMessages; }, 5s));
  const double elapsed_s = std::chrono::duration<double>(Clock::now() - start).count();
  EXPECT_EQ(received, messages);
  sim_link::LinkConfig model;
  model.kind = sim_link::LinkKind::kSpi;
  model.bitrate_bps = 10e6;
  model.spi = spi_timing_model(b.slave_config);
  const sim_link::MessageTiming one = sim_link::message_timing(model, kBytes);
  const double model_s = static_cast<double>(kMessages - 1) * one.occupancy_s + one.delivery_s;
  const double rate = kMessages * kBytes / elapsed_s, model_rate = kMessages * kBytes / model_s;
  // The period on the emulator's wire: the select times of the busy period.
  std::size_t on_period = 0, shorter = 0;
  for (std::size_t i = 1; i < b.transfers.size(); ++i) {
    const double dt = b.transfers[i].t_select_s - b.transfers[i - 1].t_select_s;
    on_period += std::abs(dt - spi_transfer_period_s(b.slave_config)) < 1e-9;
    shorter += dt < spi_transfer_period_s(b.slave_config) - 1e-9;
  }
  std::printf(
      "spi bridge at 10 MHz, master clocking at %.0f Hz: %zu B in %zu transfers, %.5f s, model "
      "%.5f s (%+.2f%%); %zu of %zu transfer intervals exactly %.1f us, %zu shorter\n",
      GetParam(), kMessages * kBytes, b.transfers.size(), elapsed_s, model_s,
      100.0 * (rate / model_rate - 1.0), on_period, b.transfers.size() - 1,
      1e6 * spi_transfer_period_s(b.slave_config), shorter);
  EXPECT_NEAR(rate / model_rate, 1.0, 0.02);
  EXPECT_NEAR(b.bridge.period_s(), 208.8e-6, 1e-12);  // 1 + 204.8 + 1 us, then the 2 us gap
  ASSERT_GE(b.transfers.size(), kMessages * one.frames - 1);
  EXPECT_EQ(shorter, 0u);
  EXPECT_GE(on_period, 95 * (b.transfers.size() - 1) / 100);
}

INSTANTIATE_TEST_SUITE_P(MasterClock, SpiBridgePacing, ::testing::Values(10e6, 1e9),
                         [](const auto& info) {
                           return info.param == 10e6 ? std::string("master10MHz")
                                                     : std::string("master1GHz");
                         });

/// Per receiving end, what the bridge's record says its reassembler must drop: the transfers
/// that arrive with VALID set and bytes other than the sender's (a 248-byte message fills its
/// segment, so every bit of it is under the CRC; an idle transfer hit in its VALID bit is
/// garbage).
std::size_t expected_drops(const std::vector<SpiBridgeTransfer>& transfers, bool mosi) {
  std::size_t drops = 0;
  for (const SpiBridgeTransfer& t : transfers) {
    const Bytes& got = mosi ? t.mosi : t.miso;
    const Bytes& sent = mosi ? t.mosi_sent : t.miso_sent;
    drops += valid(got) && got != sent;
  }
  return drops;
}

// BER 1e-4 on both lines (each 2048-bit transfer is hit with P = 18.5%): no corrupted message is
// ever delivered, each receiver drops exactly the corrupted segments the bridge's record shows,
// and the intact ones arrive.
TEST(SpiBridge, BitErrorsAreDroppedByTheReceiversAsTheBridgeRecorded) {
  boost::asio::io_context io;
  BridgedSpi b(io, "ber=1e-4,seed=5");
  constexpr std::size_t kMessages = 600, kBytes = 248;
  const BothWays r =
      run_both_ways(io, b, patterns(kMessages, kBytes, 1000), patterns(kMessages, kBytes, 5000));
  const std::vector<Bytes>& at_slave = r.at_slave;
  const std::vector<Bytes>& at_master = r.at_master;
  const SpiBridgeStats& s = b.bridge.stats();
  ASSERT_EQ(b.transfers.size(), s.transfers);
  std::size_t intact[2] = {0, 0}, corrupted[2] = {0, 0}, flipped[2] = {0, 0};
  for (const SpiBridgeTransfer& t : b.transfers) {
    intact[0] += valid(t.mosi_sent) && t.mosi == t.mosi_sent;
    intact[1] += valid(t.miso_sent) && t.miso == t.miso_sent;
    corrupted[0] += t.mosi_bits_flipped > 0;
    corrupted[1] += t.miso_bits_flipped > 0;
    flipped[0] += t.mosi_bits_flipped;
    flipped[1] += t.miso_bits_flipped;
  }
  EXPECT_EQ(s.mosi.transfers_corrupted, corrupted[0]);
  EXPECT_EQ(s.miso.transfers_corrupted, corrupted[1]);
  EXPECT_EQ(s.mosi.bits_flipped, flipped[0]);
  EXPECT_EQ(s.miso.bits_flipped, flipped[1]);
  ASSERT_GT(s.mosi.segments_corrupted, 50u) << "the run must exercise bit errors";
  ASSERT_GT(s.miso.segments_corrupted, 50u) << "the run must exercise bit errors";
  // The receivers drop what the bridge corrupted, and deliver what it left intact.
  EXPECT_EQ(b.slave->reassembler_stats().dropped(), expected_drops(b.transfers, true));
  EXPECT_EQ(b.master->reassembler_stats().dropped(), expected_drops(b.transfers, false));
  EXPECT_EQ(at_slave.size(), intact[0]);
  EXPECT_EQ(at_master.size(), intact[1]);
  std::printf(
      "spi bridge BER 1e-4: %llu transfers; MOSI %llu segments, %llu corrupted (%llu bits), "
      "slave dropped %llu, delivered %zu; MISO %llu segments, %llu corrupted (%llu bits), master "
      "dropped %llu, delivered %zu; data ready restored %llu times\n",
      static_cast<unsigned long long>(s.transfers),
      static_cast<unsigned long long>(s.mosi.segments),
      static_cast<unsigned long long>(s.mosi.segments_corrupted),
      static_cast<unsigned long long>(s.mosi.bits_flipped),
      static_cast<unsigned long long>(b.slave->reassembler_stats().dropped()), at_slave.size(),
      static_cast<unsigned long long>(s.miso.segments),
      static_cast<unsigned long long>(s.miso.segments_corrupted),
      static_cast<unsigned long long>(s.miso.bits_flipped),
      static_cast<unsigned long long>(b.master->reassembler_stats().dropped()), at_master.size(),
      static_cast<unsigned long long>(s.ready_restored));
}

/// Sequence gaps a receiver must see: runs of lost segments with a segment after them.
std::size_t expected_gaps(const std::vector<SpiBridgeTransfer>& transfers, bool mosi) {
  std::size_t gaps = 0;
  bool in_run = false;
  for (const SpiBridgeTransfer& t : transfers) {
    if (!valid(mosi ? t.mosi_sent : t.miso_sent)) continue;
    const bool lost = mosi ? t.mosi_lost : t.miso_lost;
    if (!lost && in_run) ++gaps;
    in_run = lost;
  }
  return gaps;
}

/// Messages of `segments` segments each, in order: delivered iff none of their segments is lost.
std::size_t expected_delivered(const std::vector<SpiBridgeTransfer>& transfers, bool mosi,
                               std::size_t segments) {
  std::size_t delivered = 0, index = 0;
  bool any_lost = false;
  for (const SpiBridgeTransfer& t : transfers) {
    if (!valid(mosi ? t.mosi_sent : t.miso_sent)) continue;
    any_lost |= mosi ? t.mosi_lost : t.miso_lost;
    if (++index % segments == 0) {
      delivered += !any_lost;
      any_lost = false;
    }
  }
  return delivered;
}

// Loss 5% on both lines, messages of 3 segments: every run of lost segments is a sequence gap at
// the receiver, no message with a lost segment is delivered, none without one is held back.
TEST(SpiBridge, EveryLostSegmentIsDetectedByTheReceiver) {
  boost::asio::io_context io;
  BridgedSpi b(io, "loss=0.05,seed=9");
  constexpr std::size_t kMessages = 300, kBytes = 600;  // 248 + 248 + 104
  const BothWays r =
      run_both_ways(io, b, patterns(kMessages, kBytes, 1), patterns(kMessages, kBytes, 7000));
  const std::vector<Bytes>& at_slave = r.at_slave;
  const std::vector<Bytes>& at_master = r.at_master;
  const SpiBridgeStats& s = b.bridge.stats();
  ASSERT_GT(s.mosi.segments_lost, 20u) << "the run must exercise loss";
  ASSERT_GT(s.miso.segments_lost, 20u) << "the run must exercise loss";
  EXPECT_EQ(b.slave->reassembler_stats().sequence_gaps, expected_gaps(b.transfers, true));
  EXPECT_EQ(b.master->reassembler_stats().sequence_gaps, expected_gaps(b.transfers, false));
  EXPECT_EQ(at_slave.size(), expected_delivered(b.transfers, true, 3));
  EXPECT_EQ(at_master.size(), expected_delivered(b.transfers, false, 3));
  for (const SpiBridgeTransfer& t : b.transfers) {
    if (t.mosi_lost) {
      EXPECT_EQ(t.mosi, Bytes(t.mosi.size(), 0));
    }
    if (t.miso_lost) {
      EXPECT_EQ(t.miso, Bytes(t.miso.size(), 0));
    }
  }
  std::printf(
      "spi bridge loss 5%%: MOSI %llu of %llu segments lost, slave saw %llu gaps, delivered %zu; "
      "MISO %llu of %llu lost, master saw %llu gaps, delivered %zu; data ready restored %llu\n",
      static_cast<unsigned long long>(s.mosi.segments_lost),
      static_cast<unsigned long long>(s.mosi.segments),
      static_cast<unsigned long long>(b.slave->reassembler_stats().sequence_gaps), at_slave.size(),
      static_cast<unsigned long long>(s.miso.segments_lost),
      static_cast<unsigned long long>(s.miso.segments),
      static_cast<unsigned long long>(b.master->reassembler_stats().sequence_gaps),
      at_master.size(), static_cast<unsigned long long>(s.ready_restored));
}

/// A Unix stream socket and the address of path.
int raw_socket(const std::string& path, sockaddr_un& address) {
  address = sockaddr_un{};
  address.sun_family = AF_UNIX;
  path.copy(address.sun_path, sizeof(address.sun_path) - 1);
  return ::socket(AF_UNIX, SOCK_STREAM, 0);
}

/// A raw Unix stream client (a misbehaving master).
int connect_raw(const std::string& path) {
  sockaddr_un address;
  const int fd = raw_socket(path, address);
  EXPECT_EQ(::connect(fd, reinterpret_cast<const sockaddr*>(&address), sizeof(address)), 0);
  return fd;
}

void write_raw(int fd, const Bytes& bytes) {
  ASSERT_EQ(::write(fd, bytes.data(), bytes.size()), static_cast<ssize_t>(bytes.size()));
}

// A master sends a transfer carrying a whole message, then garbage: the bridge ends naming the
// problem, the message it had accepted still reaches the slave, then the slave's link closes.
TEST(SpiBridge, AMalformedMessageEndsTheBridgeAfterWhatWasAlreadyForwarded) {
  boost::asio::io_context io;
  const SpiTransportConfig slave_config{.socket_path = spi_socket_path("ms")};
  SpiSlaveTransport slave(io, slave_config);
  SpiBridgeConfig config;
  config.master_socket_path = spi_socket_path("mm");
  config.link = slave_config;
  SpiBridge bridge(io, config);
  BridgeEnd end;
  watch_end(bridge, end);
  auto& [done, error] = end;
  bridge.start();
  const int fd = connect_raw(config.master_socket_path);
  const Bytes message = pattern(100, 3);
  const Bytes mosi = encode_spi_segment(kSpiStatusStart | kSpiStatusEnd, 0, message, 256);
  write_raw(fd, encode_spi_socket_message(kSpiSocketSelect, {}));
  write_raw(fd, encode_spi_socket_message(kSpiSocketDeselect, mosi));
  write_raw(fd, Bytes{0x07, 0, 0, 0, 0});
  std::vector<Bytes> received;
  std::vector<std::error_code> errors;
  receive_n(slave, 2, received, errors);
  ASSERT_TRUE(run_until(io, [&] { return done && !errors.empty(); }));
  EXPECT_EQ(error, "spi bridge: malformed message from the master: unknown message type 0x07");
  ASSERT_EQ(received.size(), 1u);
  EXPECT_EQ(received[0], message);
  EXPECT_EQ(errors[0], LinkErrc::kClosed);
  ::close(fd);
}

/// A raw Unix stream server (a misbehaving slave); returns the listening fd.
int listen_raw(const std::string& path) {
  sockaddr_un address;
  const int fd = raw_socket(path, address);
  EXPECT_EQ(::bind(fd, reinterpret_cast<const sockaddr*>(&address), sizeof(address)), 0);
  EXPECT_EQ(::listen(fd, 1), 0);
  return fd;
}

// A slave that answers before any SELECT: out of turn, named.
TEST(SpiBridge, AMisoWithoutSelectEndsTheBridge) {
  boost::asio::io_context io;
  SpiBridgeConfig config;
  config.master_socket_path = spi_socket_path("om");
  config.link.socket_path = spi_socket_path("os");
  const int listener = listen_raw(config.link.socket_path);
  SpiBridge bridge(io, config);
  BridgeEnd end;
  watch_end(bridge, end);
  auto& [done, error] = end;
  bool connected = false;
  bridge.set_connected_handler([&] { connected = true; });
  bridge.start();
  ASSERT_TRUE(run_until(io, [&] { return connected; }));
  const int fd = ::accept(listener, nullptr, nullptr);
  write_raw(fd, encode_spi_socket_message(kSpiSocketMiso, Bytes(256, 0)));
  ASSERT_TRUE(run_until(io, [&] { return done; }));
  EXPECT_EQ(error,
            "spi bridge: malformed message from the slave: MISO with no SELECT waiting for it");
  // A MISO of the wrong size is named with its length.
  ::close(fd);
  ::close(listener);
  std::filesystem::remove(config.link.socket_path);
}

TEST(SpiBridge, AWrongLengthIsNamed) {
  SpiSocketDecoder decoder(256);
  decoder.append(encode_spi_socket_message(kSpiSocketMiso, Bytes(12, 0)));
  EXPECT_FALSE(decoder.next());
  EXPECT_EQ(decoder.error(), "MISO of 12 bytes, expected 256 (the ends' transfer_bytes differ?)");
  SpiSocketDecoder ready(256);
  ready.append(Bytes{kSpiSocketReady, 0xFF, 0xFF, 0xFF, 0xFF});  // never waits for 4 GiB
  EXPECT_FALSE(ready.next());
  EXPECT_EQ(ready.error(), "READY of 4294967295 bytes, expected 1");
}

TEST(SpiBridge, ASlaveThatNeverAppearsIsNamed) {
  boost::asio::io_context io;
  SpiBridgeConfig config;
  config.master_socket_path = spi_socket_path("nm");
  config.link.socket_path = spi_socket_path("ns");
  config.connect_timeout_s = 0.1;
  SpiBridge bridge(io, config);
  BridgeEnd end;
  watch_end(bridge, end);
  auto& [done, error] = end;
  const auto start = Clock::now();
  bridge.start();
  ASSERT_TRUE(run_until(io, [&] { return done; }));
  EXPECT_GE(Clock::now() - start, 100ms);
  EXPECT_NE(error.find("no SPI slave listening on '" + config.link.socket_path + "' after 0.1 s"),
            std::string::npos)
      << error;
  EXPECT_FALSE(std::filesystem::exists(config.master_socket_path));  // removed at the end
}

TEST(SpiBridge, BadConfigsAreNamed) {
  boost::asio::io_context io;
  SpiBridgeConfig config;
  config.master_socket_path = spi_socket_path("cm");
  config.link.socket_path = spi_socket_path("cs");
  config.impairments = sim_link::parse_impairment_spec("delay=1ms");
  try {
    SpiBridge bridge(io, config);
    FAIL() << "delay accepted";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("delay/jitter impairments are not modelled on SPI"),
              std::string::npos)
        << e.what();
  }
  config.impairments = {};
  config.link.sck_hz = 0;
  EXPECT_THROW(SpiBridge(io, config), std::invalid_argument);
  config.link.sck_hz = 10e6;
  config.link.socket_path = config.master_socket_path;
  EXPECT_THROW(SpiBridge(io, config), std::invalid_argument);
  EXPECT_FALSE(std::filesystem::exists(config.master_socket_path));
}

}  // namespace
}  // namespace qlio::link
