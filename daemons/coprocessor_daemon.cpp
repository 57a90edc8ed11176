#include "daemons/coprocessor_daemon.hpp"

#include <fmt/format.h>

#include "daemons/run_end.hpp"
#include "protocol/codec.hpp"

namespace qlio::daemons {
namespace {

double elapsed_ms(SteadyClock::time_point from, SteadyClock::time_point to) {
  return std::chrono::duration<double, std::milli>(to - from).count();
}

std::optional<protocol::Header> header_of(std::span<const uint8_t> bytes) {
  return protocol::decode_header(bytes);
}

}  // namespace

std::string failure(const CoprocessorDaemonReport& r) {
  const std::string fused =
      fmt::format("{} of {} scans replayed were fused", r.scans_fused, r.scans_replayed);
  if (!r.conflict.empty()) return r.conflict;
  if (r.link_ended && !r.all_accounted) {
    return fmt::format(
        "the link closed before the run ended (the host or the link emulator went "
        "away): {}",
        fused);
  }
  if (r.timed_out && !r.linked) {
    return fmt::format("no host answered on {}: {} HANDSHAKEs sent, none acknowledged",
                       r.transport_name, r.handshakes_sent);
  }
  if (r.timed_out)
    return fmt::format("the host fell silent (nothing came during the drain): {}", fused);
  if (r.scans_replayed > 0 && r.scans_fused == 0) {
    return fmt::format("no scan was fused ({} replayed, {} given up{})", r.scans_replayed,
                       r.scans_abandoned,
                       r.last_abandoned.empty() ? "" : ", the last for " + r.last_abandoned);
  }
  if (r.send_errors > 0)
    return fmt::format("{} sends failed on {}", r.send_errors, r.transport_name);
  return {};
}

nlohmann::json to_json(const CoprocessorDaemonReport& r) {
  nlohmann::json scans = nlohmann::json::array();
  for (const auto& s : r.scans) {
    scans.push_back(
        {{"scan_id", s.scan_id},
         {"t_k_s", 1e-9 * static_cast<double>(s.t_k.ns)},
         {"fused", s.fused},
         {"abandoned",
          s.abandoned ? nlohmann::json(coprocessor::to_string(*s.abandoned)) : nlohmann::json()},
         {"latency_ms", s.latency_ms},
         {"measurements", s.node.measurements},
         {"message_bytes", s.node.message_bytes}});
  }
  nlohmann::json json = {
      {"node", "coprocessor"},
      {"scans_replayed", r.scans_replayed},
      {"scans_before_link", r.scans_before_link},
      {"handshakes_sent", r.handshakes_sent},
      {"scans_fused", r.scans_fused},
      {"scans_abandoned", r.scans_abandoned},
      {"last_abandoned", r.last_abandoned},
      {"latency", to_json(r.latency)},
      {"clock_offset", r.clock_offset ? to_json(*r.clock_offset) : nlohmann::json()},
      {"pings_lost", r.pings_lost},
      {"ends_sent", r.ends_sent},
      {"end_acknowledged", r.end_acknowledged},
      {"scans", scans}};
  add_to_json(json, r);
  return json;
}

CoprocessorDaemon::CoprocessorDaemon(boost::asio::io_context& io, link::Transport& transport,
                                     common::SensorSource& source, CoprocessorDaemonConfig config)
    : link_(io, transport),
      config_(std::move(config)),
      node_(config_.node,
            [this] { return std::chrono::duration<double>(SteadyClock::now() - epoch_).count(); }),
      replay_(io, source, ReplayKind::kLidar, config_.replay),
      handshake_timer_(io),
      ping_timer_(io),
      end_timer_(io) {}

void CoprocessorDaemon::start(DoneHandler on_done) {
  on_done_ = std::move(on_done);
  link_.receive([this](const link::Bytes& bytes) { on_message(bytes); }, [this] { finish(false); });
  ++handshakes_sent_;
  link_.send(node_.handshake(), [this](std::error_code ec) {
    if (ec) {
      finish(false);
      return;
    }
    retry_handshake();
    replay_.start(
        SteadyClock::now(),
        [this](const common::SensorEvent& event, SteadyClock::time_point due) {
          on_scan(std::get<common::LidarScan>(event), due);
        },
        [this] { check_done(); });
  });
}

void CoprocessorDaemon::stop() {
  if (!finished_) finish(false);
}

void CoprocessorDaemon::on_message(const link::Bytes& bytes) {
  ++messages_received_;
  const auto now = SteadyClock::now();
  if (const std::optional<HeartbeatStamp> pong = decode_heartbeat(bytes)) {
    on_pong(*pong, now);
    return;
  }
  if (decode_end(bytes)) {  // the host's echo of our END
    if (ending_ && !finished_) {
      end_acknowledged_ = true;
      end_timer_.cancel();
      finish_when_end_sent();
    }
    return;
  }
  const std::optional<protocol::Header> h = header_of(bytes);
  link_.send_all(node_.on_message(bytes));
  if (!node_.conflict().empty()) {  // a second node on the link, or another set-up
    finish(false);
    return;
  }
  feed_held();
  collect_reports();
  if (node_.linked() && !pinging_ && config_.ping_period_s > 0.0) {
    pinging_ = true;
    send_ping();
  }
  if (h && h->type == protocol::MessageType::kStateUpdate) {
    auto it = due_by_scan_.find(h->scan_id);
    if (it != due_by_scan_.end()) {
      CoprocessorDaemonScan& scan = scans_[h->scan_id];
      scan.fused = true;
      scan.latency_ms = elapsed_ms(it->second, now);
      ++scans_fused_;
      due_by_scan_.erase(it);
    }
  }
  check_done();
}

void CoprocessorDaemon::on_scan(const common::LidarScan& scan, SteadyClock::time_point due) {
  ++scans_replayed_;
  // A scan that ends before the host acknowledged the handshake (its IMU is still initializing,
  // or the ack is on the wire) waits for the link instead of being lost: the virtual-time run,
  // whose ack is not delayed by process start-up, processes it too.
  if (!node_.linked() && held_.size() < kMaxHeldScans) {
    held_.push_back({scan, due});
    return;
  }
  feed(scan, due);
}

void CoprocessorDaemon::feed_held() {
  if (!node_.linked() || held_.empty()) return;
  std::vector<HeldScan> held;
  held.swap(held_);
  for (const auto& h : held) feed(h.scan, h.due);
}

void CoprocessorDaemon::feed(const common::LidarScan& scan, SteadyClock::time_point due) {
  std::vector<coprocessor::Bytes> out = node_.on_scan(scan);
  for (const auto& bytes : out) {
    const std::optional<protocol::Header> h = header_of(bytes);
    if (!h) continue;
    if (h->type == protocol::MessageType::kPoseRequest ||
        h->type == protocol::MessageType::kScanData) {
      due_by_scan_[h->scan_id] = due;
      CoprocessorDaemonScan& s = scans_[h->scan_id];
      s.scan_id = h->scan_id;
      s.t_k = scan.end;
    }
  }
  link_.send_all(std::move(out));
}

void CoprocessorDaemon::collect_reports() {
  for (auto& r : node_.take_reports()) scans_[r.scan_id].node = r;
  // A given-up scan is accounted for; a STATE_UPDATE that still comes for it does not fuse it.
  for (const auto& a : node_.take_abandoned()) {
    scans_[a.scan_id].abandoned = a.reason;
    due_by_scan_.erase(a.scan_id);
  }
}

void CoprocessorDaemon::retry_handshake() {
  if (config_.handshake_retry_s <= 0.0) return;
  handshake_timer_.expires_after(std::chrono::duration_cast<SteadyClock::duration>(
      std::chrono::duration<double>(config_.handshake_retry_s)));
  handshake_timer_.async_wait([this](const boost::system::error_code& ec) {
    if (ec || finished_ || node_.linked()) return;
    ++handshakes_sent_;
    link_.send(node_.handshake());
    retry_handshake();
  });
}

void CoprocessorDaemon::send_ping() {
  // Also during the drain (a host that answers is alive, whatever a lossy link cost), until
  // every scan is accounted for or the END went (a pong after it would meet a closed link).
  if (finished_ || ending_ || all_accounted()) return;
  ping_sent_s_ = replay_.replay_time_s(SteadyClock::now());
  ping_out_seq_ = ping_seq_++;
  link_.send(encode_heartbeat(ping_out_seq_, *ping_sent_s_));
  // A lossy link can lose the ping or its pong: given up after ping_timeout_s, the next goes.
  ping_timer_.expires_after(std::chrono::duration_cast<SteadyClock::duration>(
      std::chrono::duration<double>(config_.ping_timeout_s)));
  ping_timer_.async_wait([this](const boost::system::error_code& ec) {
    if (ec || finished_ || !ping_sent_s_) return;
    ++pings_lost_;
    ping_sent_s_.reset();
    send_ping();
    check_done();
  });
}

void CoprocessorDaemon::on_pong(const HeartbeatStamp& pong, SteadyClock::time_point now) {
  if (ping_sent_s_ && pong.seq == ping_out_seq_) {  // else the pong of a ping given up
    clock_.add({*ping_sent_s_, pong.t_s, replay_.replay_time_s(now)});
    ping_sent_s_.reset();
    const std::optional<ClockOffsetEstimate> e = clock_.estimate();
    const double wait_s = e && e->samples < kPingBurst ? 0.0 : config_.ping_period_s;
    ping_timer_.expires_after(
        std::chrono::duration_cast<SteadyClock::duration>(std::chrono::duration<double>(wait_s)));
    ping_timer_.async_wait([this](const boost::system::error_code& ec) {
      if (!ec) send_ping();
    });
  }
  check_done();
}

bool CoprocessorDaemon::all_accounted() const {
  const auto accounted = scans_fused_ + static_cast<std::size_t>(node_.scans_before_link()) +
                         static_cast<std::size_t>(node_.scans_abandoned());
  return replay_.done() && accounted >= scans_replayed_;
}

void CoprocessorDaemon::check_done() {
  if (finished_ || !replay_.done()) return;
  // An outstanding ping is waited for: the host's answer would otherwise meet a closed link.
  if (all_accounted() && !ping_sent_s_) {
    end_run();
    return;
  }
  if (!link_.draining()) received_at_drain_ = messages_received_;
  // Scans still waiting when the drain ends: on a lossy link the host may never answer them (its
  // measurement timeout needs IMU past their end, and its replay ended with ours), so they are
  // abandoned (run_ended) and the run ends normally while the host still talks to us; a host
  // that said nothing during the whole drain is a failed run (timed_out, exit code 2).
  link_.drain(config_.drain_timeout_s, [this] {
    if (messages_received_ == received_at_drain_) {
      finish(true);
    } else {
      end_run();
    }
  });
}

void CoprocessorDaemon::end_run() {
  if (ending_ || finished_) return;
  ending_ = true;
  ping_timer_.cancel();   // no pings past the END
  if (!node_.linked()) {  // no host to tell
    finish(false);
    return;
  }
  send_end();
}

void CoprocessorDaemon::send_end() {
  if (finished_ || end_acknowledged_) return;
  if (ends_sent_ >= static_cast<uint64_t>(std::max(config_.end_tries, 1))) {
    finish(false);  // no echo: the host went away at the very end, or the link lost them
    return;
  }
  ++ends_sent_;
  ++ends_in_flight_;
  link_.send(encode_end(ping_seq_++, {static_cast<uint32_t>(scans_replayed_),
                                      static_cast<uint32_t>(scans_fused_)}),
             [this](std::error_code) {
               --ends_in_flight_;
               if (end_acknowledged_) finish_when_end_sent();
             });
  end_timer_.expires_after(std::chrono::duration_cast<SteadyClock::duration>(
      std::chrono::duration<double>(config_.end_retry_s)));
  end_timer_.async_wait([this](const boost::system::error_code& ec) {
    if (!ec) send_end();
  });
}

void CoprocessorDaemon::finish_when_end_sent() {
  // A paced line completes a send after its wire time: the echo can come back before that, and
  // closing then would cut our END short.
  if (ends_in_flight_ == 0 && !finished_) finish(false);
}

void CoprocessorDaemon::finish(bool timed_out) {
  if (finished_) return;
  accounted_at_end_ = all_accounted();  // before the pending scans are given up below
  finished_ = true;
  timed_out_ = timed_out;
  replay_.stop();
  handshake_timer_.cancel();
  ping_timer_.cancel();
  end_timer_.cancel();
  node_.abandon_pending();  // every scan ends fused or counted
  collect_reports();
  // Nothing the node would still send matters now (the last STATE_UPDATE is in, or we give up).
  link_.close();
  if (on_done_) on_done_();
}

CoprocessorDaemonReport CoprocessorDaemon::report() const {
  CoprocessorDaemonReport r;
  static_cast<DaemonLinkReport&>(r) =
      link_report(link_, replay_, node_.rejected_messages(), timed_out_);
  r.scans_replayed = scans_replayed_;
  r.scans_before_link = node_.scans_before_link();
  r.handshakes_sent = handshakes_sent_;
  r.scans_fused = scans_fused_;
  r.scans_abandoned = node_.scans_abandoned();
  r.last_abandoned = node_.last_abandoned();
  r.pings_lost = pings_lost_;
  r.clock_offset = clock_.estimate();
  r.linked = node_.linked();
  r.all_accounted = accounted_at_end_;
  r.conflict = node_.conflict();
  r.data_fingerprint = config_.node.data_fingerprint;
  r.ends_sent = ends_sent_;
  r.end_acknowledged = end_acknowledged_;
  std::vector<double> latencies;
  for (const auto& [id, s] : scans_) {
    r.scans.push_back(s);
    if (s.fused) latencies.push_back(s.latency_ms);
  }
  r.latency = summarize_latency(std::move(latencies));
  return r;
}

}  // namespace qlio::daemons
