// `qlio run --hil`: a one-command hardware-in-the-loop run. Three processes on this machine: the
// link emulator (qlio-link) and the two daemons (qlio-coprocessor, qlio-host) replaying the same
// data in real time over the emulated link; then the same configuration in virtual time in-process
// (`qlio run --mode M --link L`) for comparison. Writes DIR/report.json and the capture.

#include <fmt/format.h>

#include <cctype>
#include <chrono>
#include <csignal>
#include <fstream>
#include <iostream>
#include <limits>
#include <nlohmann/json.hpp>
#include <optional>
#include <thread>

#include "cli/process.hpp"
#include "cli/run_support.hpp"
#include "common/error.hpp"
#include "common/output_dir.hpp"
#include "common/sensor_data.hpp"
#include "dataset/trajectory_io.hpp"
#include "link/uart_transport.hpp"
#include "sim_link/link_config.hpp"

namespace qlio::cli {
namespace {

using namespace std::chrono_literals;
namespace fs = std::filesystem;

/// How the three processes are joined for one link spec.
struct HilLink {
  std::vector<std::string> emulator_args;   ///< qlio-link's, capture included; empty: none
  std::string coprocessor_link, host_link;  ///< the daemons' --link
  std::vector<std::string> host_args;       ///< more arguments for qlio-host
  fs::path capture;
  /// SPI: the co-processor (slave) starts first and listens here before qlio-link connects.
  fs::path slave_socket;
  sim_link::LinkConfig config;  ///< the link's model, impairments included
};

HilLink hil_link(const RunOptions& o, const fs::path& dir) {
  const std::string& spec = o.link;
  sim_link::LinkConfig link;
  try {
    link = parse_link_option("--hil --link", spec);
  } catch (const common::InputError& e) {
    // can:vcan0 is the daemons' SocketCAN spec, not a rate.
    const bool interface_name = spec.starts_with("can:") && spec.size() > 4 &&
                                std::isalpha(static_cast<unsigned char>(spec[4]));
    throw common::InputError(fmt::format(
        "{} (--hil takes can:RATE, canfd:ARB/DATA, uart:BAUD or spi:SCK{})", e.what(),
        interface_name ? "; a SocketCAN interface is the daemons' own --link can:IFACE" : ""));
  }
  const bool can = link.kind == sim_link::LinkKind::kCan || link.kind == sim_link::LinkKind::kCanFd;
  if (!can && o.background != "none") {
    throw common::InputError(fmt::format(
        "--hil --link '{}': --background is traffic of other ECUs on a CAN bus (can:RATE or "
        "canfd:ARB/DATA only)",
        spec));
  }
  apply_impairments(link, o);  // what the link cannot have is refused before any process starts
  HilLink h;
  h.config = link;
  h.emulator_args = {"--link",       spec,
                     "--ready-file", (dir / "link.ready").string(),
                     "--report",     (dir / "link_report.json").string()};
  // The emulator's impairments, as the virtual-time run's model gets them (per CAN frame on the
  // bus model, per UART frame, per SPI transfer and direction).
  if (o.impair != "none") h.emulator_args.insert(h.emulator_args.end(), {"--impair", o.impair});
  if (can) {
    const std::string socket = (dir / "canbus.sock").string();
    const std::string suffix = link.kind == sim_link::LinkKind::kCanFd ? "@fd" : "";
    h.capture = dir / "capture.pcap";
    h.emulator_args.insert(h.emulator_args.end(),
                           {"--socket", socket, "--capture", h.capture.string(), "--candump",
                            (dir / "capture.log").string()});
    // The bus model's background traffic, as the virtual-time run gets it.
    if (o.background != "none") {
      h.emulator_args.insert(h.emulator_args.end(), {"--background", o.background});
    }
    h.coprocessor_link = h.host_link = "canbus:" + socket + suffix;
    return h;
  }
  if (link.kind == sim_link::LinkKind::kUart) {
    // The daemons open real (pseudo) terminals: termios rates only, refused before any starts.
    if (link.bitrate_bps > std::numeric_limits<uint32_t>::max() ||
        !link::is_standard_baud(static_cast<uint32_t>(link.bitrate_bps))) {
      throw common::InputError(fmt::format(
          "--hil --link '{}': {:.0f} baud is not a standard termios rate (e.g. 115200, 460800, "
          "921600, 1000000)",
          spec, link.bitrate_bps));
    }
    const std::string baud = fmt::format("{:.0f}", link.bitrate_bps);
    h.capture = dir / "capture.pcapng";
    h.emulator_args.insert(h.emulator_args.end(),
                           {"--dev-coprocessor", (dir / "dev-coprocessor").string(), "--dev-host",
                            (dir / "dev-host").string(), "--capture", h.capture.string()});
    h.coprocessor_link = "uart:" + (dir / "dev-coprocessor").string() + "@" + baud;
    h.host_link = "uart:" + (dir / "dev-host").string() + "@" + baud;
    return h;
  }
  if (link.kind == sim_link::LinkKind::kSpi) {
    // The co-processor (slave) listens first; qlio-link connects to it and listens for the host
    // (master), which clocks the transfers through it.
    h.slave_socket = dir / "spi-slave.sock";
    const fs::path master_socket = dir / "spi.sock";
    h.capture = dir / "capture.pcapng";
    h.emulator_args.insert(h.emulator_args.end(),
                           {"--spi-slave-socket", h.slave_socket.string(), "--spi-master-socket",
                            master_socket.string(), "--capture", h.capture.string()});
    const std::string sck = "@" + spec.substr(4);
    h.coprocessor_link = "spi:" + h.slave_socket.string() + sck;
    h.host_link = "spi:" + master_socket.string() + sck;
    return h;
  }
  throw common::InputError(fmt::format(
      "--hil --link '{}': HIL runs over can:RATE, canfd:ARB/DATA, uart:BAUD or spi:SCK", spec));
}

/// The data both daemons replay: a bag (simulated into DIR/data first for sim: sources) and its
/// ground truth.
struct HilData {
  std::string bag;
  std::string ground_truth;
};

HilData hil_data(const RunOptions& o, common::LidarKind lidar, const fs::path& dir) {
  if (o.source.starts_with("bag:")) return {o.source.substr(4), o.gt_path};
  if (!o.source.starts_with("sim:")) {
    throw common::InputError(fmt::format("--source '{}': expected sim:SEQ or bag:PATH", o.source));
  }
  const std::string sequence = o.source.substr(4);
  const fs::path data = dir / "data";
  const fs::path bag = data / (sequence + ".bag");
  const std::string sensor{common::to_string(lidar)};
  if (!fs::exists(data / "groundtruth.tum")) {
    std::cerr << fmt::format("qlio run --hil: simulating {} {} s into {}\n", sequence, o.duration_s,
                             data.string());
    ChildProcess sim(find_tool("qlio", "cli"),
                     {"sim", "--sequence", sequence, "--sensor", sensor, "--profile", o.profile,
                      "--duration", fmt::format("{}", o.duration_s), "--out", data.string()},
                     dir / "sim.log");
    if (sim.wait_for(std::chrono::minutes(30)).value_or(-1) != 0) {
      throw common::InputError(
          fmt::format("simulating {} failed (see {})", sequence, (dir / "sim.log").string()));
    }
  }
  return {bag.string(), (data / "groundtruth.tum").string()};
}

/// Waits for a file the child creates (a ready file, a socket).
void wait_for_file(ChildProcess& child, const fs::path& path) {
  const auto deadline = std::chrono::steady_clock::now() + 15s;
  while (!fs::exists(path)) {
    if (!child.running() || std::chrono::steady_clock::now() > deadline) {
      throw common::InputError(fmt::format("{} did not come up (no {}) {}", child.name(),
                                           path.string(), child.see_log()));
    }
    std::this_thread::sleep_for(20ms);
  }
}

/// Runs the processes; throws naming the process that failed and its log.
void run_processes(const RunOptions& o, const HilLink& link, const HilData& data,
                   const fs::path& dir) {
  std::optional<ChildProcess> emulator;
  auto start_emulator = [&] {
    fs::remove(dir / "link.ready");  // a previous run's
    emulator.emplace(find_tool("qlio-link", "link"), link.emulator_args, dir / "link.log");
    wait_for_file(*emulator, dir / "link.ready");
  };
  if (link.slave_socket.empty()) start_emulator();
  auto daemon_args = [&](const std::string& link_spec, const std::string& out) {
    std::vector<std::string> args{"--link",  link_spec, "--source", "bag:" + data.bag, "--profile",
                                  o.profile, "--mode",  o.mode,     "--out",           out};
    if (o.duration_s > 0) args.insert(args.end(), {"--duration", fmt::format("{}", o.duration_s)});
    return args;
  };
  auto host_args = daemon_args(link.host_link, (dir / "host").string());
  host_args.insert(host_args.end(), link.host_args.begin(), link.host_args.end());
  const auto cop_args = daemon_args(link.coprocessor_link, (dir / "coprocessor").string());
  std::optional<ChildProcess> host, coprocessor;
  if (link.slave_socket.empty()) {
    // The host's link is open before the co-processor's first HANDSHAKE (which is repeated
    // until acknowledged anyway).
    fs::remove(dir / "host.ready");  // a previous run's
    host_args.insert(host_args.end(), {"--ready-file", (dir / "host.ready").string()});
    host.emplace(find_tool("qlio-host", "daemons"), host_args, dir / "host.log");
    wait_for_file(*host, dir / "host.ready");
    coprocessor.emplace(find_tool("qlio-coprocessor", "daemons"), cop_args,
                        dir / "coprocessor.log");
  } else {
    fs::remove(link.slave_socket);  // a previous run's
    coprocessor.emplace(find_tool("qlio-coprocessor", "daemons"), cop_args,
                        dir / "coprocessor.log");
    wait_for_file(*coprocessor, link.slave_socket);
    start_emulator();
    host.emplace(find_tool("qlio-host", "daemons"), host_args, dir / "host.log");
  }
  const auto limit = std::chrono::seconds(static_cast<int>(3 * o.duration_s + 120));
  const auto cop_exit = coprocessor->wait_for(limit);
  const auto host_exit = host->wait_for(cop_exit ? 60s : 1s);
  if (emulator) {
    emulator->signal(SIGINT);
    emulator->wait_for(10s);
  }
  auto check = [](ChildProcess& p, const std::optional<int>& exit) {
    if (exit == 0) return;
    throw common::InputError(fmt::format(
        "{} {} {}", p.name(),
        exit ? fmt::format("exited with {}", *exit) : std::string("did not finish"), p.see_log()));
  };
  check(*coprocessor, cop_exit);
  check(*host, host_exit);
}

nlohmann::json virtual_time_run(const RunOptions& o, const HilData& data, const fs::path& dir) {
  const fs::path out = dir / "virtual";
  std::vector<std::string> args{"run",        "--mode",          o.mode,      "--link",  o.link,
                                "--source",   "bag:" + data.bag, "--profile", o.profile, "--out",
                                out.string(), "--quiet"};
  if (!data.ground_truth.empty()) args.insert(args.end(), {"--gt", data.ground_truth});
  if (o.duration_s > 0) args.insert(args.end(), {"--limit", fmt::format("{}", o.duration_s)});
  // The same bus model as qlio-link's: its impairments and background traffic too.
  if (o.impair != "none") args.insert(args.end(), {"--impair", o.impair});
  if (o.background != "none") args.insert(args.end(), {"--background", o.background});
  ChildProcess run(find_tool("qlio", "cli"), args, dir / "virtual.log");
  if (run.wait_for(std::chrono::minutes(30)).value_or(-1) != 0) {
    throw common::InputError(fmt::format("the virtual-time run failed {}", run.see_log()));
  }
  return read_json_file(out / "summary.json");
}

/// Link figures from the emulator's report: utilization and bits per frame on the wire.
nlohmann::json link_figures(const nlohmann::json& report, double span_s) {
  nlohmann::json j = report;
  if (report.contains("bits") && report.value("frames", 0) > 0) {
    j["bits_per_frame"] = report["bits"].get<double>() / report["frames"].get<double>();
    return j;
  }
  double busy_s = 0, bits = 0, frames = 0;
  for (const char* direction : {"coprocessor_to_host", "host_to_coprocessor"}) {
    if (!report.contains(direction)) continue;
    const auto& d = report[direction];
    busy_s += d.value("busy_s", 0.0);
    bits += 10.0 * d.value("bytes", 0.0);
    frames += d.value("frames", 0.0);
  }
  if (frames > 0) j["bits_per_frame"] = bits / frames;
  // UART is full duplex: the busier direction's share of the run.
  if (span_s > 0 && report.contains("coprocessor_to_host")) {
    j["utilization"] = report["coprocessor_to_host"].value("busy_s", 0.0) / span_s;
  }
  (void)busy_s;
  return j;
}

}  // namespace

void run_hil(const RunOptions& options) {
  RunOptions o = options;
  if (o.mode == "central") o.mode = "qlio";  // the default: the callback refused it if given
  if (o.link.empty()) o.link = "canfd:1M/5M";
  const fs::path dir = common::make_output_dir(o.out_dir);
  const HilLink link = hil_link(o, fs::absolute(dir));
  const pipeline::LioProfile profile = pipeline::load_lio_profile(o.profile);
  pipeline::LinkedRunConfig config =
      pipeline::linked_run_config(profile, pipeline::parse_run_mode(o.mode));
  config.link = link.config;
  const std::string warning = scan_cycle_warning(config, o.link, profile.dataset.scan_period_s);
  if (!warning.empty()) std::cerr << warning << "\n";
  const HilData data = hil_data(o, profile.dataset.lidar, fs::absolute(dir));
  const auto start = std::chrono::steady_clock::now();
  run_processes(o, link, data, fs::absolute(dir));
  const double span_s =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  const nlohmann::json cop = read_json_file(dir / "coprocessor" / "coprocessor_report.json");
  const nlohmann::json host = read_json_file(dir / "host" / "host_report.json");
  nlohmann::json report = {
      {"link", o.link},
      {"mode", o.mode},
      {"profile", o.profile},
      {"bag", data.bag},
      {"ground_truth", data.ground_truth},
      {"capture", link.capture.string()},
      {"scans_replayed", cop["scans_replayed"]},
      {"scans_fused", cop["scans_fused"]},
      {"scans_abandoned", cop.value("scans_abandoned", 0)},
      {"scans_timed_out", host.value("scans_timed_out", 0)},
      {"latency_ms", cop["latency"]},
      {"coprocessor_transport", cop["transport_stats"]},
      {"host_transport", host["transport_stats"]},
      {"link_emulator", fs::exists(dir / "link_report.json")
                            ? link_figures(read_json_file(dir / "link_report.json"), span_s)
                            : nlohmann::json::object()}};

  if (!data.ground_truth.empty()) {
    const auto gt = dataset::read_trajectory(data.ground_truth);
    const auto est = dataset::read_tum(dir / "host" / "trajectory.tum");
    report["accuracy"] = accuracy_json(gt, est);
  }
  const nlohmann::json virt = virtual_time_run(o, data, fs::absolute(dir));
  report["virtual_time"] = {
      {"accuracy", virt.value("accuracy", nlohmann::json::object())},
      {"latency_ms", virt.value("latency_ms", nlohmann::json::object())},
      {"scans_fused", virt.value("scans", 0)},
      {"scans_abandoned", virt.value("scans_abandoned", 0)},
      {"scans_timed_out", virt.value("scans_timed_out", 0)},
      {"messages_lost",
       virt.value("link_totals", nlohmann::json::object()).value("messages_lost", 0)}};
  if (report.contains("accuracy") && virt.contains("accuracy")) {
    report["ate_ratio_hil_to_virtual"] = report["accuracy"]["ate_trans_rmse_m"].get<double>() /
                                         virt["accuracy"]["ate_trans_rmse_m"].get<double>();
  }
  open_output(dir / "report.json") << report.dump(2) << "\n";
  if (o.json) {
    std::cout << report.dump(2) << "\n";
    return;
  }
  std::cout << fmt::format(
      "qlio run --hil over {}: {} of {} scans fused ({} abandoned, {} timed out)\n", o.link,
      report["scans_fused"].get<int64_t>(), report["scans_replayed"].get<int64_t>(),
      report["scans_abandoned"].get<int64_t>(), report["scans_timed_out"].get<int64_t>());
  std::cout << fmt::format("  latency per scan   p50 {:.1f} ms, p99 {:.1f} ms\n",
                           cop["latency"]["p50_ms"].get<double>(),
                           cop["latency"]["p99_ms"].get<double>());
  if (report.contains("ate_ratio_hil_to_virtual")) {
    std::cout << fmt::format(
        "  ATE                {:.4f} m (virtual time {:.4f} m, ratio {:.3f})\n",
        report["accuracy"]["ate_trans_rmse_m"].get<double>(),
        virt["accuracy"]["ate_trans_rmse_m"].get<double>(),
        report["ate_ratio_hil_to_virtual"].get<double>());
  }
  const auto& lf = report["link_emulator"];
  if (lf.contains("utilization")) {
    std::cout << fmt::format("  link utilization   {:.1f}%\n",
                             100 * lf["utilization"].get<double>());
  }
  if (lf.contains("bits_per_frame")) {
    std::cout << fmt::format("  bits per frame     {:.1f}\n", lf["bits_per_frame"].get<double>());
  }
  std::cout << fmt::format("  capture            {}\n  report             {}\n",
                           link.capture.string(), (dir / "report.json").string());
}

}  // namespace qlio::cli
