#pragma once
// What the qlio-coprocessor and qlio-host executables do, as library functions (tested without a
// process): parse the link and source specs, build the nodes from a profile, run until the data
// ends or a signal arrives, and write the report.

#include <boost/asio/io_context.hpp>
#include <cstdint>
#include <filesystem>
#include <memory>
#include <string>
#include <string_view>

#include "common/sensor_source.hpp"
#include "link/isotp.hpp"
#include "link/transport.hpp"
#include "link/uart_transport.hpp"
#include "pipeline/linked_run.hpp"
#include "pipeline/lio_profile.hpp"

namespace qlio::daemons {

struct DaemonOptions {
  std::string link = "uart:/dev/ttyUSB0@921600";
  std::string source;  ///< bag:PATH[,PATH...] or sim:SEQUENCE
  std::string profile = "mcd-livox";
  std::string mode = "qlio";
  std::string out_dir = "qlio-daemon";
  double duration_s = 0.0;  ///< data seconds to replay; 0: all (sim: 60 s)
  double speed = 1.0;
  double ping_period_s = 0.5;  ///< co-processor: clock-offset pings (0: none)
  std::string ready_file;      ///< written once the link is open (for scripts and qlio run --hil)
  std::string role;     ///< spi: master or slave; empty: the host masters, the co-processor slaves
  std::string capture;  ///< spi: pcapng of every transfer (LINKTYPE_USER1, docs/captures.md)
  std::string isotp = "qlio";  ///< can: the ISO-TP: qlio (the project's) or kernel (can-isotp)
};

/// "uart:DEVICE@BAUD" -> the UART settings. Throws common::InputError naming the bad part.
link::UartTransportConfig parse_uart_spec(std::string_view spec);

/// Opens a "bag:PATH[,PATH...]" or "sim:SEQUENCE" source. Throws common::InputError.
std::unique_ptr<common::SensorSource> open_source(std::string_view spec,
                                                  const pipeline::LioProfile& profile,
                                                  double duration_s);

/// The run's configuration from a profile (its defaults, like `qlio run` without overrides); the
/// daemons support the split modes only (qlio, rqrs). Throws common::InputError otherwise.
pipeline::LinkedRunConfig daemon_run_config(const pipeline::LioProfile& profile,
                                            std::string_view mode);

enum class NodeRole { kCoprocessor, kHost };

/// ISO-TP ids of the two ends (normal addressing, 11-bit): the co-processor sends on
/// kCoprocessorCanId and receives on kHostCanId, the host the other way round.
inline constexpr uint32_t kCoprocessorCanId = 0x7E0;
inline constexpr uint32_t kHostCanId = 0x7E8;

/// The ISO-TP settings of one end: classic (8-byte frames padded with 0xCC) or CAN FD (64-byte
/// frames with bit-rate switch).
link::IsoTpConfig isotp_config(NodeRole role, bool fd);

/// Opens the transport of `spec` for this end: uart:DEVICE@BAUD, canbus:SOCKET[@fd] (the
/// userspace CAN bus of qlio-link) or can:IFACE[@fd] (SocketCAN), the CAN ones with ISO-TP.
/// Throws common::InputError naming the spec, with the OS error, when it cannot be opened.
/// ... and spi:SOCKET[@SCK] (the emulated SPI link: the slave listens on SOCKET, the master
/// connects and clocks at SCK, default 10M; `spi_role` "master"/"slave", empty: the host is the
/// master), with a pcapng capture of every transfer when `capture_path` is set.
/// `isotp` "kernel" runs ISO-TP on can:IFACE by the kernel's can-isotp (KernelIsoTpTransport, the
/// same ids and padding) instead of the project's ("qlio", the default).
std::unique_ptr<link::Transport> open_transport(boost::asio::io_context& io, std::string_view spec,
                                                NodeRole role, std::string_view spi_role = {},
                                                const std::string& capture_path = {},
                                                std::string_view isotp = "qlio");

/// Runs one daemon until its run ends or SIGINT/SIGTERM; writes <out>/coprocessor_report.json or
/// <out>/host_report.json (+ trajectory.tum). Returns the process exit code.
int run_coprocessor_daemon(const DaemonOptions& options);
int run_host_daemon(const DaemonOptions& options);

}  // namespace qlio::daemons
