// The CanChannel contract on every backend: the userspace CAN bus (classic and FD) and SocketCAN
// on $QLIO_VCAN (default vcan0; skipped where the kernel has no CAN support or the interface is
// absent: scripts/vcan-qemu.sh runs these in a VM with vcan). Also SocketCanChannel's errors.

#include <gtest/gtest.h>
#include <linux/can.h>
#include <linux/can/raw.h>
#include <net/if.h>
#include <sys/socket.h>
#include <unistd.h>

#include <boost/asio/io_context.hpp>
#include <cerrno>
#include <chrono>
#include <cstdlib>
#include <memory>
#include <string>
#include <system_error>
#include <vector>

#include "link/can_bus_client.hpp"
#include "link/errors.hpp"
#include "link/socketcan_channel.hpp"
#include "sim_link/can_bus_model.hpp"
#include "sim_link/link_config.hpp"
#include "tests/link/can_bus_test_util.hpp"
#include "tests/link/transport_test_util.hpp"

namespace qlio::link {
namespace {

using namespace std::chrono_literals;
using test::FrameCollector;
using test::run_until;
using test::test_fd_frame;
using test::test_frame;
using test::vcan_name;
using test::write_all;
using test::WriteTally;

/// errno of socket(PF_CAN, SOCK_RAW, CAN_RAW), 0 if the kernel has CAN raw sockets.
int can_socket_errno() {
  const int fd = ::socket(PF_CAN, SOCK_RAW, CAN_RAW);
  if (fd < 0) return errno;
  ::close(fd);
  return 0;
}

// ---- SocketCanChannel errors ----------------------------------------------------------------

TEST(SocketCanChannelTest, OpeningFailsWithTheInterfaceAndTheOsError) {
  boost::asio::io_context io;
  const int socket_errno = can_socket_errno();
  SocketCanConfig config;
  if (socket_errno == 0) {
    // The kernel has CAN: an interface that does not exist is refused by name.
    config.interface_name = "qlio-none0";
    try {
      SocketCanChannel channel(io, config);
      FAIL() << "opened " << config.interface_name;
    } catch (const std::system_error& error) {
      EXPECT_EQ(error.code(), LinkErrc::kDeviceError);
      const std::string expected = "qlio-none0: no such network interface: No such device";
      EXPECT_EQ(std::string(error.what()).substr(0, expected.size()), expected) << error.what();
    }
    return;
  }
  config.interface_name = "can0";
  try {
    SocketCanChannel channel(io, config);
    FAIL() << "opened can0 although socket(PF_CAN) fails";
  } catch (const std::system_error& error) {
    EXPECT_EQ(error.code(), LinkErrc::kDeviceError);
    const std::string expected =
        "can0: cannot open a CAN socket: " + std::generic_category().message(socket_errno) +
        " (is the can/can-raw kernel module loaded?)";
    EXPECT_EQ(std::string(error.what()).substr(0, expected.size()), expected) << error.what();
    if (socket_errno == EAFNOSUPPORT) {  // this machine: no CAN in the kernel
      EXPECT_EQ(expected,
                "can0: cannot open a CAN socket: Address family not supported by protocol (is "
                "the can/can-raw kernel module loaded?)");
    }
  }
}

// ---- the CanChannel suite -------------------------------------------------------------------

enum class Backend { kCanBus, kSocketCan };

struct ChannelCase {
  Backend backend;
  bool fd;
  const char* name;
};

class CanChannelSuite : public ::testing::TestWithParam<ChannelCase> {
 protected:
  void SetUp() override {
    const ChannelCase& param = GetParam();
    if (param.backend == Backend::kCanBus) {
      server_ = std::make_unique<test::BusServerThread>(
          sim_link::can_bus_config(sim_link::parse_link_spec(param.fd ? "canfd:1M/5M" : "can:1M")));
      CanBusClientConfig config;
      config.socket_path = server_->path();
      config.fd_capable = param.fd;
      a_ = std::make_unique<CanBusClientChannel>(io_, config);
      b_ = std::make_unique<CanBusClientChannel>(io_, config);
      return;
    }
    if (const int e = can_socket_errno(); e != 0) {
      GTEST_SKIP() << "no CAN raw sockets: " << std::generic_category().message(e);
    }
    const std::string name = vcan_name();
    if (::if_nametoindex(name.c_str()) == 0) GTEST_SKIP() << "no interface " << name;
    SocketCanConfig config;
    config.interface_name = name;
    config.fd = param.fd;
    a_ = std::make_unique<SocketCanChannel>(io_, config);
    b_ = std::make_unique<SocketCanChannel>(io_, config);
  }

  std::vector<CanFrame> test_frames() const {
    std::vector<CanFrame> frames;
    for (uint8_t len = 0; len <= 8; ++len) {
      frames.push_back(test_frame(0x100 + len, len, len));
      frames.push_back(test_frame(0x1ABCDE00 + len, len, len, /*extended=*/true));
    }
    frames.push_back(test_frame(0x7FF, 8, 20));
    frames.push_back(test_frame(0, 0, 21));
    if (GetParam().fd) {
      for (const uint8_t len : {12, 16, 20, 24, 32, 48, 64}) {
        frames.push_back(test_fd_frame(0x200 + len, len, len, len % 16 == 0));
      }
      CanFrame extended = test_fd_frame(0x1FFFFFFF, 64, 3);
      extended.extended = true;
      frames.push_back(extended);
    }
    return frames;
  }

  boost::asio::io_context io_;
  std::unique_ptr<test::BusServerThread> server_;
  std::unique_ptr<CanChannel> a_;
  std::unique_ptr<CanChannel> b_;
};

TEST_P(CanChannelSuite, FramesReachTheOtherNodeInOrderWithSteadyClockTimes) {
  FrameCollector at_a(*a_), at_b(*b_);
  const std::vector<CanFrame> frames = test_frames();
  WriteTally tally;
  const double t_before_s = test::steady_now_s();
  write_all(*a_, frames, tally);
  ASSERT_TRUE(run_until(io_, [&] { return at_b.frames.size() >= frames.size(); }));
  const double t_after_s = test::steady_now_s();
  run_until(
      io_, [] { return false; }, 20ms);  // a node does not receive its own frames
  EXPECT_TRUE(at_a.frames.empty());
  EXPECT_EQ(tally.done, frames.size());
  EXPECT_TRUE(tally.errors.empty());
  ASSERT_EQ(at_b.frames.size(), frames.size());
  for (std::size_t i = 0; i < frames.size(); ++i) {
    SCOPED_TRACE(i);
    EXPECT_EQ(at_b.frames[i].frame, frames[i]);
    EXPECT_EQ(at_b.frames[i].frame.extended, frames[i].extended);
    EXPECT_EQ(at_b.frames[i].frame.fd, frames[i].fd);
    EXPECT_EQ(at_b.frames[i].frame.brs, frames[i].brs);
    EXPECT_GE(at_b.frames[i].t_s, t_before_s);
    EXPECT_LE(at_b.frames[i].t_s, t_after_s);
    if (i > 0) {
      EXPECT_GE(at_b.frames[i].t_s, at_b.frames[i - 1].t_s);
    }
  }
  // And the other way.
  WriteTally back;
  write_all(*b_, {test_frame(0x55, 2, 1)}, back);
  ASSERT_TRUE(run_until(io_, [&] { return !at_a.frames.empty(); }));
  EXPECT_EQ(at_a.frames[0].frame, test_frame(0x55, 2, 1));
}

TEST_P(CanChannelSuite, RefusedFramesAndClose) {
  EXPECT_EQ(a_->fd_capable(), GetParam().fd);
  std::vector<std::error_code> results;
  a_->async_write(test_frame(0x800), [&](std::error_code ec) { results.push_back(ec); });
  CanFrame too_long = test_frame(0x1, 8);
  too_long.len = 9;
  a_->async_write(too_long, [&](std::error_code ec) { results.push_back(ec); });
  ASSERT_TRUE(run_until(io_, [&] { return results.size() == 2; }));
  EXPECT_EQ(results[0], LinkErrc::kMalformedFrame);
  EXPECT_EQ(results[1], LinkErrc::kMalformedFrame);
  if (!GetParam().fd) {
    a_->async_write(test_fd_frame(0x1, 64, 0), [&](std::error_code ec) { results.push_back(ec); });
    ASSERT_TRUE(run_until(io_, [&] { return results.size() == 3; }));
    EXPECT_EQ(results[2], LinkErrc::kDeviceError);
  }
  std::error_code read_result;
  a_->async_read([&](std::error_code ec, const CanFrame&, double) { read_result = ec; });
  a_->close();
  a_->close();  // idempotent
  ASSERT_TRUE(run_until(io_, [&] { return static_cast<bool>(read_result); }));
  EXPECT_EQ(read_result, LinkErrc::kClosed);
  std::error_code write_result;
  a_->async_write(test_frame(0x1), [&](std::error_code ec) { write_result = ec; });
  ASSERT_TRUE(run_until(io_, [&] { return static_cast<bool>(write_result); }));
  EXPECT_EQ(write_result, LinkErrc::kClosed);
}

TEST_P(CanChannelSuite, Describe) {
  const std::string described = a_->describe();
  if (GetParam().backend == Backend::kCanBus) {
    EXPECT_EQ(described, "canbus:" + server_->path());
  } else {
    EXPECT_EQ(described, "socketcan:" + vcan_name());
  }
}

INSTANTIATE_TEST_SUITE_P(Backends, CanChannelSuite,
                         ::testing::Values(ChannelCase{Backend::kCanBus, false, "canbus_classic"},
                                           ChannelCase{Backend::kCanBus, true, "canbus_fd"},
                                           ChannelCase{Backend::kSocketCan, false, "socketcan"},
                                           ChannelCase{Backend::kSocketCan, true, "socketcan_fd"}),
                         [](const ::testing::TestParamInfo<ChannelCase>& info) {
                           return std::string(info.param.name);
                         });

}  // namespace
}  // namespace qlio::link
