#include "captures/capture_report.hpp"

#include <fmt/format.h>

#include "protocol/messages.hpp"

namespace qlio::captures {
namespace {

nlohmann::json traffic_json(const TrafficStats& t) {
  return {{"messages", t.messages},
          {"message_bytes", t.message_bytes},
          {"frames", t.frames},
          {"fc_frames", t.fc_frames},
          {"link_bytes", t.link_bytes},
          {"payload_bits", t.payload_bits},
          {"overhead_bits", t.overhead_bits},
          {"wire_bits", t.wire_bits},
          {"busy_s", t.busy_s},
          {"measurements", t.measurements}};
}

nlohmann::json per_type_json(const std::vector<TypeStats>& types) {
  nlohmann::json j = nlohmann::json::object();
  for (const TypeStats& t : types)
    j[std::string(protocol::to_string(t.type))] = traffic_json(t.traffic);
  return j;
}

nlohmann::json optional_json(const std::optional<double>& v) {
  return v ? nlohmann::json(*v) : nlohmann::json(nullptr);
}

nlohmann::json scan_json(const ScanStats& s) {
  nlohmann::json j = traffic_json(s.traffic);
  j["scan_id"] = s.scan_id;
  j["groups"] = s.groups;
  j["t_first_s"] = s.t_first_s;
  j["t_last_s"] = s.t_last_s;
  j["latency_s"] = optional_json(s.latency_s);
  j["bits_per_measurement"] = s.bits_per_measurement;
  j["payload_bits_per_measurement"] = s.payload_bits_per_measurement;
  j["overhead_share"] = s.overhead_share;
  j["per_type"] = per_type_json(s.per_type);
  return j;
}

nlohmann::json totals_json(const CaptureTotals& t) {
  return {{"frames", t.frames},
          {"payload_bytes", t.payload_bytes},
          {"fc_frames", t.fc_frames},
          {"messages", t.messages},
          {"message_bytes", t.message_bytes},
          {"measurements", t.measurements},
          {"payload_bits", t.payload_bits},
          {"wire_bits", t.wire_bits},
          {"overhead_bits", t.overhead_bits},
          {"busy_s", t.busy_s},
          {"span_s", t.span_s},
          {"channels", t.channels},
          {"utilization", t.utilization},
          {"overhead_share", t.overhead_share},
          {"bits_per_measurement", t.bits_per_measurement},
          {"coprocessor_to_host",
           {{"frames", t.frames_coprocessor_to_host},
            {"payload_bytes", t.payload_bytes_coprocessor_to_host},
            {"messages", traffic_json(t.coprocessor_to_host)}}},
          {"host_to_coprocessor",
           {{"frames", t.frames_host_to_coprocessor},
            {"payload_bytes", t.payload_bytes_host_to_coprocessor},
            {"messages", traffic_json(t.host_to_coprocessor)}}}};
}

nlohmann::json problems_json(const CaptureProblems& p) {
  return {{"total", p.total()},
          {"frames_other_id", p.frames_other_id},
          {"frames_fd_on_classic", p.frames_fd_on_classic},
          {"frames_malformed", p.frames_malformed},
          {"frames_unexpected", p.frames_unexpected},
          {"frames_crc_mismatch", p.frames_crc_mismatch},
          {"frames_lost", p.frames_lost},
          {"packets_malformed", p.packets_malformed},
          {"packets_other_link", p.packets_other_link},
          {"messages_incomplete", p.messages_incomplete},
          {"messages_oversize", p.messages_oversize},
          {"messages_undecodable", p.messages_undecodable},
          {"spi_idle_lines", p.spi_idle_lines},
          {"notes", p.notes}};
}

nlohmann::json message_json(const MessageRecord& m) {
  nlohmann::json j = {{"direction", std::string(to_string(m.direction))},
                      {"decoded", m.decoded},
                      {"bytes", m.bytes},
                      {"frames", m.frames},
                      {"fc_frames", m.fc_frames},
                      {"link_bytes", m.link_bytes},
                      {"payload_bits", m.payload_bits},
                      {"wire_bits", m.wire_bits},
                      {"overhead_bits", m.overhead_bits},
                      {"busy_s", m.busy_s},
                      {"t_start_s", m.t_start_s},
                      {"t_end_s", m.t_end_s}};
  if (m.has_header) {
    j["type"] = std::string(protocol::to_string(m.type));
    j["seq"] = m.seq;
    j["scan_id"] = m.scan_id;
  }
  if (!m.error.empty()) j["error"] = m.error;
  if (m.type == protocol::MessageType::kMeasurements && m.decoded) {
    j["measurements"] = m.measurements;
    j["groups"] = m.groups;
  }
  return j;
}

std::string latency_text(const std::optional<double>& latency_s) {
  return latency_s ? fmt::format("{:.3f}", *latency_s * 1e3) : std::string("-");
}

}  // namespace

nlohmann::json to_json(const CaptureAnalysis& a, bool with_messages) {
  nlohmann::json j = {
      {"link", a.link},
      {"format", std::string(to_string(a.format))},
      {"timestamp_at", a.timestamp_at == TimestampAt::kFrameEnd ? "frame_end" : "frame_start"},
      {"t0_s", a.t0_s},
      {"totals", totals_json(a.totals)},
      {"per_type", per_type_json(a.per_type)},
      {"problems", problems_json(a.problems)}};
  nlohmann::json scans = nlohmann::json::array();
  for (const ScanStats& s : a.scans) scans.push_back(scan_json(s));
  j["scans"] = std::move(scans);
  nlohmann::json buckets = nlohmann::json::array();
  for (const BucketCount& b : a.buckets) {
    buckets.push_back({{"key", b.key}, {"measurements", b.measurements}, {"groups", b.groups}});
  }
  j["buckets"] = std::move(buckets);
  nlohmann::json bins = nlohmann::json::array();
  for (const UtilizationBin& b : a.utilization) {
    bins.push_back({{"t_start_s", b.t_start_s},
                    {"busy_s", b.busy_s},
                    {"wire_bits", b.wire_bits},
                    {"utilization", b.utilization}});
  }
  j["utilization"] = {{"bin_s", a.utilization_bin_s}, {"bins", std::move(bins)}};
  if (a.handshake_params) {
    const protocol::QuantizerParams& p = *a.handshake_params;
    j["handshake"] = {{"l_p", p.l_p}, {"l_n", p.l_n}, {"l_z", p.l_z}};
  }
  if (with_messages) {
    nlohmann::json messages = nlohmann::json::array();
    for (const MessageRecord& m : a.messages) messages.push_back(message_json(m));
    j["messages"] = std::move(messages);
  }
  return j;
}

nlohmann::json to_json(const CaptureComparison& c) {
  nlohmann::json scans = nlohmann::json::array();
  for (const ScanComparison& s : c.scans) {
    scans.push_back({{"scan_id", s.scan_id},
                     {"a", scan_json(s.a)},
                     {"b", scan_json(s.b)},
                     {"wire_bits_diff", s.wire_bits_diff},
                     {"overhead_share_diff", s.overhead_share_diff},
                     {"latency_diff_s", optional_json(s.latency_diff_s)}});
  }
  return {{"link_a", c.link_a},
          {"link_b", c.link_b},
          {"scans", std::move(scans)},
          {"scans_only_a", c.scans_only_a},
          {"scans_only_b", c.scans_only_b},
          {"totals_a", totals_json(c.totals_a)},
          {"totals_b", totals_json(c.totals_b)},
          {"mean_wire_bits_a", c.mean_wire_bits_a},
          {"mean_wire_bits_b", c.mean_wire_bits_b},
          {"mean_overhead_share_a", c.mean_overhead_share_a},
          {"mean_overhead_share_b", c.mean_overhead_share_b},
          {"mean_latency_a_s", optional_json(c.mean_latency_a_s)},
          {"mean_latency_b_s", optional_json(c.mean_latency_b_s)}};
}

std::string format_summary(const CaptureAnalysis& a) {
  const CaptureTotals& t = a.totals;
  std::string out = fmt::format("capture over {} ({}), {} scans, {:.3f} s\n", a.link,
                                to_string(a.format), a.scans.size(), t.span_s);
  out += fmt::format("  frames             {} ({} flow control), {} data bytes\n", t.frames,
                     t.fc_frames, t.payload_bytes);
  out += fmt::format("  messages           {} ({} bytes), {} measurements\n", t.messages,
                     t.message_bytes, t.measurements);
  out += fmt::format("  bits on the wire   {} = payload {} + overhead {} ({:.1f}%)\n", t.wire_bits,
                     t.payload_bits, t.overhead_bits, 100.0 * t.overhead_share);
  out += fmt::format("  bits/measurement   {:.2f}\n", t.bits_per_measurement);
  out += fmt::format("  busy               {:.6f} s, utilization {:.1f}%\n", t.busy_s,
                     100.0 * t.utilization);
  if (!a.scans.empty()) {
    double mean = 0, max = 0, latency = 0;
    std::size_t latencies = 0;
    for (const ScanStats& s : a.scans) {
      mean += static_cast<double>(s.traffic.wire_bits);
      max = std::max(max, static_cast<double>(s.traffic.wire_bits));
      if (s.latency_s) {
        latency += *s.latency_s;
        ++latencies;
      }
    }
    mean /= static_cast<double>(a.scans.size());
    out += fmt::format("  bits per scan      mean {:.0f}, max {:.0f}\n", mean, max);
    if (latencies > 0) {
      out += fmt::format(
          "  latency            mean {:.3f} ms (POSE_REQUEST -> STATE_UPDATE, {} "
          "scans)\n",
          latency / static_cast<double>(latencies) * 1e3, latencies);
    }
  }
  out += "  per message type   messages   bytes        wire bits    overhead  busy s\n";
  for (const TypeStats& ts : a.per_type) {
    const TrafficStats& x = ts.traffic;
    out += fmt::format("    {:<16} {:>8} {:>12} {:>12} {:>9.1f}% {:>9.6f}\n",
                       protocol::to_string(ts.type), x.messages, x.message_bytes, x.wire_bits,
                       x.wire_bits > 0 ? 100.0 * static_cast<double>(x.overhead_bits) /
                                             static_cast<double>(x.wire_bits)
                                       : 0.0,
                       x.busy_s);
  }
  const CaptureProblems& p = a.problems;
  out += fmt::format("  problems           {}", p.total());
  if (p.total() > 0) {
    out += fmt::format(
        " (other ids {}, FD on classic CAN {}, malformed {}, unexpected {}, CRC {}, lost {}, bad "
        "packets {}, incomplete {}, oversize {}, undecodable {})",
        p.frames_other_id, p.frames_fd_on_classic, p.frames_malformed, p.frames_unexpected,
        p.frames_crc_mismatch, p.frames_lost, p.packets_malformed + p.packets_other_link,
        p.messages_incomplete, p.messages_oversize, p.messages_undecodable);
  }
  out += "\n";
  for (const std::string& n : p.notes) out += "    " + n + "\n";
  return out;
}

std::string format_scan_table(const CaptureAnalysis& a) {
  std::string out = fmt::format(
      "{:>8} {:>6} {:>8} {:>10} {:>10} {:>10} {:>9} {:>8} {:>10} {:>10}\n", "scan", "msgs", "meas",
      "payload_b", "overhd_b", "wire_b", "b/meas", "ovh%", "busy_ms", "latency_ms");
  for (const ScanStats& s : a.scans) {
    out +=
        fmt::format("{:>8} {:>6} {:>8} {:>10} {:>10} {:>10} {:>9.2f} {:>8.1f} {:>10.3f} {:>10}\n",
                    s.scan_id, s.traffic.messages, s.traffic.measurements, s.traffic.payload_bits,
                    s.traffic.overhead_bits, s.traffic.wire_bits, s.bits_per_measurement,
                    100.0 * s.overhead_share, s.traffic.busy_s * 1e3, latency_text(s.latency_s));
  }
  return out;
}

std::string format_scan_csv(const CaptureAnalysis& a) {
  std::string out =
      "scan_id,t_first_s,t_last_s,messages,measurements,groups,frames,fc_frames,message_bytes,"
      "link_bytes,payload_bits,overhead_bits,wire_bits,bits_per_measurement,overhead_share,busy_s,"
      "latency_s\n";
  for (const ScanStats& s : a.scans) {
    const TrafficStats& t = s.traffic;
    out += fmt::format("{},{:.9f},{:.9f},{},{},{},{},{},{},{},{},{},{},{:.6f},{:.6f},{:.9f},{}\n",
                       s.scan_id, s.t_first_s, s.t_last_s, t.messages, t.measurements, s.groups,
                       t.frames, t.fc_frames, t.message_bytes, t.link_bytes, t.payload_bits,
                       t.overhead_bits, t.wire_bits, s.bits_per_measurement, s.overhead_share,
                       t.busy_s, s.latency_s ? fmt::format("{:.9f}", *s.latency_s) : "");
  }
  return out;
}

std::string format_comparison(const CaptureComparison& c) {
  std::string out = fmt::format("A: {}   B: {}   ({} scans matched, {} only in A, {} only in B)\n",
                                c.link_a, c.link_b, c.scans.size(), c.scans_only_a, c.scans_only_b);
  out += fmt::format("{:>8} {:>10} {:>10} {:>10} {:>7} {:>7} {:>10} {:>10} {:>10}\n", "scan",
                     "wire_b A", "wire_b B", "B-A", "ovh% A", "ovh% B", "lat_ms A", "lat_ms B",
                     "B-A ms");
  for (const ScanComparison& s : c.scans) {
    out += fmt::format("{:>8} {:>10} {:>10} {:>10.0f} {:>7.1f} {:>7.1f} {:>10} {:>10} {:>10}\n",
                       s.scan_id, s.a.traffic.wire_bits, s.b.traffic.wire_bits, s.wire_bits_diff,
                       100.0 * s.a.overhead_share, 100.0 * s.b.overhead_share,
                       latency_text(s.a.latency_s), latency_text(s.b.latency_s),
                       latency_text(s.latency_diff_s));
  }
  out += fmt::format("mean bits per scan  A {:.0f}  B {:.0f}\n", c.mean_wire_bits_a,
                     c.mean_wire_bits_b);
  out += fmt::format("mean overhead share A {:.1f}%  B {:.1f}%\n", 100.0 * c.mean_overhead_share_a,
                     100.0 * c.mean_overhead_share_b);
  out += fmt::format("utilization         A {:.1f}%  B {:.1f}%\n", 100.0 * c.totals_a.utilization,
                     100.0 * c.totals_b.utilization);
  if (c.mean_latency_a_s && c.mean_latency_b_s) {
    out += fmt::format("mean latency        A {:.3f} ms  B {:.3f} ms\n", *c.mean_latency_a_s * 1e3,
                       *c.mean_latency_b_s * 1e3);
  }
  return out;
}

}  // namespace qlio::captures
