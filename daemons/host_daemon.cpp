#include "daemons/host_daemon.hpp"

#include <fmt/format.h>

#include <algorithm>
#include <fstream>

#include "common/error.hpp"
#include "daemons/run_end.hpp"
#include "dataset/trajectory_io.hpp"
#include "protocol/codec.hpp"

namespace qlio::daemons {

std::string failure(const HostDaemonReport& r) {
  if (!r.replay_started) {
    return fmt::format("no co-processor HANDSHAKE came on {}{}", r.transport_name,
                       r.link_ended ? " before the link closed" : "");
  }
  if (!r.conflict.empty()) return r.conflict;
  if (r.scans_fused == 0) {
    return fmt::format(
        "no scan was fused ({} IMU samples replayed, {} scans given up for their "
        "measurements{})",
        r.imu_replayed, r.scans_timed_out,
        r.last_timeout.empty() ? "" : ", the last for " + r.last_timeout);
  }
  if (!r.coprocessor_end) {
    return fmt::format(
        "the co-processor did not end the run: {} without its END (it went away, or the link "
        "lost the END and its retries); {} scans fused",
        r.link_ended ? "the link closed" : "nothing came for the drain after the IMU data",
        r.scans_fused);
  }
  if (r.send_errors > 0)
    return fmt::format("{} sends failed on {}", r.send_errors, r.transport_name);
  return {};
}

nlohmann::json to_json(const HostDaemonReport& r) {
  nlohmann::json json = {
      {"node", "host"},
      {"imu_replayed", r.imu_replayed},
      {"scans_fused", r.scans_fused},
      {"scans_applied", r.scans_applied},
      {"scans_timed_out", r.scans_timed_out},
      {"last_timeout", r.last_timeout},
      {"pings_answered", r.pings_answered},
      {"coprocessor_end",
       r.coprocessor_end ? nlohmann::json{{"scans_replayed", r.coprocessor_end->scans_replayed},
                                          {"scans_fused", r.coprocessor_end->scans_fused}}
                         : nlohmann::json()},
      {"update_ms_p50", r.update_ms_p50},
      {"update_ms_max", r.update_ms_max}};
  add_to_json(json, r);
  return json;
}

HostDaemon::HostDaemon(boost::asio::io_context& io, link::Transport& transport,
                       common::SensorSource& source, HostDaemonConfig config)
    : link_(io, transport),
      config_(std::move(config)),
      node_(config_.node,
            [this] { return std::chrono::duration<double>(SteadyClock::now() - epoch_).count(); }),
      replay_(io, source, ReplayKind::kImu, config_.replay),
      linger_timer_(io) {}

void HostDaemon::start(DoneHandler on_done) {
  on_done_ = std::move(on_done);
  // The co-processor closing the link (or the transport failing) ends the run.
  link_.receive([this](const link::Bytes& bytes) { on_message(bytes); }, [this] { finish(false); });
}

void HostDaemon::stop() {
  if (!finished_) finish(false);
}

void HostDaemon::on_message(const link::Bytes& bytes) {
  // A clock-offset ping: answered at once with our replay clock (daemons/clock_offset.hpp).
  if (const std::optional<HeartbeatStamp> ping = decode_heartbeat(bytes)) {
    if (replay_started_) {
      link_.send(encode_heartbeat(ping->seq, replay_.replay_time_s(SteadyClock::now())));
      ++pings_answered_;
    }
    return;
  }
  if (const std::optional<EndMessage> end = decode_end(bytes)) {
    on_end(*end);
    return;
  }
  const std::optional<protocol::Header> h = protocol::decode_header(bytes);
  if (!replay_started_ && h && h->type == protocol::MessageType::kHandshake) start_replay();
  std::vector<link::Bytes> out = node_.on_message(bytes);
  collect_reports();
  link_.send_all(std::move(out));
  // A second node on the link, or another set-up: what the node still said (the
  // acknowledgement naming our extrinsic) gets its time on the link, then the run ends.
  if (!node_.conflict().empty()) finish_after_linger();
}

void HostDaemon::finish_after_linger() {
  if (lingering_) return;
  lingering_ = true;
  linger_timer_.expires_after(std::chrono::duration_cast<SteadyClock::duration>(
      std::chrono::duration<double>(config_.end_linger_s)));
  linger_timer_.async_wait([this](const boost::system::error_code& ec) {
    if (!ec) finish(false);
  });
}

void HostDaemon::on_end(const EndMessage& end) {
  if (!replay_started_) return;  // not a co-processor we run with
  // The echo (its seq echoed, as a pong's) tells the co-processor it may close; a repeated END
  // (our echo was lost) is echoed again, and the run ends end_linger_s after the first.
  link_.send(encode_end(end.seq, end.end));
  if (!coprocessor_end_) coprocessor_end_ = end.end;
  finish_after_linger();
}

void HostDaemon::start_replay() {
  replay_started_ = true;
  replay_.start(
      SteadyClock::now(),
      [this](const common::SensorEvent& event, SteadyClock::time_point) {
        link_.send_all(node_.on_imu(std::get<common::ImuSample>(event)));
        collect_reports();
      },
      [this] { link_.drain(config_.drain_timeout_s, [this] { finish(true); }); });
}

void HostDaemon::collect_reports() {
  for (auto& r : node_.take_reports()) reports_.push_back(std::move(r));
}

void HostDaemon::finish(bool timed_out) {
  if (finished_) return;
  finished_ = true;
  timed_out_ = timed_out;
  linger_timer_.cancel();
  replay_.stop();
  collect_reports();
  link_.close();
  if (on_done_) on_done_();
}

HostDaemonReport HostDaemon::report() const {
  HostDaemonReport r;
  static_cast<DaemonLinkReport&>(r) =
      link_report(link_, replay_, node_.rejected_messages(), timed_out_);
  r.imu_replayed = replay_.events_replayed();
  r.scans_timed_out = node_.scans_timed_out();
  r.last_timeout = node_.last_timeout();
  r.pings_answered = pings_answered_;
  r.replay_started = replay_started_;
  r.conflict = node_.conflict();
  r.data_fingerprint = config_.node.data_fingerprint;
  r.coprocessor_end = coprocessor_end_;
  std::vector<double> update_ms;
  for (const auto& s : reports_) {
    r.trajectory.push_back(s.pose);
    if (s.applied) ++r.scans_applied;
    update_ms.push_back(s.update_ms);
  }
  r.scans_fused = r.trajectory.size();
  const LatencySummary u = summarize_latency(std::move(update_ms));
  r.update_ms_p50 = u.p50_ms;
  r.update_ms_max = u.max_ms;
  return r;
}

void write_host_outputs(const std::filesystem::path& dir, const HostDaemonReport& report) {
  std::filesystem::create_directories(dir);
  dataset::write_tum(dir / "trajectory.tum", report.trajectory);
  std::ofstream out(dir / "host_report.json");
  out << to_json(report).dump(2) << "\n";
  if (!out) {
    throw common::InputError(fmt::format("writing {} failed", (dir / "host_report.json").string()));
  }
}

}  // namespace qlio::daemons
