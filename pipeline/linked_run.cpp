#include "pipeline/linked_run.hpp"

#include <fmt/format.h>

#include <algorithm>
#include <limits>
#include <optional>
#include <stdexcept>

#include "common/error.hpp"
#include "protocol/codec.hpp"

namespace qlio::pipeline {
namespace {

constexpr RunMode kModes[] = {RunMode::kCentral, RunMode::kQlio, RunMode::kRqrs, RunMode::kInt8,
                              RunMode::kDraco};

/// The header of a message a node produced (the nodes only send valid ones).
protocol::Header header_of(const coprocessor::Bytes& bytes) {
  return protocol::decode_header(bytes).value_or(protocol::Header{});
}

bool carries_scan(protocol::MessageType type) {
  return type == protocol::MessageType::kMeasurements || type == protocol::MessageType::kScanData;
}

double sum(const coprocessor::CoprocessorTimes& t) {
  return t.preprocess_ms + t.undistort_ms + t.downsample_ms + t.association_ms + t.resample_ms +
         t.encode_ms + t.map_insert_ms;
}

}  // namespace

std::string_view to_string(RunMode mode) {
  switch (mode) {
    case RunMode::kCentral:
      return "central";
    case RunMode::kQlio:
      return "qlio";
    case RunMode::kRqrs:
      return "rqrs";
    case RunMode::kInt8:
      return "int8";
    case RunMode::kDraco:
      return "draco";
  }
  return "unknown";
}

RunMode parse_run_mode(std::string_view name) {
  for (const RunMode mode : kModes) {
    if (to_string(mode) == name) return mode;
  }
  throw common::InputError(
      fmt::format("--mode '{}': expected one of central, qlio, rqrs, int8, draco", name));
}

bool is_split(RunMode mode) { return mode == RunMode::kQlio || mode == RunMode::kRqrs; }

LinkedRunConfig linked_run_config(const LioProfile& profile, RunMode mode) {
  LinkedRunConfig c;
  c.mode = mode;
  c.lio = profile.central;
  c.quantizer = profile.quantizer;
  c.resample = profile.resample;
  c.refine = profile.refine;
  c.budget = profile.budget;
  c.motion_samples = profile.motion_samples;
  c.prior_spread = profile.prior_spread;
  c.host_point_var_m2 = profile.host_point_var_m2;
  c.host_acc_cov = profile.host_acc_cov;
  c.update.method = profile.update_method;
  c.coprocessor_plane_threshold_m = profile.coprocessor_plane_threshold_m;
  return c;
}

coprocessor::CoprocessorConfig coprocessor_node_config(const LinkedRunConfig& c) {
  coprocessor::CoprocessorConfig cop;
  cop.mode =
      is_split(c.mode) ? coprocessor::FrontEndMode::kSplit : coprocessor::FrontEndMode::kScanCodec;
  cop.preprocess = c.lio.preprocess;
  cop.scan_voxel_m = c.lio.scan_voxel_m;
  cop.map = c.lio.map;
  cop.association = c.lio.association;
  if (is_split(c.mode) && c.coprocessor_plane_threshold_m > 0.0) {
    cop.association.plane_threshold_m = c.coprocessor_plane_threshold_m;
  }
  cop.T_body_lidar = c.lio.T_body_lidar;
  cop.quantizer = c.quantizer;
  cop.quantizer.encoding = c.mode == RunMode::kRqrs ? protocol::MeasurementEncoding::kFloat32
                                                    : protocol::MeasurementEncoding::kQuantized;
  cop.resample = c.resample;
  cop.refine = c.refine;
  cop.budget = c.budget;
  if (c.mode == RunMode::kRqrs) cop.resample.enabled = true;
  cop.scan_codec = c.scan_codec;
  cop.scan_codec.codec = c.mode == RunMode::kInt8    ? protocol::ScanCodec::kInt8MinMax
                         : c.mode == RunMode::kDraco ? protocol::ScanCodec::kDraco
                                                     : protocol::ScanCodec::kFloat32;
  return cop;
}

host::HostNodeConfig host_node_config(const LinkedRunConfig& c) {
  host::HostNodeConfig host;
  host.estimator = c.lio.estimator;
  if (c.host_acc_cov > 0.0) host.estimator.noise.acc_cov = c.host_acc_cov;
  host.update = c.update;
  host.update.sigma2_m2 =
      c.host_point_var_m2 > 0.0 ? c.host_point_var_m2 : c.lio.laser_point_var_m2;
  host.T_body_lidar = c.lio.T_body_lidar;
  host.motion_samples = c.motion_samples;
  host.send_prior_spread = c.prior_spread;
  return host;
}

LinkedRun::LinkedRun(const LinkedRunConfig& config, StageClock wall_clock)
    : config_(config), wall_(std::move(wall_clock)), link_(config.link) {
  coprocessor_ =
      std::make_unique<coprocessor::Coprocessor>(coprocessor_node_config(config_), wall_);
  if (is_split(config_.mode)) {
    split_host_ = std::make_unique<host::HostNode>(host_node_config(config_), wall_);
  } else {
    central_host_ = std::make_unique<CentralHost>(config_.lio, wall_);
  }
}

template <typename Work>
void LinkedRun::run_on(Side side, double t_arrival_s, Work&& work) {
  double& busy = busy_until_s_[side == Side::kHost];
  const double start_s = std::max(t_arrival_s, busy);
  const double w0 = wall_ ? wall_() : 0.0;
  std::vector<coprocessor::Bytes> out = work();
  const double work_s = config_.measured_compute && wall_ ? wall_() - w0 : 0.0;
  const double done_s = start_s + work_s;
  busy = done_s;
  if (side == Side::kCoprocessor) {
    for (const auto& bytes : out) {
      const protocol::Header h = header_of(bytes);
      Timeline& timeline = timelines_[h.scan_id];
      if (h.type == protocol::MessageType::kPoseRequest ||
          h.type == protocol::MessageType::kScanData) {
        timeline.t_k_s = t_arrival_s;  // sent on the scan's arrival
      }
      if (carries_scan(h.type)) timeline.ready_s = done_s;
    }
  }
  collect_reports(done_s);
  send(side, done_s, std::move(out));
}

void LinkedRun::send(Side from, double t_ready_s, std::vector<coprocessor::Bytes> messages) {
  const auto end = from == Side::kHost ? sim_link::End::kHost : sim_link::End::kCoprocessor;
  for (auto& bytes : messages) {
    // Ready when the work ended, which may be after what the link has run to: it starts then.
    const uint64_t tag = next_tag_++;
    link_.submit(end, bytes.size(), t_ready_s, tag);
    in_flight_.emplace(tag, InFlight{from, std::move(bytes)});
  }
}

void LinkedRun::deliver_until(double t_s) {
  while (const std::optional<double> next_s = link_.next_event_s()) {
    if (*next_s > t_s) break;
    for (const sim_link::Delivery& d : link_.advance_to(*next_s)) handle_delivery(d);
  }
}

void LinkedRun::handle_delivery(const sim_link::Delivery& d) {
  const auto it = in_flight_.find(d.tag);
  if (it == in_flight_.end()) throw std::logic_error("LinkedRun: a delivery of no message sent");
  InFlight message = std::move(it->second);
  in_flight_.erase(it);
  ++totals_.messages;
  totals_.message_bytes += message.bytes.size();
  totals_.wire_bits += d.wire_bits;
  totals_.frames += d.frames;
  totals_.error_frames += d.error_frames;
  const protocol::Header h = header_of(message.bytes);
  if (d.lost) {  // the receiver dropped it (a lost or corrupted frame): it never arrives
    ++totals_.messages_lost;
    lost_.push_back({h.type, h.scan_id});
    return;
  }
  // A scan's timeline lives from its POSE_REQUEST until take_scans reports it. MEASUREMENTS
  // that arrive after that (the host had timed the scan out, and the co-processor abandoned it)
  // are counted in the totals only, not made into a second scan.
  if (message.from == Side::kCoprocessor && carries_scan(h.type) &&
      timelines_.contains(h.scan_id)) {
    LinkedScan& scan = scans_[h.scan_id];
    scan.scan_id = h.scan_id;
    scan.wire_bits = d.wire_bits;
    scan.frames = d.frames;
    scan.link_s = d.t_delivered_s - d.t_ready_s;
    timelines_[h.scan_id].delivered_s = d.t_delivered_s;
  }
  now_s_ = std::max(now_s_, d.t_delivered_s);
  if (message.from == Side::kHost) {
    run_on(Side::kCoprocessor, d.t_delivered_s,
           [&] { return coprocessor_->on_message(message.bytes); });
  } else if (split_host_) {
    run_on(Side::kHost, d.t_delivered_s, [&] { return split_host_->on_message(message.bytes); });
  } else {
    run_on(Side::kHost, d.t_delivered_s, [&] { return central_host_->on_message(message.bytes); });
  }
}

void LinkedRun::add(const common::SensorEvent& event) {
  const common::Stamp t = common::available_at(event);
  if (!started_) {
    started_ = true;
    t0_ns_ = t.ns;
    send(Side::kCoprocessor, 0.0, {coprocessor_->handshake()});
  }
  const double t_s = seconds(t);
  deliver_until(t_s);
  now_s_ = std::max(now_s_, t_s);
  if (const auto* imu = std::get_if<common::ImuSample>(&event)) {
    if (split_host_) {
      run_on(Side::kHost, t_s, [&] { return split_host_->on_imu(*imu); });
    } else {
      run_on(Side::kHost, t_s, [&] { return central_host_->on_imu(*imu); });
    }
  } else {
    const auto& scan = std::get<common::LidarScan>(event);
    run_on(Side::kCoprocessor, t_s, [&] { return coprocessor_->on_scan(scan); });
  }
}

void LinkedRun::finish() {
  deliver_until(std::numeric_limits<double>::infinity());  // the link drains
  if (split_host_) {
    // What still waits for the host now never gets an answer: every scan ends mapped or
    // abandoned.
    coprocessor_->abandon_pending();
    collect_reports(busy_until_s_[0]);
  }
  if (central_host_) {
    run_on(Side::kHost, busy_until_s_[1], [&] {
      central_host_->finish();
      return std::vector<coprocessor::Bytes>{};
    });
  }
  next_complete_ = std::numeric_limits<uint32_t>::max();  // everything left is complete
}

void LinkedRun::collect_reports(double done_s) {
  for (const auto& r : coprocessor_->take_reports()) {
    timelines_[r.scan_id].cop_done_s = done_s;
    LinkedScan& scan = scans_[r.scan_id];
    scan.scan_id = r.scan_id;
    scan.t_k = r.t_k;
    scan.points_in = r.points_in;
    scan.points_preprocessed = r.points_preprocessed;
    scan.points_downsampled = r.points_downsampled;
    scan.matches = r.matches;
    scan.in_range = r.in_range;
    scan.measurements = r.measurements;
    if (!is_split(config_.mode)) scan.points_sent = r.measurements;  // the points in SCAN_DATA
    scan.groups = r.groups;
    scan.message_bytes = r.message_bytes;
    scan.encode_ms = r.times.encode_ms;
    scan.map_insert_ms = r.times.map_insert_ms;
    scan.coprocessor_ms = sum(r.times);
  }
  for (const auto& a : coprocessor_->take_abandoned()) {
    timelines_[a.scan_id].cop_done_s = done_s;  // the co-processor is done with it
    LinkedScan& scan = scans_[a.scan_id];
    scan.scan_id = a.scan_id;
    scan.t_k = a.t_k;
    scan.abandoned = std::string(coprocessor::to_string(a.reason));
  }
  if (split_host_) {
    for (const auto& r : split_host_->take_reports()) {
      timelines_[r.scan_id].host_done_s = done_s;
      LinkedScan& scan = scans_[r.scan_id];
      scan.scan_id = r.scan_id;  // also when its STATE_UPDATE was lost
      scan.t_k = r.t_k;
      scan.fused = true;
      scan.pose = r.pose;
      scan.iterations = r.iterations;
      scan.decode_ms = r.decode_ms;
      scan.update_ms = r.update_ms;
      scan.host_ms = r.decode_ms + r.update_ms;
    }
  } else {
    for (const auto& r : central_host_->take_reports()) {
      timelines_[r.scan_id].host_done_s = done_s;
      LinkedScan& scan = scans_[r.scan_id];
      scan.fused = true;
      scan.pose = r.scan.pose;
      scan.iterations = r.scan.iterations;
      scan.decode_ms = r.decode_ms;
      scan.update_ms = r.scan.times.solve_ms;
      scan.host_ms = r.decode_ms + r.scan.times.total_ms;
      scan.points_downsampled = r.scan.points_downsampled;
      scan.matches = r.scan.points_used;
      scan.measurements = r.scan.points_used;  // what the estimator used (paper Table II avg.num)
    }
  }
}

std::vector<LinkedScan> LinkedRun::take_scans() {
  std::vector<LinkedScan> out;
  for (auto it = scans_.begin(); it != scans_.end();) {
    const Timeline& timeline = timelines_[it->first];
    // Split: the co-processor inserted the scan, so the host has answered it (fused, or refused
    // and counted).
    const bool done = is_split(config_.mode) ? timeline.cop_done_s >= 0 : it->second.fused;
    if (!done && next_complete_ != std::numeric_limits<uint32_t>::max()) break;
    LinkedScan scan = it->second;
    if (scan.fused) scan.latency_s = timeline.host_done_s - timeline.t_k_s;
    if (is_split(config_.mode) && timeline.cop_done_s >= 0) {
      scan.cycle_s = timeline.cop_done_s - timeline.t_k_s;
    }
    out.push_back(std::move(scan));
    timelines_.erase(it->first);
    it = scans_.erase(it);
  }
  return out;
}

int64_t LinkedRun::scans_dropped() const {
  int64_t dropped = coprocessor_->scans_before_link();
  if (central_host_) {
    dropped +=
        central_host_->odometry().scans_before_init() + central_host_->odometry().scans_late();
  }
  return dropped;
}

int64_t LinkedRun::rejected_messages() const {
  return coprocessor_->rejected_messages() +
         (split_host_ ? split_host_->rejected_messages() : central_host_->rejected_messages());
}

int64_t LinkedRun::scans_abandoned() const { return coprocessor_->scans_abandoned(); }

int64_t LinkedRun::scans_timed_out() const {
  return split_host_ ? split_host_->scans_timed_out() : 0;
}

std::string LinkedRun::last_error() const {
  if (!coprocessor_->last_error().empty()) return coprocessor_->last_error();
  return split_host_ ? split_host_->last_error() : central_host_->last_error();
}

}  // namespace qlio::pipeline
