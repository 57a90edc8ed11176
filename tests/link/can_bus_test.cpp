// The userspace CAN bus: wire records, CanBusServer and CanBusClientChannel in real time, against
// the frame-time model of sim_link (frame_timing.hpp) and hand-computed bytes.

#include <gtest/gtest.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <boost/asio/io_context.hpp>
#include <chrono>
#include <cstdint>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <memory>
#include <stdexcept>
#include <string>
#include <system_error>
#include <vector>

#include "link/can_bus_client.hpp"
#include "link/can_bus_server.hpp"
#include "link/can_bus_wire.hpp"
#include "link/capture.hpp"
#include "link/errors.hpp"
#include "sim_link/can_bus_model.hpp"
#include "sim_link/frame_timing.hpp"
#include "sim_link/link_config.hpp"
#include "tests/link/can_bus_test_util.hpp"
#include "tests/link/transport_test_util.hpp"

namespace qlio::link {
namespace {

using namespace std::chrono_literals;
using test::BusServerThread;
using test::FrameCollector;
using test::run_until;
using test::test_fd_frame;
using test::test_frame;
using test::write_all;
using test::WriteTally;

sim_link::CanBusConfig bus(const char* spec) {
  return sim_link::can_bus_config(sim_link::parse_link_spec(spec));
}

CanBusClientConfig client_config(const std::string& path, bool fd = false) {
  CanBusClientConfig config;
  config.socket_path = path;
  config.fd_capable = fd;
  return config;
}

CanBusServerConfig server_config(const std::string& path, const sim_link::CanBusConfig& bus) {
  CanBusServerConfig config;
  config.socket_path = path;
  config.bus = bus;
  return config;
}

std::vector<CanFrame> frames_of(const std::vector<test::ReceivedFrame>& received) {
  std::vector<CanFrame> out;
  for (const test::ReceivedFrame& r : received) out.push_back(r.frame);
  return out;
}

/// Runs io for `duration` (handlers that arrive meanwhile run).
void run_for(boost::asio::io_context& io, std::chrono::milliseconds duration) {
  run_until(
      io, [] { return false; }, duration);
}

// ---- wire records -----------------------------------------------------------------------------

TEST(CanBusWire, FrameRecordBytes) {
  const CanBusFrameRecord classic = encode_can_bus_record(test_frame(0x123, 3, 0));
  const std::array<uint8_t, 11> head = {0x23, 0x01, 0x00, 0x00, 3, 0, 0, 0, 1, 8, 15};
  EXPECT_TRUE(std::equal(head.begin(), head.end(), classic.begin()));
  EXPECT_TRUE(std::all_of(classic.begin() + 11, classic.end(), [](uint8_t b) { return b == 0; }));

  // 29-bit id 0x1ABCDEF0 | CAN_EFF_FLAG = 0x9ABCDEF0, little-endian; FDF | BRS = 0x05.
  CanFrame fd = test_fd_frame(0x1ABCDEF0, 64, 2);
  fd.extended = true;
  const CanBusDeliveryRecord delivery = encode_can_bus_delivery(fd, 0x0102030405060708ULL);
  EXPECT_EQ(delivery[0], 0xF0);
  EXPECT_EQ(delivery[1], 0xDE);
  EXPECT_EQ(delivery[2], 0xBC);
  EXPECT_EQ(delivery[3], 0x9A);
  EXPECT_EQ(delivery[4], 64);
  EXPECT_EQ(delivery[5], 0x05);
  EXPECT_EQ(delivery[71], fd.data[63]);
  const std::array<uint8_t, 8> t_le = {8, 7, 6, 5, 4, 3, 2, 1};
  EXPECT_TRUE(std::equal(t_le.begin(), t_le.end(), delivery.begin() + 72));

  EXPECT_EQ(delivery[6], 0);

  CanFrame decoded;
  uint64_t t_ns = 0;
  bool confirm = true;
  ASSERT_FALSE(decode_can_bus_delivery(delivery, decoded, t_ns, confirm));
  EXPECT_EQ(decoded, fd);
  EXPECT_TRUE(decoded.extended && decoded.fd && decoded.brs);
  EXPECT_EQ(t_ns, 0x0102030405060708ULL);
  EXPECT_FALSE(confirm);

  // The transmit confirmation differs in byte 6 only; other values there are malformed.
  CanBusDeliveryRecord confirmation = encode_can_bus_delivery(fd, 0x0102030405060708ULL, true);
  EXPECT_EQ(confirmation[6], 0x01);
  confirmation[6] = 0;
  EXPECT_EQ(confirmation, delivery);
  confirmation[6] = 0x01;
  ASSERT_FALSE(decode_can_bus_delivery(confirmation, decoded, t_ns, confirm));
  EXPECT_EQ(decoded, fd);
  EXPECT_TRUE(confirm);
  confirmation[6] = 0x02;
  EXPECT_EQ(decode_can_bus_delivery(confirmation, decoded, t_ns, confirm),
            make_error_code(LinkErrc::kMalformedFrame));
  ASSERT_FALSE(decode_can_bus_record(classic, decoded));
  EXPECT_EQ(decoded, test_frame(0x123, 3, 0));
  EXPECT_FALSE(decoded.fd || decoded.extended || decoded.brs);
  EXPECT_THROW(encode_can_bus_record(test_frame(0x800)), std::invalid_argument);
}

TEST(CanBusWire, MalformedRecordsAreRefused) {
  const CanBusFrameRecord good = encode_can_bus_record(test_frame(0x123, 8, 1));
  auto refused = [](CanBusFrameRecord record) {
    CanFrame frame = test_frame(0x7, 1, 9);
    const CanFrame before = frame;
    const std::error_code ec = decode_can_bus_record(record, frame);
    EXPECT_EQ(frame, before) << "the frame is untouched on failure";
    return ec == LinkErrc::kMalformedFrame;
  };
  CanBusFrameRecord r = good;
  r[3] |= 0x40;  // RTR
  EXPECT_TRUE(refused(r));
  r = good;
  r[3] |= 0x20;  // error frame
  EXPECT_TRUE(refused(r));
  r = good;
  r[1] |= 0x08;  // bit 11 of an 11-bit id
  EXPECT_TRUE(refused(r));
  r = good;
  r[4] = 9;  // classic len 9
  EXPECT_TRUE(refused(r));
  r = good;
  r[5] = 0x01;  // BRS without FDF
  EXPECT_TRUE(refused(r));
  r = good;
  r[5] = 0x08;  // unknown flag
  EXPECT_TRUE(refused(r));
  r = good;
  r[5] = 0x04;
  r[4] = 13;  // not a CAN FD length
  EXPECT_TRUE(refused(r));
  r = good;
  r[6] = 1;  // reserved
  EXPECT_TRUE(refused(r));
  r = good;
  r[5] = 0x06;  // FDF + ESI: accepted, ESI ignored
  CanFrame frame;
  EXPECT_FALSE(decode_can_bus_record(r, frame));
  EXPECT_TRUE(frame.fd);
}

// ---- delivery ---------------------------------------------------------------------------------

TEST(CanBusServerTest, TwoClientsGetEachOthersFramesInOrderAndNotTheirOwn) {
  BusServerThread server(bus("can:1M"));
  boost::asio::io_context io;
  CanBusClientChannel a(io, client_config(server.path()));
  CanBusClientChannel b(io, client_config(server.path()));
  FrameCollector at_a(a);
  FrameCollector at_b(b);
  std::vector<CanFrame> from_a;
  for (uint8_t i = 0; i < 30; ++i) {
    from_a.push_back(test_frame(0x100 + (i % 7) * 0x40, i % 9, i, i % 3 == 0));
  }
  const std::vector<CanFrame> from_b = {test_frame(0x7FF, 8, 1), test_frame(0, 0, 2)};
  WriteTally wa, wb;
  write_all(a, from_a, wa);
  write_all(b, from_b, wb);
  ASSERT_TRUE(run_until(io, [&] { return at_b.frames.size() >= 30 && at_a.frames.size() >= 2; }));
  run_for(io, 20ms);  // nothing else may arrive (no echo of a node's own frames)
  EXPECT_EQ(frames_of(at_b.frames), from_a);
  EXPECT_EQ(frames_of(at_a.frames), from_b);
  EXPECT_EQ(wa.done, 30u);
  EXPECT_TRUE(wa.errors.empty());
  server.stop();
  EXPECT_EQ(server.stats().clients_accepted, 2u);
  EXPECT_EQ(server.stats().bus.frames, 32u);
  ASSERT_EQ(server.records().size(), 32u);
}

TEST(CanBusServerTest, ThreeClientsEachFrameReachesTheTwoOthers) {
  BusServerThread server(bus("canfd:500k/2M"));
  boost::asio::io_context io;
  CanBusClientChannel a(io, client_config(server.path(), true));
  CanBusClientChannel b(io, client_config(server.path(), true));
  CanBusClientChannel c(io, client_config(server.path(), true));
  FrameCollector at_a(a), at_b(b), at_c(c);
  const std::vector<CanFrame> from_a = {test_fd_frame(0x10, 64, 1), test_frame(0x11, 8, 2)};
  const std::vector<CanFrame> from_c = {test_fd_frame(0x20, 12, 3, false), test_frame(0x21, 1, 4)};
  WriteTally wa, wc;
  write_all(a, from_a, wa);
  write_all(c, from_c, wc);
  ASSERT_TRUE(run_until(io, [&] {
    return at_a.frames.size() >= 2 && at_b.frames.size() >= 4 && at_c.frames.size() >= 2;
  }));
  run_for(io, 20ms);
  EXPECT_EQ(frames_of(at_a.frames), from_c);
  EXPECT_EQ(frames_of(at_c.frames), from_a);
  ASSERT_EQ(at_b.frames.size(), 4u);
  // B sees both streams, each in its order, on one bus timeline.
  std::vector<CanFrame> b_from_a, b_from_c;
  for (const test::ReceivedFrame& r : at_b.frames) {
    (r.frame.id < 0x20 ? b_from_a : b_from_c).push_back(r.frame);
  }
  EXPECT_EQ(b_from_a, from_a);
  EXPECT_EQ(b_from_c, from_c);
  for (std::size_t i = 1; i < at_b.frames.size(); ++i) {
    EXPECT_GT(at_b.frames[i].t_s, at_b.frames[i - 1].t_s);
  }
}

// ---- timing -----------------------------------------------------------------------------------

TEST(CanBusServerTest, ThousandFramesAt500kTakeTheirModelTime) {
  // 8 data bytes, 11-bit id, worst-case stuffing: 135 bits = 270 us at 500 kbit/s (Davis).
  const double frame_s =
      static_cast<double>(sim_link::can_frame_bits(8, false, sim_link::Stuffing::kWorstCase)) /
      500e3;
  ASSERT_DOUBLE_EQ(frame_s, 270e-6);
  constexpr std::size_t kFrames = 1000;
  BusServerThread server(bus("can:500k"));
  boost::asio::io_context io;
  CanBusClientChannel a(io, client_config(server.path()));
  CanBusClientChannel b(io, client_config(server.path()));
  FrameCollector at_b(b);
  std::vector<CanFrame> frames;
  for (std::size_t i = 0; i < kFrames; ++i) {
    frames.push_back(test_frame(0x123, 8, static_cast<uint8_t>(i)));
    frames.back().data[0] = static_cast<uint8_t>(i & 0xFF);  // every frame distinct
    frames.back().data[1] = static_cast<uint8_t>(i >> 8);
  }
  WriteTally tally;
  const double t_write_s = test::steady_now_s();
  write_all(a, frames, tally);
  ASSERT_TRUE(run_until(
      io, [&] { return at_b.frames.size() >= kFrames; }, 10s));
  ASSERT_EQ(frames_of(at_b.frames), frames);

  // On-wire times: never closer than one frame time (1 ns rounding per record); the bus idles
  // only where the sender did not keep it fed, so the span is (kFrames - 1) frame times within 2%.
  std::size_t gaps = 0;
  for (std::size_t i = 1; i < kFrames; ++i) {
    const double spacing_s = at_b.frames[i].t_s - at_b.frames[i - 1].t_s;
    ASSERT_GE(spacing_s, frame_s - 3e-9) << i;
    gaps += spacing_s > frame_s + 3e-9 ? 1 : 0;
  }
  // The span on the wire, first SOF to last end: 1000 x 270 us within 2%.
  const double wire_span_s = at_b.frames.back().t_s - (at_b.frames.front().t_s - frame_s);
  EXPECT_NEAR(wire_span_s, kFrames * frame_s, 0.02 * kFrames * frame_s);
  // Real time, on the steady clock the client shares: the bus cannot finish before the model
  // time after the first write (the first frame starts when the server has read it: within 5%),
  // and no frame arrives before its on-wire end.
  const double wire_end_s = at_b.frames.back().t_s - t_write_s;
  EXPECT_GE(wire_end_s, kFrames * frame_s - 1e-6);
  EXPECT_NEAR(wire_end_s, kFrames * frame_s, 0.05 * kFrames * frame_s);
  std::vector<double> lags_s;
  for (const test::ReceivedFrame& r : at_b.frames) {
    EXPECT_GE(r.t_recv_s, r.t_s - 1e-9);
    lags_s.push_back(r.t_recv_s - r.t_s);
  }
  // The receptions follow (a scheduling delay of the last one only adds to this span).
  const double measured_s = at_b.frames.back().t_recv_s - t_write_s;
  EXPECT_GE(measured_s, wire_end_s);
  EXPECT_LT(measured_s, wire_end_s + 0.05);
  const double recv_span_s = at_b.frames.back().t_recv_s - at_b.frames.front().t_recv_s;
  std::sort(lags_s.begin(), lags_s.end());
  std::cout << "[ measured ] 1000 x 8 B at 500k: write->last on-wire end " << wire_end_s * 1e3
            << " ms, ->last receive " << measured_s * 1e3 << " ms (model "
            << kFrames * frame_s * 1e3 << " ms), on-wire span " << wire_span_s * 1e3
            << " ms, receive span " << recv_span_s * 1e3 << " ms, delivery lag median "
            << lags_s[kFrames / 2] * 1e6 << " us, max " << lags_s.back() * 1e6 << " us, idle gaps "
            << gaps << "\n";
  server.stop();
  EXPECT_EQ(server.stats().bus.frames, kFrames);
  EXPECT_EQ(server.stats().bus.bits, kFrames * 135);
  EXPECT_NEAR(server.stats().bus.busy_s, kFrames * frame_s, 1e-9);
}

TEST(CanBusServerTest, FdFramesAreSpacedByTheFdFrameTime) {
  // 64 bytes with BRS at 500k/2M: 34 arbitration + 678 data bits = 68 + 339 = 407 us (links.md).
  const double frame_s = sim_link::can_fd_frame_duration_s(
      sim_link::can_fd_frame_bits(64, false, sim_link::Stuffing::kWorstCase), 500e3, 2e6);
  ASSERT_NEAR(frame_s, 407e-6, 1e-12);
  BusServerThread server(bus("canfd:500k/2M"));
  boost::asio::io_context io;
  CanBusClientChannel a(io, client_config(server.path(), true));
  CanBusClientChannel b(io, client_config(server.path(), true));
  FrameCollector at_b(b);
  std::vector<CanFrame> frames;
  for (uint8_t i = 0; i < 50; ++i) frames.push_back(test_fd_frame(0x42, 64, i));
  WriteTally tally;
  write_all(a, frames, tally);
  ASSERT_TRUE(run_until(io, [&] { return at_b.frames.size() >= 50; }));
  EXPECT_EQ(frames_of(at_b.frames), frames);
  for (std::size_t i = 1; i < 50; ++i) {
    EXPECT_GE(at_b.frames[i].t_s - at_b.frames[i - 1].t_s, frame_s - 3e-9) << i;
  }
  // Queued at once: back to back but for a late first batch (the spacing of frames 1..49).
  EXPECT_NEAR(at_b.frames[49].t_s - at_b.frames[1].t_s, 48 * frame_s, 0.02 * 48 * frame_s);
}

TEST(CanBusServerTest, PendingFramesOfTwoClientsGoOutByArbitration) {
  // 50 kbit/s: an 8-byte frame takes 2.7 ms. C keeps the bus busy with 10 frames of id 0x001;
  // once the first reached D, A queues five 0x300 frames and then B five 0x100 frames. When C is
  // done both queues are pending: B's wait for nothing although A wrote first; A's follow.
  const double frame_s = 135 / 50e3;
  BusServerThread server(bus("can:50k"));
  boost::asio::io_context io;
  CanBusClientChannel a(io, client_config(server.path()));
  CanBusClientChannel b(io, client_config(server.path()));
  CanBusClientChannel c(io, client_config(server.path()));
  CanBusClientChannel d(io, client_config(server.path()));
  FrameCollector at_d(d);
  WriteTally wa, wb, wc;
  write_all(c, std::vector<CanFrame>(10, test_frame(0x001)), wc);
  ASSERT_TRUE(run_until(io, [&] { return !at_d.frames.empty(); }));
  write_all(a, std::vector<CanFrame>(5, test_frame(0x300)), wa);
  ASSERT_TRUE(run_until(io, [&] { return wa.done == 5; }));
  write_all(b, std::vector<CanFrame>(5, test_frame(0x100)), wb);
  ASSERT_TRUE(run_until(io, [&] { return at_d.frames.size() >= 20; }));
  std::vector<uint32_t> ids;
  for (const test::ReceivedFrame& r : at_d.frames) ids.push_back(r.frame.id);
  std::vector<uint32_t> expected(10, 0x001);
  expected.insert(expected.end(), 5, 0x100);
  expected.insert(expected.end(), 5, 0x300);
  EXPECT_EQ(ids, expected);
  // The bus never idled: 20 frames back to back.
  for (std::size_t i = 1; i < at_d.frames.size(); ++i) {
    EXPECT_NEAR(at_d.frames[i].t_s - at_d.frames[i - 1].t_s, frame_s, 3e-9) << i;
  }
}

TEST(CanBusServerTest, AWriteCompletesOnceFewerThanTheWindowWaitForTheBus) {
  // 50 kbit/s, 2.7 ms per frame, a window of 3: of 8 frames written at once, 2 complete at the
  // hand-over, each later one when the frame 2 places ahead of it has crossed (its transmit
  // confirmation), so a writer that waits for its writes never has more than 3 frames at the bus.
  BusServerThread server(bus("can:50k"));
  boost::asio::io_context io;
  CanBusClientConfig config = client_config(server.path());
  config.tx_window_frames = 3;
  CanBusClientChannel a(io, config);
  CanBusClientChannel b(io, client_config(server.path()));
  FrameCollector at_b(b);
  std::vector<CanFrame> confirmed;
  ASSERT_TRUE(a.set_tx_confirm_handler([&](const CanFrame& f, double) { confirmed.push_back(f); }));
  std::vector<CanFrame> frames;
  for (uint8_t i = 0; i < 8; ++i) frames.push_back(test_frame(0x70, 8, i));
  struct Done {
    std::size_t write, confirmed, received_by_b;
  };
  std::vector<Done> done;
  for (std::size_t i = 0; i < frames.size(); ++i) {
    a.async_write(frames[i], [&, i](std::error_code ec) {
      EXPECT_FALSE(ec);
      done.push_back({i, confirmed.size(), at_b.frames.size()});
    });
  }
  ASSERT_TRUE(run_until(io, [&] { return done.size() == 8 && at_b.frames.size() == 8; }));
  for (std::size_t k = 0; k < 8; ++k) {
    SCOPED_TRACE(k);
    EXPECT_EQ(done[k].write, k);
    // Write k (from 0) completes at the confirmation of frame k - 2 (k - 1 frames confirmed):
    // fewer than 3 of the frames up to it wait; B has not seen more than that (it gets each
    // frame at the same end time).
    EXPECT_EQ(done[k].confirmed, k < 2 ? 0 : k - 1);
    EXPECT_LE(done[k].received_by_b, done[k].confirmed);
  }
  EXPECT_EQ(confirmed, frames);  // every frame confirmed to its sender, in order
  EXPECT_EQ(frames_of(at_b.frames), frames);
  EXPECT_THROW(CanBusClientChannel(io,
                                   [&] {
                                     CanBusClientConfig zero = client_config(server.path());
                                     zero.tx_window_frames = 0;
                                     return zero;
                                   }()),
               std::invalid_argument);
}

// ---- clients leaving, errors ------------------------------------------------------------------

TEST(CanBusServerTest, AClientThatLeavesDoesNotDisturbTheOthers) {
  // 50 kbit/s, 2.7 ms per frame: C queues 20 frames and leaves after two reached A. The frame on
  // the wire then still arrives; the rest of C's queue is dropped. B's later frames reach A.
  BusServerThread server(bus("can:50k"));
  boost::asio::io_context io;
  CanBusClientChannel a(io, client_config(server.path()));
  CanBusClientChannel b(io, client_config(server.path()));
  CanBusClientConfig config_c = client_config(server.path());
  config_c.tx_window_frames = 21;  // all 20 writes complete once handed to the server
  auto c = std::make_unique<CanBusClientChannel>(io, config_c);
  FrameCollector at_a(a), at_b(b);
  std::vector<CanFrame> from_c;
  for (uint8_t i = 0; i < 20; ++i) from_c.push_back(test_frame(0x50, 8, i));
  WriteTally wc, wb;
  write_all(*c, from_c, wc);
  ASSERT_TRUE(run_until(io, [&] { return at_a.frames.size() >= 2 && wc.done == 20; }));
  c->close();
  c.reset();
  run_for(io, 30ms);  // > 10 frame times: C's frames would have kept coming
  const std::size_t got = at_a.frames.size();
  EXPECT_GE(got, 2u);
  EXPECT_LE(got, 10u);  // the rest of the 20 was dropped (the server noticed within ms)
  const std::vector<CanFrame> prefix(from_c.begin(), from_c.begin() + static_cast<long>(got));
  EXPECT_EQ(frames_of(at_a.frames), prefix);
  EXPECT_EQ(frames_of(at_b.frames), prefix);
  const std::vector<CanFrame> from_b = {test_frame(0x60, 2, 1), test_frame(0x61, 3, 2)};
  write_all(b, from_b, wb);
  ASSERT_TRUE(run_until(io, [&] { return at_a.frames.size() >= got + 2; }));
  EXPECT_EQ(at_a.frames[got].frame, from_b[0]);
  EXPECT_EQ(at_a.frames[got + 1].frame, from_b[1]);
  EXPECT_TRUE(wb.errors.empty());
  server.stop();
  EXPECT_EQ(server.stats().clients_disconnected, 1u);
  EXPECT_EQ(server.stats().bus.frames_dropped, 20 - got);
  EXPECT_EQ(server.stats().bus.frames, got + 2);
}

TEST(CanBusClientTest, ConnectingWithoutAServerNamesThePath) {
  const std::string path = test::unique_socket_path();
  boost::asio::io_context io;
  try {
    CanBusClientChannel channel(io, client_config(path));
    FAIL() << "connected to " << path;
  } catch (const std::system_error& error) {
    EXPECT_EQ(error.code(), LinkErrc::kDeviceError);
    const std::string what = error.what();
    EXPECT_NE(what.find("can bus '" + path + "': cannot connect: No such file or directory"),
              std::string::npos)
        << what;
  }
}

TEST(CanBusServerTest, ListeningReplacesStaleSocketsOnly) {
  const std::string path = test::unique_socket_path();
  {  // a socket file nobody accepts on, as a crashed server leaves it
    const int fd = ::socket(AF_UNIX, SOCK_STREAM, 0);
    sockaddr_un address{};
    address.sun_family = AF_UNIX;
    std::strncpy(address.sun_path, path.c_str(), sizeof(address.sun_path) - 1);
    ASSERT_EQ(::bind(fd, reinterpret_cast<const sockaddr*>(&address), sizeof(address)), 0);
    ::close(fd);
  }
  boost::asio::io_context io;
  try {
    CanBusClientChannel channel(io, client_config(path));
    FAIL() << "connected to a stale socket";
  } catch (const std::system_error& error) {
    EXPECT_NE(std::string(error.what()).find("Connection refused"), std::string::npos);
  }
  auto server = std::make_unique<CanBusServer>(io, server_config(path, bus("can:1M")));
  EXPECT_EQ(server->describe(), "canbus-server:" + path + " can:1M");
  try {
    CanBusServer second(io, server_config(path, bus("can:1M")));
    FAIL() << "two servers on one path";
  } catch (const std::system_error& error) {
    EXPECT_NE(std::string(error.what()).find("another server is listening"), std::string::npos)
        << error.what();
  }
  server->close();
  EXPECT_FALSE(std::filesystem::exists(path));
  const std::string file = path + ".txt";
  std::ofstream(file) << "x";
  EXPECT_THROW(CanBusServer(io, server_config(file, bus("can:1M"))), std::system_error);
  std::filesystem::remove(file);
}

TEST(CanBusClientTest, RefusedWritesAndReads) {
  BusServerThread server(bus("can:1M"));
  boost::asio::io_context io;
  CanBusClientChannel a(io, client_config(server.path()));
  EXPECT_FALSE(a.fd_capable());
  EXPECT_EQ(a.describe(), "canbus:" + server.path());
  std::vector<std::error_code> results;
  a.async_write(test_frame(0x800), [&](std::error_code ec) { results.push_back(ec); });
  a.async_write(test_fd_frame(0x1, 64, 0), [&](std::error_code ec) { results.push_back(ec); });
  EXPECT_TRUE(results.empty()) << "handlers are posted";
  std::error_code second_read;
  a.async_read([](std::error_code, const CanFrame&, double) {});
  a.async_read([&](std::error_code ec, const CanFrame&, double) { second_read = ec; });
  ASSERT_TRUE(run_until(io, [&] { return results.size() == 2 && second_read; }));
  EXPECT_EQ(results[0], LinkErrc::kMalformedFrame);
  EXPECT_EQ(results[1], LinkErrc::kDeviceError);
  EXPECT_EQ(second_read, std::errc::operation_in_progress);
  a.close();
  a.async_write(test_frame(0x1), [&](std::error_code ec) { results.push_back(ec); });
  ASSERT_TRUE(run_until(io, [&] { return results.size() == 3; }));
  EXPECT_EQ(results[2], LinkErrc::kClosed);
}

TEST(CanBusServerTest, AnFdFrameOnAClassicBusClosesThatClient) {
  BusServerThread server(bus("can:1M"));
  boost::asio::io_context io;
  CanBusClientChannel wrong(io, client_config(server.path(), /*fd=*/true));
  CanBusClientChannel other(io, client_config(server.path()));
  FrameCollector at_wrong(wrong), at_other(other);
  WriteTally tally;
  write_all(wrong, {test_fd_frame(0x1, 64, 0)}, tally);
  ASSERT_TRUE(run_until(io, [&] { return static_cast<bool>(at_wrong.error); }));
  EXPECT_EQ(at_wrong.error, LinkErrc::kClosed);
  WriteTally later;
  write_all(wrong, {test_frame(0x1)}, later);
  ASSERT_TRUE(run_until(io, [&] { return later.done == 1; }));
  EXPECT_EQ(later.errors.at(0), LinkErrc::kClosed);
  run_for(io, 10ms);
  EXPECT_TRUE(at_other.frames.empty());
  server.stop();
  EXPECT_EQ(server.stats().records_rejected, 1u);
  EXPECT_EQ(server.stats().bus.frames, 0u);
}

TEST(CanBusServerTest, ClosingTheServerEndsTheClients) {
  auto server = std::make_unique<BusServerThread>(bus("can:1M"));
  boost::asio::io_context io;
  CanBusClientChannel a(io, client_config(server->path()));
  FrameCollector at_a(a);
  server->stop();
  ASSERT_TRUE(run_until(io, [&] { return static_cast<bool>(at_a.error); }));
  EXPECT_EQ(at_a.error, LinkErrc::kClosed);
}

TEST(CanBusServerTest, TheCaptureHookSeesWhatTheClientsReceive) {
  BusServerThread server(bus("can:250k"));
  boost::asio::io_context io;
  CanBusClientChannel a(io, client_config(server.path()));
  CanBusClientChannel b(io, client_config(server.path()));
  FrameCollector at_b(b);
  const std::vector<CanFrame> frames = {test_frame(0x1, 1, 1), test_frame(0x2, 2, 2, true),
                                        test_frame(0x3, 8, 3)};
  WriteTally tally;
  write_all(a, frames, tally);
  ASSERT_TRUE(run_until(io, [&] { return at_b.frames.size() >= 3; }));
  server.stop();
  const std::vector<CanBusServerRecord>& records = server.records();
  ASSERT_EQ(records.size(), 3u);
  for (std::size_t i = 0; i < 3; ++i) {
    SCOPED_TRACE(i);
    EXPECT_EQ(records[i].node, 0u);  // a connected first
    EXPECT_EQ(records[i].frame, frames[i]);
    EXPECT_DOUBLE_EQ(static_cast<double>(records[i].t_end_ns) * 1e-9, at_b.frames[i].t_s);
    const double bits = static_cast<double>(sim_link::can_frame_bits(
        frames[i].len, frames[i].extended, sim_link::Stuffing::kWorstCase));
    EXPECT_NEAR(records[i].t_end_s - records[i].t_start_s, bits / 250e3, 1e-12);
  }
  // The records make a capture: a LINKTYPE_CAN_SOCKETCAN pcap at the on-wire times.
  const std::string pcap_path = server.path() + ".pcap";
  {
    CanPcapWriter writer(pcap_path);
    for (const CanBusServerRecord& r : records) {
      writer.write_ns(static_cast<int64_t>(r.t_end_ns), r.frame);
    }
  }
  const std::vector<CanCaptureRecord> captured = read_can_pcap(pcap_path);
  std::filesystem::remove(pcap_path);
  ASSERT_EQ(captured.size(), 3u);
  for (std::size_t i = 0; i < 3; ++i) {
    EXPECT_EQ(captured[i].frame, at_b.frames[i].frame);
    EXPECT_EQ(captured[i].t_ns, static_cast<int64_t>(records[i].t_end_ns));
  }
}

}  // namespace
}  // namespace qlio::link
