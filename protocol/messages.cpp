#include "protocol/messages.hpp"

#include <fmt/format.h>

#include <cmath>
#include <numbers>
#include <type_traits>

namespace qlio::protocol {

std::string_view to_string(RqMode mode) {
  for (const auto& [name, value] : kRqModeNames) {
    if (value == mode) return name;
  }
  return "unknown";
}

std::string_view to_string(MessageType type) {
  switch (type) {
    case MessageType::kHandshake:
      return "HANDSHAKE";
    case MessageType::kPoseRequest:
      return "POSE_REQUEST";
    case MessageType::kPoseResponse:
      return "POSE_RESPONSE";
    case MessageType::kMeasurements:
      return "MEASUREMENTS";
    case MessageType::kStateUpdate:
      return "STATE_UPDATE";
    case MessageType::kHeartbeat:
      return "HEARTBEAT";
    case MessageType::kScanData:
      return "SCAN_DATA";
    case MessageType::kEnd:
      return "END";
  }
  return "UNKNOWN";
}

std::string_view to_string(ScanCodec codec) {
  switch (codec) {
    case ScanCodec::kFloat32:
      return "float32";
    case ScanCodec::kInt8MinMax:
      return "int8";
    case ScanCodec::kDraco:
      return "draco";
  }
  return "unknown";
}

std::string extrinsic_difference(const Eigen::Isometry3d& ours, const Eigen::Isometry3d& theirs) {
  constexpr double kExtrinsicTolerance = 1e-9;
  const double dt_m = (ours.translation() - theirs.translation()).norm();
  const double dr_rad = Eigen::AngleAxisd(ours.linear().transpose() * theirs.linear()).angle();
  if (dt_m <= kExtrinsicTolerance && dr_rad <= kExtrinsicTolerance) return {};
  return fmt::format("by {:.3g} mm and {:.3g} deg", 1e3 * dt_m, dr_rad * 180.0 / std::numbers::pi);
}

Handshake acknowledgement(const Handshake& received, uint32_t host_session,
                          const Eigen::Isometry3d& T_body_lidar, uint64_t data_fingerprint) {
  Handshake ack = received;
  ack.host_session = host_session;
  ack.T_body_lidar = T_body_lidar;
  ack.data_fingerprint = data_fingerprint;
  return ack;
}

bool different_data(uint64_t ours, uint64_t theirs) {
  return ours != 0 && theirs != 0 && ours != theirs;
}

MessageType type_of(const Body& body) {
  return std::visit(
      [](const auto& b) {
        using T = std::decay_t<decltype(b)>;
        if constexpr (std::is_same_v<T, Handshake>) return MessageType::kHandshake;
        if constexpr (std::is_same_v<T, PoseRequest>) return MessageType::kPoseRequest;
        if constexpr (std::is_same_v<T, PoseResponse>) return MessageType::kPoseResponse;
        if constexpr (std::is_same_v<T, Measurements>) return MessageType::kMeasurements;
        if constexpr (std::is_same_v<T, StateUpdate>) return MessageType::kStateUpdate;
        if constexpr (std::is_same_v<T, Heartbeat>) return MessageType::kHeartbeat;
        if constexpr (std::is_same_v<T, ScanData>) return MessageType::kScanData;
        if constexpr (std::is_same_v<T, End>) return MessageType::kEnd;
      },
      body);
}

Message make_message(Body body, uint16_t seq, uint32_t scan_id) {
  Message message;
  message.header.type = type_of(body);
  message.header.seq = seq;
  message.header.scan_id = scan_id;
  message.body = std::move(body);
  return message;
}

}  // namespace qlio::protocol
