#include "coprocessor/coprocessor_node.hpp"

#include <fmt/format.h>

#include <algorithm>
#include <stdexcept>

#include "common/geometry.hpp"
#include "coprocessor/undistort.hpp"
#include "coprocessor/voxel_downsample.hpp"
#include "protocol/codec.hpp"
#include "protocol/quantizer.hpp"

namespace qlio::coprocessor {
namespace {

/// The intra-scan motion of a POSE_RESPONSE: T_prev_k^-1 at t_{k-1}, the host's IMU motion
/// samples, identity at t_k; interpolated between them (and extrapolated before t_{k-1}). Without
/// samples this is the paper's constant-velocity interpolation of dT_k.
IntraScanMotion motion_from_pose_response(const protocol::PoseResponse& pose) {
  IntraScanMotion motion;
  const double dt_s = pose.t_prev.sec_since(pose.t_k);
  if (dt_s < 0.0) motion.push_back({dt_s, pose.T_prev_k.inverse()});
  for (const protocol::MotionSample& s : pose.motion) {
    Eigen::Isometry3d T_end_body = Eigen::Isometry3d::Identity();
    T_end_body.linear() = common::so3_exp(s.rotation_rad.cast<double>());
    T_end_body.translation() = s.translation_m.cast<double>();
    motion.push_back({-1e-6 * s.before_us, T_end_body});
  }
  motion.push_back({0.0, Eigen::Isometry3d::Identity()});
  return motion;
}

/// One association as the rQ stage sees it: bucket key, residual z and the LiDAR-frame point.
struct RqMeasurement {
  uint32_t key = 0;
  double z_m = 0.0;
  Eigen::Vector3d normal_world;
  Eigen::Vector3d p_lidar;
};

/// The rQ vector of a match (paper Sec. III-B): the canonical unit normal with the signed residual,
/// or the residual vector n = z u with z = |n|.
RqMeasurement rq_measurement(const PlaneMatch& match, const protocol::Quantizer& quantizer,
                             protocol::RqMode mode) {
  RqMeasurement m;
  m.p_lidar = match.p_lidar;
  m.normal_world = match.normal_world;
  m.z_m = match.residual_m;
  protocol::canonical_normal(m.normal_world, m.z_m);
  if (mode == protocol::RqMode::kNormal) {
    m.key = quantizer.bucket_key(m.normal_world);
  } else {
    m.key = quantizer.bucket_key(quantizer.residual_in_range(m.z_m) * m.normal_world);
    if (m.z_m < 0.0) m.normal_world = -m.normal_world, m.z_m = -m.z_m;
  }
  return m;
}

/// The residual the host's model of `m` must see at the prior for it to predict the plane's
/// residual at the refined pose exactly. The host predicts z + n_b . (T p_q - T_prior p_q) at a
/// pose T (host/quantized_update.hpp, predicted_residual_change), with the bucket normal n_b and
/// the dequantized point p_q; the plane's residual at T_refined is z + u . (T_refined p -
/// T_prior p). Sent at the prior, the difference of the two terms at T_refined corrects for n_b
/// and p_q over the refined step, where the host's update ends up (kNormal mode: there n_b does
/// not depend on z).
double anchored_residual(const RqMeasurement& m, const protocol::Quantizer& quantizer,
                         const Eigen::Isometry3d& T_world_lidar_prior,
                         const Eigen::Isometry3d& T_world_lidar_refined) {
  const Eigen::Vector3d p_host = quantizer.reconstructed_point(m.p_lidar);
  const Eigen::Vector3d n_host = quantizer.bucket_normal(m.key);
  const double plane_change =
      m.normal_world.dot(T_world_lidar_refined * m.p_lidar - T_world_lidar_prior * m.p_lidar);
  const double host_change =
      n_host.dot(T_world_lidar_refined * p_host - T_world_lidar_prior * p_host);
  return m.z_m + plane_change - host_change;
}

/// The rQ buckets cut to the MEASUREMENTS byte cap by information (budget_select.hpp); the
/// rows are taken at the prior attitude of the LiDAR. The cap is that of the quantized message
/// at the handshake's bit widths in both encodings: the float32 baseline (rQrs-float) sends the
/// very measurements QLIO would, so that the two differ only by the quantization.
std::vector<RqBucket> keep_within_budget(std::vector<RqBucket> buckets,
                                         const std::vector<RqMeasurement>& rq,
                                         const Eigen::Matrix3d& R_world_lidar,
                                         const CoprocessorConfig& config) {
  if (config.budget.max_message_bytes == 0) return buckets;
  protocol::QuantizerParams quantized = config.quantizer;
  quantized.encoding = protocol::MeasurementEncoding::kQuantized;
  std::vector<Eigen::Matrix<double, 6, 1>> rows(rq.size());  // filled for the candidates only
  for (const auto& bucket : buckets) {
    for (const uint32_t i : bucket.members) {
      rows[i] = pose_jacobian(rq[i].normal_world, R_world_lidar * rq[i].p_lidar);
    }
  }
  return select_to_budget(buckets, rows, quantized, config.budget);
}

}  // namespace

std::string_view to_string(AbandonReason reason) {
  switch (reason) {
    case AbandonReason::kNoPoseResponse:
      return "no_pose_response";
    case AbandonReason::kNoStateUpdate:
      return "no_state_update";
    case AbandonReason::kPendingLimit:
      return "pending_limit";
    case AbandonReason::kRunEnded:
      return "run_ended";
  }
  return "unknown";
}

Coprocessor::Coprocessor(const CoprocessorConfig& config, Clock clock)
    : config_(config), clock_(std::move(clock)), map_(config.map), associator_(config.association) {
  protocol::Quantizer validate(config.quantizer);  // throws on bad parameters
  (void)validate;
  if (config.max_pending_scans < 1) {
    throw std::invalid_argument("CoprocessorConfig.max_pending_scans = 0: must be at least 1");
  }
}

Bytes Coprocessor::encode(protocol::Body body, uint32_t scan_id) {
  return protocol::encode(protocol::make_message(std::move(body), seq_++, scan_id),
                          config_.quantizer);
}

Bytes Coprocessor::handshake() {
  return encode(protocol::Handshake{config_.quantizer, config_.session, 0, config_.T_body_lidar,
                                    config_.data_fingerprint},
                0);
}

std::vector<Bytes> Coprocessor::on_scan(const common::LidarScan& scan) {
  if (!linked()) {
    ++scans_before_link_;
    return {};
  }
  PendingScan pending{next_scan_id_++, scan, std::nullopt, false};
  if (config_.mode == FrontEndMode::kScanCodec) return {process_scan_codec(pending)};
  pending_.push_back(std::move(pending));
  std::vector<Bytes> out{encode(protocol::PoseRequest{scan.end}, pending_.back().scan_id)};
  while (pending_.size() > config_.max_pending_scans) {
    abandon_front(
        AbandonReason::kPendingLimit,
        fmt::format("more than {} scans waiting for the host", config_.max_pending_scans));
  }
  for (auto& bytes : advance()) out.push_back(std::move(bytes));
  return out;
}

void Coprocessor::abandon_front(AbandonReason reason, std::string why) {
  const PendingScan& front = pending_.front();
  abandoned_.push_back({front.scan_id, front.scan.end, reason});
  ++scans_abandoned_;
  last_abandoned_ = fmt::format("co-processor: scan {} abandoned ({}): {}", front.scan_id,
                                to_string(reason), why);
  // Its measurements' report and points are never inserted; the next scan's overwrite them.
  if (front.measurements_sent) current_report_.reset();
  pending_.pop_front();
}

void Coprocessor::abandon_pending() {
  while (!pending_.empty()) {
    abandon_front(AbandonReason::kRunEnded, "the run ended while it waited for the host");
  }
}

void Coprocessor::reject(std::string error) {
  ++rejected_messages_;
  last_error_ = std::move(error);
}

std::vector<Bytes> Coprocessor::on_message(std::span<const uint8_t> bytes) {
  auto decoded = protocol::decode(bytes, config_.quantizer);
  if (!decoded.message) {
    reject("co-processor: " + decoded.error);
    return {};
  }
  const protocol::Message& message = *decoded.message;
  if (const auto* ack = std::get_if<protocol::Handshake>(&message.body)) {
    return on_acknowledgement(*ack);
  }
  if (const auto* pose = std::get_if<protocol::PoseResponse>(&message.body)) {
    const auto it = std::find_if(pending_.begin(), pending_.end(), [&](const PendingScan& p) {
      return p.scan_id == message.header.scan_id && p.scan.end == pose->t_k && !p.pose;
    });
    if (it == pending_.end()) {
      if (last_answered_id_ && message.header.scan_id <= *last_answered_id_) {
        // The host answers each request once and in order: a second answer is a second host.
        set_conflict(fmt::format(
            "a second POSE_RESPONSE for scan {} (answered up to scan {}): a second host answers "
            "on this link",
            message.header.scan_id, *last_answered_id_));
      }
      reject(
          fmt::format("co-processor: POSE_RESPONSE for unknown scan {}", message.header.scan_id));
      return {};
    }
    last_answered_id_ = it->scan_id;
    // The host answers in order: it is done with every earlier scan.
    const uint32_t scan_id = it->scan_id;
    while (pending_.front().scan_id != scan_id) {
      const bool sent = pending_.front().measurements_sent;
      abandon_front(sent ? AbandonReason::kNoStateUpdate : AbandonReason::kNoPoseResponse,
                    fmt::format("the host answered scan {} {}", message.header.scan_id,
                                sent ? "before its STATE_UPDATE" : "without answering it"));
    }
    pending_.front().pose = *pose;
    return advance();
  }
  if (const auto* state = std::get_if<protocol::StateUpdate>(&message.body)) {
    if (pending_.empty() || !pending_.front().measurements_sent ||
        pending_.front().scan_id != message.header.scan_id ||
        pending_.front().scan.end != state->t_k) {
      reject(
          fmt::format("co-processor: STATE_UPDATE for unexpected scan {}", message.header.scan_id));
      return {};
    }
    insert_scan(state->T_world_body);
    pending_.pop_front();
    return advance();
  }
  if (std::holds_alternative<protocol::Heartbeat>(message.body)) return {};
  reject(fmt::format("co-processor: unexpected {} from the host",
                     protocol::to_string(message.header.type)));
  return {};
}

void Coprocessor::set_conflict(std::string why) {
  if (conflict_.empty()) conflict_ = "co-processor: " + std::move(why);
}

std::vector<Bytes> Coprocessor::on_acknowledgement(const protocol::Handshake& ack) {
  if (ack.host_session == 0) {
    set_conflict(fmt::format(
        "a HANDSHAKE of co-processor session {:08x} (ours: {:08x}): a second co-processor is on "
        "this link",
        ack.coprocessor_session, config_.session));
    return {};
  }
  if (ack.coprocessor_session != config_.session) {
    set_conflict(fmt::format(
        "the host acknowledged co-processor session {:08x}, not ours ({:08x}): a second "
        "co-processor is on this link",
        ack.coprocessor_session, config_.session));
    return {};
  }
  if (host_session_ && *host_session_ != ack.host_session) {
    set_conflict(fmt::format(
        "two hosts acknowledged the HANDSHAKE (host sessions {:08x} and {:08x}): two hosts are "
        "on this link",
        *host_session_, ack.host_session));
    return {};
  }
  if (!(ack.params == config_.quantizer)) {
    reject("co-processor: the host acknowledged other quantizer parameters");
    return {};
  }
  if (const std::string d = protocol::extrinsic_difference(config_.T_body_lidar, ack.T_body_lidar);
      !d.empty()) {
    set_conflict("the host's T_body_lidar differs from ours " + d +
                 ": the two ends run different profiles");
    return {};
  }
  if (protocol::different_data(config_.data_fingerprint, ack.data_fingerprint)) {
    set_conflict(fmt::format(
        "the host replays other data (fingerprint {:016x}; ours: {:016x}): the two ends were "
        "given different bags or sequences",
        ack.data_fingerprint, config_.data_fingerprint));
    return {};
  }
  host_session_ = ack.host_session;
  return {};
}

std::vector<Bytes> Coprocessor::advance() {
  std::vector<Bytes> out;
  if (!pending_.empty() && pending_.front().pose && !pending_.front().measurements_sent) {
    out.push_back(process_split(pending_.front()));
    pending_.front().measurements_sent = true;
  }
  return out;
}

Bytes Coprocessor::process_split(PendingScan& pending) {
  const protocol::PoseResponse& pose = *pending.pose;
  CoprocessorScanReport report;
  report.scan_id = pending.scan_id;
  report.t_k = pose.t_k;
  report.points_in = pending.scan.points.size();
  const double t0 = now();
  TimedCloud cloud = preprocess(pending.scan, config_.preprocess);
  report.points_preprocessed = cloud.size();
  const double t_pre = now();
  undistort(cloud, motion_from_pose_response(pose), config_.T_body_lidar);
  const double t_undistort = now();
  const TimedCloud down = voxel_downsample(cloud, config_.scan_voxel_m);
  scan_points_.clear();
  for (const auto& point : down) scan_points_.push_back(point.p_lidar);
  report.points_downsampled = scan_points_.size();
  const double t_down = now();

  protocol::Measurements measurements;
  measurements.t_k = pose.t_k;
  double t_assoc = t_down, t_resample = t_down;
  if (map_.point_count() > 0) {
    const Eigen::Isometry3d T_world_body_prior = pose.T_world_body_prev * pose.T_prev_k;
    associator_.reset(scan_points_);
    const Associations associations =
        associate_at_prior(T_world_body_prior, pose.prior_pose_sqrt_cov);
    report.matches = associations.matches.size();
    t_assoc = now();

    const protocol::Quantizer quantizer(config_.quantizer);
    const bool anchor_refined =
        config_.refine.anchor == ResidualAnchor::kRefined && config_.refine.iterations > 0 &&
        config_.quantizer.mode == protocol::RqMode::kNormal &&
        config_.quantizer.encoding == protocol::MeasurementEncoding::kQuantized;
    const Eigen::Isometry3d T_world_lidar_prior = T_world_body_prior * config_.T_body_lidar;
    const Eigen::Isometry3d T_world_lidar_refined =
        associations.T_world_body * config_.T_body_lidar;
    std::vector<RqMeasurement> rq;
    rq.reserve(associations.matches.size());
    for (const auto& match : associations.matches) {
      RqMeasurement m = rq_measurement(match, quantizer, config_.quantizer.mode);
      if (anchor_refined) {
        m.z_m = anchored_residual(m, quantizer, T_world_lidar_prior, T_world_lidar_refined);
      }
      if (!quantizer.accepts_residual(m.z_m)) continue;
      rq.push_back(m);
    }
    report.in_range = rq.size();
    std::vector<uint32_t> keys;
    std::vector<Eigen::Vector3d> points;
    keys.reserve(rq.size());
    points.reserve(rq.size());
    for (const auto& m : rq) keys.push_back(m.key), points.push_back(m.p_lidar);
    const auto buckets =
        keep_within_budget(rq_resample(keys, points, config_.resample, pending.scan_id), rq,
                           (T_world_body_prior * config_.T_body_lidar).linear(), config_);
    t_resample = now();

    uint32_t member_index = 0;  // in stream order, for the residual dither
    for (const auto& bucket : buckets) {
      if (config_.quantizer.encoding == protocol::MeasurementEncoding::kFloat32) {
        for (const uint32_t i : bucket.members) {
          measurements.floats.push_back({rq[i].p_lidar.cast<float>(),
                                         rq[i].normal_world.cast<float>(),
                                         static_cast<float>(rq[i].z_m)});
        }
        continue;
      }
      protocol::MeasurementGroup group;
      group.key = bucket.key;
      for (const uint32_t i : bucket.members) {
        protocol::QuantizedMember member;
        member.z_code =
            quantizer.dithered_residual_code(rq[i].z_m, pending.scan_id, member_index++);
        quantizer.point_codes(rq[i].p_lidar, member.p_code);
        group.members.push_back(member);
      }
      measurements.groups.push_back(std::move(group));
    }
    report.groups = buckets.size();
    report.measurements = protocol::measurement_count(measurements);
  }
  Bytes bytes = encode(std::move(measurements), pending.scan_id);
  const double t_encoded = now();
  report.message_bytes = bytes.size();
  report.times.preprocess_ms = 1e3 * (t_pre - t0);
  report.times.undistort_ms = 1e3 * (t_undistort - t_pre);
  report.times.downsample_ms = 1e3 * (t_down - t_undistort);
  report.times.association_ms = 1e3 * (t_assoc - t_down);
  report.times.resample_ms = 1e3 * (t_resample - t_assoc);
  report.times.encode_ms = 1e3 * (t_encoded - t_resample);
  current_report_ = report;
  return bytes;
}

Coprocessor::Associations Coprocessor::associate_at_prior(
    const Eigen::Isometry3d& T_world_body_prior,
    const std::optional<protocol::Matrix6f>& prior_sqrt_cov) {
  const Eigen::Isometry3d T_world_lidar_prior = T_world_body_prior * config_.T_body_lidar;
  if (config_.refine.iterations <= 0) {
    return {associator_.associate(map_, T_world_lidar_prior, true), T_world_body_prior};
  }
  Associations out;
  out.T_world_body = refine_association_pose(associator_, map_, T_world_body_prior,
                                             config_.T_body_lidar, config_.refine, prior_sqrt_cov);
  out.matches = associator_.associate(map_, out.T_world_body * config_.T_body_lidar, true);
  // The planes are chosen at the refined pose; the residuals are those at the prior, where the
  // host linearizes.
  for (auto& match : out.matches) {
    match.residual_m = match.normal_world.dot(T_world_lidar_prior * match.p_lidar) + match.offset_m;
  }
  return out;
}

void Coprocessor::insert_scan(const Eigen::Isometry3d& T_world_body) {
  const double t0 = now();
  const Eigen::Isometry3f T_world_lidar = (T_world_body * config_.T_body_lidar).cast<float>();
  std::vector<Eigen::Vector3f> p_world;
  p_world.reserve(scan_points_.size());
  for (const auto& p : scan_points_) p_world.push_back(T_world_lidar * p);
  std::size_t inserted = p_world.size();
  if (map_.point_count() == 0) {
    map_.add_points(p_world);
  } else {
    inserted = map_.insert(p_world, associator_.neighbors());
  }
  if (current_report_) {
    current_report_->points_inserted = inserted;
    current_report_->map_points = map_.point_count();
    current_report_->times.map_insert_ms = 1e3 * (now() - t0);
    reports_.push_back(*current_report_);
    current_report_.reset();
  }
}

Bytes Coprocessor::process_scan_codec(PendingScan& pending) {
  CoprocessorScanReport report;
  report.scan_id = pending.scan_id;
  report.t_k = pending.scan.end;
  report.points_in = pending.scan.points.size();
  const double t0 = now();
  const TimedCloud cloud = preprocess(pending.scan, config_.preprocess);
  report.points_preprocessed = cloud.size();
  const double t_pre = now();
  std::vector<protocol::ScanPoint> points;
  points.reserve(cloud.size());
  for (const auto& p : cloud) points.push_back({p.p_lidar, p.t_rel_end_s});
  protocol::ScanData data;
  data.start = pending.scan.start;
  data.end = pending.scan.end;
  data.codec = config_.scan_codec.codec;
  data.payload = protocol::encode_scan(points, config_.scan_codec);
  Bytes bytes = encode(std::move(data), pending.scan_id);
  report.measurements = cloud.size();
  report.message_bytes = bytes.size();
  report.times.preprocess_ms = 1e3 * (t_pre - t0);
  report.times.encode_ms = 1e3 * (now() - t_pre);
  reports_.push_back(report);
  return bytes;
}

std::vector<CoprocessorScanReport> Coprocessor::take_reports() {
  std::vector<CoprocessorScanReport> out;
  out.swap(reports_);
  return out;
}

std::vector<AbandonedScan> Coprocessor::take_abandoned() {
  std::vector<AbandonedScan> out;
  out.swap(abandoned_);
  return out;
}

}  // namespace qlio::coprocessor
