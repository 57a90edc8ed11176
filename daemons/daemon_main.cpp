#include "daemons/daemon_main.hpp"

#include <fmt/format.h>

#include <boost/asio/signal_set.hpp>
#include <charconv>
#include <chrono>
#include <cmath>
#include <csignal>
#include <filesystem>
#include <fstream>
#include <random>
#include <system_error>
#include <vector>

#include "common/error.hpp"
#include "common/output_dir.hpp"
#include "daemons/coprocessor_daemon.hpp"
#include "daemons/host_daemon.hpp"
#include "dataset/bag_source.hpp"
#include "dataset/replay_fingerprint.hpp"
#include "dataset/sim_source.hpp"
#include "link/can_bus_client.hpp"
#include "link/capture.hpp"
#include "link/isotp_transport.hpp"
#include "link/kernel_isotp_transport.hpp"
#include "link/socketcan_channel.hpp"
#include "link/spi_transport.hpp"
#include "sim_link/link_config.hpp"

namespace qlio::daemons {
namespace {

constexpr double kDefaultSimDurationS = 60.0;

std::vector<std::filesystem::path> split_paths(std::string_view list) {
  std::vector<std::filesystem::path> paths;
  while (!list.empty()) {
    const std::size_t comma = list.find(',');
    paths.emplace_back(std::string(list.substr(0, comma)));
    list = comma == std::string_view::npos ? std::string_view{} : list.substr(comma + 1);
  }
  return paths;
}

/// Tells a waiting script that the link is open (the content: the transport's description).
void write_ready_file(const std::string& path, const std::string& description) {
  if (path.empty()) return;
  std::ofstream out(path);
  out << description << "\n";
  if (!out) throw common::InputError(fmt::format("--ready-file '{}': cannot write it", path));
}

ReplayConfig replay_config(const DaemonOptions& o) {
  if (!(o.speed > 0.0 && std::isfinite(o.speed))) {
    throw common::InputError(fmt::format("--speed {}: must be a finite number > 0", o.speed));
  }
  if (!(o.duration_s >= 0.0 && std::isfinite(o.duration_s))) {
    throw common::InputError(
        fmt::format("--duration {}: must be a finite number >= 0", o.duration_s));
  }
  if (!(o.ping_period_s >= 0.0 && std::isfinite(o.ping_period_s))) {
    throw common::InputError(
        fmt::format("--ping-period {}: must be a finite number >= 0", o.ping_period_s));
  }
  ReplayConfig replay;
  replay.speed = o.speed;
  replay.duration_s = o.duration_s;
  return replay;
}

/// Runs io until the daemon ends or a signal stops it; true if a signal did (a stop asked for:
/// not a failure of the run, whatever it had reached).
template <typename Daemon>
bool run_until_done(boost::asio::io_context& io, Daemon& daemon) {
  bool signalled = false;
  boost::asio::signal_set signals(io, SIGINT, SIGTERM);
  signals.async_wait([&](const boost::system::error_code& ec, int signal_number) {
    if (ec) return;
    fmt::print(stderr, "signal {}: stopping\n", signal_number);
    signalled = true;
    daemon.stop();
  });
  daemon.start([&] { signals.cancel(); });
  io.run();
  return signalled;
}

void write_json(const std::filesystem::path& path, const nlohmann::json& json) {
  std::ofstream out(path);
  out << json.dump(2) << "\n";
  if (!out) throw common::InputError(fmt::format("writing {} failed", path.string()));
}

/// 0, or 2 with the failure on stderr (the reports are written either way).
int exit_code(std::string_view daemon, const std::string& failure) {
  if (failure.empty()) return 0;
  fmt::print(stderr, "{}: error: {}\n", daemon, failure);
  return 2;
}

}  // namespace

namespace {

/// A fresh session id for a HANDSHAKE: random, nonzero.
uint32_t random_session() {
  std::random_device device;
  uint32_t session = 0;
  while (session == 0) session = device();
  return session;
}

}  // namespace

link::UartTransportConfig parse_uart_spec(std::string_view spec) {
  constexpr std::string_view kPrefix = "uart:";
  const std::size_t at = spec.rfind('@');
  if (!spec.starts_with(kPrefix) || at == std::string_view::npos || at <= kPrefix.size()) {
    throw common::InputError(fmt::format("--link '{}': expected uart:DEVICE@BAUD", spec));
  }
  link::UartTransportConfig c;
  c.device_path = std::string(spec.substr(kPrefix.size(), at - kPrefix.size()));
  const std::string_view baud = spec.substr(at + 1);
  const auto [end, ec] = std::from_chars(baud.data(), baud.data() + baud.size(), c.baud_bps);
  if (ec != std::errc{} || end != baud.data() + baud.size() ||
      !link::is_standard_baud(c.baud_bps)) {
    throw common::InputError(fmt::format(
        "--link '{}': baud '{}' is not a standard rate (e.g. 115200, 921600)", spec, baud));
  }
  return c;
}

std::unique_ptr<common::SensorSource> open_source(std::string_view spec,
                                                  const pipeline::LioProfile& profile,
                                                  double duration_s) {
  if (spec.starts_with("bag:") && spec.size() > 4) {
    for (const auto& path : split_paths(spec.substr(4))) {
      if (!std::filesystem::exists(path)) {
        throw common::InputError(fmt::format("--source: no such bag '{}'", path.string()));
      }
    }
    return std::make_unique<dataset::BagSource>(split_paths(spec.substr(4)), profile.dataset);
  }
  if (spec.starts_with("sim:") && spec.size() > 4) {
    dataset::SimConfig sim = dataset::sim_config_for(profile.dataset, std::string(spec.substr(4)));
    sim.duration_s = duration_s > 0.0 ? duration_s : kDefaultSimDurationS;
    return std::make_unique<dataset::SimSource>(sim);
  }
  throw common::InputError(
      fmt::format("--source '{}': expected bag:PATH[,PATH...] or sim:SEQUENCE", spec));
}

pipeline::LinkedRunConfig daemon_run_config(const pipeline::LioProfile& profile,
                                            std::string_view mode) {
  const pipeline::RunMode run_mode = pipeline::parse_run_mode(mode);
  if (!pipeline::is_split(run_mode)) {
    throw common::InputError(
        fmt::format("--mode '{}': the daemons run the split modes only (qlio, rqrs)", mode));
  }
  return pipeline::linked_run_config(profile, run_mode);
}

namespace {

/// "NAME" or "NAME@fd": the device or socket, and whether the CAN bus is CAN FD.
std::pair<std::string, bool> can_target(std::string_view spec, std::string_view rest) {
  const bool fd = rest.ends_with("@fd");
  if (fd) rest.remove_suffix(3);
  if (rest.empty() || rest.find('@') != std::string_view::npos) {
    throw common::InputError(
        fmt::format("--link '{}': expected can:IFACE[@fd] or canbus:SOCKET[@fd]", spec));
  }
  return {std::string(rest), fd};
}

std::unique_ptr<link::Transport> open_can(boost::asio::io_context& io, std::string_view spec,
                                          NodeRole role, std::string_view isotp) {
  const bool bus = spec.starts_with("canbus:");
  const auto [target, fd] = can_target(spec, spec.substr(bus ? 7 : 4));
  if (isotp == "kernel") {
    if (bus) {
      throw common::InputError(fmt::format(
          "--link '{}': --isotp kernel needs a SocketCAN interface (can:IFACE[@fd])", spec));
    }
    return std::make_unique<link::KernelIsoTpTransport>(
        io, link::KernelIsoTpConfig{.interface_name = target, .isotp = isotp_config(role, fd)});
  }
  if (isotp != "qlio") {
    throw common::InputError(fmt::format("--isotp '{}': expected qlio or kernel", isotp));
  }
  std::shared_ptr<link::CanChannel> channel;
  if (bus) {
    channel = std::make_shared<link::CanBusClientChannel>(
        io, link::CanBusClientConfig{.socket_path = target, .fd_capable = fd});
  } else {
    channel = std::make_shared<link::SocketCanChannel>(
        io, link::SocketCanConfig{.interface_name = target, .fd = fd});
  }
  return std::make_unique<link::IsoTpTransport>(io, channel, isotp_config(role, fd));
}

/// The SPI end of this daemon, its transfers optionally captured.
std::unique_ptr<link::Transport> open_spi(boost::asio::io_context& io, std::string_view spec,
                                          NodeRole role, std::string_view spi_role,
                                          const std::string& capture_path) {
  std::string_view rest = spec.substr(4);
  link::SpiTransportConfig config;
  const std::size_t at = rest.rfind('@');
  if (at != std::string_view::npos) {
    config.sck_hz =
        sim_link::parse_link_spec("spi:" + std::string(rest.substr(at + 1))).bitrate_bps;
    rest = rest.substr(0, at);
  }
  if (rest.empty())
    throw common::InputError(fmt::format("--link '{}': expected spi:SOCKET[@SCK]", spec));
  config.socket_path = std::string(rest);
  const bool master = spi_role.empty() ? role == NodeRole::kHost : spi_role == "master";
  if (!capture_path.empty()) {
    auto writer = std::make_shared<link::PcapngWriter>(capture_path);
    const uint32_t interface = writer->add_interface(link::kLinkTypeSpi, "spi");
    const int64_t offset_ns = std::chrono::duration_cast<std::chrono::nanoseconds>(
                                  std::chrono::system_clock::now().time_since_epoch() -
                                  std::chrono::steady_clock::now().time_since_epoch())
                                  .count();
    // MOSI goes from the master to the slave: the pseudo-header's direction is MOSI's.
    const link::CaptureDirection mosi_direction = master == (role == NodeRole::kHost)
                                                      ? link::CaptureDirection::kHostToCoprocessor
                                                      : link::CaptureDirection::kCoprocessorToHost;
    config.on_transfer = [writer, interface, offset_ns, mosi_direction](
                             double t_s, std::span<const uint8_t> mosi,
                             std::span<const uint8_t> miso) {
      link::LinkCapturePacket packet;
      packet.kind = link::CaptureLinkKind::kSpi;
      packet.direction = mosi_direction;
      packet.wire.assign(mosi.begin(), mosi.end());
      packet.miso.assign(miso.begin(), miso.end());
      writer->write_packet(interface, link::seconds_to_ns(t_s) + offset_ns,
                           link::encode_link_packet(packet));
    };
  }
  if (master) return std::make_unique<link::SpiMasterTransport>(io, config);
  return std::make_unique<link::SpiSlaveTransport>(io, config);
}

}  // namespace

link::IsoTpConfig isotp_config(NodeRole role, bool fd) {
  link::IsoTpConfig c;
  c.tx_id = role == NodeRole::kCoprocessor ? kCoprocessorCanId : kHostCanId;
  c.rx_id = role == NodeRole::kCoprocessor ? kHostCanId : kCoprocessorCanId;
  c.fd = fd;
  c.tx_dl = fd ? 64 : 8;
  c.brs = fd;
  c.padding = 0xCC;
  c.n_bs_timeout_s = sim_link::kQlioNBsTimeout_s;  // as the virtual-time link's
  return c;
}

std::unique_ptr<link::Transport> open_transport(boost::asio::io_context& io, std::string_view spec,
                                                NodeRole role, std::string_view spi_role,
                                                const std::string& capture_path,
                                                std::string_view isotp) {
  // What another link kind would take is refused, not dropped.
  const bool spi = spec.starts_with("spi:");
  const bool can = spec.starts_with("can:") || spec.starts_with("canbus:");
  if (!spi && !spi_role.empty()) {
    throw common::InputError(fmt::format("--role: for spi: links only, not '{}'", spec));
  }
  if (!spi && !capture_path.empty()) {
    throw common::InputError(fmt::format(
        "--capture: for spi: links only, not '{}' (qlio-link captures CAN and UART)", spec));
  }
  if (!can && isotp != "qlio") {
    throw common::InputError(fmt::format("--isotp {}: for can: links only, not '{}'", isotp, spec));
  }
  try {
    if (spi) return open_spi(io, spec, role, spi_role, capture_path);
    if (spec.starts_with("can:") || spec.starts_with("canbus:"))
      return open_can(io, spec, role, isotp);
    if (spec.starts_with("uart:")) {
      return std::make_unique<link::UartTransport>(io, parse_uart_spec(spec));
    }
  } catch (const std::system_error& e) {
    throw common::InputError(fmt::format("--link '{}': {}", spec, e.what()));
  } catch (const std::invalid_argument& e) {
    throw common::InputError(fmt::format("--link '{}': {}", spec, e.what()));
  }
  throw common::InputError(
      fmt::format("--link '{}': expected uart:DEVICE@BAUD, canbus:SOCKET[@fd], can:IFACE[@fd] or "
                  "spi:SOCKET[@SCK]",
                  spec));
}

int run_coprocessor_daemon(const DaemonOptions& o) {
  const pipeline::LioProfile profile = pipeline::load_lio_profile(o.profile);
  CoprocessorDaemonConfig config;
  config.node = pipeline::coprocessor_node_config(daemon_run_config(profile, o.mode));
  config.node.session = random_session();
  config.replay = replay_config(o);
  config.ping_period_s = o.ping_period_s;
  dataset::FingerprintedSource source(open_source(o.source, profile, o.duration_s));
  config.node.data_fingerprint = source.fingerprint();
  common::make_output_dir(o.out_dir);  // a bad --out fails before the run, not after it
  boost::asio::io_context io;
  auto transport = open_transport(io, o.link, NodeRole::kCoprocessor, o.role, o.capture, o.isotp);
  write_ready_file(o.ready_file, transport->describe());
  CoprocessorDaemon daemon(io, *transport, source, config);
  const bool signalled = run_until_done(io, daemon);
  const CoprocessorDaemonReport report = daemon.report();
  write_json(std::filesystem::path(o.out_dir) / "coprocessor_report.json", to_json(report));
  fmt::print("scans {} fused {} latency p50 {:.1f} ms p99 {:.1f} ms\n", report.scans_replayed,
             report.scans_fused, report.latency.p50_ms, report.latency.p99_ms);
  if (report.clock_offset) {
    fmt::print("clock offset (host - co-processor) {:.3f} ms +- {:.3f} ms ({} pings)\n",
               1e3 * report.clock_offset->offset_s, 1e3 * report.clock_offset->uncertainty_s,
               report.clock_offset->samples);
  }
  return signalled ? 0 : exit_code("qlio-coprocessor", failure(report));
}

int run_host_daemon(const DaemonOptions& o) {
  const pipeline::LioProfile profile = pipeline::load_lio_profile(o.profile);
  HostDaemonConfig config;
  config.node = pipeline::host_node_config(daemon_run_config(profile, o.mode));
  config.node.session = random_session();
  config.replay = replay_config(o);
  dataset::FingerprintedSource source(open_source(o.source, profile, o.duration_s));
  config.node.data_fingerprint = source.fingerprint();
  common::make_output_dir(o.out_dir);  // a bad --out fails before the run, not after it
  boost::asio::io_context io;
  auto transport = open_transport(io, o.link, NodeRole::kHost, o.role, o.capture, o.isotp);
  write_ready_file(o.ready_file, transport->describe());
  fmt::print(stderr, "qlio-host: waiting for the co-processor's HANDSHAKE on {}\n",
             transport->describe());
  HostDaemon daemon(io, *transport, source, config);
  const bool signalled = run_until_done(io, daemon);
  const HostDaemonReport report = daemon.report();
  write_host_outputs(o.out_dir, report);
  fmt::print("imu {} scans fused {}\n", report.imu_replayed, report.scans_fused);
  return signalled ? 0 : exit_code("qlio-host", failure(report));
}

}  // namespace qlio::daemons
