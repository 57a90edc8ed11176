// qlio-link: the link emulator daemon. It stands between the co-processor and the host and
// enforces what the real link would (docs/links.md):
//   qlio-link --link can:500k|can:1M|canfd:1M/5M --socket PATH [--impair SPEC] [--background
//       ID:PERIOD_MS:LEN,...] [--capture F.pcap] [--candump F.log]
//       a userspace CAN bus: every client of PATH is a node (qlio-coprocessor / qlio-host with
//       --link canbus:PATH[@fd]); arbitration by id and the frame-time model, in real time.
//   qlio-link --link uart:921600 --dev-coprocessor PATH --dev-host PATH [--impair SPEC]
//       [--capture F.pcapng]
//       two ptys bridged at the baud rate with the impairments (delay/jitter, loss, bit errors).
//   qlio-link --link can:500k|canfd:1M/5M --bridge vcan0,vcan1 [--capture F.pcap] [--candump F.log]
//       two SocketCAN interfaces joined into one emulated bus (both directions share it): a frame
//       read on either is forwarded to the other at the end of its modelled transmission.
//   qlio-link --link spi:10M --spi-slave-socket PATH --spi-master-socket PATH [--impair SPEC]
//       [--spi-master host|coprocessor] [--capture F.pcapng]
//       between the SPI slave (listening on PATH) and the master (connecting to the bridge's
//       PATH): transfers paced at SCK, loss and bit errors per transfer (link/spi_bridge.hpp).
// It runs until SIGINT/SIGTERM, then writes --report (JSON) and closes the captures.

#include <fmt/format.h>

#include <CLI/CLI.hpp>
#include <array>
#include <boost/asio/io_context.hpp>
#include <boost/asio/signal_set.hpp>
#include <chrono>
#include <fstream>
#include <memory>
#include <optional>
#include <system_error>

#include "common/steady_clock.hpp"
#include "link/can_bridge.hpp"
#include "link/can_bus_server.hpp"
#include "link/capture.hpp"
#include "link/parent_lifetime.hpp"
#include "link/socketcan_channel.hpp"
#include "link/spi_bridge.hpp"
#include "link/uart_bridge.hpp"
#include "link/uart_framing.hpp"
#include "sim_link/link_config.hpp"

namespace {

using qlio::sim_link::LinkKind;

struct Options {
  std::string link;
  std::string socket_path;
  std::string bridge;  ///< "IFACE0,IFACE1": SocketCAN bridge instead of the userspace bus
  std::string dev_coprocessor, dev_host;
  std::string spi_master_socket, spi_slave_socket;
  std::string spi_master = "host";  ///< which end masters the SPI bus (the capture's directions)
  std::string impair = "none";
  std::string background = "none";  ///< CAN: periodic frames ID:PERIOD_MS:LEN[,...]
  std::string stuffing = "worst";
  std::string capture, candump, report, ready_file;
};

/// Steady-clock ns -> wall-clock ns, fixed once at start (captures carry wall times).
struct WallClock {
  int64_t offset_ns = std::chrono::duration_cast<std::chrono::nanoseconds>(
                          std::chrono::system_clock::now().time_since_epoch() -
                          std::chrono::steady_clock::now().time_since_epoch())
                          .count();
  int64_t from_steady_s(double t_s) const { return qlio::link::seconds_to_ns(t_s) + offset_ns; }
};

void write_text(const std::string& path, const std::string& text) {
  if (path.empty()) return;
  std::ofstream out(path);
  out << text;
  if (!out) throw std::runtime_error(fmt::format("cannot write '{}'", path));
}

void announce(const Options& o, const std::string& what) {
  fmt::print("qlio-link: ready: {}\n", what);
  std::fflush(stdout);
  write_text(o.ready_file, what + "\n");
}

void wait_for_signal(boost::asio::io_context& io, const std::function<void()>& on_stop) {
  boost::asio::signal_set signals(io, SIGINT, SIGTERM);
  signals.async_wait([&](const boost::system::error_code& ec, int) {
    if (!ec) on_stop();
  });
  io.run();
}

/// The --capture pcap and --candump log of a CAN link: every frame at the end of its transmission.
class CanCaptures {
 public:
  explicit CanCaptures(const Options& o) {
    if (!o.capture.empty()) pcap_.emplace(o.capture);
    if (!o.candump.empty()) candump_.emplace(o.candump);
  }
  void write(const qlio::link::RealTimeCanDelivery& r) {
    const int64_t t_ns = static_cast<int64_t>(r.t_end_ns) + wall_.offset_ns;
    if (pcap_) pcap_->write_ns(t_ns, r.frame);
    if (candump_) candump_->write_ns(t_ns, r.frame);
  }

 private:
  std::optional<qlio::link::CanPcapWriter> pcap_;
  std::optional<qlio::link::CandumpWriter> candump_;
  WallClock wall_;
};

/// A bridge side: CAN FD frames enabled where the interface has the FD MTU (on a classic bus too,
/// so that FD frames arriving there are seen and counted instead of silently filtered).
std::shared_ptr<qlio::link::SocketCanChannel> open_bridge_side(boost::asio::io_context& io,
                                                               const std::string& name,
                                                               bool fd_bus) {
  try {
    return std::make_shared<qlio::link::SocketCanChannel>(
        io, qlio::link::SocketCanConfig{.interface_name = name, .fd = true});
  } catch (const std::system_error&) {
    if (fd_bus) throw;
    return std::make_shared<qlio::link::SocketCanChannel>(
        io, qlio::link::SocketCanConfig{.interface_name = name, .fd = false});
  }
}

/// The CAN bus model of the options: rates, stuffing, --impair, --background.
qlio::sim_link::CanBusConfig can_bus_options(const Options& o,
                                             const qlio::sim_link::LinkConfig& link) {
  qlio::sim_link::CanBusConfig bus = qlio::sim_link::can_bus_config(link);
  if (o.stuffing == "exact") bus.stuffing = qlio::sim_link::CanBusStuffing::kExact;
  bus.impairments = qlio::sim_link::parse_impairment_spec(o.impair);
  bus.background = qlio::sim_link::parse_can_background_spec(o.background);
  qlio::sim_link::validate(bus);
  return bus;
}

/// The impairment and background counters of a CAN report (JSON members, leading comma).
std::string can_impairment_json(const qlio::sim_link::CanBusConfig& bus,
                                const qlio::sim_link::CanBusStats& s, double span_s) {
  return fmt::format(
      ", \"impairments\": \"{}\", \"background\": \"{}\", \"error_frames\": {}, "
      "\"retransmissions\": {}, \"error_bits\": {}, \"frames_lost\": {}, "
      "\"background_frames\": {}, \"background_load\": {:.6f}",
      qlio::sim_link::to_string(bus.impairments), qlio::sim_link::to_string(bus.background),
      s.error_frames, s.retransmissions, s.error_bits, s.frames_lost, s.background_frames,
      span_s > 0 ? s.background_busy_s / span_s : 0.0);
}

int run_bridge(const Options& o, const qlio::sim_link::LinkConfig& link) {
  const std::size_t comma = o.bridge.find(',');
  if (comma == std::string::npos || comma == 0 || comma + 1 == o.bridge.size() ||
      o.bridge.find(',', comma + 1) != std::string::npos) {
    throw CLI::ValidationError("--bridge", "expected IFACE0,IFACE1 (e.g. vcan0,vcan1)");
  }
  const qlio::sim_link::CanBusConfig bus = can_bus_options(o, link);
  boost::asio::io_context io;
  const std::array<std::string, 2> names = {o.bridge.substr(0, comma), o.bridge.substr(comma + 1)};
  qlio::link::CanBridge bridge(
      io, {open_bridge_side(io, names[0], bus.fd), open_bridge_side(io, names[1], bus.fd)}, bus);
  CanCaptures captures(o);
  bridge.set_capture_hook([&](const qlio::link::RealTimeCanDelivery& r) { captures.write(r); });
  announce(o, bridge.describe());
  wait_for_signal(io, [&] { bridge.close(); });
  const qlio::link::CanBridgeStats stats = bridge.stats();
  const double span_s = bridge.now_s();
  write_text(o.report,
             fmt::format("{{\"link\": \"{}\", \"bridge\": [\"{}\", \"{}\"], \"frames\": {}, "
                         "\"bits\": {}, \"busy_s\": {:.6f}, \"span_s\": {:.6f}, "
                         "\"utilization\": {:.6f}, \"frames_forwarded\": [{}, {}], "
                         "\"frames_rejected\": [{}, {}], \"write_errors\": [{}, {}]{}}}\n",
                         qlio::sim_link::to_string(link), names[0], names[1], stats.bus.frames,
                         stats.bus.bits, stats.bus.busy_s, span_s,
                         span_s > 0 ? stats.bus.busy_s / span_s : 0.0, stats.frames_forwarded[0],
                         stats.frames_forwarded[1], stats.frames_rejected[0],
                         stats.frames_rejected[1], stats.write_errors[0], stats.write_errors[1],
                         can_impairment_json(bus, stats.bus, span_s)));
  return 0;
}

int run_can(const Options& o, const qlio::sim_link::LinkConfig& link) {
  if (!o.bridge.empty()) return run_bridge(o, link);
  if (o.socket_path.empty())
    throw CLI::ValidationError("--socket", "required for a CAN link (or --bridge)");
  qlio::link::CanBusServerConfig config;
  config.socket_path = o.socket_path;
  config.bus = can_bus_options(o, link);
  boost::asio::io_context io;
  qlio::link::CanBusServer server(io, config);
  CanCaptures captures(o);
  server.set_capture_hook([&](const qlio::link::CanBusServerRecord& r) { captures.write(r); });
  announce(o, fmt::format("{} bus on {}", qlio::sim_link::to_string(link), o.socket_path));
  wait_for_signal(io, [&] { server.close(); });
  const auto stats = server.stats();
  const double span_s = server.now_s();
  write_text(o.report,
             fmt::format("{{\"link\": \"{}\", \"frames\": {}, \"bits\": {}, \"busy_s\": {:.6f}, "
                         "\"span_s\": {:.6f}, \"utilization\": {:.6f}, \"clients\": {}, "
                         "\"deliveries_dropped\": {}{}}}\n",
                         qlio::sim_link::to_string(link), stats.bus.frames, stats.bus.bits,
                         stats.bus.busy_s, span_s, span_s > 0 ? stats.bus.busy_s / span_s : 0.0,
                         stats.clients_accepted, stats.deliveries_dropped,
                         can_impairment_json(config.bus, stats.bus, span_s)));
  return 0;
}

/// The --capture pcapng of a UART or SPI link (none when path is empty): one interface.
struct LinkCapture {
  LinkCapture(const std::string& path, uint16_t link_type, const std::string& name) {
    if (path.empty()) return;
    writer.emplace(path);
    interface = writer->add_interface(link_type, name);
  }
  std::optional<qlio::link::PcapngWriter> writer;
  uint32_t interface = 0;
};

std::string bridge_stats_json(const qlio::link::UartBridgeStats& s) {
  return fmt::format(
      "{{\"frames\": {}, \"bytes\": {}, \"frames_lost\": {}, \"frames_corrupted\": {}, "
      "\"bits_flipped\": {}, \"busy_s\": {:.6f}}}",
      s.frames, s.bytes, s.frames_lost, s.frames_corrupted, s.bits_flipped, s.busy_s);
}

int run_uart(const Options& o, const qlio::sim_link::LinkConfig& link) {
  if (o.dev_coprocessor.empty() || o.dev_host.empty()) {
    throw CLI::ValidationError("--dev-coprocessor/--dev-host", "required for a UART link");
  }
  if (o.dev_coprocessor == o.dev_host) {
    throw CLI::ValidationError("--dev-coprocessor/--dev-host",
                               "the two ends need two paths, not '" + o.dev_host + "' twice");
  }
  qlio::link::UartBridgeConfig config;
  config.baud_bps = static_cast<uint32_t>(link.bitrate_bps);
  config.impairments = qlio::sim_link::parse_impairment_spec(o.impair);
  config.link_paths = {o.dev_coprocessor, o.dev_host};
  boost::asio::io_context io;
  qlio::link::UartBridge bridge(io, config);
  LinkCapture capture(o.capture, qlio::link::kLinkTypeUart, "uart");
  const WallClock wall;
  bridge.set_frame_hook([&](const qlio::link::UartBridgeFrame& f) {
    if (!capture.writer) return;
    qlio::link::LinkCapturePacket packet;
    packet.kind = qlio::link::CaptureLinkKind::kUart;
    packet.direction = f.from_end == 0 ? qlio::link::CaptureDirection::kCoprocessorToHost
                                       : qlio::link::CaptureDirection::kHostToCoprocessor;
    std::vector<uint8_t> payload;
    const bool delimited = !f.wire.empty() && f.wire.back() == 0x00;
    const std::span<const uint8_t> body(f.wire.data(), f.wire.size() - (delimited ? 1 : 0));
    if (delimited && !qlio::link::decode_uart_frame(body, 1 << 20, payload)) {
      packet.flags |= qlio::link::kCaptureFlagCrcOk;
    }
    if (f.corrupted || f.lost) packet.flags |= qlio::link::kCaptureFlagAltered;
    packet.wire = f.wire;
    capture.writer->write_packet(capture.interface, wall.from_steady_s(f.t_end_s),
                                 qlio::link::encode_link_packet(packet), f.lost ? "lost" : "");
  });
  bridge.start();
  announce(o, fmt::format("{} between {} and {}", qlio::sim_link::to_string(link),
                          bridge.device_path(0), bridge.device_path(1)));
  wait_for_signal(io, [&] { bridge.stop(); });
  write_text(
      o.report,
      fmt::format("{{\"link\": \"{}\", \"impairments\": \"{}\", "
                  "\"coprocessor_to_host\": {}, \"host_to_coprocessor\": {}}}\n",
                  qlio::sim_link::to_string(link), qlio::sim_link::to_string(config.impairments),
                  bridge_stats_json(bridge.stats(0)), bridge_stats_json(bridge.stats(1))));
  return 0;
}

std::string spi_direction_json(const qlio::link::SpiBridgeDirectionStats& s) {
  return fmt::format(
      "{{\"transfers\": {}, \"segments\": {}, \"bytes\": {}, \"bits_flipped\": {}, "
      "\"transfers_corrupted\": {}, \"transfers_lost\": {}, \"segments_corrupted\": {}, "
      "\"segments_lost\": {}}}",
      s.transfers, s.segments, s.bytes, s.bits_flipped, s.transfers_corrupted, s.transfers_lost,
      s.segments_corrupted, s.segments_lost);
}

/// What the impairments did to one transfer, for its capture comment ("" when nothing).
std::string spi_transfer_comment(const qlio::link::SpiBridgeTransfer& t) {
  std::string comment;
  auto add = [&](const std::string& part) { comment += (comment.empty() ? "" : ", ") + part; };
  if (t.mosi_lost) add("MOSI lost");
  if (t.mosi_bits_flipped) add(fmt::format("MOSI {} bits flipped", t.mosi_bits_flipped));
  if (t.miso_lost) add("MISO lost");
  if (t.miso_bits_flipped) add(fmt::format("MISO {} bits flipped", t.miso_bits_flipped));
  return comment;
}

int run_spi(const Options& o, const qlio::sim_link::LinkConfig& link) {
  if (o.spi_master_socket.empty() || o.spi_slave_socket.empty()) {
    throw CLI::ValidationError("--spi-master-socket/--spi-slave-socket",
                               "required for an SPI link");
  }
  qlio::link::SpiBridgeConfig config;
  config.master_socket_path = o.spi_master_socket;
  config.link.socket_path = o.spi_slave_socket;
  config.link.sck_hz = link.bitrate_bps;
  config.impairments = qlio::sim_link::parse_impairment_spec(o.impair);
  boost::asio::io_context io;
  qlio::link::SpiBridge bridge(io, config);
  LinkCapture capture(o.capture, qlio::link::kLinkTypeSpi, "spi");
  const WallClock wall;
  // MOSI goes from the master to the slave: the pseudo-header's direction is MOSI's.
  const qlio::link::CaptureDirection mosi_direction =
      o.spi_master == "host" ? qlio::link::CaptureDirection::kHostToCoprocessor
                             : qlio::link::CaptureDirection::kCoprocessorToHost;
  bridge.set_transfer_hook([&](const qlio::link::SpiBridgeTransfer& t) {
    if (!capture.writer) return;
    qlio::link::LinkCapturePacket packet;  // what each receiver got, at the on-wire select
    packet.kind = qlio::link::CaptureLinkKind::kSpi;
    packet.direction = mosi_direction;
    if (t.altered()) packet.flags |= qlio::link::kCaptureFlagAltered;
    packet.wire = t.mosi;
    packet.miso = t.miso;
    capture.writer->write_packet(capture.interface, wall.from_steady_s(t.t_select_s),
                                 qlio::link::encode_link_packet(packet), spi_transfer_comment(t));
  });
  std::string failure;
  bridge.set_connected_handler([&] { announce(o, bridge.describe()); });
  bridge.set_done_handler([&](const std::string& error) {
    if (error.empty()) return;  // an end closed: the link is over, the report comes at the signal
    failure = error;
    io.stop();
  });
  const double start_s = qlio::common::steady_now_s();
  bridge.start();
  wait_for_signal(io, [&] { bridge.close(); });
  bridge.close();
  const double span_s = qlio::common::steady_now_s() - start_s;
  const qlio::link::SpiBridgeStats& s = bridge.stats();
  write_text(o.report,
             fmt::format("{{\"link\": \"{}\", \"impairments\": \"{}\", \"spi_master\": \"{}\", "
                         "\"transfers\": {}, \"busy_s\": {:.6f}, \"span_s\": {:.6f}, "
                         "\"utilization\": {:.6f}, \"ready_sent\": {}, \"ready_restored\": {}, "
                         "\"mosi\": {}, \"miso\": {}{}}}\n",
                         qlio::sim_link::to_string(link),
                         qlio::sim_link::to_string(config.impairments), o.spi_master, s.transfers,
                         s.busy_s, span_s, span_s > 0 ? s.busy_s / span_s : 0.0, s.ready_sent,
                         s.ready_restored, spi_direction_json(s.mosi), spi_direction_json(s.miso),
                         failure.empty() ? "" : fmt::format(", \"error\": \"{}\"", failure)));
  if (!failure.empty()) throw std::runtime_error(failure);
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  qlio::link::end_with_parent();
  CLI::App app{"qlio-link: the link emulator between qlio-coprocessor and qlio-host"};
  Options o;
  app.add_option("--link", o.link,
                 "can:RATE | canfd:ARB/DATA | uart:BAUD | spi:SCK (docs/links.md)")
      ->required();
  app.add_option("--socket", o.socket_path, "CAN: the bus socket the daemons connect to");
  app.add_option("--bridge", o.bridge,
                 "CAN: bridge two SocketCAN interfaces (IFACE0,IFACE1, e.g. vcan0,vcan1) instead");
  app.add_option("--stuffing", o.stuffing, "CAN: bit stuffing, worst (Davis) or exact")
      ->check(CLI::IsMember({"worst", "exact"}))
      ->capture_default_str();
  app.add_option("--dev-coprocessor", o.dev_coprocessor, "UART: the co-processor's device link");
  app.add_option("--dev-host", o.dev_host, "UART: the host's device link");
  app.add_option("--spi-slave-socket", o.spi_slave_socket,
                 "SPI: the slave's socket (the co-processor listens there; the bridge connects)");
  app.add_option("--spi-master-socket", o.spi_master_socket,
                 "SPI: the bridge listens here for the master (the host connects)");
  app.add_option("--spi-master", o.spi_master,
                 "SPI: which end masters the bus (the capture's MOSI direction)")
      ->check(CLI::IsMember({"host", "coprocessor"}))
      ->capture_default_str();
  app.add_option("--impair", o.impair,
                 "UART and CAN: delay=T,jitter=T[:uniform|normal|pareto],loss=P|ge:P:R,ber=B,"
                 "seed=N (CAN: a bit error -> error frame + retransmission; SPI: loss and ber per "
                 "transfer, no delay; docs/links.md)")
      ->capture_default_str();
  app.add_option("--background", o.background,
                 "CAN: background traffic ID:PERIOD_MS:LEN[,...] (e.g. 0x100:10:8), competing in "
                 "the arbitration")
      ->capture_default_str();
  app.add_option("--capture", o.capture,
                 "CAN: pcap (LINKTYPE_CAN_SOCKETCAN); UART, SPI: pcapng (LINKTYPE_USER0/USER1)");
  app.add_option("--candump", o.candump, "CAN: candump -L log as well");
  app.add_option("--report", o.report, "JSON statistics written at exit");
  app.add_option("--ready-file", o.ready_file, "written once the link is up (for launchers)");
  CLI11_PARSE(app, argc, argv);
  try {
    const qlio::sim_link::LinkConfig link = qlio::sim_link::parse_link_spec(o.link);
    if (link.kind == LinkKind::kCan || link.kind == LinkKind::kCanFd) return run_can(o, link);
    if (link.kind == LinkKind::kUart) return run_uart(o, link);
    if (link.kind == LinkKind::kSpi) return run_spi(o, link);
    throw CLI::ValidationError("--link", "the emulator bridges can, canfd, uart and spi links");
  } catch (const CLI::Error& e) {
    return app.exit(e);
  } catch (const std::exception& e) {
    fmt::print(stderr, "qlio-link: error: {}\n", e.what());
    return 1;
  }
}
