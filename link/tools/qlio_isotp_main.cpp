// qlio-isotp: one ISO-TP message over SocketCAN with the project's own ISO-TP, in the formats of
// can-utils' isotpsend / isotprecv (hex bytes), for interop checks against the kernel's can-isotp:
//   qlio-isotp send --iface vcan0 --tx 0x700 --rx 0x701 [--fd] < hex
//   qlio-isotp recv --iface vcan0 --tx 0x701 --rx 0x700 [--fd] [--timeout S] > hex
// --isotp kernel does the same through the kernel's can-isotp socket (KernelIsoTpTransport).

#include <fmt/format.h>

#include <CLI/CLI.hpp>
#include <boost/asio/io_context.hpp>
#include <chrono>
#include <iostream>
#include <memory>
#include <sstream>

#include "link/isotp_transport.hpp"
#include "link/kernel_isotp_transport.hpp"
#include "link/socketcan_channel.hpp"

namespace {

struct Options {
  std::string mode, iface = "vcan0";
  uint32_t tx_id = 0x700, rx_id = 0x701;
  bool fd = false;
  std::string isotp = "qlio";
  double timeout_s = 5.0;
};

qlio::link::Bytes read_hex(std::istream& in) {
  qlio::link::Bytes bytes;
  std::string token;
  while (in >> token) {
    if (token.size() % 2 != 0) throw std::runtime_error("odd number of hex digits: " + token);
    for (std::size_t i = 0; i < token.size(); i += 2) {
      bytes.push_back(static_cast<uint8_t>(std::stoul(token.substr(i, 2), nullptr, 16)));
    }
  }
  return bytes;
}

int run(const Options& o) {
  boost::asio::io_context io;
  qlio::link::IsoTpConfig config;
  config.tx_id = o.tx_id;
  config.rx_id = o.rx_id;
  config.fd = o.fd;
  config.tx_dl = o.fd ? 64 : 8;
  config.brs = o.fd;
  std::unique_ptr<qlio::link::Transport> transport;
  if (o.isotp == "kernel") {
    transport = std::make_unique<qlio::link::KernelIsoTpTransport>(
        io, qlio::link::KernelIsoTpConfig{.interface_name = o.iface, .isotp = config});
  } else {
    transport = std::make_unique<qlio::link::IsoTpTransport>(
        io,
        std::make_shared<qlio::link::SocketCanChannel>(
            io, qlio::link::SocketCanConfig{.interface_name = o.iface, .fd = o.fd}),
        config);
  }
  std::error_code result = std::make_error_code(std::errc::timed_out);
  if (o.mode == "send") {
    transport->async_send(read_hex(std::cin), [&](std::error_code ec) {
      result = ec;
      io.stop();
    });
  } else {
    transport->async_receive([&](std::error_code ec, qlio::link::Bytes message) {
      result = ec;
      if (!ec) {
        std::string line;
        for (const uint8_t b : message) line += fmt::format("{:02X} ", b);
        std::cout << line << "\n";
      }
      io.stop();
    });
  }
  io.run_for(std::chrono::duration_cast<std::chrono::nanoseconds>(
      std::chrono::duration<double>(o.timeout_s)));
  if (result) fmt::print(stderr, "qlio-isotp {}: {}\n", o.mode, result.message());
  return result ? 1 : 0;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"qlio-isotp: one ISO-TP message over SocketCAN (interop with can-isotp)"};
  Options o;
  app.add_option("mode", o.mode, "send (hex on stdin) or recv (hex on stdout)")
      ->required()
      ->check(CLI::IsMember({"send", "recv"}));
  app.add_option("--iface", o.iface, "CAN interface")->capture_default_str();
  app.add_option("--tx", o.tx_id, "id we send on (data when sending, FC when receiving)");
  app.add_option("--rx", o.rx_id, "id we receive on");
  app.add_flag("--fd", o.fd, "CAN FD frames (64-byte link data length, bit-rate switch)");
  app.add_option("--timeout", o.timeout_s, "seconds")->capture_default_str();
  app.add_option("--isotp", o.isotp, "qlio (the project's ISO-TP) or kernel (can-isotp)")
      ->check(CLI::IsMember({"qlio", "kernel"}))
      ->capture_default_str();
  CLI11_PARSE(app, argc, argv);
  try {
    return run(o);
  } catch (const std::exception& e) {
    fmt::print(stderr, "qlio-isotp: error: {}\n", e.what());
    return 1;
  }
}
