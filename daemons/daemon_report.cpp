#include "daemons/daemon_report.hpp"

#include <fmt/format.h>

#include <algorithm>
#include <cmath>

#include "daemons/daemon_link.hpp"
#include "daemons/sensor_replay.hpp"

namespace qlio::daemons {
namespace {

double nearest_rank(const std::vector<double>& sorted, double percent) {
  const auto rank =
      static_cast<std::size_t>(std::ceil(percent / 100.0 * static_cast<double>(sorted.size())));
  return sorted[std::clamp<std::size_t>(rank, 1, sorted.size()) - 1];
}

}  // namespace

LatencySummary summarize_latency(std::vector<double> latencies_ms) {
  LatencySummary s;
  s.count = latencies_ms.size();
  if (latencies_ms.empty()) return s;
  std::sort(latencies_ms.begin(), latencies_ms.end());
  s.p50_ms = nearest_rank(latencies_ms, 50.0);
  s.p99_ms = nearest_rank(latencies_ms, 99.0);
  s.max_ms = latencies_ms.back();
  return s;
}

int64_t steady_ns(std::chrono::steady_clock::time_point t) {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(t.time_since_epoch()).count();
}

nlohmann::json to_json(const link::TransportStats& s) {
  return {{"messages_sent", s.messages_sent},
          {"messages_received", s.messages_received},
          {"payload_bytes_sent", s.payload_bytes_sent},
          {"payload_bytes_received", s.payload_bytes_received},
          {"frames_sent", s.frames_sent},
          {"frames_received", s.frames_received},
          {"wire_bytes_sent", s.wire_bytes_sent},
          {"wire_bytes_received", s.wire_bytes_received},
          {"frames_dropped", s.frames_dropped},
          {"messages_failed", s.messages_failed}};
}

DaemonLinkReport link_report(const DaemonLink& link, const SensorReplay& replay,
                             int64_t rejected_messages, bool timed_out) {
  DaemonLinkReport r;
  r.transport = link.transport().stats();
  r.transport_name = link.transport().describe();
  r.rejected_messages = rejected_messages;
  r.send_errors = link.send_errors();
  r.sends_lost = link.sends_lost();
  r.timed_out = timed_out;
  r.link_ended = link.ended();
  r.max_replay_late_ms = 1e3 * replay.max_late_s();
  if (replay.started()) r.replay_start_steady_ns = steady_ns(replay.start_time());
  return r;
}

void add_to_json(nlohmann::json& json, const DaemonLinkReport& r) {
  json["transport"] = r.transport_name;
  json["transport_stats"] = to_json(r.transport);
  json["rejected_messages"] = r.rejected_messages;
  json["send_errors"] = r.send_errors;
  json["sends_lost"] = r.sends_lost;
  json["timed_out"] = r.timed_out;
  json["link_ended"] = r.link_ended;
  json["conflict"] = r.conflict;
  json["data_fingerprint"] = fmt::format("{:016x}", r.data_fingerprint);
  json["max_replay_late_ms"] = r.max_replay_late_ms;
  json["replay_start_steady_ns"] = r.replay_start_steady_ns;
}

nlohmann::json to_json(const LatencySummary& l) {
  return {{"count", l.count}, {"p50_ms", l.p50_ms}, {"p99_ms", l.p99_ms}, {"max_ms", l.max_ms}};
}

}  // namespace qlio::daemons
