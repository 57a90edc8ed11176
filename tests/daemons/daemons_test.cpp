#include <fcntl.h>
#include <gtest/gtest.h>
#include <poll.h>
#include <signal.h>
#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <atomic>
#include <boost/asio/io_context.hpp>
#include <boost/asio/post.hpp>
#include <boost/asio/steady_timer.hpp>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <functional>
#include <iomanip>
#include <iostream>
#include <iterator>
#include <memory>
#include <nlohmann/json.hpp>
#include <optional>
#include <sstream>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include "common/error.hpp"
#include "daemons/clock_offset.hpp"
#include "daemons/coprocessor_daemon.hpp"
#include "daemons/daemon_main.hpp"
#include "daemons/host_daemon.hpp"
#include "daemons/run_end.hpp"
#include "dataset/bag_source.hpp"
#include "dataset/bag_writer.hpp"
#include "dataset/metrics.hpp"
#include "dataset/replay_fingerprint.hpp"
#include "dataset/sim_source.hpp"
#include "dataset/trajectory_io.hpp"
#include "link/loopback_transport.hpp"
#include "link/uart_transport.hpp"
#include "pipeline/linked_run.hpp"
#include "pipeline/lio_profile.hpp"
#include "protocol/codec.hpp"
#include "tests/test_util.hpp"

namespace qlio::daemons {
namespace {

using test::read_text;

constexpr double kBagDurationS = 5.0;
constexpr uint32_t kUartBaudBps = 921600;

/// A short simulated Livox sequence written as an MCD bag once per test binary, with its ground
/// truth at the scan ends.
struct LivoxBag {
  std::filesystem::path path;
  common::Trajectory ground_truth;
  std::size_t scans = 0;
};

const LivoxBag& livox_bag() {
  static const LivoxBag bag = [] {
    const pipeline::LioProfile profile = pipeline::load_lio_profile("mcd-livox");
    dataset::SimConfig sim = dataset::sim_config_for(profile.dataset, "day02");
    sim.duration_s = kBagDurationS;
    dataset::SimSource source(sim);
    LivoxBag b;
    const auto dir = std::filesystem::path(QLIO_BINARY_DIR) / "daemons_test";
    std::filesystem::create_directories(dir);
    // Written under a name of this process and renamed into place: ctest may run several of
    // these test processes at once, and a reader keeps the file it opened.
    b.path = dir / "livox_day02.bag";
    const auto partial = dir / ("livox_day02.bag." + std::to_string(getpid()));
    dataset::BagWriter writer(partial, profile.dataset);
    while (auto event = source.next()) {
      if (const auto* scan = std::get_if<common::LidarScan>(&*event)) {
        writer.write(*scan);
        ++b.scans;
      } else {
        writer.write(std::get<common::ImuSample>(*event));
      }
    }
    writer.close();
    std::filesystem::rename(partial, b.path);
    b.ground_truth = source.ground_truth_at_scans();
    return b;
  }();
  return bag;
}

std::unique_ptr<dataset::BagSource> open_bag() {
  return std::make_unique<dataset::BagSource>(std::vector<std::filesystem::path>{livox_bag().path},
                                              pipeline::load_lio_profile("mcd-livox").dataset);
}

pipeline::LinkedRunConfig run_config() {
  const pipeline::LioProfile profile = pipeline::load_lio_profile("mcd-livox");
  pipeline::LinkedRunConfig c = pipeline::linked_run_config(profile, pipeline::RunMode::kQlio);
  c.link = sim_link::parse_link_spec("uart:921600");
  c.measured_compute = false;
  return c;
}

/// The oracle: the same configuration in one process in virtual time.
common::Trajectory run_virtual_time(const pipeline::LinkedRunConfig& config) {
  pipeline::LinkedRun run(config, {});
  auto source = open_bag();
  common::Trajectory estimate;
  auto take = [&] {
    for (const auto& s : run.take_scans()) {
      if (s.fused) estimate.push_back(s.pose);
    }
  };
  while (auto event = source->next()) {
    run.add(*event);
    take();
  }
  run.finish();
  take();
  return estimate;
}

struct DaemonResult {
  CoprocessorDaemonReport coprocessor;
  HostDaemonReport host;
};

/// Both daemons on one io_context over the given ends, each reading its own copy of the bag.
/// `tweak` changes the daemons' configurations before they start; `stop_coprocessor_after_s`
/// stops the co-processor (as a signal would) that long after the start.
DaemonResult run_daemons(
    boost::asio::io_context& io, link::Transport& coprocessor_end, link::Transport& host_end,
    double host_start_delay_s = 0.0,
    const std::function<void(CoprocessorDaemonConfig&, HostDaemonConfig&)>& tweak = {},
    std::optional<double> stop_coprocessor_after_s = std::nullopt) {
  const pipeline::LinkedRunConfig config = run_config();
  auto cop_source = open_bag();
  auto host_source = open_bag();
  CoprocessorDaemonConfig cop_config;
  cop_config.node = pipeline::coprocessor_node_config(config);
  cop_config.node.session = 0xc0c0;
  HostDaemonConfig host_config;
  host_config.node = pipeline::host_node_config(config);
  host_config.node.session = 0x4040;
  if (tweak) tweak(cop_config, host_config);
  CoprocessorDaemon cop(io, coprocessor_end, *cop_source, cop_config);
  HostDaemon host(io, host_end, *host_source, host_config);
  boost::asio::steady_timer guard(io, std::chrono::seconds(30));
  guard.async_wait([&](const boost::system::error_code& ec) {
    if (ec) return;
    cop.stop();
    host.stop();
  });
  auto both_done = [&] {
    if (cop.finished() && host.finished()) guard.cancel();
  };
  boost::asio::steady_timer host_start(io, std::chrono::duration_cast<SteadyClock::duration>(
                                               std::chrono::duration<double>(host_start_delay_s)));
  host_start.async_wait([&](const boost::system::error_code&) { host.start(both_done); });
  boost::asio::steady_timer cop_stop(io);
  if (stop_coprocessor_after_s) {
    cop_stop.expires_after(std::chrono::duration_cast<SteadyClock::duration>(
        std::chrono::duration<double>(*stop_coprocessor_after_s)));
    cop_stop.async_wait([&](const boost::system::error_code& ec) {
      if (!ec) cop.stop();
    });
  }
  cop.start(both_done);
  io.run();
  return {cop.report(), host.report()};
}

double ate_rmse_m(const common::Trajectory& estimate) {
  return dataset::evaluate_trajectory(livox_bag().ground_truth, estimate, dataset::MetricsConfig{})
      .ate_trans_m.rmse;
}

/// Every byte one end sent, the other received, as whole messages, nothing dropped.
void expect_consistent_stats(const link::TransportStats& a, const link::TransportStats& b) {
  EXPECT_EQ(a.messages_sent, b.messages_received);
  EXPECT_EQ(a.messages_received, b.messages_sent);
  EXPECT_EQ(a.payload_bytes_sent, b.payload_bytes_received);
  EXPECT_EQ(a.payload_bytes_received, b.payload_bytes_sent);
  EXPECT_EQ(a.wire_bytes_sent, b.wire_bytes_received);
  EXPECT_EQ(a.wire_bytes_received, b.wire_bytes_sent);
  EXPECT_EQ(a.frames_dropped + b.frames_dropped, 0u);
  EXPECT_EQ(a.messages_failed + b.messages_failed, 0u);
}

/// The clock offset the pings measured against the truth: both daemons ran on this machine's
/// steady clock, so host replay clock - ours = our replay start - the host's.
void expect_clock_offset_within_its_bound(const nlohmann::json& offset, int64_t cop_start_ns,
                                          int64_t host_start_ns, uint64_t pings_answered) {
  ASSERT_TRUE(offset.is_object()) << offset;
  const double true_offset_ms = 1e-6 * static_cast<double>(cop_start_ns - host_start_ns);
  std::cout << "clock offset " << offset["offset_ms"] << " ms +- " << offset["uncertainty_ms"]
            << " ms (" << offset["samples"] << " pings), true " << true_offset_ms << " ms\n";
  EXPECT_GE(offset["samples"].get<uint64_t>(), 8u);
  EXPECT_EQ(offset["samples"].get<uint64_t>(), pings_answered);
  EXPECT_NEAR(offset["offset_ms"].get<double>(), true_offset_ms,
              offset["uncertainty_ms"].get<double>() + 1e-6);
  EXPECT_LT(offset["uncertainty_ms"].get<double>(), 5.0);
}

void expect_like_oracle(const DaemonResult& r, const char* label) {
  const CoprocessorDaemonReport& cop = r.coprocessor;
  ASSERT_TRUE(cop.clock_offset.has_value());
  expect_clock_offset_within_its_bound(to_json(*cop.clock_offset), cop.replay_start_steady_ns,
                                       r.host.replay_start_steady_ns, r.host.pings_answered);
  EXPECT_FALSE(cop.timed_out);
  EXPECT_FALSE(r.host.timed_out);
  EXPECT_EQ(cop.scans_replayed, livox_bag().scans);
  // Every scan sent after the link came up was fused (its STATE_UPDATE came back).
  EXPECT_EQ(cop.scans_fused + static_cast<std::size_t>(cop.scans_before_link), cop.scans_replayed);
  EXPECT_GT(cop.scans_fused, livox_bag().scans / 2);
  EXPECT_EQ(r.host.scans_fused, cop.scans_fused);
  EXPECT_EQ(cop.rejected_messages, 0);
  EXPECT_EQ(r.host.rejected_messages, 0);
  EXPECT_EQ(cop.scans_abandoned, 0) << cop.last_abandoned;
  EXPECT_EQ(r.host.scans_timed_out, 0) << r.host.last_timeout;
  EXPECT_EQ(cop.send_errors + r.host.send_errors, 0u);
  expect_consistent_stats(cop.transport, r.host.transport);
  // The run ended with the co-processor's END and the host's echo, both ends clean.
  EXPECT_EQ(cop.ends_sent, 1u);
  EXPECT_TRUE(cop.end_acknowledged);
  ASSERT_TRUE(r.host.coprocessor_end.has_value());
  EXPECT_EQ(r.host.coprocessor_end->scans_replayed, cop.scans_replayed);
  EXPECT_EQ(r.host.coprocessor_end->scans_fused, cop.scans_fused);
  EXPECT_EQ(failure(cop), "");
  EXPECT_EQ(failure(r.host), "");

  const common::Trajectory oracle = run_virtual_time(run_config());
  const double ate_oracle_m = ate_rmse_m(oracle);
  const double ate_daemons_m = ate_rmse_m(r.host.trajectory);
  std::cout << label << ": scans " << cop.scans_fused << " fused (oracle " << oracle.size()
            << "), ATE daemons " << ate_daemons_m << " m vs virtual time " << ate_oracle_m
            << " m; latency p50 " << cop.latency.p50_ms << " ms p99 " << cop.latency.p99_ms
            << " ms max " << cop.latency.max_ms << " ms; replay late max " << cop.max_replay_late_ms
            << " ms\n";
  // The same nodes on the same data: the posteriors only differ where real-time scheduling made
  // the link come up one scan earlier or later (the first fused scan). 5 % of the oracle's ATE,
  // or 5 mm when that is smaller (one scan of map initialization at the start).
  EXPECT_NEAR(ate_daemons_m, ate_oracle_m, std::max(0.05 * ate_oracle_m, 0.005));
  EXPECT_LE(std::abs(static_cast<long>(oracle.size()) - static_cast<long>(cop.scans_fused)), 1);
}

TEST(Daemons, LoopbackRunMatchesTheVirtualTimeRun) {
  boost::asio::io_context io;
  auto [cop_end, host_end] = link::make_loopback_pair(io);
  const DaemonResult r = run_daemons(io, *cop_end, *host_end);
  expect_like_oracle(r, "loopback");
}

/// One end of a link that silently loses the messages `lose` picks (the send completes, nothing
/// arrives), as a lossy link would; everything else goes through.
class LosingSends : public link::Transport {
 public:
  using Predicate = std::function<bool(const link::Bytes&)>;
  LosingSends(boost::asio::io_context& io, link::Transport& inner, Predicate lose)
      : io_(io), inner_(inner), lose_(std::move(lose)) {}
  void async_send(link::Bytes message, SendHandler handler) override {
    if (lose_(message)) {
      ++lost_;
      boost::asio::post(io_, [handler = std::move(handler)] { handler({}); });
      return;
    }
    inner_.async_send(std::move(message), std::move(handler));
  }
  void async_receive(ReceiveHandler handler) override { inner_.async_receive(std::move(handler)); }
  void close() override { inner_.close(); }
  link::TransportStats stats() const override { return inner_.stats(); }
  std::string describe() const override { return "losing sends over " + inner_.describe(); }
  uint64_t lost() const { return lost_; }

 private:
  boost::asio::io_context& io_;
  link::Transport& inner_;
  Predicate lose_;
  uint64_t lost_ = 0;
};

TEST(Daemons, ALostPongCostsItsPingNotTheRun) {
  // Every pong from the 10th on is lost, the last ping's included: the co-processor gives each
  // up after ping_timeout_s, sends the next, and ends the run normally; the offset comes from
  // the 10 answered pings.
  boost::asio::io_context io;
  auto [cop_end, host_end] = link::make_loopback_pair(io);
  LosingSends host_link(io, *host_end, [](const link::Bytes& m) {
    const std::optional<HeartbeatStamp> pong = decode_heartbeat(m);
    return pong && pong->seq >= 10;
  });
  const DaemonResult r = run_daemons(io, *cop_end, host_link);
  const CoprocessorDaemonReport& cop = r.coprocessor;
  EXPECT_FALSE(cop.timed_out);
  EXPECT_FALSE(r.host.timed_out);
  ASSERT_GT(host_link.lost(), 0u);
  EXPECT_EQ(cop.pings_lost, host_link.lost());
  EXPECT_EQ(r.host.pings_answered, 10u + host_link.lost());
  ASSERT_TRUE(cop.clock_offset.has_value());
  EXPECT_EQ(cop.clock_offset->samples, 10u);
  EXPECT_EQ(cop.scans_fused + static_cast<std::size_t>(cop.scans_before_link), cop.scans_replayed);
  EXPECT_EQ(cop.scans_abandoned, 0) << cop.last_abandoned;
  std::cout << "[ measured ] pongs from seq 10 on lost: " << host_link.lost() << " pings given up, "
            << cop.scans_fused << " of " << cop.scans_replayed << " scans fused\n";
}

TEST(Daemons, ALossAtTheEndThatLeavesTheHostWaitingIsANormalEnd) {
  // The next-to-last scan's MEASUREMENTS are lost: the host waits for them (its timeout needs
  // IMU 0.5 s past that scan, which the data does not have) and answers no more requests. The
  // co-processor pings on through its drain, the host answers, so the run ends normally with
  // the last two scans abandoned (run_ended) and every other one fused.
  const std::size_t scans = livox_bag().scans;
  std::optional<uint32_t> lost_scan;
  boost::asio::io_context io;
  auto [cop_end, host_end] = link::make_loopback_pair(io);
  uint32_t measurements_seen = 0;
  LosingSends cop_link(io, *cop_end, [&](const link::Bytes& m) {
    const std::optional<protocol::Header> h = protocol::decode_header(m);
    if (!h || h->type != protocol::MessageType::kMeasurements) return false;
    if (++measurements_seen != scans - 1) return false;
    lost_scan = h->scan_id;
    return true;
  });
  const DaemonResult r = run_daemons(io, cop_link, *host_end);
  const CoprocessorDaemonReport& cop = r.coprocessor;
  ASSERT_TRUE(lost_scan.has_value()) << measurements_seen << " MEASUREMENTS of " << scans;
  EXPECT_FALSE(cop.timed_out);
  EXPECT_EQ(cop.scans_replayed, scans);
  EXPECT_EQ(cop.scans_abandoned, 2) << cop.last_abandoned;
  EXPECT_EQ(cop.scans_fused, scans - 2);
  EXPECT_EQ(r.host.scans_fused, scans - 2);
  EXPECT_NE(cop.last_abandoned.find("run_ended"), std::string::npos) << cop.last_abandoned;
  std::cout << "[ measured ] MEASUREMENTS of scan " << *lost_scan << " lost: " << cop.scans_fused
            << " of " << scans << " fused, " << cop.scans_abandoned << " abandoned ("
            << cop.last_abandoned << ")\n";
}

TEST(Daemons, ALostEndEchoIsAnsweredAgainAndBothEndsEndClean) {
  // The host's first echo of the END is lost: the co-processor sends the END again after
  // end_retry_s, the lingering host echoes it again, and both runs end normally.
  boost::asio::io_context io;
  auto [cop_end, host_end] = link::make_loopback_pair(io);
  int echoes = 0;
  LosingSends host_link(io, *host_end,
                        [&](const link::Bytes& m) { return decode_end(m) && ++echoes == 1; });
  const DaemonResult r = run_daemons(io, *cop_end, host_link);  // the default timings
  EXPECT_EQ(host_link.lost(), 1u);
  EXPECT_EQ(r.coprocessor.ends_sent, 2u);
  EXPECT_TRUE(r.coprocessor.end_acknowledged);
  EXPECT_EQ(echoes, 2);
  ASSERT_TRUE(r.host.coprocessor_end.has_value());
  EXPECT_EQ(failure(r.coprocessor), "");
  EXPECT_EQ(failure(r.host), "");
}

TEST(Daemons, ACoprocessorThatGoesAwayFailsTheHostByName) {
  // Stopped 1.5 s into the run, as a signal or a crash would: no END.
  for (const bool pty : {false, true}) {
    SCOPED_TRACE(pty ? "pty" : "loopback");
    boost::asio::io_context io;
    link::UartTransportConfig uart;
    uart.baud_bps = kUartBaudBps;
    std::unique_ptr<link::Transport> cop_end, host_end;
    if (pty) {
      std::tie(cop_end, host_end) = link::make_pty_uart_pair(io, uart);
    } else {
      std::tie(cop_end, host_end) = link::make_loopback_pair(io);
    }
    const DaemonResult r = run_daemons(
        io, *cop_end, *host_end, 0.0,
        [](CoprocessorDaemonConfig&, HostDaemonConfig& host) { host.drain_timeout_s = 1.0; }, 1.5);
    EXPECT_EQ(r.coprocessor.ends_sent, 0u);
    EXPECT_FALSE(r.host.coprocessor_end.has_value());
    EXPECT_GT(r.host.scans_fused, 0u);
    // A pty shows its other side's close too (a real serial line would not: the host would end
    // on its drain, DaemonFailure names that case).
    EXPECT_NE(failure(r.host).find("the co-processor did not end the run: the link closed "
                                   "without its END"),
              std::string::npos)
        << failure(r.host);
  }
}

TEST(Daemons, EndsWithAnotherLidarExtrinsicNameItAndStop) {
  // The host's profile puts the LiDAR 30 mm higher: the host names the difference and
  // acknowledges with its own extrinsic, the co-processor names it too, and neither runs on.
  boost::asio::io_context io;
  auto [cop_end, host_end] = link::make_loopback_pair(io);
  const DaemonResult r =
      run_daemons(io, *cop_end, *host_end, 0.0, [](CoprocessorDaemonConfig&, HostDaemonConfig& h) {
        h.node.T_body_lidar.translation().z() += 0.03;
      });
  EXPECT_EQ(failure(r.host),
            "host: the co-processor's T_body_lidar differs from this host's by 30 mm and 0 deg: "
            "the two ends run different profiles");
  EXPECT_EQ(failure(r.coprocessor),
            "co-processor: the host's T_body_lidar differs from ours by 30 mm and 0 deg: the two "
            "ends run different profiles");
  EXPECT_FALSE(r.coprocessor.linked);
  EXPECT_EQ(r.coprocessor.scans_fused, 0u);
  EXPECT_EQ(r.host.scans_fused, 0u);
}

TEST(Daemons, HandshakeIsRepeatedUntilALateHostAnswers) {
  // The host starts 1.2 s after the co-processor: HANDSHAKEs at 0, 0.5 and 1.0 s wait in the
  // loopback queue; the host answers each (duplicates are harmless) and the scans held meanwhile
  // are processed once the link is up.
  boost::asio::io_context io;
  auto [cop_end, host_end] = link::make_loopback_pair(io);
  const DaemonResult r = run_daemons(io, *cop_end, *host_end, 1.2);
  EXPECT_GE(r.coprocessor.handshakes_sent, 3u);
  EXPECT_EQ(r.coprocessor.rejected_messages, 0);
  EXPECT_EQ(r.host.rejected_messages, 0);
  EXPECT_EQ(r.coprocessor.scans_fused, livox_bag().scans);
  EXPECT_EQ(r.host.scans_fused, livox_bag().scans);
  EXPECT_NEAR(ate_rmse_m(r.host.trajectory), ate_rmse_m(run_virtual_time(run_config())), 0.005);
}

TEST(Daemons, PtyUartRunMatchesTheVirtualTimeRunWithinLatency) {
  boost::asio::io_context io;
  link::UartTransportConfig uart;
  uart.baud_bps = kUartBaudBps;
  auto [cop_end, host_end] = link::make_pty_uart_pair(io, uart);
  const DaemonResult r = run_daemons(io, *cop_end, *host_end);
  expect_like_oracle(r, "uart 921600");
#ifndef __SANITIZE_ADDRESS__  // the latency target is the uninstrumented build's (as RunHil's)
  EXPECT_LT(r.coprocessor.latency.p99_ms, 100.0);
#endif
  EXPECT_GT(r.coprocessor.latency.p50_ms, 0.0);
  EXPECT_GT(r.coprocessor.transport.wire_bytes_sent, r.coprocessor.transport.payload_bytes_sent);
}

TEST(ClockOffset, ShortestRoundTripBoundsTheTrueOffset) {
  // Remote clock = local + 0.25 s. Exchanges with asymmetric delays (out d1, back d2): the
  // estimate of each is off by (d2 - d1) / 2, so the shortest round trip's wins.
  constexpr double kOffsetS = 0.25;
  ClockOffsetEstimator estimator;
  EXPECT_FALSE(estimator.estimate().has_value());
  const double delays_s[][2] = {{0.010, 0.002}, {0.001, 0.003}, {0.004, 0.004}};
  double t_s = 1.0;
  for (const auto& d : delays_s) {
    EXPECT_TRUE(estimator.add({t_s, t_s + d[0] + kOffsetS, t_s + d[0] + d[1]}));
    t_s += 1.0;
  }
  EXPECT_FALSE(estimator.add({5.0, 5.0, 4.0}));  // answered before it was asked: ignored
  const ClockOffsetEstimate e = *estimator.estimate();
  EXPECT_EQ(e.samples, 3u);
  EXPECT_NEAR(e.rtt_s, 0.004, 1e-12);
  EXPECT_NEAR(e.offset_s, kOffsetS + (0.001 - 0.003) / 2, 1e-12);
  EXPECT_NEAR(e.uncertainty_s, 0.002, 1e-12);
  EXPECT_LE(std::abs(e.offset_s - kOffsetS), e.uncertainty_s);
}

TEST(ClockOffset, HeartbeatCarriesItsSeqAndStamp) {
  const std::vector<uint8_t> bytes = encode_heartbeat(7, 12.345678901);
  const std::optional<HeartbeatStamp> beat = decode_heartbeat(bytes);
  ASSERT_TRUE(beat.has_value());
  EXPECT_EQ(beat->seq, 7);
  EXPECT_NEAR(beat->t_s, 12.345678901, 1e-9);
  std::vector<uint8_t> truncated(bytes.begin(), bytes.end() - 1);
  EXPECT_FALSE(decode_heartbeat(truncated).has_value());
  const std::vector<uint8_t> other = protocol::encode(
      protocol::make_message(protocol::PoseRequest{common::Stamp::from_sec(1.0)}, 1, 1), {});
  EXPECT_FALSE(decode_heartbeat(other).has_value());
}

TEST(Daemons, LatencySummaryUsesNearestRank) {
  std::vector<double> values;
  for (int i = 1; i <= 200; ++i) values.push_back(i);
  const LatencySummary s = summarize_latency(values);
  EXPECT_EQ(s.count, 200u);
  EXPECT_DOUBLE_EQ(s.p50_ms, 100.0);
  EXPECT_DOUBLE_EQ(s.p99_ms, 198.0);
  EXPECT_DOUBLE_EQ(s.max_ms, 200.0);
  EXPECT_DOUBLE_EQ(summarize_latency({7.0}).p99_ms, 7.0);
}

// ---- the executables, as two processes over a pty relay ----------------------------------------

/// A pty whose slave path a daemon opens; the test keeps the slave open too (never reading it) so
/// that the master does not hang up between the daemons' opens and closes.
struct Pty {
  int master_fd = -1, slave_keep_fd = -1;
  std::string slave_path;
  Pty() {
    master_fd = posix_openpt(O_RDWR | O_NOCTTY);
    if (master_fd < 0 || grantpt(master_fd) != 0 || unlockpt(master_fd) != 0) {
      throw std::runtime_error("posix_openpt failed");
    }
    slave_path = ptsname(master_fd);
    slave_keep_fd = open(slave_path.c_str(), O_RDWR | O_NOCTTY);
  }
  ~Pty() {
    close(slave_keep_fd);
    close(master_fd);
  }
};

/// Copies bytes between two pty masters until stopped: the two slaves become the ends of one line.
class PtyRelay {
 public:
  PtyRelay() : thread_([this] { run(); }) {}
  ~PtyRelay() {
    stop_ = true;
    thread_.join();
  }
  const std::string& path(int end) const { return ptys_[end].slave_path; }

 private:
  void run() {
    std::vector<uint8_t> buffer(4096);
    while (!stop_) {
      pollfd fds[2] = {{ptys_[0].master_fd, POLLIN, 0}, {ptys_[1].master_fd, POLLIN, 0}};
      if (poll(fds, 2, 20) <= 0) continue;
      for (int i = 0; i < 2; ++i) {
        if (!(fds[i].revents & POLLIN)) continue;
        const ssize_t n = read(ptys_[i].master_fd, buffer.data(), buffer.size());
        for (ssize_t done = 0; n > 0 && done < n;) {
          const ssize_t w = write(ptys_[1 - i].master_fd, buffer.data() + done, n - done);
          if (w <= 0) break;
          done += w;
        }
      }
    }
  }

  Pty ptys_[2];
  std::atomic<bool> stop_{false};
  std::thread thread_;
};

/// Starts qlio-NODE ARGS; its stderr into `stderr_path` when given.
pid_t spawn(const std::string& node, const std::vector<std::string>& args,
            const std::filesystem::path& stderr_path = {}) {
  const std::string exe = std::string(QLIO_BINARY_DIR) + "/daemons/qlio-" + node;
  std::vector<std::string> all = {exe};
  all.insert(all.end(), args.begin(), args.end());
  std::vector<char*> argv;
  for (auto& a : all) argv.push_back(a.data());
  argv.push_back(nullptr);
  posix_spawn_file_actions_t actions;
  posix_spawn_file_actions_init(&actions);
  if (!stderr_path.empty()) {
    posix_spawn_file_actions_addopen(&actions, STDERR_FILENO, stderr_path.c_str(),
                                     O_WRONLY | O_CREAT | O_TRUNC, 0644);
  }
  pid_t pid = -1;
  const int rc = posix_spawn(&pid, exe.c_str(), &actions, nullptr, argv.data(), environ);
  posix_spawn_file_actions_destroy(&actions);
  return rc == 0 ? pid : -1;
}

/// The exit code of pid, killing it (SIGKILL, by its pid) if it has not ended within timeout_s.
int wait_exit(pid_t pid, double timeout_s) {
  const auto deadline = SteadyClock::now() + std::chrono::duration<double>(timeout_s);
  int status = 0;
  while (waitpid(pid, &status, WNOHANG) == 0) {
    if (SteadyClock::now() > deadline) {
      kill(pid, SIGKILL);
      waitpid(pid, &status, 0);
      return -1;
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  return WIFEXITED(status) ? WEXITSTATUS(status) : -1;
}

nlohmann::json read_json(const std::filesystem::path& path) {
  std::ifstream in(path);
  return nlohmann::json::parse(in);
}

std::filesystem::path fresh_dir(const std::string& name) {
  const auto dir = std::filesystem::path(QLIO_BINARY_DIR) / "daemons_test" / name;
  std::filesystem::remove_all(dir);
  return dir;
}

TEST(DaemonExecutables, TwoProcessesOverAPtyLineMatchTheVirtualTimeRun) {
  const std::string bag = "bag:" + livox_bag().path.string();
  const auto out = fresh_dir("processes");
  PtyRelay relay;
  const std::string link0 = "uart:" + relay.path(0) + "@921600";
  const std::string link1 = "uart:" + relay.path(1) + "@921600";
  const pid_t host = spawn("host", {"--link", link1, "--source", bag, "--out", (out / "host")});
  ASSERT_GT(host, 0);
  std::this_thread::sleep_for(std::chrono::milliseconds(300));  // the host listens first
  const pid_t cop =
      spawn("coprocessor", {"--link", link0, "--source", bag, "--out", (out / "coprocessor")});
  ASSERT_GT(cop, 0);
  EXPECT_EQ(wait_exit(cop, 30.0), 0);
  EXPECT_EQ(wait_exit(host, 30.0), 0);

  const nlohmann::json c = read_json(out / "coprocessor" / "coprocessor_report.json");
  const nlohmann::json h = read_json(out / "host" / "host_report.json");
  EXPECT_EQ(c["scans_replayed"].get<std::size_t>(), livox_bag().scans);
  EXPECT_EQ(c["scans_fused"].get<std::size_t>() + c["scans_before_link"].get<std::size_t>(),
            livox_bag().scans);
  EXPECT_EQ(h["scans_fused"], c["scans_fused"]);
  EXPECT_EQ(c["rejected_messages"], 0);
  EXPECT_EQ(h["rejected_messages"], 0);
  EXPECT_EQ(c["scans_abandoned"], 0);
  EXPECT_EQ(h["scans_timed_out"], 0);
  const auto& cs = c["transport_stats"];
  const auto& hs = h["transport_stats"];
  EXPECT_EQ(cs["messages_sent"], hs["messages_received"]);
  EXPECT_EQ(cs["messages_received"], hs["messages_sent"]);
  EXPECT_EQ(cs["wire_bytes_sent"], hs["wire_bytes_received"]);
  EXPECT_EQ(cs["wire_bytes_received"], hs["wire_bytes_sent"]);
#ifndef __SANITIZE_ADDRESS__  // the latency target is the uninstrumented build's (as RunHil's)
  EXPECT_LT(c["latency"]["p99_ms"].get<double>(), 100.0);
#endif
  expect_clock_offset_within_its_bound(c["clock_offset"], c["replay_start_steady_ns"],
                                       h["replay_start_steady_ns"], h["pings_answered"]);

  const common::Trajectory estimate = dataset::read_trajectory(out / "host" / "trajectory.tum");
  const double ate_oracle_m = ate_rmse_m(run_virtual_time(run_config()));
  const double ate_processes_m = ate_rmse_m(estimate);
  std::cout << "processes: ATE " << ate_processes_m << " m vs virtual time " << ate_oracle_m
            << " m; latency p50 " << c["latency"]["p50_ms"] << " ms p99 " << c["latency"]["p99_ms"]
            << " ms\n";
  // TUM keeps 9 decimals of the stamps and positions: far below the slack.
  EXPECT_NEAR(ate_processes_m, ate_oracle_m, std::max(0.05 * ate_oracle_m, 0.005));
}

TEST(DaemonExecutables, SigtermStopsTheHostAndTheReportIsWritten) {
  const auto out = fresh_dir("sigterm");
  PtyRelay relay;
  const pid_t host = spawn("host", {"--link", "uart:" + relay.path(1) + "@921600", "--source",
                                    "bag:" + livox_bag().path.string(), "--out", out.string()});
  ASSERT_GT(host, 0);
  std::this_thread::sleep_for(std::chrono::milliseconds(500));
  kill(host, SIGTERM);
  EXPECT_EQ(wait_exit(host, 10.0), 0);
  const nlohmann::json h = read_json(out / "host_report.json");
  EXPECT_EQ(h["imu_replayed"], 0);  // no co-processor, no HANDSHAKE: the replay never started
  EXPECT_EQ(h["transport_stats"]["messages_received"], 0);
  EXPECT_TRUE(std::filesystem::exists(out / "trajectory.tum"));
}

// Each way a run can fail is named; a clean run and a lossy one that still fused are not failures.
TEST(DaemonFailure, EachFailedEndIsNamedAndACleanOneIsNot) {
  CoprocessorDaemonReport c;
  c.transport_name = "uart:/dev/pts/9@921600";
  c.scans_replayed = 20;
  c.scans_fused = 18;
  c.linked = true;
  c.all_accounted = true;
  EXPECT_EQ(failure(c), "");
  c.link_ended = true;  // the link ended once every scan was accounted for: not a failure
  EXPECT_EQ(failure(c), "");
  c.all_accounted = false;
  c.scans_fused = 9;
  EXPECT_EQ(failure(c),
            "the link closed before the run ended (the host or the link emulator went away): 9 of "
            "20 scans replayed were fused");
  c.link_ended = false;
  c.timed_out = true;
  EXPECT_EQ(failure(c),
            "the host fell silent (nothing came during the drain): 9 of 20 scans replayed were "
            "fused");
  c.linked = false;
  c.handshakes_sent = 14;
  EXPECT_EQ(failure(c),
            "no host answered on uart:/dev/pts/9@921600: 14 HANDSHAKEs sent, none acknowledged");
  c = {};
  c.scans_replayed = 20;
  c.linked = c.all_accounted = true;
  c.scans_abandoned = 20;
  c.last_abandoned = "message_lost";
  EXPECT_EQ(failure(c), "no scan was fused (20 replayed, 20 given up, the last for message_lost)");
  c.scans_fused = 1;
  c.send_errors = 3;
  c.transport_name = "canbus:/tmp/bus";
  EXPECT_EQ(failure(c), "3 sends failed on canbus:/tmp/bus");

  HostDaemonReport h;
  h.transport_name = "canbus:/tmp/bus";
  EXPECT_EQ(failure(h), "no co-processor HANDSHAKE came on canbus:/tmp/bus");
  h.link_ended = true;
  EXPECT_EQ(failure(h), "no co-processor HANDSHAKE came on canbus:/tmp/bus before the link closed");
  h.replay_started = true;
  h.imu_replayed = 400;
  EXPECT_EQ(
      failure(h),
      "no scan was fused (400 IMU samples replayed, 0 scans given up for their measurements)");
  h.scans_fused = 12;
  EXPECT_EQ(failure(h),
            "the co-processor did not end the run: the link closed without its END (it went "
            "away, or the link lost the END and its retries); 12 scans fused");
  h.link_ended = false;
  EXPECT_EQ(failure(h),
            "the co-processor did not end the run: nothing came for the drain after the IMU data "
            "without its END (it went away, or the link lost the END and its retries); 12 scans "
            "fused");
  h.coprocessor_end = protocol::End{20, 12};
  EXPECT_EQ(failure(h), "");
  h.conflict = "host: two hosts on one link";
  EXPECT_EQ(failure(h), "host: two hosts on one link") << "named before anything else";
  c.conflict = "co-processor: a second co-processor is on this link";
  EXPECT_EQ(failure(c), c.conflict);
}

// A co-processor with no host on its line says so and exits 2, its report written.
TEST(DaemonExecutables, ACoprocessorWithNoHostFailsAndSaysSo) {
  const auto out = fresh_dir("no_host");
  std::filesystem::create_directories(out);
  PtyRelay relay;
  const pid_t cop = spawn("coprocessor",
                          {"--link", "uart:" + relay.path(0) + "@921600", "--source",
                           "bag:" + livox_bag().path.string(), "--out", out.string()},
                          out / "stderr.txt");
  ASSERT_GT(cop, 0);
  EXPECT_EQ(wait_exit(cop, 60.0), 2);
  const std::string err = read_text(out / "stderr.txt");
  EXPECT_NE(err.find("qlio-coprocessor: error: no host answered on uart:"), std::string::npos)
      << err;
  EXPECT_NE(err.find("HANDSHAKEs sent, none acknowledged"), std::string::npos) << err;
  const nlohmann::json c = read_json(out / "coprocessor_report.json");
  EXPECT_EQ(c["scans_fused"], 0);
  EXPECT_TRUE(c["timed_out"].get<bool>());
  EXPECT_GT(c["handshakes_sent"].get<int>(), 1);
}

std::string hex16(uint64_t value) {
  std::ostringstream out;
  out << std::hex << std::setw(16) << std::setfill('0') << value;
  return out.str();
}

// The host replays the day02 bag, the co-processor the day10 sequence (same profile, same start
// stamp, same length): both name the other data by its fingerprint and stop, nothing fused.
TEST(DaemonExecutables, EndsReplayingDifferentDataNameItAndStop) {
  const auto out = fresh_dir("other_data");
  std::filesystem::create_directories(out);
  dataset::SimConfig day10 =
      dataset::sim_config_for(pipeline::load_lio_profile("mcd-livox").dataset, "day10");
  day10.duration_s = kBagDurationS;
  const std::string ours = hex16(dataset::FingerprintedSource(open_bag()).fingerprint());
  const std::string theirs = hex16(
      dataset::FingerprintedSource(std::make_unique<dataset::SimSource>(day10)).fingerprint());
  ASSERT_NE(ours, theirs);
  PtyRelay relay;
  const pid_t host = spawn("host",
                           {"--link", "uart:" + relay.path(1) + "@921600", "--source",
                            "bag:" + livox_bag().path.string(), "--out", (out / "host").string()},
                           out / "host.txt");
  ASSERT_GT(host, 0);
  std::this_thread::sleep_for(std::chrono::milliseconds(300));
  const pid_t cop = spawn("coprocessor",
                          {"--link", "uart:" + relay.path(0) + "@921600", "--source", "sim:day10",
                           "--duration", "5", "--out", (out / "coprocessor").string()},
                          out / "coprocessor.txt");
  ASSERT_GT(cop, 0);
  EXPECT_EQ(wait_exit(cop, 30.0), 2);
  EXPECT_EQ(wait_exit(host, 30.0), 2);
  const std::string host_err = read_text(out / "host.txt");
  const std::string cop_err = read_text(out / "coprocessor.txt");
  EXPECT_NE(host_err.find("the co-processor replays other data (fingerprint " + theirs +
                          "; this host's: " + ours +
                          "): the two ends were given different bags or sequences"),
            std::string::npos)
      << host_err;
  EXPECT_NE(cop_err.find("the host replays other data (fingerprint " + ours + "; ours: " + theirs),
            std::string::npos)
      << cop_err;
  const nlohmann::json c = read_json(out / "coprocessor" / "coprocessor_report.json");
  const nlohmann::json h = read_json(out / "host" / "host_report.json");
  EXPECT_EQ(c["data_fingerprint"], theirs);
  EXPECT_EQ(h["data_fingerprint"], ours);
  EXPECT_EQ(c["scans_fused"], 0);
  EXPECT_EQ(h["scans_fused"], 0);
  EXPECT_NE(c["conflict"].get<std::string>(), "");
  EXPECT_NE(h["conflict"].get<std::string>(), "");
}

TEST(DaemonExecutables, BadSpecsAndMissingDevicesFailClearly) {
  const std::string bag = "bag:" + livox_bag().path.string();
  EXPECT_EQ(wait_exit(spawn("coprocessor", {"--link", "uart:/dev/qlio-missing@921600", "--source",
                                            bag, "--out", fresh_dir("bad").string()}),
                      10.0),
            1);
  EXPECT_EQ(wait_exit(spawn("host", {"--link", "uart:/dev/null@12345", "--source", bag}), 10.0), 1);
  EXPECT_EQ(wait_exit(spawn("host", {"--source", "tape:x"}), 10.0), 1);
  // What another link kind takes is refused by name, before the device is opened.
  const auto dir = fresh_dir("other_kinds");
  std::filesystem::create_directories(dir);
  const struct {
    std::vector<std::string> flags;
    std::string says;
  } others[] = {{{"--capture", "x.pcapng"}, "--capture: for spi: links only"},
                {{"--role", "master"}, "--role: for spi: links only"},
                {{"--isotp", "kernel"}, "--isotp kernel: for can: links only"}};
  for (const auto& other : others) {
    std::vector<std::string> args{"--link", "uart:/dev/qlio-missing@921600", "--source", bag};
    args.insert(args.end(), other.flags.begin(), other.flags.end());
    EXPECT_EQ(wait_exit(spawn("host", args, dir / "err.txt"), 10.0), 1) << other.says;
    const std::string err = read_text(dir / "err.txt");
    EXPECT_NE(err.find(other.says), std::string::npos) << err;
  }
  EXPECT_THROW(parse_uart_spec("uart:/dev/ttyUSB0"), common::InputError);
  EXPECT_THROW(parse_uart_spec("can:/dev/x@1"), common::InputError);
  const link::UartTransportConfig c = parse_uart_spec("uart:/dev/pts/3@115200");
  EXPECT_EQ(c.device_path, "/dev/pts/3");
  EXPECT_EQ(c.baud_bps, 115200u);
}

}  // namespace
}  // namespace qlio::daemons
