#pragma once
// Pieces shared by the daemons' reports.

#include <chrono>
#include <cstdint>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "link/transport.hpp"

namespace qlio::daemons {

struct LatencySummary {
  std::size_t count = 0;
  double p50_ms = 0.0, p99_ms = 0.0, max_ms = 0.0;
};

/// Nearest-rank percentiles (p99 of fewer than 100 values is the largest).
LatencySummary summarize_latency(std::vector<double> latencies_ms);

/// A time point of the steady clock (CLOCK_MONOTONIC: one per machine, shared by its processes)
/// in ns; 0 for a default one.
int64_t steady_ns(std::chrono::steady_clock::time_point t);

class DaemonLink;
class SensorReplay;

/// What both daemons report of their link and their replay clock (flat in their JSON reports).
struct DaemonLinkReport {
  link::TransportStats transport;
  std::string transport_name;
  int64_t rejected_messages = 0;  ///< messages the node refused (malformed or unexpected)
  uint64_t send_errors = 0;
  uint64_t sends_lost = 0;  ///< sends the link lost (ISO-TP N_Bs: no flow control)
  bool timed_out = false;   ///< ended by the drain timeout, not by the peer closing the link
  bool link_ended = false;  ///< the peer or the transport closed the link (not this daemon)
  /// Why the link could not run (a second node on it, or the two ends' LiDAR extrinsics or
  /// replayed data differ: the node's conflict()); empty when nothing showed.
  std::string conflict;
  /// This end's replayed data in its HANDSHAKE (dataset::FingerprintedSource; JSON: 16 hex
  /// digits, as the conflict names them).
  uint64_t data_fingerprint = 0;
  double max_replay_late_ms = 0.0;
  /// When the replay clock started, on this machine's steady clock (steady_ns; compares two
  /// processes on one machine only; 0: it never started).
  int64_t replay_start_steady_ns = 0;
};

/// The link's and the replay's part of a daemon's report.
DaemonLinkReport link_report(const DaemonLink& link, const SensorReplay& replay,
                             int64_t rejected_messages, bool timed_out);

/// Adds the DaemonLinkReport fields to a daemon's JSON report.
void add_to_json(nlohmann::json& json, const DaemonLinkReport& report);

nlohmann::json to_json(const link::TransportStats& stats);
nlohmann::json to_json(const LatencySummary& latency);

}  // namespace qlio::daemons
