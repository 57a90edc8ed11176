#include "host/host_node.hpp"

#include <fmt/format.h>

#include <cmath>
#include <stdexcept>

#include "common/geometry.hpp"
#include "protocol/codec.hpp"
#include "protocol/quantizer.hpp"

namespace qlio::host {

std::vector<QuantizedResidual> dequantize_measurements(const protocol::Measurements& measurements,
                                                       const protocol::QuantizerParams& params,
                                                       const Eigen::Isometry3d& T_body_lidar,
                                                       uint32_t scan_id) {
  std::vector<QuantizedResidual> residuals;
  for (const auto& m : measurements.floats) {
    const double z = m.residual_m;
    residuals.push_back({T_body_lidar * m.p_lidar.cast<double>(),
                         m.normal_world.cast<double>().normalized(), z, z});
  }
  if (measurements.groups.empty()) return residuals;
  const protocol::Quantizer quantizer(params);
  for (const auto& group : measurements.groups) {
    const Eigen::Vector3d normal = quantizer.bucket_normal(group.key);
    for (const auto& member : group.members) {
      const Eigen::Vector3d p_lidar = quantizer.point_vector(member.p_code);
      const auto interval = quantizer.dithered_residual_interval(
          member.z_code, scan_id, static_cast<uint32_t>(residuals.size()));
      residuals.push_back({T_body_lidar * p_lidar, normal, interval.lo_m, interval.hi_m});
    }
  }
  return residuals;
}

std::optional<protocol::Matrix6f> pose_sqrt_cov(const Belief& belief) {
  static_assert(kRot == kPos + 3, "the pose block is [dp, dtheta]");
  const Eigen::LLT<Matrix6d> llt(belief.P.block<6, 6>(kPos, kPos));
  if (llt.info() != Eigen::Success) return std::nullopt;
  const protocol::Matrix6f L = llt.matrixL().toDenseMatrix().cast<float>();
  if (!L.allFinite() || !(L.diagonal().array() > 0.0f).all()) return std::nullopt;
  return L;
}

HostNode::HostNode(const HostNodeConfig& config, Clock clock)
    : config_(config), clock_(std::move(clock)), filter_(config.estimator) {
  if (!(config.measurement_timeout_s > 0.0) || !std::isfinite(config.measurement_timeout_s)) {
    throw std::invalid_argument(
        fmt::format("HostNodeConfig.measurement_timeout_s = {}: must be a finite number > 0 [s]",
                    config.measurement_timeout_s));
  }
  if (config.session == 0) {
    throw std::invalid_argument(
        "HostNodeConfig.session = 0: must be nonzero (0 marks a co-processor's HANDSHAKE)");
  }
  if (config.motion_samples < 0 ||
      config.motion_samples > static_cast<int>(protocol::kMaxMotionSamples)) {
    throw std::invalid_argument(
        fmt::format("HostNodeConfig.motion_samples = {}: must be in [0, {}]", config.motion_samples,
                    protocol::kMaxMotionSamples));
  }
}

std::vector<protocol::MotionSample> HostNode::motion_samples(
    const protocol::PoseResponse& response, const Eigen::Isometry3d& T_world_body_k) const {
  std::vector<protocol::MotionSample> samples;
  const int64_t span_us = (response.t_k.ns - response.t_prev.ns) / 1000;
  const int n = config_.motion_samples;
  if (span_us <= n) return samples;  // no room for n distinct whole-microsecond offsets
  const Eigen::Isometry3d T_k_world = T_world_body_k.inverse();
  for (int j = n; j >= 1; --j) {  // oldest first
    protocol::MotionSample s;
    s.before_us = static_cast<uint32_t>(span_us * j / (n + 1));
    const auto T_world_body =
        filter_.history().pose_at(common::Stamp{response.t_k.ns - int64_t{s.before_us} * 1000});
    if (!T_world_body) continue;
    const Eigen::Isometry3d T_k_body = T_k_world * *T_world_body;
    s.rotation_rad = common::so3_log(T_k_body.linear()).cast<float>();
    s.translation_m = T_k_body.translation().cast<float>();
    samples.push_back(s);
  }
  return samples;
}

Bytes HostNode::encode(protocol::Body body, uint32_t scan_id) {
  return protocol::encode(protocol::make_message(std::move(body), seq_++, scan_id),
                          handshake_ ? handshake_->params : protocol::QuantizerParams{});
}

void HostNode::reject(std::string error) {
  ++rejected_messages_;
  last_error_ = std::move(error);
}

bool HostNode::past_deadline(common::Stamp t_k) const {
  return filter_.live_stamp().sec_since(t_k) > config_.measurement_timeout_s;
}

void HostNode::time_out(const Request& request, bool answered) {
  ++scans_timed_out_;
  last_timed_out_id_ = request.scan_id;
  last_timeout_ = fmt::format(
      "host: scan {} given up: {} by {:.3f} s of IMU past its end (measurement_timeout_s {})",
      request.scan_id, answered ? "no MEASUREMENTS" : "its turn came",
      filter_.live_stamp().sec_since(request.t_k), config_.measurement_timeout_s);
}

std::vector<Bytes> HostNode::on_imu(const common::ImuSample& sample) {
  filter_.add_imu(sample);
  return answer_ready();
}

std::vector<Bytes> HostNode::answer_ready() {
  std::vector<Bytes> out;
  if (!filter_.initialized() || !conflict_.empty()) return out;
  if (handshake_ && !acked_) {
    out.push_back(acknowledgement());
    acked_ = true;
  }
  if (awaiting_ && past_deadline(awaiting_->t_k)) {
    time_out(*awaiting_, true);
    awaiting_.reset();
  }
  while (!awaiting_ && !requests_.empty()) {
    const Request request = requests_.front();
    const std::optional<Belief> prior = filter_.prior_at(request.t_k);
    if (!prior && request.t_k > filter_.live_stamp()) break;  // the IMU has not reached t_k yet
    requests_.pop_front();
    if (past_deadline(request.t_k)) {  // its MEASUREMENTS would time out at once
      time_out(request, false);
      continue;
    }
    protocol::PoseResponse response;
    response.t_k = request.t_k;
    // A request older than the filter can update (before its last update or its IMU window) is
    // answered from the pose database, so the co-processor goes on; its measurements will be
    // refused and counted.
    const Eigen::Isometry3d T_world_body_k =
        prior ? prior->x.T_world_body()
              : filter_.history().pose_at(request.t_k).value_or(filter_.live().x.T_world_body());
    if (last_posterior_ && last_posterior_->stamp < request.t_k) {
      response.t_prev = last_posterior_->stamp;
      response.T_world_body_prev = last_posterior_->T_world_body;
      response.T_prev_k = last_posterior_->T_world_body.inverse() * T_world_body_k;
    } else {
      response.t_prev = request.t_k;
      response.T_world_body_prev = T_world_body_k;
    }
    response.motion = motion_samples(response, T_world_body_k);
    if (prior && config_.send_prior_spread) response.prior_pose_sqrt_cov = pose_sqrt_cov(*prior);
    out.push_back(encode(response, request.scan_id));
    awaiting_ = request;
    awaiting_->T_world_body_prior = T_world_body_k;
  }
  return out;
}

std::vector<Bytes> HostNode::on_message(std::span<const uint8_t> bytes) {
  const double t0 = now();
  auto decoded =
      protocol::decode(bytes, handshake_ ? handshake_->params : protocol::QuantizerParams{});
  const double decode_s = now() - t0;
  if (!decoded.message) {
    reject("host: " + decoded.error);
    return {};
  }
  const protocol::Message& message = *decoded.message;
  if (!conflict_.empty()) return {};
  if (const auto* handshake = std::get_if<protocol::Handshake>(&message.body)) {
    return on_handshake(*handshake);
  }
  if (!handshake_) {
    reject(fmt::format("host: {} before the handshake", protocol::to_string(message.header.type)));
    return {};
  }
  if (const auto* request = std::get_if<protocol::PoseRequest>(&message.body)) {
    requests_.push_back({message.header.scan_id, request->t_k});
    return answer_ready();
  }
  if (std::holds_alternative<protocol::Measurements>(message.body)) {
    std::vector<Bytes> out{apply_measurements(message, bytes.size(), decode_s)};
    if (out.front().empty()) out.clear();
    for (auto& b : answer_ready()) out.push_back(std::move(b));
    return out;
  }
  if (std::holds_alternative<protocol::Heartbeat>(message.body)) return {};
  reject(fmt::format("host: unexpected {} from the co-processor",
                     protocol::to_string(message.header.type)));
  return {};
}

std::vector<Bytes> HostNode::on_handshake(const protocol::Handshake& handshake) {
  if (handshake.host_session != 0) {
    conflict_ = fmt::format(
        "host: another host's acknowledgement (host session {:08x}; ours: {:08x}) is on this link: "
        "two hosts on one link",
        handshake.host_session, config_.session);
    return {};
  }
  if (handshake_ && handshake_->coprocessor_session != handshake.coprocessor_session) {
    conflict_ = fmt::format(
        "host: a HANDSHAKE of co-processor session {:08x} while session {:08x} runs: two "
        "co-processors on one link, or the co-processor restarted (restart the host with it)",
        handshake.coprocessor_session, handshake_->coprocessor_session);
    return {};
  }
  handshake_ = handshake;
  acked_ = false;
  if (const std::string d =
          protocol::extrinsic_difference(config_.T_body_lidar, handshake.T_body_lidar);
      !d.empty()) {
    conflict_ = "host: the co-processor's T_body_lidar differs from this host's " + d +
                ": the two ends run different profiles";
  } else if (protocol::different_data(config_.data_fingerprint, handshake.data_fingerprint)) {
    conflict_ = fmt::format(
        "host: the co-processor replays other data (fingerprint {:016x}; this host's: {:016x}): "
        "the two ends were given different bags or sequences",
        handshake.data_fingerprint, config_.data_fingerprint);
  }
  if (!conflict_.empty()) {
    // Acknowledged all the same (with this host's extrinsic and fingerprint), so that the
    // co-processor names the difference too instead of waiting for an answer.
    acked_ = true;
    return {acknowledgement()};
  }
  return answer_ready();
}

Bytes HostNode::acknowledgement() {
  return encode(protocol::acknowledgement(*handshake_, config_.session, config_.T_body_lidar,
                                          config_.data_fingerprint),
                0);
}

Bytes HostNode::apply_measurements(const protocol::Message& message, std::size_t bytes,
                                   double decode_s) {
  const auto& measurements = std::get<protocol::Measurements>(message.body);
  if (!awaiting_ || awaiting_->scan_id != message.header.scan_id ||
      awaiting_->t_k != measurements.t_k) {
    const bool timed_out = last_timed_out_id_ == message.header.scan_id;
    reject(fmt::format("host: MEASUREMENTS for unexpected scan {}{}", message.header.scan_id,
                       timed_out ? " (given up: measurement_timeout_s)" : ""));
    return {};
  }
  HostScanReport report;
  report.scan_id = message.header.scan_id;
  report.t_k = measurements.t_k;
  report.message_bytes = bytes;
  report.groups = measurements.groups.size();
  const double t0 = now();
  const auto residuals = dequantize_measurements(measurements, handshake_->params,
                                                 config_.T_body_lidar, message.header.scan_id);
  report.measurements = residuals.size();
  const double t_dequantized = now();
  QuantizedUpdateConfig update = config_.update;
  if (!measurements.floats.empty()) update.method = QuantizedUpdateMethod::kGaussian;
  UpdateResult result;
  try {
    result = filter_.update_at(measurements.t_k, [&](Belief& belief) {
      return quantized_update(belief, residuals, update);
    });
  } catch (const std::exception& e) {
    // Too late for the IMU buffer (or a bad measurement): the scan is not fused, and the
    // co-processor inserts it with the pose it associated at, so that the pipeline goes on.
    reject(fmt::format("host: scan {} not fused: {}", message.header.scan_id, e.what()));
    const Eigen::Isometry3d T_prior = awaiting_->T_world_body_prior;
    awaiting_.reset();
    return encode(protocol::StateUpdate{measurements.t_k, T_prior}, message.header.scan_id);
  }
  report.decode_ms = 1e3 * (decode_s + t_dequantized - t0);  // message decode + dequantization
  report.update_ms = 1e3 * (now() - t_dequantized);
  report.applied = result.applied;
  report.iterations = result.iterations;
  const Eigen::Isometry3d T_world_body = filter_.posterior_pose(measurements.t_k);
  report.pose = {measurements.t_k, T_world_body};
  last_posterior_ = report.pose;
  awaiting_.reset();
  reports_.push_back(report);
  return encode(protocol::StateUpdate{measurements.t_k, T_world_body}, message.header.scan_id);
}

std::vector<HostScanReport> HostNode::take_reports() {
  std::vector<HostScanReport> out;
  out.swap(reports_);
  return out;
}

}  // namespace qlio::host
