#include "pipeline/central_host.hpp"

#include <fmt/format.h>

#include <cmath>

#include "protocol/codec.hpp"
#include "protocol/scan_codec.hpp"

namespace qlio::pipeline {
namespace {

CentralConfig pass_through(CentralConfig config) {
  config.preprocess.blind_m = 0.0;
  config.preprocess.max_range_m = std::numeric_limits<double>::infinity();
  config.preprocess.point_filter_num = 1;
  return config;
}

/// The decoded points as a LiDAR scan (time offsets from the sweep start).
common::LidarScan to_scan(const protocol::ScanData& data,
                          const std::vector<protocol::ScanPoint>& points) {
  common::LidarScan scan;
  scan.start = data.start;
  scan.end = data.end;
  const double span_s = data.end.sec_since(data.start);
  scan.points.reserve(points.size());
  for (const auto& p : points) {
    common::LidarPoint point;
    point.p_lidar = p.p_m;
    const double offset_s = std::clamp(span_s + p.t_rel_end_s, 0.0, span_s);
    point.offset_ns = static_cast<uint32_t>(std::llround(offset_s * 1e9));
    point.range_mm = static_cast<uint32_t>(std::lround(1e3 * p.p_m.norm()));
    scan.points.push_back(point);
  }
  // Draco may reorder points; the front end wants them by time.
  std::stable_sort(scan.points.begin(), scan.points.end(),
                   [](const auto& a, const auto& b) { return a.offset_ns < b.offset_ns; });
  return scan;
}

}  // namespace

CentralHost::CentralHost(const CentralConfig& config, StageClock clock)
    : clock_(clock), T_body_lidar_(config.T_body_lidar), odometry_(pass_through(config), clock) {}

std::vector<Bytes> CentralHost::on_imu(const common::ImuSample& sample) {
  imu_.push_back(sample);
  // A fed scan completes with the first IMU sample after its end.
  if (!in_flight_.empty()) feed_until(in_flight_.back().scan.pose.stamp);
  return {};
}

void CentralHost::feed_until(common::Stamp t) {
  bool fed_past = false;
  while (!imu_.empty() && !fed_past) {
    fed_past = imu_.front().stamp > t;
    collect(odometry_.add(imu_.front()));
    imu_.pop_front();
  }
  // A scan that did not complete with the sample after its end was dropped by the odometry
  // (before the IMU initialization, or late).
  if (fed_past) {
    while (!in_flight_.empty() && in_flight_.front().scan.pose.stamp <= t) in_flight_.pop_front();
  }
}

void CentralHost::collect(std::vector<ScanReport> reports) {
  for (auto& report : reports) {
    while (!in_flight_.empty() && in_flight_.front().scan.pose.stamp < report.pose.stamp) {
      in_flight_.pop_front();  // dropped by the odometry (before init or late)
    }
    if (in_flight_.empty()) continue;
    CentralHostReport done = in_flight_.front();
    in_flight_.pop_front();
    done.scan = std::move(report);
    reports_.push_back(std::move(done));
  }
}

std::vector<Bytes> CentralHost::on_message(std::span<const uint8_t> bytes) {
  const double t0 = clock_ ? clock_() : 0.0;
  auto decoded = protocol::decode(bytes, params_);
  if (!decoded.message) {
    ++rejected_messages_;
    last_error_ = "host: " + decoded.error;
    return {};
  }
  const protocol::Message& message = *decoded.message;
  if (const auto* handshake = std::get_if<protocol::Handshake>(&message.body)) {
    params_ = handshake->params;
    // In-process: one source feeds both ends, so the co-processor's fingerprint is ours.
    const protocol::Handshake ack =
        protocol::acknowledgement(*handshake, kSession, T_body_lidar_, handshake->data_fingerprint);
    return {protocol::encode(protocol::make_message(ack, seq_++, 0), params_)};
  }
  const auto* data = std::get_if<protocol::ScanData>(&message.body);
  if (!data) {
    ++rejected_messages_;
    last_error_ = fmt::format("host: unexpected {} in a central mode",
                              protocol::to_string(message.header.type));
    return {};
  }
  const auto points = protocol::decode_scan(data->payload, data->codec);
  if (!points.ok()) {
    ++rejected_messages_;
    last_error_ = "host: SCAN_DATA: " + points.error;
    return {};
  }
  CentralHostReport report;
  report.scan_id = message.header.scan_id;
  report.message_bytes = bytes.size();
  report.points = points.points.size();
  const common::LidarScan scan = to_scan(*data, points.points);
  report.decode_ms = 1e3 * ((clock_ ? clock_() : 0.0) - t0);
  report.scan.pose.stamp = scan.end;  // placeholder until fused
  // Everything up to the scan end goes in first, then the scan, then the sample after its end.
  while (!imu_.empty() && imu_.front().stamp <= scan.end) {
    collect(odometry_.add(imu_.front()));
    imu_.pop_front();
  }
  in_flight_.push_back(report);
  collect(odometry_.add(scan));
  if (!imu_.empty()) feed_until(scan.end);
  return {};
}

void CentralHost::finish() {
  feed_until(common::Stamp::from_ns(std::numeric_limits<int64_t>::max()));
  collect(odometry_.finish());
}

std::vector<CentralHostReport> CentralHost::take_reports() {
  std::vector<CentralHostReport> out;
  out.swap(reports_);
  return out;
}

}  // namespace qlio::pipeline
