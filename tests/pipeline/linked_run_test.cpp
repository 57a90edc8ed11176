#include "pipeline/linked_run.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <bit>
#include <cctype>
#include <cmath>
#include <deque>
#include <iostream>
#include <map>
#include <ostream>
#include <random>
#include <set>
#include <string>
#include <vector>

#include "common/steady_clock.hpp"
#include "dataset/metrics.hpp"
#include "dataset/sim_source.hpp"
#include "pipeline/lio_profile.hpp"
#include "protocol/codec.hpp"
#include "sim_link/frame_timing.hpp"
#include "sim_link/impairments.hpp"

namespace qlio::pipeline {
namespace {

/// A simulated sequence, generated once per (profile, sequence, duration) and shared by the tests.
struct Sequence {
  std::vector<common::SensorEvent> events;
  common::Trajectory ground_truth;
  std::size_t scans = 0;
};

const Sequence& sequence(const std::string& profile_name, const std::string& name,
                         double duration_s) {
  static std::map<std::string, Sequence> cache;
  const std::string key = profile_name + "/" + name + "/" + std::to_string(duration_s);
  auto it = cache.find(key);
  if (it != cache.end()) return it->second;
  const LioProfile profile = load_lio_profile(profile_name);
  dataset::SimConfig sim = dataset::sim_config_for(profile.dataset, name);
  sim.duration_s = duration_s;
  dataset::SimSource source(sim);
  Sequence s;
  while (auto event = source.next()) {
    if (std::holds_alternative<common::LidarScan>(*event)) ++s.scans;
    s.events.push_back(std::move(*event));
  }
  s.ground_truth = source.ground_truth_at_scans();
  return cache.emplace(key, std::move(s)).first->second;
}

LinkedRunConfig livox_config(RunMode mode, const std::string& link) {
  const LioProfile profile = load_lio_profile("mcd-livox");
  LinkedRunConfig c = linked_run_config(profile, mode);
  c.refine = {};  // the paper's single association: these runs are about the link, not accuracy
  c.prior_spread = false;  // which the host's covariance would not change
  c.link = sim_link::parse_link_spec(link);
  c.measured_compute = false;
  return c;
}

struct LinkedResult {
  std::vector<LinkedScan> scans;
  LinkTotals totals;
  int64_t dropped = 0, rejected = 0;
};

LinkedResult run_linked(const LinkedRunConfig& config, const Sequence& seq, StageClock clock = {}) {
  LinkedRun run(config, std::move(clock));
  LinkedResult r;
  auto take = [&] {
    for (auto& s : run.take_scans()) r.scans.push_back(std::move(s));
  };
  for (const auto& event : seq.events) {
    run.add(event);
    take();
  }
  run.finish();
  take();
  r.totals = run.totals();
  r.dropped = run.scans_dropped();
  r.rejected = run.rejected_messages();
  return r;
}

common::Trajectory fused_poses(const std::vector<LinkedScan>& scans) {
  common::Trajectory t;
  for (const auto& s : scans) {
    if (s.fused) t.push_back(s.pose);
  }
  return t;
}

double max_pose_difference(const common::StampedPose& a, const common::StampedPose& b) {
  return (a.T_world_body.matrix() - b.T_world_body.matrix()).cwiseAbs().maxCoeff();
}

/// Every scan was fused (none lost on the way) and the runs reached the data's end.
void expect_all_fused(const LinkedResult& r, const Sequence& seq) {
  EXPECT_EQ(r.rejected, 0);
  EXPECT_EQ(r.scans.size() + static_cast<std::size_t>(r.dropped), seq.scans);
  EXPECT_GT(r.scans.size(), seq.scans / 2);
  for (const auto& s : r.scans) EXPECT_TRUE(s.fused) << "scan " << s.scan_id;
}

void expect_same_poses(const common::Trajectory& a, const common::Trajectory& b, double tol) {
  ASSERT_EQ(a.size(), b.size());
  for (std::size_t i = 0; i < a.size(); ++i) {
    EXPECT_EQ(a[i].stamp, b[i].stamp) << i;
    EXPECT_LE(max_pose_difference(a[i], b[i]), tol) << "pose " << i;
  }
}

// ---- an independent in-process wiring of the split (ideal link, instantaneous compute) --------

/// Co-processor and host joined directly: every message is handed to the other end at once, in
/// send order, until both are quiet, before the next sensor event (what an ideal link with zero
/// compute time means). Records every message that crossed.
struct DirectSplit {
  std::vector<coprocessor::Bytes> messages;
  std::map<uint32_t, host::HostScanReport> host_reports;
  std::map<uint32_t, coprocessor::CoprocessorScanReport> cop_reports;
};

DirectSplit run_direct_split(const LinkedRunConfig& c, const Sequence& seq) {
  coprocessor::CoprocessorConfig cop_config;
  cop_config.mode = coprocessor::FrontEndMode::kSplit;
  cop_config.preprocess = c.lio.preprocess;
  cop_config.scan_voxel_m = c.lio.scan_voxel_m;
  cop_config.map = c.lio.map;
  cop_config.association = c.lio.association;
  cop_config.T_body_lidar = c.lio.T_body_lidar;
  cop_config.quantizer = c.quantizer;
  cop_config.quantizer.encoding = protocol::MeasurementEncoding::kQuantized;
  cop_config.resample = c.resample;
  cop_config.budget = c.budget;
  coprocessor::Coprocessor cop(cop_config);
  host::HostNode host(host_node_config(c));  // the profile's estimator and point variance

  DirectSplit out;
  std::deque<std::pair<bool, coprocessor::Bytes>> queue;  // (to the host, bytes)
  auto post = [&](bool to_host, std::vector<coprocessor::Bytes> bytes) {
    for (auto& b : bytes) {
      out.messages.push_back(b);
      queue.emplace_back(to_host, std::move(b));
    }
  };
  auto drain = [&] {
    while (!queue.empty()) {
      auto [to_host, bytes] = std::move(queue.front());
      queue.pop_front();
      if (to_host) {
        post(false, host.on_message(bytes));
      } else {
        post(true, cop.on_message(bytes));
      }
    }
    for (auto& r : host.take_reports()) out.host_reports[r.scan_id] = r;
    for (auto& r : cop.take_reports()) out.cop_reports[r.scan_id] = r;
  };
  post(true, {cop.handshake()});
  drain();
  for (const auto& event : seq.events) {
    if (const auto* imu = std::get_if<common::ImuSample>(&event)) {
      post(false, host.on_imu(*imu));
    } else {
      post(true, cop.on_scan(std::get<common::LidarScan>(event)));
    }
    drain();
  }
  return out;
}

/// The MEASUREMENTS size from the paper's stream layout: 8 header + 8 t_k + 2 group count bytes,
/// then per group 3 l_n key bits, the Elias-gamma count (2 floor(log2 n) + 1 bits) and n members
/// of l_z + 3 l_p bits, zero-padded to a byte.
std::size_t expected_measurements_bytes(const protocol::Measurements& m,
                                        const protocol::QuantizerParams& q) {
  std::size_t bits = 0;
  for (const auto& g : m.groups) {
    const std::size_t n = g.members.size();
    const std::size_t floor_log2 = std::bit_width(n) - 1;
    bits += 3 * q.l_n + 2 * floor_log2 + 1 + n * (q.l_z + 3 * q.l_p);
  }
  return 18 + (bits + 7) / 8;
}

// The split's co-processor may fit its planes with its own threshold; the central filter, and
// the host in the scan-codec modes, keep the mapping section's.
TEST(LinkedRun, TheCoprocessorsPlaneThresholdIsTheSplitsOnly) {
  LioProfile profile = load_lio_profile("mcd-livox");
  profile.central.association.plane_threshold_m = 0.1;
  profile.coprocessor_plane_threshold_m = 0.0;
  EXPECT_DOUBLE_EQ(coprocessor_node_config(linked_run_config(profile, RunMode::kQlio))
                       .association.plane_threshold_m,
                   0.1)
      << "unset: the central mapping's";
  profile.coprocessor_plane_threshold_m = 0.05;
  for (const RunMode mode : {RunMode::kQlio, RunMode::kRqrs}) {
    const LinkedRunConfig c = linked_run_config(profile, mode);
    EXPECT_DOUBLE_EQ(coprocessor_node_config(c).association.plane_threshold_m, 0.05);
    EXPECT_DOUBLE_EQ(c.lio.association.plane_threshold_m, 0.1) << "the central filter's own";
  }
  for (const RunMode mode : {RunMode::kCentral, RunMode::kInt8, RunMode::kDraco}) {
    EXPECT_DOUBLE_EQ(
        coprocessor_node_config(linked_run_config(profile, mode)).association.plane_threshold_m,
        0.1)
        << "the host associates in the scan-codec modes, with the central settings";
  }
}

// The profile's `qlio: estimator` and `host_point_var_m2` are what the split host fuses with.
TEST(LinkedRun, TheProfilesEstimatorReachesTheHost) {
  LioProfile profile = load_lio_profile("mcd-livox");
  profile.host_point_var_m2 = 0.0;
  for (const auto& [name, method] : host::kQuantizedUpdateMethodNames) {
    profile.update_method = method;
    const host::HostNodeConfig host = host_node_config(linked_run_config(profile, RunMode::kQlio));
    EXPECT_EQ(host.update.method, method) << name;
    EXPECT_DOUBLE_EQ(host.update.sigma2_m2, profile.central.laser_point_var_m2) << "unset";
  }
  profile.host_point_var_m2 = 3e-4;
  EXPECT_DOUBLE_EQ(host_node_config(linked_run_config(profile, RunMode::kQlio)).update.sigma2_m2,
                   3e-4);
}

// `qlio: host_acc_cov` sets the split host's accelerometer noise alone: unset, it is the central
// filter's imu.acc_cov; set, the host propagates with it and the central filter keeps its own.
TEST(LinkedRun, TheProfilesHostAccelerometerNoiseReachesTheSplitHostOnly) {
  LioProfile profile = load_lio_profile("mcd-livox");
  const double central_acc_cov = profile.central.estimator.noise.acc_cov;
  profile.host_acc_cov = 0.0;
  EXPECT_DOUBLE_EQ(
      host_node_config(linked_run_config(profile, RunMode::kQlio)).estimator.noise.acc_cov,
      central_acc_cov);
  profile.host_acc_cov = 0.25 * central_acc_cov;
  const LinkedRunConfig split = linked_run_config(profile, RunMode::kQlio);
  const host::HostNodeConfig host = host_node_config(split);
  EXPECT_DOUBLE_EQ(host.estimator.noise.acc_cov, 0.25 * central_acc_cov);
  EXPECT_DOUBLE_EQ(host.estimator.noise.gyr_cov, profile.central.estimator.noise.gyr_cov);
  EXPECT_DOUBLE_EQ(linked_run_config(profile, RunMode::kCentral).lio.estimator.noise.acc_cov,
                   central_acc_cov)
      << "the central filter keeps imu.acc_cov";
}

// `imu: init_velocity_cov` is the initial velocity variance of both filters, central and split.
TEST(LinkedRun, TheProfilesInitialVelocityVarianceReachesBothFilters) {
  LioProfile profile = load_lio_profile("mcd-livox");
  profile.central.estimator.init.p0_velocity = 2.5e-4;
  EXPECT_DOUBLE_EQ(
      host_node_config(linked_run_config(profile, RunMode::kQlio)).estimator.init.p0_velocity,
      2.5e-4);
  EXPECT_DOUBLE_EQ(linked_run_config(profile, RunMode::kCentral).lio.estimator.init.p0_velocity,
                   2.5e-4);
}

// The host applies each scan's update at t_k and re-propagates, so a slow link delays the
// posteriors but does not change them: the same QLIO run over an ideal link and over 500 kbit/s
// CAN gives the same pose for every scan. The CAN latency covers at least the POSE_REQUEST,
// POSE_RESPONSE and MEASUREMENTS transfers, one after another.
TEST(LinkedRun, DelayedUpdatesDoNotChangeThePosteriors) {
  const Sequence& seq = sequence("mcd-livox", "day02", 4.0);
  const LinkedRunConfig ideal_config = livox_config(RunMode::kQlio, "ideal");
  const LinkedRunConfig can_config = livox_config(RunMode::kQlio, "can:500k");
  const LinkedResult ideal = run_linked(ideal_config, seq);
  const LinkedResult can = run_linked(can_config, seq);
  expect_all_fused(ideal, seq);
  expect_all_fused(can, seq);
  expect_same_poses(fused_poses(ideal.scans), fused_poses(can.scans), 1e-12);

  const double request_s =
      sim_link::message_timing(can_config.link, protocol::kHeaderBytes + 8).delivery_s;
  const double response_s =
      sim_link::message_timing(can_config.link, protocol::kHeaderBytes + 128).delivery_s;
  ASSERT_GT(request_s, 1e-4);
  ASSERT_EQ(ideal.scans.size(), can.scans.size());
  std::size_t measured = 0;
  for (std::size_t i = 0; i < can.scans.size(); ++i) {
    const LinkedScan& a = ideal.scans[i];
    const LinkedScan& b = can.scans[i];
    ASSERT_EQ(a.scan_id, b.scan_id);
    EXPECT_EQ(a.message_bytes, b.message_bytes) << "scan " << b.scan_id;
    EXPECT_EQ(a.link_s, 0.0);
    const double measurements_s =
        sim_link::message_timing(can_config.link, b.message_bytes).delivery_s;
    EXPECT_GE(b.link_s, measurements_s - 1e-12) << "scan " << b.scan_id;
    EXPECT_GE(b.latency_s, request_s + response_s + b.link_s - 1e-9) << "scan " << b.scan_id;
    EXPECT_GT(b.latency_s, a.latency_s) << "scan " << b.scan_id;
    EXPECT_GE(a.latency_s, 0.0);
    measured += b.measurements > 0;
  }
  EXPECT_GE(measured + 1, can.scans.size());
}

// The compute times only move the virtual clock: two runs whose wall clocks advance by different
// random amounts on every read give the same poses (over CAN, where the timing interleaves
// messages differently), while their latencies differ.
TEST(LinkedRun, RandomComputeTimesDoNotChangeThePoses) {
  const Sequence& seq = sequence("mcd-livox", "day02", 4.0);
  LinkedRunConfig config = livox_config(RunMode::kQlio, "can:1M");
  config.measured_compute = true;
  auto random_clock = [](uint32_t seed) {
    auto rng = std::make_shared<std::mt19937>(seed);
    auto t = std::make_shared<double>(100.0);
    return [rng, t] {
      *t += std::uniform_real_distribution<double>(0.0, 2e-3)(*rng);
      return *t;
    };
  };
  const LinkedResult a = run_linked(config, seq, random_clock(1));
  const LinkedResult b = run_linked(config, seq, random_clock(2));
  expect_all_fused(a, seq);
  expect_all_fused(b, seq);
  expect_same_poses(fused_poses(a.scans), fused_poses(b.scans), 0.0);
  ASSERT_EQ(a.scans.size(), b.scans.size());
  std::size_t latency_differs = 0;
  for (std::size_t i = 0; i < a.scans.size(); ++i) {
    latency_differs += a.scans[i].latency_s != b.scans[i].latency_s;
    EXPECT_GT(a.scans[i].encode_ms, 0.0);  // the clock was read around the encoder
  }
  EXPECT_GT(latency_differs, a.scans.size() / 2);
}

// The bits are counted from what crossed: against a direct wiring of the same co-processor and
// host that records every message, LinkedRun gives the same poses, each MEASUREMENTS message has
// the size of the paper's stream layout computed from its decoded groups, the link totals are the
// sums over all recorded messages, and each scan's wire bits are the link model's for its message.
TEST(LinkedRun, BitsAreCountedFromWhatCrossedTheLink) {
  const Sequence& seq = sequence("mcd-livox", "day02", 3.0);
  const LinkedRunConfig ideal_config = livox_config(RunMode::kQlio, "ideal");
  const DirectSplit direct = run_direct_split(ideal_config, seq);
  const LinkedResult ideal = run_linked(ideal_config, seq);
  expect_all_fused(ideal, seq);

  protocol::QuantizerParams params = ideal_config.quantizer;
  params.encoding = protocol::MeasurementEncoding::kQuantized;
  std::map<uint32_t, std::size_t> expected_bytes;
  uint64_t all_bytes = 0;
  for (const auto& bytes : direct.messages) {
    all_bytes += bytes.size();
    const protocol::DecodeResult d = protocol::decode(bytes, params);
    ASSERT_TRUE(d) << d.error;
    if (const auto* m = std::get_if<protocol::Measurements>(&d.message->body)) {
      expected_bytes[d.message->header.scan_id] = expected_measurements_bytes(*m, params);
      EXPECT_EQ(bytes.size(), expected_bytes[d.message->header.scan_id]);
      const auto& report = direct.cop_reports.at(d.message->header.scan_id);
      EXPECT_EQ(report.groups, m->groups.size());
      EXPECT_EQ(report.measurements, protocol::measurement_count(*m));
    }
  }
  EXPECT_EQ(ideal.totals.messages, direct.messages.size());
  EXPECT_EQ(ideal.totals.message_bytes, all_bytes);
  EXPECT_EQ(ideal.totals.wire_bits, 8 * all_bytes);  // ideal: 8 bits per byte

  ASSERT_EQ(ideal.scans.size(), direct.host_reports.size());
  ASSERT_GT(expected_bytes.size(), ideal.scans.size() / 2);
  for (const auto& s : ideal.scans) {
    EXPECT_EQ(s.message_bytes, expected_bytes.at(s.scan_id)) << "scan " << s.scan_id;
    EXPECT_EQ(s.groups, direct.cop_reports.at(s.scan_id).groups);
    const auto& host = direct.host_reports.at(s.scan_id);
    EXPECT_EQ(s.pose.stamp, host.pose.stamp);
    EXPECT_EQ(max_pose_difference(s.pose, host.pose), 0.0) << "scan " << s.scan_id;
  }

  // The same run over CAN FD: the same messages, each on the wire as the link model frames it.
  const LinkedRunConfig fd_config = livox_config(RunMode::kQlio, "canfd:1M/5M");
  const LinkedResult fd = run_linked(fd_config, seq);
  expect_all_fused(fd, seq);
  uint64_t wire_bits = 0, frames = 0;
  for (const auto& bytes : direct.messages) {
    const auto timing = sim_link::message_timing(fd_config.link, bytes.size());
    wire_bits += timing.wire_bits;
    frames += timing.frames;
  }
  EXPECT_EQ(fd.totals.messages, direct.messages.size());
  EXPECT_EQ(fd.totals.message_bytes, all_bytes);
  EXPECT_EQ(fd.totals.wire_bits, wire_bits);
  EXPECT_EQ(fd.totals.frames, frames);
  for (const auto& s : fd.scans) {
    ASSERT_EQ(s.message_bytes, expected_bytes.at(s.scan_id));
    const auto timing = sim_link::message_timing(fd_config.link, s.message_bytes);
    EXPECT_EQ(s.wire_bits, timing.wire_bits) << "scan " << s.scan_id;
    EXPECT_EQ(s.frames, timing.frames) << "scan " << s.scan_id;
    EXPECT_GT(s.wire_bits, 8 * s.message_bytes);
  }
}

// The central baseline over the link is the float LIO: the same poses as CentralOdometry fed the
// same events in one process.
struct LossyLink {
  const char* link;
  const char* impair;
};

std::ostream& operator<<(std::ostream& os, const LossyLink& l) {
  return os << l.link << " " << l.impair;
}

class LinkedRunLoss : public ::testing::TestWithParam<LossyLink> {};

// A lost FF or FC holds the co-processor's next messages for N_Bs; at ISO 15765-2's 1 s (not
// the link's default) that outlasts the host's wait for a scan's MEASUREMENTS (0.5 s): the scans
// behind it time out at the host, and their MEASUREMENTS arrive after the co-processor gave them
// up. Each is still reported once, with its id, and the run goes on to the end of the data.
// Several loss seeds, so that at least one loses an FF or FC whatever the message sizes.
TEST(LinkedRun, MeasurementsAfterTheirScanWasGivenUpAreNotASecondScan) {
  const Sequence& seq = sequence("mcd-livox", "day02", 6.0);
  LinkedRunConfig config = livox_config(RunMode::kQlio, "can:1M");
  config.resample.alpha = 0.0;
  config.budget.max_message_bytes = 1500;
  config.motion_samples = 4;
  config.link.isotp.n_bs_timeout_s = 1.0;  // ISO 15765-2's, above the host's timeout
  int runs_with_late_measurements = 0;
  for (int loss_seed = 1; loss_seed <= 6; ++loss_seed) {
    SCOPED_TRACE("loss seed " + std::to_string(loss_seed));
    config.link.impairments =
        sim_link::parse_impairment_spec("loss=0.002,seed=" + std::to_string(loss_seed));
    const LinkedResult r = run_linked(config, seq);
    if (r.rejected >= 1) ++runs_with_late_measurements;
    std::set<uint32_t> ids;
    for (const LinkedScan& s : r.scans) {
      EXPECT_NE(s.scan_id, 0u);
      EXPECT_TRUE(ids.insert(s.scan_id).second) << "scan " << s.scan_id << " reported twice";
      EXPECT_TRUE(s.fused || !s.abandoned.empty()) << "scan " << s.scan_id;
    }
    EXPECT_EQ(r.scans.size() + static_cast<std::size_t>(r.dropped), seq.scans);
    // The run recovers: a scan after the first one given up is fused again.
    const auto given_up =
        std::find_if(r.scans.begin(), r.scans.end(), [](const LinkedScan& s) { return !s.fused; });
    if (given_up != r.scans.end()) {
      EXPECT_TRUE(std::any_of(given_up, r.scans.end(), [](const LinkedScan& s) { return s.fused; }))
          << "nothing fused after scan " << given_up->scan_id;
    }
  }
  EXPECT_GE(runs_with_late_measurements, 1) << "no MEASUREMENTS came after its scan was given up";
}

// A lossy link (CAN frames lost on the bus model, UART frames lost or hit by bit errors, SPI
// transfers lost or hit): every message the link lost costs exactly the scan it belonged to, and
// nothing else. The oracle is the link's own record of what it lost: a lost POSE_REQUEST,
// POSE_RESPONSE or MEASUREMENTS leaves its scan unfused; a lost STATE_UPDATE leaves it fused on
// the host but out of the co-processor's map; each of those scans is abandoned once by the
// co-processor; the run goes on to the end of the data.
TEST_P(LinkedRunLoss, EveryLostMessageCostsExactlyItsScan) {
  const Sequence& seq = sequence("mcd-livox", "day02", 6.0);
  LinkedRunConfig config = livox_config(RunMode::kQlio, GetParam().link);
  config.link.impairments = sim_link::parse_impairment_spec(GetParam().impair);
  // The oracle holds while the sender's N_Bs wait after a lost FF or FC (tested in sim_link) is
  // shorter than the host's measurement timeout (0.5 s), as the link's default is: with
  // ISO-TP's 1 s the scans queued behind that wait time out too
  // (LinkedRun.MeasurementsAfterTheirScanWasGivenUpAreNotASecondScan).
  ASSERT_LT(config.link.isotp.n_bs_timeout_s, 0.5);
  LinkedRun run(config, {});
  std::vector<LinkedScan> scans;
  for (const auto& event : seq.events) {
    run.add(event);
    for (auto& s : run.take_scans()) scans.push_back(std::move(s));
  }
  run.finish();
  for (auto& s : run.take_scans()) scans.push_back(std::move(s));

  std::set<uint32_t> unfused_by_loss, unmapped_by_loss;
  std::size_t lost_replies = 0;  // POSE_RESPONSE or MEASUREMENTS: the host times the scan out
  for (const auto& lost : run.lost_messages()) {
    switch (lost.type) {
      case protocol::MessageType::kPoseResponse:
      case protocol::MessageType::kMeasurements:
        ++lost_replies;
        [[fallthrough]];
      case protocol::MessageType::kPoseRequest:
        unfused_by_loss.insert(lost.scan_id);
        [[fallthrough]];
      case protocol::MessageType::kStateUpdate:
        unmapped_by_loss.insert(lost.scan_id);
        break;
      default:
        break;
    }
  }
  ASSERT_EQ(run.totals().messages_lost, run.lost_messages().size());
  ASSERT_GE(unmapped_by_loss.size(), 3u) << "too few losses for the test to mean anything";

  // The scans still waiting when the data ended are abandoned as run_ended (the host's timeout
  // needs IMU past t_k + measurement_timeout_s, which did not come): the oracle leaves them out.
  std::set<uint32_t> seen, unfused, abandoned, run_ended;
  uint32_t last_fused = 0;
  for (const auto& s : scans) {
    EXPECT_TRUE(seen.insert(s.scan_id).second) << "scan " << s.scan_id << " reported twice";
    EXPECT_TRUE(s.fused || !s.abandoned.empty()) << "scan " << s.scan_id << " vanished";
    if (s.abandoned == "run_ended") {
      run_ended.insert(s.scan_id);
      continue;
    }
    if (!s.fused) unfused.insert(s.scan_id);
    if (!s.abandoned.empty()) abandoned.insert(s.scan_id);
    if (s.fused) last_fused = std::max(last_fused, s.scan_id);
  }
  const auto without_run_end = [&](std::set<uint32_t> ids) {
    for (const uint32_t id : run_ended) ids.erase(id);
    return ids;
  };
  EXPECT_EQ(unfused, without_run_end(unfused_by_loss));
  EXPECT_EQ(abandoned, without_run_end(unmapped_by_loss));
  EXPECT_EQ(run.scans_abandoned(), static_cast<int64_t>(abandoned.size() + run_ended.size()));
  std::size_t replies_lost_before_the_end = 0;
  for (const auto& lost : run.lost_messages()) {
    replies_lost_before_the_end += (lost.type == protocol::MessageType::kPoseResponse ||
                                    lost.type == protocol::MessageType::kMeasurements) &&
                                   !run_ended.contains(lost.scan_id);
  }
  EXPECT_EQ(run.scans_timed_out(), static_cast<int64_t>(replies_lost_before_the_end));
  EXPECT_LE(lost_replies, replies_lost_before_the_end + run_ended.size());
  // The run went on after the losses: the run-ended scans are the last ones, less than a second
  // of them, and scans after the first loss were fused.
  ASSERT_FALSE(scans.empty());
  EXPECT_EQ(scans.size() + static_cast<std::size_t>(run.scans_dropped()), seq.scans);
  if (!run_ended.empty()) {
    EXPECT_GT(*run_ended.begin(), last_fused);
  }
  EXPECT_LE(run_ended.size(), 10u);
  EXPECT_GT(last_fused, *unfused_by_loss.begin());
  std::cout << "[ measured ] " << GetParam() << ": " << scans.size() << " scans, "
            << scans.size() - unfused.size() - run_ended.size() << " fused, "
            << run.totals().messages_lost << " messages lost, " << abandoned.size()
            << " abandoned for a loss, " << run_ended.size() << " at the run's end, "
            << run.scans_timed_out() << " timed out\n";
}

INSTANTIATE_TEST_SUITE_P(Links, LinkedRunLoss,
                         ::testing::Values(LossyLink{"can:1M", "loss=0.002,seed=5"},
                                           LossyLink{"uart:921600", "loss=0.04,ber=2e-6,seed=5"},
                                           LossyLink{"spi:10M", "loss=0.01,ber=1e-6,seed=5"}),
                         [](const ::testing::TestParamInfo<LossyLink>& info) {
                           std::string name = info.param.link;
                           for (char& c : name)
                             c = std::isalnum(static_cast<unsigned char>(c)) ? c : '_';
                           return name;
                         });

TEST(LinkedRun, CentralOverTheLinkIsTheInProcessOdometry) {
  const Sequence& seq = sequence("mcd-livox", "day02", 3.0);
  const LinkedRunConfig config = livox_config(RunMode::kCentral, "ideal");
  const LinkedResult linked = run_linked(config, seq);
  expect_all_fused(linked, seq);
  CentralOdometry odometry(config.lio);
  common::Trajectory in_process;
  auto take = [&](std::vector<ScanReport> reports) {
    for (const auto& r : reports) in_process.push_back(r.pose);
  };
  for (const auto& event : seq.events) take(odometry.add(event));
  take(odometry.finish());
  ASSERT_GT(in_process.size(), 20u);
  expect_same_poses(fused_poses(linked.scans), in_process, 0.0);
  EXPECT_EQ(linked.dropped, odometry.scans_before_init() + odometry.scans_late());
}

// The other modes complete a short run with every scan fused, and send what their formats say:
// float32 scans 33 + 16 n bytes, INT8 scans 65 + 4 n bytes and Draco scans fewer than float32
// (n preprocessed points), rQrs-float residuals 20 + 28 bytes per measurement.
TEST(LinkedRun, BaselineModesSendTheirFormats) {
  const Sequence& seq = sequence("mcd-livox", "day02", 3.0);
  std::map<RunMode, LinkedResult> runs;
  for (const RunMode mode : {RunMode::kCentral, RunMode::kInt8, RunMode::kDraco, RunMode::kRqrs}) {
    runs[mode] = run_linked(livox_config(mode, "ideal"), seq);
    SCOPED_TRACE(std::string(to_string(mode)));
    expect_all_fused(runs[mode], seq);
  }
  const auto& central = runs[RunMode::kCentral].scans;
  ASSERT_EQ(runs[RunMode::kInt8].scans.size(), central.size());
  ASSERT_EQ(runs[RunMode::kDraco].scans.size(), central.size());
  double central_bytes = 0, int8_bytes = 0, draco_bytes = 0;
  for (std::size_t i = 0; i < central.size(); ++i) {
    const LinkedScan& f = central[i];
    const LinkedScan& q = runs[RunMode::kInt8].scans[i];
    const LinkedScan& d = runs[RunMode::kDraco].scans[i];
    ASSERT_EQ(q.scan_id, f.scan_id);
    ASSERT_EQ(d.scan_id, f.scan_id);
    ASSERT_GT(f.points_preprocessed, 1000u);
    EXPECT_EQ(q.points_preprocessed, f.points_preprocessed);
    EXPECT_EQ(f.message_bytes, 33 + 16 * f.points_preprocessed) << "scan " << f.scan_id;
    EXPECT_EQ(q.message_bytes, 65 + 4 * q.points_preprocessed) << "scan " << q.scan_id;
    EXPECT_LT(d.message_bytes, f.message_bytes) << "scan " << d.scan_id;
    if (i > 0) {
      EXPECT_GT(f.measurements, 100u);  // the first scan starts the map
    }
    central_bytes += static_cast<double>(f.message_bytes);
    int8_bytes += static_cast<double>(q.message_bytes);
    draco_bytes += static_cast<double>(d.message_bytes);
  }
  EXPECT_LT(int8_bytes, 0.3 * central_bytes);
  EXPECT_LT(draco_bytes, central_bytes);
  std::size_t measured = 0;
  for (const auto& s : runs[RunMode::kRqrs].scans) {
    EXPECT_EQ(s.message_bytes, protocol::kHeaderBytes + 12 + 28 * s.measurements)
        << "scan " << s.scan_id;
    EXPECT_LE(s.measurements, s.in_range);
    measured += s.measurements > 0;
  }
  EXPECT_GE(measured + 1, runs[RunMode::kRqrs].scans.size());
}

// INT8 and Draco report what their codecs cost, measured with a wall clock: the co-processor's
// compression (encode_ms) and the host's decompression (decode_ms) of every fused scan.
TEST(LinkedRun, ScanCodecsReportTheirEncodeAndDecodeTimes) {
  const Sequence& seq = sequence("mcd-livox", "day02", 2.0);
  const StageClock wall = common::steady_now_s;
  for (const RunMode mode : {RunMode::kInt8, RunMode::kDraco}) {
    SCOPED_TRACE(std::string(to_string(mode)));
    const LinkedResult run = run_linked(livox_config(mode, "ideal"), seq, wall);
    expect_all_fused(run, seq);
    std::size_t fused = 0;
    for (const LinkedScan& s : run.scans) {
      if (!s.fused) continue;
      ++fused;
      EXPECT_GT(s.encode_ms, 0.0) << "scan " << s.scan_id;
      EXPECT_GT(s.decode_ms, 0.0) << "scan " << s.scan_id;
    }
    EXPECT_GT(fused, 10u);
  }
}

// The split's accuracy target at the shipped profiles: on 10 s of simulated data QLIO with l_p =
// 12, l_n = 3, l_z = 2 (each profile's rQrs, byte cap, re-association and host update) tracks
// within 5% of the float central baseline's ATE. Measured here (day01, the sequence's own noise,
// zero compute): Mid-70 0.0245 m against central's 0.0318 m (0.77), OS1-128 0.0085 m against
// 0.0188 m (0.45). Over 10 s the other sequences' single-draw ratios are the noise draw at the
// 1-3 cm level (0.38-1.88 over the twelve sequence-sensor pairs), so they are not asserted; the
// 60 s figures over 160 noise realizations are in bench/README.md.
class TenSecondSplit : public ::testing::TestWithParam<std::string> {};

TEST_P(TenSecondSplit, MatchesTheCentralAteAtTheShippedProfile) {
  const LioProfile profile = load_lio_profile(GetParam());
  const Sequence& seq = sequence(GetParam(), "day01", 10.0);
  auto config = [&](RunMode mode) {
    LinkedRunConfig c = linked_run_config(profile, mode);
    c.link = sim_link::parse_link_spec("ideal");
    c.measured_compute = false;
    return c;
  };
  const LinkedRunConfig qlio_config = config(RunMode::kQlio);
  ASSERT_EQ(qlio_config.quantizer.l_p, 12);
  ASSERT_EQ(qlio_config.quantizer.l_n, 3);
  ASSERT_EQ(qlio_config.quantizer.l_z, 2);
  const LinkedResult central = run_linked(config(RunMode::kCentral), seq);
  const LinkedResult qlio = run_linked(qlio_config, seq);
  expect_all_fused(central, seq);
  expect_all_fused(qlio, seq);
  const auto mc = dataset::evaluate_trajectory(seq.ground_truth, fused_poses(central.scans),
                                               dataset::MetricsConfig{});
  const auto mq = dataset::evaluate_trajectory(seq.ground_truth, fused_poses(qlio.scans),
                                               dataset::MetricsConfig{});
  EXPECT_GE(mq.poses_matched, qlio.scans.size() - 1);
  EXPECT_GT(mq.path_length_m, 20.0);
  EXPECT_LT(mc.ate_trans_m.rmse, 0.005 * mc.path_length_m);
  EXPECT_LE(mq.ate_trans_m.rmse, 1.05 * mc.ate_trans_m.rmse)
      << "qlio " << mq.ate_trans_m.rmse << " m, central " << mc.ate_trans_m.rmse << " m";
  // Rotation is not part of the target; a loose bound, so that a divergence fails.
  EXPECT_LT(mq.ate_rot_deg.rmse, 1.0);
  EXPECT_LT(mc.ate_rot_deg.rmse, 0.2);
  std::cout << GetParam() << " day01: ATE qlio " << mq.ate_trans_m.rmse << " m / "
            << mq.ate_rot_deg.rmse << " deg, central " << mc.ate_trans_m.rmse << " m / "
            << mc.ate_rot_deg.rmse << " deg, ratio " << mq.ate_trans_m.rmse / mc.ate_trans_m.rmse
            << "\n";
}

INSTANTIATE_TEST_SUITE_P(Sensors, TenSecondSplit, ::testing::Values("mcd-livox", "mcd-ouster"),
                         [](const ::testing::TestParamInfo<std::string>& info) {
                           return info.param == "mcd-livox" ? std::string("Mid70")
                                                            : std::string("OS1_128");
                         });

}  // namespace
}  // namespace qlio::pipeline
