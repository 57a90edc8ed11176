#pragma once
// The host's real-time driver: a host::HostNode on an io_context, over any link::Transport, fed
// with the IMU samples of a SensorSource replayed in real time. The replay clock starts when the
// co-processor's HANDSHAKE arrives (see coprocessor_daemon.hpp for what that assumes).

#include <boost/asio/io_context.hpp>
#include <boost/asio/steady_timer.hpp>
#include <cstdint>
#include <filesystem>
#include <functional>
#include <memory>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "common/sensor_source.hpp"
#include "daemons/clock_offset.hpp"
#include "daemons/daemon_link.hpp"
#include "daemons/daemon_report.hpp"
#include "daemons/run_end.hpp"
#include "daemons/sensor_replay.hpp"
#include "host/host_node.hpp"
#include "link/transport.hpp"

namespace qlio::daemons {

struct HostDaemonConfig {
  host::HostNodeConfig node;
  ReplayConfig replay;
  /// After the last IMU sample: how long to keep serving the co-processor before ending [s].
  /// The run normally ends earlier, on the co-processor's END; this covers the co-processor's
  /// own drain (CoprocessorDaemonConfig.drain_timeout_s, 5 s) and its END (under 1 s).
  double drain_timeout_s = 10.0;
  /// After echoing the co-processor's END (or answering a HANDSHAKE that showed a conflict):
  /// how long the link stays open before the run ends [s]. A send completes when the transport took
  /// it, while the link emulator or a kernel queue still holds it for its wire time; closing at
  /// once could lose the echo. An END that comes again meanwhile (the echo was lost) is echoed
  /// again: the co-processor's retries (CoprocessorDaemonConfig end_retry_s 0.2 s, end_tries 3)
  /// end 0.4 s after its first END.
  double end_linger_s = 1.0;
};

struct HostDaemonReport : DaemonLinkReport {
  std::size_t imu_replayed = 0;
  std::size_t scans_fused = 0;    ///< posteriors produced
  std::size_t scans_applied = 0;  ///< of those, with measurements
  /// Scans given up for their MEASUREMENTS (host::HostNode measurement_timeout_s), and why the
  /// last one was.
  int64_t scans_timed_out = 0;
  std::string last_timeout;
  uint64_t pings_answered = 0;  ///< clock-offset pings of the co-processor answered
  double update_ms_p50 = 0.0, update_ms_max = 0.0;
  common::Trajectory trajectory;  ///< posterior body poses at each scan's t_k, in order
  bool replay_started = false;    ///< a HANDSHAKE came, so the IMU replay began
  /// The co-processor's END (its run ended normally), with its counts; unset: none came.
  std::optional<protocol::End> coprocessor_end;
};

/// Why the run failed, in words for the user; empty when it did not: no HANDSHAKE came, the
/// link showed a second node or another set-up (conflict), no scan was fused, the co-processor
/// never ended the run (no END: it went away, or the link lost the END and its retries), or
/// sends failed.
std::string failure(const HostDaemonReport& report);

nlohmann::json to_json(const HostDaemonReport& report);

/// Not thread safe: construct, start(), run the io_context. The daemon, the transport and the
/// source must outlive the run.
class HostDaemon {
 public:
  using DoneHandler = std::function<void()>;

  HostDaemon(boost::asio::io_context& io, link::Transport& transport, common::SensorSource& source,
             HostDaemonConfig config);

  /// Starts receiving; the IMU replay starts with the HANDSHAKE.
  void start(DoneHandler on_done = {});
  /// Ends the run now (closes the transport).
  void stop();

  bool finished() const { return finished_; }
  HostDaemonReport report() const;

 private:
  void on_message(const link::Bytes& bytes);
  void on_end(const EndMessage& end);
  /// Ends the run config.end_linger_s from now (once), so that what was just sent arrives.
  void finish_after_linger();
  void start_replay();
  void collect_reports();
  void finish(bool timed_out);

  DaemonLink link_;
  HostDaemonConfig config_;
  SteadyClock::time_point epoch_ = SteadyClock::now();
  host::HostNode node_;
  SensorReplay replay_;
  DoneHandler on_done_;
  std::vector<host::HostScanReport> reports_;
  bool replay_started_ = false;
  uint64_t pings_answered_ = 0;
  std::optional<protocol::End> coprocessor_end_;
  boost::asio::steady_timer linger_timer_;
  bool lingering_ = false;
  bool finished_ = false, timed_out_ = false;
};

/// Writes the report as JSON and the trajectory as TUM (trajectory.tum) into dir.
void write_host_outputs(const std::filesystem::path& dir, const HostDaemonReport& report);

}  // namespace qlio::daemons
