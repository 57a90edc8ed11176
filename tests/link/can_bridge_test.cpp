// CanBridge: two CAN channels joined into one emulated bus. In-process on two MemoryCanBus
// instances (no timing of their own, so every delay is the bridge's), and on SocketCAN
// $QLIO_VCAN <-> $QLIO_VCAN_PEER (default vcan0 <-> vcan1; skipped without them, as in
// scripts/vcan-qemu.sh's VM which runs them).

#include "link/can_bridge.hpp"

#include <gtest/gtest.h>

#include <boost/asio/io_context.hpp>
#include <chrono>
#include <cstdlib>
#include <memory>
#include <string>
#include <system_error>
#include <vector>

#include "link/memory_can_bus.hpp"
#include "link/socketcan_channel.hpp"
#include "sim_link/link_config.hpp"
#include "tests/link/can_bus_test_util.hpp"
#include "tests/link/transport_test_util.hpp"

namespace qlio::link {
namespace {

using namespace std::chrono_literals;
using test::FrameCollector;
using test::run_until;
using test::steady_now_s;
using test::test_fd_frame;
using test::test_frame;
using test::write_all;
using test::WriteTally;

/// Davis worst case for an 11-bit id with n data bytes (docs/links.md), intermission included.
double classic_worst_case_s(int n, double bitrate_bps) { return (55.0 + 10.0 * n) / bitrate_bps; }

std::vector<CanFrame> frames_of(uint32_t id, int count, uint8_t seed) {
  std::vector<CanFrame> frames;
  for (int i = 0; i < count; ++i)
    frames.push_back(test_frame(id, 8, static_cast<uint8_t>(seed + i)));
  return frames;
}

std::vector<CanFrame> frames_in(const FrameCollector& collector) {
  std::vector<CanFrame> frames;
  for (const auto& received : collector.frames) frames.push_back(received.frame);
  return frames;
}

/// Side 0 on bus_a (with node `a`), side 1 on bus_b (with node `b`).
struct MemoryBridge {
  explicit MemoryBridge(boost::asio::io_context& io, const sim_link::CanBusConfig& bus)
      : bus_a(io), bus_b(io) {
    bus_a.add_node("bridge-a");
    bus_b.add_node("bridge-b");
    bus_a.add_node("a");
    a = bus_a.node(1);
    bus_b.add_node("b");
    b = bus_b.node(1);
    bridge = std::make_unique<CanBridge>(
        io, std::array<std::shared_ptr<CanChannel>, 2>{bus_a.node(0), bus_b.node(0)}, bus);
    bridge->set_capture_hook([this](const RealTimeCanDelivery& d) { records.push_back(d); });
  }
  MemoryCanBus bus_a, bus_b;
  std::shared_ptr<CanChannel> a, b;
  std::unique_ptr<CanBridge> bridge;
  std::vector<RealTimeCanDelivery> records;
};

TEST(CanBridgeTest, EachSidesFramesReachTheOtherSideOnlyAtTheEndOfTheirTransmission) {
  boost::asio::io_context io;
  const sim_link::CanBusConfig bus =
      sim_link::can_bus_config(sim_link::parse_link_spec("can:500k"));
  MemoryBridge m(io, bus);
  FrameCollector at_a(*m.a), at_b(*m.b);
  const std::vector<CanFrame> from_a = frames_of(0x123, 40, 1), from_b = frames_of(0x321, 20, 90);
  WriteTally tally_a, tally_b;
  const double t0_s = steady_now_s();
  write_all(*m.a, from_a, tally_a);
  write_all(*m.b, from_b, tally_b);
  ASSERT_TRUE(run_until(io, [&] {
    return at_b.frames.size() == from_a.size() && at_a.frames.size() == from_b.size();
  }));
  const double t_last_s = steady_now_s();
  io.run_for(20ms);  // nothing else arrives: no echo of what the bridge wrote
  EXPECT_EQ(frames_in(at_b), from_a);
  EXPECT_EQ(frames_in(at_a), from_b);
  EXPECT_TRUE(tally_a.errors.empty() && tally_b.errors.empty());

  // One bus for both directions: every frame takes the Davis time, none overlaps another.
  const double frame_s = classic_worst_case_s(8, 500e3);  // 270 us
  ASSERT_EQ(m.records.size(), from_a.size() + from_b.size());
  for (std::size_t i = 0; i < m.records.size(); ++i) {
    EXPECT_NEAR(m.records[i].t_end_s - m.records[i].t_start_s, frame_s, 1e-9);
    if (i > 0) {
      EXPECT_GE(m.records[i].t_start_s, m.records[i - 1].t_end_s - 1e-9);
    }
  }
  // Measured: the last frame arrived no sooner than 60 frame times after the first write.
  EXPECT_GE(t_last_s - t0_s, 60 * frame_s);
  EXPECT_LT(t_last_s - t0_s, 60 * frame_s + 0.5);
  for (std::size_t i = 0; i < at_b.frames.size(); ++i) {
    EXPECT_GE(at_b.frames[i].t_recv_s, t0_s + (i + 1) * frame_s - 1e-6) << i;
  }
  const CanBridgeStats stats = m.bridge->stats();
  EXPECT_EQ(stats.frames_forwarded[0], from_a.size());
  EXPECT_EQ(stats.frames_forwarded[1], from_b.size());
  EXPECT_EQ(stats.bus.frames, from_a.size() + from_b.size());
  EXPECT_EQ(stats.bus.bits, (from_a.size() + from_b.size()) * 135U);
  EXPECT_EQ(m.bridge->describe(), "bridge memcan:bridge-a <-> memcan:bridge-b can:500k");
}

TEST(CanBridgeTest, CanFdFramesOnAClassicBridgeAreCountedAndNotForwarded) {
  boost::asio::io_context io;
  MemoryBridge m(io, sim_link::can_bus_config(sim_link::parse_link_spec("can:1M")));
  FrameCollector at_b(*m.b);
  const std::vector<CanFrame> sent = {test_frame(0x100, 8, 1), test_fd_frame(0x101, 64, 2),
                                      test_frame(0x102, 3, 3)};
  WriteTally tally;
  write_all(*m.a, sent, tally);
  ASSERT_TRUE(run_until(io, [&] { return at_b.frames.size() == 2; }));
  io.run_for(20ms);
  EXPECT_EQ(frames_in(at_b), (std::vector<CanFrame>{sent[0], sent[2]}));
  const CanBridgeStats stats = m.bridge->stats();
  EXPECT_EQ(stats.frames_rejected[0], 1U);
  EXPECT_EQ(stats.frames_forwarded[0], 2U);
  EXPECT_EQ(stats.bus.frames, 2U);
}

TEST(CanBridgeTest, CanFdFramesCrossAnFdBridgeWithTheirDataPhaseAtTheDataRate) {
  boost::asio::io_context io;
  const sim_link::CanBusConfig bus =
      sim_link::can_bus_config(sim_link::parse_link_spec("canfd:1M/5M"));
  MemoryBridge m(io, bus);
  FrameCollector at_b(*m.b);
  const std::vector<CanFrame> sent = {test_fd_frame(0x7E0, 64, 1), test_fd_frame(0x7E0, 12, 2)};
  WriteTally tally;
  write_all(*m.a, sent, tally);
  ASSERT_TRUE(run_until(io, [&] { return at_b.frames.size() == 2; }));
  EXPECT_EQ(frames_in(at_b), sent);
  ASSERT_EQ(m.records.size(), 2U);
  // Bounds that do not need the frame-time model: the 512 data bits alone take 102.4 us at
  // 5 Mbit/s; all of the frame's ~700 bits at the arbitration rate would take 700 us.
  const double d0 = m.records[0].t_end_s - m.records[0].t_start_s;
  EXPECT_GT(d0, 512.0 / 5e6);
  EXPECT_LT(d0, 712.0 / 1e6);
  EXPECT_GT(d0, m.records[1].t_end_s - m.records[1].t_start_s);
}

// ---- SocketCAN: vcan0 <-> vcan1 -----------------------------------------------------------

std::string env_or(const char* name, const char* fallback) {
  const char* value = std::getenv(name);
  return value != nullptr && *value != '\0' ? value : fallback;
}

/// An FD-capable channel on the interface, or nullptr (the test skips) without vcan.
std::shared_ptr<SocketCanChannel> open_vcan(boost::asio::io_context& io, const std::string& name) {
  try {
    return std::make_shared<SocketCanChannel>(io,
                                              SocketCanConfig{.interface_name = name, .fd = true});
  } catch (const std::system_error&) {
    return nullptr;
  }
}

TEST(CanBridgeSocketCanTest, Vcan0ToVcan1WithoutEchoAndFdFramesRejectedOnAClassicBus) {
  boost::asio::io_context io;
  const std::string iface0 = env_or("QLIO_VCAN", "vcan0"),
                    iface1 = env_or("QLIO_VCAN_PEER", "vcan1");
  auto side0 = open_vcan(io, iface0), side1 = open_vcan(io, iface1);
  if (!side0 || !side1) GTEST_SKIP() << "no " << iface0 << " / " << iface1 << " (CAN FD MTU)";
  auto writer0 = open_vcan(io, iface0), monitor0 = open_vcan(io, iface0);
  auto writer1 = open_vcan(io, iface1), reader1 = open_vcan(io, iface1);
  CanBridge bridge(io, {side0, side1},
                   sim_link::can_bus_config(sim_link::parse_link_spec("can:1M")));
  FrameCollector at0(*monitor0), at1(*reader1);
  std::vector<CanFrame> sent0 = frames_of(0x7E0, 30, 5);
  sent0.insert(sent0.begin() + 10, test_fd_frame(0x7E1, 64, 9));  // refused by the classic bus
  const std::vector<CanFrame> sent1 = frames_of(0x7E8, 5, 50);
  WriteTally tally0, tally1;
  write_all(*writer0, sent0, tally0);
  write_all(*writer1, sent1, tally1);
  // vcan1 sees the 30 classic frames of vcan0 (the bridge's) and writer1's own 5 (loopback to
  // other sockets); vcan0 sees writer0's 31 and the bridge's 5 from vcan1.
  ASSERT_TRUE(run_until(io, [&] { return at1.frames.size() >= 35 && at0.frames.size() >= 36; }));
  io.run_for(50ms);  // an echo (the bridge re-reading its own writes) would show up by now
  EXPECT_EQ(at1.frames.size(), 35U);
  EXPECT_EQ(at0.frames.size(), 36U);
  const CanBridgeStats stats = bridge.stats();
  EXPECT_EQ(stats.frames_forwarded[0], 30U);
  EXPECT_EQ(stats.frames_forwarded[1], 5U);
  EXPECT_EQ(stats.frames_rejected[0], 1U);
  EXPECT_EQ(stats.frames_rejected[1], 0U);
  EXPECT_EQ(stats.bus.frames, 35U);
  std::vector<CanFrame> forwarded;
  for (const auto& r : at1.frames) {
    if (r.frame.id == 0x7E0) forwarded.push_back(r.frame);
  }
  sent0.erase(sent0.begin() + 10);
  EXPECT_EQ(forwarded, sent0);
}

}  // namespace
}  // namespace qlio::link
