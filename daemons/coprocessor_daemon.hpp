#pragma once
// The co-processor's real-time driver: a coprocessor::Coprocessor on an io_context, over any
// link::Transport, fed with the LiDAR scans of a SensorSource replayed in real time.
//
// Start agreement: the daemon sends the HANDSHAKE and starts its replay clock when that send
// completed; the host starts its own replay of the same data when it receives the HANDSHAKE. Once
// the link is up the daemon measures how well that held: HEARTBEAT ping-pongs stamped with both
// replay clocks give the clock offset between the two ends (daemons/clock_offset.hpp), which holds
// for boards with independent clocks too.

#include <boost/asio/io_context.hpp>
#include <boost/asio/steady_timer.hpp>
#include <cstdint>
#include <filesystem>
#include <functional>
#include <map>
#include <memory>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "common/sensor_source.hpp"
#include "coprocessor/coprocessor_node.hpp"
#include "daemons/clock_offset.hpp"
#include "daemons/daemon_link.hpp"
#include "daemons/daemon_report.hpp"
#include "daemons/sensor_replay.hpp"
#include "link/transport.hpp"

namespace qlio::daemons {

struct CoprocessorDaemonConfig {
  coprocessor::CoprocessorConfig node;
  ReplayConfig replay;
  /// After the last scan: how long to wait for outstanding STATE_UPDATEs before giving up [s].
  double drain_timeout_s = 5.0;
  /// Clock-offset pings (HEARTBEAT ping-pong) from the link coming up to the end of the drain:
  /// the first kPingBurst back to back, then one every ping_period_s [s]; 0: none. Their pongs
  /// during the drain tell a live host (normal end) from a silent one (timed_out).
  double ping_period_s = 0.5;
  /// A ping whose pong has not come after this long is counted lost and the next is sent [s].
  double ping_timeout_s = 1.0;
  /// The HANDSHAKE is sent again this often until the host acknowledged it (a host that came up
  /// after the first one, or a lost frame) [s]; 0: once.
  double handshake_retry_s = 0.5;
  /// The END that closes a normal run: sent again end_retry_s [s] after the last one without
  /// the host's echo, end_tries times in all; then the run ends all the same (end_acknowledged
  /// false). All of them fall inside the host's linger (HostDaemonConfig.end_linger_s).
  double end_retry_s = 0.2;
  int end_tries = 3;
};

/// One scan as the daemon saw it.
struct CoprocessorDaemonScan {
  uint32_t scan_id = 0;
  common::Stamp t_k;
  bool fused = false;  ///< its STATE_UPDATE arrived
  /// The node gave it up (a lost message; coprocessor::Coprocessor), never mapped.
  std::optional<coprocessor::AbandonReason> abandoned;
  double latency_ms = 0.0;  ///< scan end (its due time) -> STATE_UPDATE received
  coprocessor::CoprocessorScanReport node;
};

struct CoprocessorDaemonReport : DaemonLinkReport {
  std::size_t scans_replayed = 0;
  int64_t scans_before_link = 0;
  uint64_t handshakes_sent = 0;  ///< the first and its retries until the host acknowledged
  std::size_t scans_fused = 0;
  /// Scans the node gave up (each once: a lost message, the pending bound, or still waiting when
  /// the run ended), and why the last one was.
  int64_t scans_abandoned = 0;
  std::string last_abandoned;
  LatencySummary latency;
  /// Host replay clock minus ours, from the pings (unset: no ping was answered).
  std::optional<ClockOffsetEstimate> clock_offset;
  uint64_t pings_lost = 0;  ///< pings without a pong within ping_timeout_s (a lossy link)
  std::vector<CoprocessorDaemonScan> scans;
  bool linked = false;            ///< the host acknowledged the HANDSHAKE
  bool all_accounted = false;     ///< the replay ended and every scan was fused or given up
  uint64_t ends_sent = 0;         ///< END messages (the first and its retries)
  bool end_acknowledged = false;  ///< the host echoed the END
};

/// Why the run failed, in words for the user; empty when it did not: the link showed a conflict
/// (a second node, another extrinsic: named first), the link ended before every scan was
/// accounted for, no host answered or it fell silent (the drain timed out), no scan was fused,
/// or sends failed.
std::string failure(const CoprocessorDaemonReport& report);

nlohmann::json to_json(const CoprocessorDaemonReport& report);

/// Not thread safe: construct it, call start(), then run the io_context; every handler runs on
/// that context's thread. The daemon, the transport and the source must outlive the run.
class CoprocessorDaemon {
 public:
  using DoneHandler = std::function<void()>;

  CoprocessorDaemon(boost::asio::io_context& io, link::Transport& transport,
                    common::SensorSource& source, CoprocessorDaemonConfig config);

  /// Sends the HANDSHAKE and starts receiving; the replay starts when the HANDSHAKE went out.
  /// on_done runs once, when the run ended (see finished()).
  void start(DoneHandler on_done = {});
  /// Ends the run now (closes the transport): for signals and the --duration limit.
  void stop();

  bool finished() const { return finished_; }
  CoprocessorDaemonReport report() const;

 private:
  void on_message(const link::Bytes& bytes);
  void on_scan(const common::LidarScan& scan, SteadyClock::time_point due);
  void feed(const common::LidarScan& scan, SteadyClock::time_point due);
  void feed_held();
  void collect_reports();
  void retry_handshake();
  void send_ping();
  /// The replay ended and every scan it sent is fused or abandoned.
  bool all_accounted() const;
  void on_pong(const HeartbeatStamp& pong, SteadyClock::time_point now);
  void check_done();
  /// A normal end: END to the host, finish() on its echo (or after config.end_tries).
  void end_run();
  void send_end();
  void finish_when_end_sent();
  void finish(bool timed_out);

  DaemonLink link_;
  CoprocessorDaemonConfig config_;
  SteadyClock::time_point epoch_ = SteadyClock::now();
  coprocessor::Coprocessor node_;
  SensorReplay replay_;
  DoneHandler on_done_;
  std::map<uint32_t, SteadyClock::time_point> due_by_scan_;
  /// Scans that ended before the link came up, fed once it is (at most kMaxHeldScans).
  struct HeldScan {
    common::LidarScan scan;
    SteadyClock::time_point due;
  };
  static constexpr std::size_t kMaxHeldScans = 50;
  std::vector<HeldScan> held_;
  std::map<uint32_t, CoprocessorDaemonScan> scans_;
  static constexpr std::size_t kPingBurst = 8;
  boost::asio::steady_timer handshake_timer_;
  uint64_t handshakes_sent_ = 0;
  boost::asio::steady_timer ping_timer_;
  boost::asio::steady_timer end_timer_;
  bool ending_ = false, end_acknowledged_ = false;
  uint64_t ends_sent_ = 0;
  int ends_in_flight_ = 0;  ///< END sends not yet completed
  ClockOffsetEstimator clock_;
  std::optional<double> ping_sent_s_;  ///< our replay clock when the outstanding ping left
  uint16_t ping_seq_ = 0;
  uint16_t ping_out_seq_ = 0;  ///< the outstanding ping's seq (its pong echoes it)
  uint64_t pings_lost_ = 0;    ///< given up after ping_timeout_s
  bool pinging_ = false;
  std::size_t scans_replayed_ = 0, scans_fused_ = 0;
  bool finished_ = false, timed_out_ = false;
  bool accounted_at_end_ = false;   ///< all_accounted() when the run ended, before abandon_pending
  uint64_t messages_received_ = 0;  ///< from the host, pongs included
  uint64_t received_at_drain_ = 0;  ///< messages_received_ when the drain started
};

}  // namespace qlio::daemons
