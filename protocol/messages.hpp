#pragma once

#include <Eigen/Geometry>
#include <array>
#include <cstddef>
#include <cstdint>
#include <optional>
#include <string>
#include <string_view>
#include <utility>
#include <variant>
#include <vector>

#include "common/stamp.hpp"

namespace qlio::protocol {

/// The QLIO wire protocol between the co-processor and the host (bit layout: protocol/README.md).
inline constexpr uint8_t kProtocolVersion = 7;  ///< 2: POSE_RESPONSE carries intra-scan motion;
                                                ///< 3: HANDSHAKE carries the residual gate;
                                                ///< 4: POSE_RESPONSE carries the prior's spread;
                                                ///< 5: HANDSHAKE carries the residual dither;
                                                ///< 6: HANDSHAKE carries the sessions and the
                                                ///< LiDAR extrinsic; END;
                                                ///< 7: HANDSHAKE carries the data fingerprint

enum class MessageType : uint8_t {
  kHandshake = 1,
  kPoseRequest = 2,
  kPoseResponse = 3,
  kMeasurements = 4,
  kStateUpdate = 5,
  kHeartbeat = 6,
  kScanData = 7,  ///< a whole (compressed) scan, for the centralized baselines
  kEnd = 8,       ///< the co-processor ended the run; the host acknowledges (the daemons)
};

std::string_view to_string(MessageType type);

/// What the rQ bucket key quantizes: the paper's text quantizes the residual vector, the authors'
/// code the plane's normal (docs/qlio.md, "Quantization (paper Sec. IV-A) and the rQ vector").
enum class RqMode : uint8_t {
  kNormal = 0,  ///< the plane's unit normal (canonical sign); signed residual z (authors' code)
  kResidualVector = 1,  ///< n = z u (paper text); z = |n| >= 0 and the direction comes from n^q
};

/// The modes by the names profiles and the command line use.
inline constexpr std::array<std::pair<std::string_view, RqMode>, 2> kRqModeNames{{
    {"normal", RqMode::kNormal},
    {"residual", RqMode::kResidualVector},
}};

/// The mode's name in kRqModeNames.
std::string_view to_string(RqMode mode);

/// How MEASUREMENTS carries each measurement.
enum class MeasurementEncoding : uint8_t {
  kQuantized = 0,  ///< grouped fixed-point stream Z^q (paper eq. compressed_stragy)
  kFloat32 = 1,    ///< p_lidar, normal and residual as IEEE float32 (the rQrs-float baseline)
};

/// The quantizer parameters both ends agree on in the handshake (paper Sec. IV-A).
struct QuantizerParams {
  int l_p = 12;            ///< bits per point coordinate
  int l_n = 3;             ///< bits per rQ-vector axis (the bucket key has 3 l_n bits)
  int l_z = 2;             ///< bits per residual
  double r_max_m = 200.0;  ///< point range (-r_max, r_max) [m]
  double r_thr_m = 0.08;   ///< residual quantizer range: |z| < r_thr [m]
  /// Residual gate |z| < r_gate [m]; 0: r_thr (the paper: the gate is the quantizer's range).
  /// r_gate > r_thr saturates the quantizer: residuals in [r_thr, r_gate) go into the end cells,
  /// whose intervals then reach +-r_gate, so that r_thr can match the cell width to the residual
  /// noise without the gate cutting the distribution's tails.
  double r_gate_m = 0.0;
  RqMode mode = RqMode::kNormal;
  MeasurementEncoding encoding = MeasurementEncoding::kQuantized;
  /// Subtractive dither of the residual code (an extension; the paper has none): each member's
  /// residual is coded with a pseudo-random offset of up to half a cell that both ends derive
  /// from the scan id and the member's index (Quantizer::residual_dither_m), and the far end
  /// takes it off the cell again. The interval still holds the residual exactly, but the cell
  /// edges differ from member to member, so that many members of one plane resolve its offset
  /// finer than a cell. kNormal mode only; the float32 encoding does not use it.
  bool dither = false;

  bool operator==(const QuantizerParams&) const = default;
};

/// Common header of every message.
struct Header {
  uint8_t version = kProtocolVersion;
  MessageType type = MessageType::kHeartbeat;
  uint16_t seq = 0;      ///< per-sender sequence number, wraps
  uint32_t scan_id = 0;  ///< the scan this message belongs to (0 when none)

  bool operator==(const Header&) const = default;
};

/// Co-processor -> host, and back as the host's acknowledgement. Besides the quantizer it carries
/// what lets each end tell that the other is the one peer it should be talking to, running the
/// same sensor set-up: the co-processor's session (a random id per run, echoed in the ack), the
/// acknowledging host's session (0 in the co-processor's HANDSHAKE), and the sender's LiDAR
/// extrinsic (both ends use it: the co-processor to build the map, the host in its Jacobians).
struct Handshake {
  QuantizerParams params;
  uint32_t coprocessor_session = 0;
  uint32_t host_session = 0;  ///< 0: sent by the co-processor; else the acknowledging host's id
  Eigen::Isometry3d T_body_lidar = Eigen::Isometry3d::Identity();
  /// The sender's replayed data (dataset::FingerprintedSource); 0: none to compare (no IMU in
  /// the data's first second, an in-process run)
  uint64_t data_fingerprint = 0;
  bool operator==(const Handshake& o) const {
    return params == o.params && coprocessor_session == o.coprocessor_session &&
           host_session == o.host_session && T_body_lidar.matrix() == o.T_body_lidar.matrix() &&
           data_fingerprint == o.data_fingerprint;
  }
};

/// Co-processor -> host: scan k ended at t_k; send the relative pose.
struct PoseRequest {
  common::Stamp t_k;
  bool operator==(const PoseRequest&) const = default;
};

using Matrix6f = Eigen::Matrix<float, 6, 6>;

/// The most intra-scan motion samples one POSE_RESPONSE carries.
inline constexpr std::size_t kMaxMotionSamples = 16;

/// The body's pose at t = t_k - before_us inside (t_prev, t_k), relative to the body at t_k
/// (p_body_k = R p_body_t + translation), by the host's IMU integration. f32 on the wire, so
/// held as f32 here and a round trip is exact.
struct MotionSample {
  uint32_t before_us = 0;                                   ///< t_k - t [us], > 0
  Eigen::Vector3f rotation_rad = Eigen::Vector3f::Zero();   ///< rotation vector of R
  Eigen::Vector3f translation_m = Eigen::Vector3f::Zero();  ///< [m]
  bool operator==(const MotionSample&) const = default;
};

/// Host -> co-processor: dT_k (body at t_k in the body frame at t_{k-1}) by IMU integration from
/// the posterior at t_{k-1}, and that posterior T_world_body(t_{k-1}). For the first scan t_prev =
/// t_k, dT_k is identity and T_world_body_prev is the pose at t_k. `motion` (optional) samples the
/// IMU-integrated motion inside the sweep, so that the co-processor undistorts with the IMU's
/// motion; empty, it interpolates at constant velocity between t_prev and t_k (the paper's way).
struct PoseResponse {
  common::Stamp t_k;
  common::Stamp t_prev;
  Eigen::Isometry3d T_prev_k = Eigen::Isometry3d::Identity();
  Eigen::Isometry3d T_world_body_prev = Eigen::Isometry3d::Identity();
  std::vector<MotionSample> motion;  ///< sorted by time: before_us strictly decreasing
  /// Optional: the lower-triangular Cholesky factor L (P = L L^T) of the host's prior covariance
  /// of the body pose at t_k, over [dp_world [m], dtheta [rad]] with the attitude right-perturbed
  /// (R Exp(dtheta)). f32 on the wire (its 21 lower entries); the diagonal must be > 0 and finite.
  std::optional<Matrix6f> prior_pose_sqrt_cov;
};

/// One quantized measurement: residual code and the three point codes (LiDAR frame).
struct QuantizedMember {
  uint32_t z_code = 0;
  uint32_t p_code[3] = {0, 0, 0};
  bool operator==(const QuantizedMember&) const = default;
};

/// One non-empty rQ bucket: its 3 l_n-bit key and members.
struct MeasurementGroup {
  uint32_t key = 0;
  std::vector<QuantizedMember> members;
  bool operator==(const MeasurementGroup&) const = default;
};

/// One float measurement (rQrs-float baseline): point (LiDAR frame at t_k), world unit normal,
/// signed residual u . p_world + d.
struct FloatMeasurement {
  Eigen::Vector3f p_lidar = Eigen::Vector3f::Zero();
  Eigen::Vector3f normal_world = Eigen::Vector3f::UnitZ();
  float residual_m = 0.f;
  bool operator==(const FloatMeasurement&) const = default;
};

/// Co-processor -> host: the measurements of scan k. Exactly one of `groups` (quantized encoding)
/// and `floats` (float32 encoding) is used, as the handshake's encoding says.
struct Measurements {
  common::Stamp t_k;
  std::vector<MeasurementGroup> groups;
  std::vector<FloatMeasurement> floats;
  bool operator==(const Measurements&) const = default;
};

/// Host -> co-processor: the posterior body pose at t_k (the co-processor inserts scan k with it).
struct StateUpdate {
  common::Stamp t_k;
  Eigen::Isometry3d T_world_body = Eigen::Isometry3d::Identity();
};

struct Heartbeat {
  common::Stamp t;
  bool operator==(const Heartbeat&) const = default;
};

/// Co-processor -> host when its run ended normally, and the host's echo as the acknowledgement:
/// neither a serial line nor a CAN bus says that a peer went away, so a host that sees no END
/// knows that its co-processor did not finish.
struct End {
  uint32_t scans_replayed = 0;  ///< LiDAR scans the co-processor took from its source
  uint32_t scans_fused = 0;     ///< of those, scans whose STATE_UPDATE came back
  bool operator==(const End&) const = default;
};

enum class ScanCodec : uint8_t {
  kFloat32 = 0,     ///< x, y, z, t as float32 per point (central float baseline)
  kInt8MinMax = 1,  ///< per-axis min-max INT8 (paper's Mid-INT(8))
  kDraco = 2,  ///< Draco point-cloud compression, b-bit positions (default 8: paper's OS-draco(8))
};

std::string_view to_string(ScanCodec codec);

/// Co-processor -> host: a whole preprocessed scan, codec-encoded (the centralized baselines).
struct ScanData {
  common::Stamp start;
  common::Stamp end;
  ScanCodec codec = ScanCodec::kFloat32;
  std::vector<uint8_t> payload;  ///< the codec's bytes (protocol/scan_codec.hpp)
  bool operator==(const ScanData&) const = default;
};

using Body = std::variant<Handshake, PoseRequest, PoseResponse, Measurements, StateUpdate,
                          Heartbeat, ScanData, End>;

struct Message {
  Header header;
  Body body;
};

/// A host's acknowledgement of `received`: its quantizer parameters and co-processor session,
/// the host's session (nonzero), the host's LiDAR extrinsic and the host's data fingerprint.
Handshake acknowledgement(const Handshake& received, uint32_t host_session,
                          const Eigen::Isometry3d& T_body_lidar, uint64_t data_fingerprint);

/// True when both data fingerprints are set and differ: the two ends replay different data. 0 on
/// either side means nothing to compare.
bool different_data(uint64_t ours, uint64_t theirs);

/// How far `theirs` lies from `ours` ("by 12 mm and 0.5 deg", 3 significant digits), or empty when
/// the two agree to kExtrinsicTolerance (1e-9 m, 1e-9 rad): both ends parse one profile into
/// identical values, so any larger difference means two profiles.
std::string extrinsic_difference(const Eigen::Isometry3d& ours, const Eigen::Isometry3d& theirs);

/// The type a body carries.
MessageType type_of(const Body& body);

/// A message with the current version, the body's type, and the sender's sequence number.
Message make_message(Body body, uint16_t seq, uint32_t scan_id);

}  // namespace qlio::protocol
