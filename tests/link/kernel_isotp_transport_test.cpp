// KernelIsoTpTransport: its errors here (no CAN in this kernel), and on $QLIO_VCAN (default vcan0,
// skipped without it; scripts/vcan-qemu.sh runs them in a VM): the kernel's can-isotp and the
// project's ISO-TP put the same frames on the wire (ids, PCI, padding) for the same messages.
// The Transport contract itself is tests/link/transport_suite_test.cpp's (kernel_isotp_*).

#include "link/kernel_isotp_transport.hpp"

#include <gtest/gtest.h>
#include <linux/can.h>
#include <linux/can/isotp.h>
#include <sys/socket.h>
#include <unistd.h>

#include <boost/asio/io_context.hpp>
#include <cerrno>
#include <cstdlib>
#include <memory>
#include <stdexcept>
#include <string>
#include <system_error>
#include <vector>

#include "link/errors.hpp"
#include "link/isotp_transport.hpp"
#include "link/socketcan_channel.hpp"
#include "tests/link/can_bus_test_util.hpp"
#include "tests/link/transport_test_util.hpp"

namespace qlio::link {
namespace {

using test::FrameCollector;
using test::pattern;
using test::receive_n;
using test::run_until;
using test::vcan_name;

/// errno of socket(PF_CAN, SOCK_DGRAM, CAN_ISOTP), 0 if the kernel has can-isotp.
int isotp_socket_errno() {
  const int fd = ::socket(PF_CAN, SOCK_DGRAM, CAN_ISOTP);
  if (fd < 0) return errno;
  ::close(fd);
  return 0;
}

TEST(KernelIsoTpTransportTest, SocketErrorsNameWhatTheKernelLacks) {
  EXPECT_EQ(kernel_isotp_socket_error("vcan0", EPROTONOSUPPORT),
            "vcan0: kernel has no can-isotp (modprobe can-isotp)");
  EXPECT_EQ(kernel_isotp_socket_error("can0", EAFNOSUPPORT),
            "can0: cannot open a CAN socket: " + std::generic_category().message(EAFNOSUPPORT) +
                " (is the can kernel module loaded?)");
}

TEST(KernelIsoTpTransportTest, OpeningFailsWithTheKernelsReason) {
  boost::asio::io_context io;
  const int socket_errno = isotp_socket_errno();
  KernelIsoTpConfig config;
  config.interface_name = socket_errno == 0 ? "qlio-none0" : vcan_name();
  try {
    KernelIsoTpTransport transport(io, config);
    FAIL() << "opened " << transport.describe();
  } catch (const std::system_error& e) {
    EXPECT_EQ(e.code(), LinkErrc::kDeviceError);
    if (socket_errno != 0) {
      // Without can-raw the frame counter's raw socket fails first, naming the same family.
      const std::string what = e.what();
      EXPECT_NE(what.find(config.interface_name + ": "), std::string::npos) << what;
      EXPECT_NE(what.find(std::generic_category().message(socket_errno)), std::string::npos)
          << what;
    } else {
      EXPECT_NE(std::string(e.what()).find("qlio-none0: no such network interface"),
                std::string::npos)
          << e.what();
    }
  }
}

TEST(KernelIsoTpTransportTest, AnInvalidConfigIsRefusedBeforeAnySocket) {
  boost::asio::io_context io;
  KernelIsoTpConfig config;
  config.isotp.rx_id = config.isotp.tx_id;
  EXPECT_THROW(KernelIsoTpTransport(io, config), std::invalid_argument);
}

// ---- on vcan: the same frames as the project's ISO-TP ------------------------------------

IsoTpConfig end_config(bool sender, bool fd) { return test::daemon_isotp_config(sender, fd); }

std::unique_ptr<Transport> open_end(boost::asio::io_context& io, bool kernel, bool sender,
                                    bool fd) {
  if (kernel) {
    return std::make_unique<KernelIsoTpTransport>(
        io, KernelIsoTpConfig{.interface_name = vcan_name(), .isotp = end_config(sender, fd)});
  }
  auto channel = std::make_shared<SocketCanChannel>(
      io, SocketCanConfig{.interface_name = vcan_name(), .fd = fd});
  return std::make_unique<IsoTpTransport>(io, channel, end_config(sender, fd));
}

/// The frames (both ids) that crossed vcan while `kernel_sends` ? kernel -> project : project ->
/// kernel carried `message`; the receiver must get it whole.
std::vector<CanFrame> frames_of_one_message(bool kernel_sends, bool fd, const Bytes& message) {
  boost::asio::io_context io;
  SocketCanChannel monitor(io, SocketCanConfig{.interface_name = vcan_name(), .fd = fd});
  FrameCollector frames(monitor);
  auto sender = open_end(io, kernel_sends, true, fd);
  auto receiver = open_end(io, !kernel_sends, false, fd);
  std::vector<Bytes> received;
  std::vector<std::error_code> errors;
  receive_n(*receiver, 1, received, errors);
  bool sent = false;
  sender->async_send(message, [&](std::error_code ec) {
    EXPECT_FALSE(ec) << ec.message();
    sent = true;
  });
  EXPECT_TRUE(run_until(io, [&] { return sent && !received.empty(); }));
  io.run_for(std::chrono::milliseconds(20));
  EXPECT_EQ(received, std::vector<Bytes>{message});
  std::vector<CanFrame> out;
  for (const auto& f : frames.frames) out.push_back(f.frame);
  return out;
}

TEST(KernelIsoTpSocketCanTest, KernelAndProjectIsoTpPutTheSameFramesOnTheWire) {
  if (const int e = isotp_socket_errno(); e != 0) {
    GTEST_SKIP() << kernel_isotp_socket_error(vcan_name(), e);
  }
  try {
    boost::asio::io_context io;
    SocketCanChannel probe(io, SocketCanConfig{.interface_name = vcan_name(), .fd = true});
  } catch (const std::system_error& e) {
    GTEST_SKIP() << e.what();
  }
  for (const bool fd : {false, true}) {
    for (const std::size_t size : {3, 7, 62, 100, 1500, 5000}) {
      const Bytes message = pattern(size, static_cast<uint32_t>(size));
      const std::vector<CanFrame> by_kernel = frames_of_one_message(true, fd, message);
      const std::vector<CanFrame> by_project = frames_of_one_message(false, fd, message);
      ASSERT_FALSE(by_kernel.empty());
      ASSERT_EQ(by_kernel.size(), by_project.size()) << (fd ? "fd " : "classic ") << size;
      for (std::size_t i = 0; i < by_kernel.size(); ++i) {
        EXPECT_EQ(by_kernel[i], by_project[i])
            << (fd ? "fd " : "classic ") << size << " frame " << i << " id 0x" << std::hex
            << by_kernel[i].id << " len " << std::dec << int(by_kernel[i].len) << " vs "
            << int(by_project[i].len);
      }
    }
  }
}

}  // namespace
}  // namespace qlio::link
