#include "link/isotp_transport.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <boost/asio/io_context.hpp>
#include <boost/asio/post.hpp>
#include <chrono>
#include <functional>
#include <memory>
#include <stdexcept>
#include <vector>

#include "link/errors.hpp"
#include "link/memory_can_bus.hpp"
#include "sim_link/frame_timing.hpp"
#include "tests/link/capture_test_util.hpp"
#include "tests/link/transport_test_util.hpp"

namespace qlio::link {
namespace {

using namespace std::chrono_literals;
using test::make_frame;
using test::pattern;
using test::receive_n;
using test::run_until;

constexpr uint32_t kEndAId = 0x7E0;
constexpr uint32_t kEndBId = 0x7E8;

IsoTpConfig config_a(bool fd) {
  IsoTpConfig config;
  config.tx_id = kEndAId;
  config.rx_id = kEndBId;
  config.padding = 0xCC;
  if (fd) {
    config.fd = true;
    config.brs = true;
    config.tx_dl = 64;
  }
  return config;
}

IsoTpConfig swapped(IsoTpConfig config) {
  std::swap(config.tx_id, config.rx_id);
  return config;
}

// What the independent model says one side puts on the bus: its messages' data frames and the
// FCs it answers the peer's messages with.
struct WireCount {
  uint64_t frames = 0, bytes = 0;
};

WireCount planned(const std::vector<Bytes>& own, const std::vector<Bytes>& peers,
                  const IsoTpConfig& config) {
  WireCount count;
  const auto add = [&](const Bytes& m, bool fc) {
    for (const sim_link::IsoTpFrame& f :
         sim_link::plan_isotp(m.size(), config.tx_dl, config.padding.has_value()).frames) {
      if ((f.type == sim_link::IsoTpFrameType::kFlowControl) != fc) continue;
      ++count.frames;
      count.bytes += f.frame_bytes;
    }
  };
  for (const Bytes& m : own) add(m, false);
  for (const Bytes& m : peers) add(m, true);
  return count;
}

WireCount logged(const MemoryCanBus& bus, std::size_t node) {
  WireCount count;
  for (const MemoryCanBus::Record& r : bus.log()) {
    if (r.node != node) continue;
    ++count.frames;
    count.bytes += r.frame.len;
  }
  return count;
}

// ---- the bus ----------------------------------------------------------------------------------

TEST(MemoryCanBus, DeliversToEveryOtherNodeInOrderAndLogs) {
  boost::asio::io_context io;
  MemoryCanBus bus(io);
  CanChannel& a = bus.add_node("a");
  CanChannel& b = bus.add_node("b");
  CanChannel& c = bus.add_node("c");
  EXPECT_TRUE(a.fd_capable());
  EXPECT_EQ(a.describe(), "memcan:a");
  std::vector<std::error_code> writes;
  a.async_write(make_frame(0x100, {1}), [&](std::error_code ec) { writes.push_back(ec); });
  a.async_write(make_frame(0x101, {2, 3}), [&](std::error_code ec) { writes.push_back(ec); });
  EXPECT_TRUE(writes.empty());  // posted
  std::vector<uint32_t> at_b;
  bool a_read = false;
  std::function<void()> read_b = [&] {
    b.async_read([&](std::error_code ec, const CanFrame& frame, double) {
      ASSERT_FALSE(ec);
      at_b.push_back(frame.id);
      if (at_b.size() < 2) read_b();
    });
  };
  read_b();
  a.async_read([&](std::error_code, const CanFrame&, double) { a_read = true; });
  ASSERT_TRUE(run_until(io, [&] { return writes.size() == 2 && at_b.size() == 2; }));
  EXPECT_EQ(writes, (std::vector<std::error_code>{{}, {}}));
  EXPECT_EQ(at_b, (std::vector<uint32_t>{0x100, 0x101}));
  EXPECT_FALSE(a_read);  // the writer does not hear itself
  // c had no read pending: its frames were queued, in order.
  std::vector<CanFrame> at_c;
  c.async_read([&](std::error_code, const CanFrame& f, double) {
    at_c.push_back(f);
    c.async_read([&](std::error_code, const CanFrame& g, double) { at_c.push_back(g); });
  });
  ASSERT_TRUE(run_until(io, [&] { return at_c.size() == 2; }));
  EXPECT_EQ(at_c[0], make_frame(0x100, {1}));
  EXPECT_EQ(at_c[1], make_frame(0x101, {2, 3}));
  ASSERT_EQ(bus.log().size(), 2u);
  EXPECT_EQ(bus.log()[1].node, 0u);
  EXPECT_EQ(bus.log()[1].frame, make_frame(0x101, {2, 3}));
  EXPECT_EQ(bus.frames_written(0), 2u);
  EXPECT_EQ(bus.frames_written(1), 0u);
}

TEST(MemoryCanBus, RefusesInvalidFramesFdOnClassicAndClosedNodes) {
  boost::asio::io_context io;
  MemoryCanBus bus(io, {.fd_capable = false});
  CanChannel& a = bus.add_node("a");
  CanChannel& b = bus.add_node("b");
  EXPECT_FALSE(a.fd_capable());
  std::vector<std::error_code> results;
  const auto record = [&](std::error_code ec) { results.push_back(ec); };
  CanFrame too_long = make_frame(0x100, {1, 2, 3, 4, 5, 6, 7, 8});
  too_long.len = 9;
  a.async_write(too_long, record);
  CanFrame fd = make_frame(0x100, {1});
  fd.fd = true;
  a.async_write(fd, record);
  bool b_closed = false;
  b.async_read(
      [&](std::error_code ec, const CanFrame&, double) { b_closed = ec == LinkErrc::kClosed; });
  b.close();
  b.close();  // idempotent
  b.async_write(make_frame(0x100, {1}), record);
  a.async_write(make_frame(0x100, {1}), record);  // fine: nobody else listens
  ASSERT_TRUE(run_until(io, [&] { return results.size() == 4 && b_closed; }));
  EXPECT_EQ(results[0], LinkErrc::kMalformedFrame);
  EXPECT_EQ(results[1], LinkErrc::kDeviceError);
  EXPECT_EQ(results[2], LinkErrc::kClosed);
  EXPECT_FALSE(results[3]);
  EXPECT_EQ(bus.log().size(), 1u);
}

// ---- two transports ---------------------------------------------------------------------------

class IsoTpTransportExchange : public ::testing::TestWithParam<bool> {};  // CAN FD?

TEST_P(IsoTpTransportExchange, MessagesBothWaysArriveInOrderAndStatsMatchTheBus) {
  const bool fd = GetParam();
  boost::asio::io_context io;
  MemoryCanBus bus(io);
  IsoTpTransport a(io, bus.add_node("a"), config_a(fd));
  IsoTpTransport b(io, bus.add_node("b"), swapped(config_a(fd)));
  std::vector<Bytes> to_b, to_a;
  std::vector<std::error_code> results;
  for (std::size_t size : {1, 7, 62, 1500, 5000}) {
    to_b.push_back(pattern(size, 1));
    to_a.push_back(pattern(size, 2));
    a.async_send(to_b.back(), [&](std::error_code ec) { results.push_back(ec); });
    b.async_send(to_a.back(), [&](std::error_code ec) { results.push_back(ec); });
  }
  std::vector<Bytes> at_b, at_a;
  std::vector<std::error_code> receive_errors;
  receive_n(b, to_b.size(), at_b, receive_errors);
  receive_n(a, to_a.size(), at_a, receive_errors);
  ASSERT_TRUE(
      run_until(io, [&] { return results.size() == 10 && at_a.size() + at_b.size() == 10; }))
      << results.size() << " sends, " << at_a.size() << " + " << at_b.size() << " received";
  for (std::error_code ec : results) EXPECT_FALSE(ec) << ec.message();
  EXPECT_TRUE(receive_errors.empty());
  EXPECT_EQ(at_b, to_b);
  EXPECT_EQ(at_a, to_a);

  const WireCount a_plan = planned(to_b, to_a, config_a(fd));
  const WireCount b_plan = planned(to_a, to_b, swapped(config_a(fd)));
  const TransportStats sa = a.stats(), sb = b.stats();
  EXPECT_EQ(sa.frames_sent, logged(bus, 0).frames);
  EXPECT_EQ(sa.wire_bytes_sent, logged(bus, 0).bytes);
  EXPECT_EQ(sb.frames_sent, logged(bus, 1).frames);
  EXPECT_EQ(sa.frames_sent, a_plan.frames);
  EXPECT_EQ(sa.wire_bytes_sent, a_plan.bytes);
  EXPECT_EQ(sb.frames_sent, b_plan.frames);
  EXPECT_EQ(sb.wire_bytes_sent, b_plan.bytes);
  EXPECT_EQ(sb.frames_received, sa.frames_sent);
  EXPECT_EQ(sa.frames_received, sb.frames_sent);
  EXPECT_EQ(sb.wire_bytes_received, sa.wire_bytes_sent);
  for (const TransportStats* s : {&sa, &sb}) {
    EXPECT_EQ(s->messages_sent, 5u);
    EXPECT_EQ(s->messages_received, 5u);
    EXPECT_EQ(s->payload_bytes_sent, 1u + 7 + 62 + 1500 + 5000);
    EXPECT_EQ(s->payload_bytes_received, 1u + 7 + 62 + 1500 + 5000);
    EXPECT_EQ(s->frames_dropped, 0u);
    EXPECT_EQ(s->messages_failed, 0u);
  }
  for (const MemoryCanBus::Record& r : bus.log()) EXPECT_EQ(r.frame.fd, fd);
}

INSTANTIATE_TEST_SUITE_P(ClassicAndFd, IsoTpTransportExchange, ::testing::Bool(),
                         [](const ::testing::TestParamInfo<bool>& info) {
                           return info.param ? std::string("fd") : std::string("classic");
                         });

TEST(IsoTpTransport, TwoPairsShareOneBusWithoutCrosstalk) {
  boost::asio::io_context io;
  MemoryCanBus bus(io);
  IsoTpConfig second = config_a(false);
  second.tx_id = 0x7E1;
  second.rx_id = 0x7E9;
  IsoTpTransport a(io, bus.add_node("a"), config_a(false));
  IsoTpTransport b(io, bus.add_node("b"), swapped(config_a(false)));
  IsoTpTransport c(io, bus.add_node("c"), second);
  IsoTpTransport d(io, bus.add_node("d"), swapped(second));
  std::vector<std::error_code> results;
  const auto record = [&](std::error_code ec) { results.push_back(ec); };
  a.async_send(pattern(300, 1), record);
  c.async_send(pattern(400, 2), record);
  std::vector<Bytes> at_b, at_d;
  std::vector<std::error_code> errors;
  receive_n(b, 1, at_b, errors);
  receive_n(d, 1, at_d, errors);
  ASSERT_TRUE(run_until(io, [&] { return results.size() == 2 && at_b.size() + at_d.size() == 2; }));
  EXPECT_EQ(at_b, std::vector<Bytes>{pattern(300, 1)});
  EXPECT_EQ(at_d, std::vector<Bytes>{pattern(400, 2)});
  // b counts only a's frames (FF + 42 CFs), not c's.
  EXPECT_EQ(b.stats().frames_received, a.stats().frames_sent);
  EXPECT_EQ(a.stats().frames_sent, 43u);
  EXPECT_GT(b.engine_stats().frames_ignored, 0u);
}

TEST(IsoTpTransport, ConsecutiveFramesKeepTheReceiversStMinOnTheBus) {
  boost::asio::io_context io;
  MemoryCanBus bus(io);
  IsoTpConfig receiver = swapped(config_a(false));
  receiver.st_min_us = 2000;  // 0x02
  receiver.block_size = 8;
  IsoTpTransport a(io, bus.add_node("a"), config_a(false));
  IsoTpTransport b(io, bus.add_node("b"), receiver);
  std::vector<std::error_code> results;
  a.async_send(pattern(150, 9), [&](std::error_code ec) { results.push_back(ec); });
  std::vector<Bytes> received;
  std::vector<std::error_code> errors;
  receive_n(b, 1, received, errors);
  ASSERT_TRUE(run_until(io, [&] { return !results.empty() && !received.empty(); }));
  EXPECT_FALSE(results[0]);
  EXPECT_EQ(received, std::vector<Bytes>{pattern(150, 9)});
  std::vector<double> cf_times;
  for (const MemoryCanBus::Record& r : bus.log()) {
    if (r.node == 0 && (r.frame.data[0] >> 4) == 2) cf_times.push_back(r.t_s);
  }
  ASSERT_EQ(cf_times.size(), 21u);  // ceil(144 / 7), in blocks of 8 (3 FCs)
  EXPECT_EQ(bus.frames_written(1), 3u);
  for (std::size_t i = 1; i < cf_times.size(); ++i) {
    EXPECT_GE(cf_times[i] - cf_times[i - 1], 0.002) << "CF " << i;
  }
  EXPECT_LT(cf_times.back() - cf_times.front(), 1.0);  // paced, not stalled
}

TEST(IsoTpTransport, ReceiverThatNeverSendsFlowControlFailsTheSendWithNBs) {
  boost::asio::io_context io;
  MemoryCanBus bus(io);
  IsoTpConfig config = config_a(false);
  config.n_bs_timeout_s = 0.1;
  IsoTpTransport a(io, bus.add_node("a"), config);
  bus.add_node("silent");  // hears the FF, never answers
  std::vector<std::error_code> results;
  const auto start = std::chrono::steady_clock::now();
  std::chrono::duration<double> elapsed{};
  a.async_send(pattern(100, 3), [&](std::error_code ec) {
    elapsed = std::chrono::steady_clock::now() - start;
    results.push_back(ec);
  });
  ASSERT_TRUE(run_until(
      io, [&] { return !results.empty(); }, 5s));
  EXPECT_EQ(results[0], LinkErrc::kTimeoutBs);
  EXPECT_GE(elapsed.count(), 0.1);
  EXPECT_LT(elapsed.count(), 1.0);
  EXPECT_EQ(bus.frames_written(0), 1u);  // the FF only
  EXPECT_EQ(a.stats().frames_sent, 1u);
  EXPECT_EQ(a.stats().messages_failed, 1u);
  EXPECT_EQ(a.stats().messages_sent, 0u);
  // The link stays usable: a single frame needs no flow control.
  a.async_send(Bytes{9, 8, 7}, [&](std::error_code ec) { results.push_back(ec); });
  ASSERT_TRUE(run_until(io, [&] { return results.size() == 2; }));
  EXPECT_FALSE(results[1]);
  EXPECT_EQ(bus.log().back().frame, make_frame(kEndAId, {0x03, 9, 8, 7, 0xCC, 0xCC, 0xCC, 0xCC}));
}

TEST(IsoTpTransport, MissingConsecutiveFramesAreCountedAndSkipped) {
  boost::asio::io_context io;
  MemoryCanBus bus(io);
  IsoTpConfig config = config_a(false);
  config.n_cr_timeout_s = 0.1;
  IsoTpTransport a(io, bus.add_node("a"), config);
  CanChannel& peer = bus.add_node("peer");
  std::vector<Bytes> received;
  std::vector<std::error_code> errors;
  receive_n(a, 1, received, errors);
  peer.async_write(make_frame(kEndBId, {0x10, 20, 1, 2, 3, 4, 5, 6}), [](std::error_code) {});
  ASSERT_TRUE(run_until(
      io, [&] { return a.stats().messages_failed == 1; }, 5s));
  EXPECT_TRUE(received.empty());
  EXPECT_EQ(bus.frames_written(0), 1u);  // a answered the FF with its FC
  EXPECT_EQ(bus.log().back().frame,
            make_frame(kEndAId, {0x30, 0, 0, 0xCC, 0xCC, 0xCC, 0xCC, 0xCC}));
  peer.async_write(make_frame(kEndBId, {0x02, 0xAB, 0xCD}), [](std::error_code) {});
  ASSERT_TRUE(run_until(io, [&] { return !received.empty(); }));
  EXPECT_EQ(received[0], (Bytes{0xAB, 0xCD}));
  EXPECT_TRUE(errors.empty());
}

TEST(IsoTpTransport, CloseCancelsPendingHandlersWithClosed) {
  boost::asio::io_context io;
  MemoryCanBus bus(io);
  CanChannel& node = bus.add_node("a");
  IsoTpTransport a(io, node, config_a(false));
  bus.add_node("silent");
  std::vector<std::error_code> sends, receives;
  a.async_send(pattern(100, 4), [&](std::error_code ec) { sends.push_back(ec); });  // waits for FC
  a.async_send(pattern(5, 5), [&](std::error_code ec) { sends.push_back(ec); });    // queued
  a.async_receive([&](std::error_code ec, Bytes) { receives.push_back(ec); });
  ASSERT_TRUE(run_until(io, [&] { return bus.frames_written(0) == 1; }));  // the FF went out
  a.close();
  EXPECT_TRUE(sends.empty());  // posted, not inline
  EXPECT_TRUE(receives.empty());
  ASSERT_TRUE(run_until(io, [&] { return sends.size() == 2 && receives.size() == 1; }));
  EXPECT_EQ(sends, (std::vector<std::error_code>{LinkErrc::kClosed, LinkErrc::kClosed}));
  EXPECT_EQ(receives, std::vector<std::error_code>{LinkErrc::kClosed});

  a.close();  // idempotent
  a.async_send(Bytes{1}, [&](std::error_code ec) { sends.push_back(ec); });
  a.async_receive([&](std::error_code ec, Bytes) { receives.push_back(ec); });
  std::error_code channel_write;
  node.async_write(make_frame(kEndAId, {0x01, 1}), [&](std::error_code ec) { channel_write = ec; });
  ASSERT_TRUE(run_until(io, [&] { return sends.size() == 3 && receives.size() == 2; }));
  io.run_for(200ms);            // past any timer the transport might still have had
  EXPECT_EQ(sends.size(), 3u);  // each handler ran exactly once
  EXPECT_EQ(receives.size(), 2u);
  EXPECT_EQ(sends[2], LinkErrc::kClosed);
  EXPECT_EQ(receives[1], LinkErrc::kClosed);
  EXPECT_EQ(channel_write, LinkErrc::kClosed);  // close() closed the channel too
  EXPECT_EQ(bus.frames_written(0), 1u);
}

TEST(IsoTpTransport, SharedChannelOutlivesItsBus) {
  boost::asio::io_context io;
  auto bus = std::make_unique<MemoryCanBus>(io);
  bus->add_node("a");
  bus->add_node("silent");
  std::shared_ptr<CanChannel> node = bus->node(0);
  auto a = std::make_unique<IsoTpTransport>(io, std::move(node), config_a(false));
  std::vector<std::error_code> results;
  a->async_send(pattern(100, 10), [&](std::error_code ec) { results.push_back(ec); });
  ASSERT_TRUE(run_until(io, [&] { return bus->frames_written(0) == 1; }));
  bus.reset();  // closes the nodes: the transport's read ends with kClosed, and so does the send
  ASSERT_TRUE(run_until(io, [&] { return !results.empty(); }));
  EXPECT_EQ(results[0], LinkErrc::kClosed);
  a->async_send(Bytes{1}, [&](std::error_code ec) { results.push_back(ec); });
  ASSERT_TRUE(run_until(io, [&] { return results.size() == 2; }));
  EXPECT_EQ(results[1], LinkErrc::kClosed);
  EXPECT_EQ(a->describe(), "isotp:memcan:a tx=0x7E0 rx=0x7E8 tx_dl=8");
  a.reset();
  io.run_for(50ms);
}

TEST(IsoTpTransport, HandlersNeverRunInsideTheInitiatingCall) {
  boost::asio::io_context io;
  MemoryCanBus bus(io);
  IsoTpTransport a(io, bus.add_node("a"), config_a(true));
  IsoTpTransport b(io, bus.add_node("b"), swapped(config_a(true)));
  bool sent = false, received = false, refused = false;
  a.async_send(Bytes{1, 2, 3}, [&](std::error_code ec) { sent = !ec; });
  a.async_send(Bytes{}, [&](std::error_code ec) { refused = ec == std::errc::invalid_argument; });
  b.async_receive([&](std::error_code ec, Bytes m) { received = !ec && m == Bytes{1, 2, 3}; });
  EXPECT_FALSE(sent);
  EXPECT_FALSE(refused);
  EXPECT_FALSE(received);
  ASSERT_TRUE(run_until(io, [&] { return sent && received && refused; }));
  EXPECT_EQ(a.stats().messages_failed, 1u);
}

TEST(IsoTpTransport, OversizeSendFailsWithMessageTooLargeAndTheLinkStaysUsable) {
  boost::asio::io_context io;
  MemoryCanBus bus(io);
  IsoTpConfig config = config_a(true);
  config.max_message_bytes = 4000;
  IsoTpTransport a(io, bus.add_node("a"), config);
  IsoTpTransport b(io, bus.add_node("b"), swapped(config));
  std::vector<std::error_code> results;
  a.async_send(Bytes(4001, 0x5A), [&](std::error_code ec) { results.push_back(ec); });
  a.async_send(pattern(4000, 6), [&](std::error_code ec) { results.push_back(ec); });
  std::vector<Bytes> received;
  std::vector<std::error_code> errors;
  receive_n(b, 1, received, errors);
  ASSERT_TRUE(run_until(io, [&] { return results.size() == 2 && !received.empty(); }));
  EXPECT_EQ(results[0], LinkErrc::kMessageTooLarge);
  EXPECT_FALSE(results[1]);
  EXPECT_EQ(received, std::vector<Bytes>{pattern(4000, 6)});
}

TEST(IsoTpTransport, PeerOverflowFailsTheSend) {
  boost::asio::io_context io;
  MemoryCanBus bus(io);
  IsoTpConfig big = config_a(true);
  big.max_message_bytes = 10000;
  IsoTpConfig small = swapped(config_a(true));
  small.max_message_bytes = 2000;
  IsoTpTransport a(io, bus.add_node("a"), big);
  IsoTpTransport b(io, bus.add_node("b"), small);
  std::error_code result;
  bool done = false;
  a.async_send(pattern(5000, 7), [&](std::error_code ec) {
    result = ec;
    done = true;
  });
  ASSERT_TRUE(run_until(io, [&] { return done; }));
  EXPECT_EQ(result, LinkErrc::kOverflow);
  EXPECT_EQ(b.stats().messages_failed, 1u);
  EXPECT_EQ(bus.frames_written(0), 1u);  // FF
  EXPECT_EQ(bus.frames_written(1), 1u);  // FC overflow
}

/// A channel that passes everything to `inner` but fails chosen writes (1-based) with
/// kDeviceError without putting them on the bus.
class FailingWrites final : public CanChannel {
 public:
  FailingWrites(boost::asio::io_context& io, CanChannel& inner, std::vector<std::size_t> failing)
      : io_(io), inner_(inner), failing_(std::move(failing)) {}
  void async_write(const CanFrame& frame, WriteHandler handler) override {
    if (std::find(failing_.begin(), failing_.end(), ++writes_) != failing_.end()) {
      boost::asio::post(io_, [handler = std::move(handler)] { handler(LinkErrc::kDeviceError); });
      return;
    }
    inner_.async_write(frame, std::move(handler));
  }
  void async_read(ReadHandler handler) override { inner_.async_read(std::move(handler)); }
  void close() override { inner_.close(); }
  bool fd_capable() const override { return inner_.fd_capable(); }
  std::string describe() const override { return "failing:" + inner_.describe(); }

 private:
  boost::asio::io_context& io_;
  CanChannel& inner_;
  std::vector<std::size_t> failing_;
  std::size_t writes_ = 0;
};

TEST(IsoTpTransport, FailedWritesFailTheSendAndAreNotCounted) {
  boost::asio::io_context io;
  MemoryCanBus bus(io);
  // Writes 1 FF, 2 CF, 3 CF (fails), then 4: the next message's SF (fails, its only frame),
  // then 5: an SF that goes out.
  FailingWrites channel(io, bus.add_node("a"), {3, 4});
  IsoTpTransport a(io, channel, config_a(false));
  IsoTpTransport b(io, bus.add_node("b"), swapped(config_a(false)));
  std::vector<std::error_code> results;
  const auto record = [&](std::error_code ec) { results.push_back(ec); };
  a.async_send(pattern(100, 8), record);
  a.async_send(Bytes{1, 2}, record);
  a.async_send(Bytes{3, 4}, record);
  std::vector<Bytes> received;
  std::vector<std::error_code> errors;
  receive_n(b, 1, received, errors);
  ASSERT_TRUE(run_until(io, [&] { return results.size() == 3 && !received.empty(); }));
  EXPECT_EQ(results,
            (std::vector<std::error_code>{LinkErrc::kDeviceError, LinkErrc::kDeviceError, {}}));
  EXPECT_EQ(received, std::vector<Bytes>{Bytes({3, 4})});
  EXPECT_EQ(bus.frames_written(0), 3u);  // FF, CF 1, SF
  EXPECT_EQ(a.stats().frames_sent, 3u);
  EXPECT_EQ(a.stats().wire_bytes_sent, 24u);
  EXPECT_EQ(a.stats().messages_sent, 1u);
  EXPECT_EQ(a.stats().messages_failed, 2u);
  EXPECT_EQ(a.engine_stats().frames_sent, 5u);  // the engine handed out five
}

TEST(IsoTpTransport, FdConfigOnAClassicChannelIsRefused) {
  boost::asio::io_context io;
  MemoryCanBus bus(io, {.fd_capable = false});
  CanChannel& node = bus.add_node("a");
  EXPECT_THROW(IsoTpTransport(io, node, config_a(true)), std::invalid_argument);
  IsoTpConfig bad = config_a(false);
  bad.tx_dl = 12;
  EXPECT_THROW(IsoTpTransport(io, node, bad), std::invalid_argument);
  IsoTpTransport a(io, node, config_a(false));
  EXPECT_EQ(a.describe(), "isotp:memcan:a tx=0x7E0 rx=0x7E8 tx_dl=8");
}

}  // namespace
}  // namespace qlio::link
