#pragma once

#include <Eigen/Geometry>
#include <cstdint>
#include <deque>
#include <functional>
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "common/sensor_data.hpp"
#include "coprocessor/association_refine.hpp"
#include "coprocessor/budget_select.hpp"
#include "coprocessor/local_map.hpp"
#include "coprocessor/plane_association.hpp"
#include "coprocessor/preprocess.hpp"
#include "coprocessor/rq_resample.hpp"
#include "protocol/messages.hpp"
#include "protocol/scan_codec.hpp"

namespace qlio::coprocessor {

using Bytes = std::vector<uint8_t>;

/// What the co-processor sends for each scan.
enum class FrontEndMode {
  kSplit,      ///< the QLIO 4-stage pipeline: measurements from its own map (qlio, rqrs)
  kScanCodec,  ///< the whole preprocessed scan, codec-encoded (central, int8, draco baselines)
};

struct CoprocessorConfig {
  FrontEndMode mode = FrontEndMode::kSplit;
  PreprocessConfig preprocess;
  double scan_voxel_m = 0.4;  ///< scan downsampling leaf [m]
  LocalMapConfig map;
  AssociationConfig association;
  AssociationRefineConfig refine;  ///< re-association before the measurements (default off)
  /// LiDAR -> body (IMU) extrinsic, fixed: p_body = T_body_lidar * p_lidar.
  Eigen::Isometry3d T_body_lidar = Eigen::Isometry3d::Identity();
  protocol::QuantizerParams quantizer;
  RqResampleConfig resample;
  BudgetSelectConfig budget;  ///< MEASUREMENTS byte cap (quantized encoding; default none)
  protocol::ScanCodecConfig scan_codec;  ///< kScanCodec only
  /// Split mode: the most scans held waiting for the host (a dead host must not make the
  /// co-processor keep every LiDAR scan); beyond it the oldest is abandoned. At least 1.
  std::size_t max_pending_scans = 32;
  /// This run's id in the HANDSHAKE, which the host echoes (the daemon draws it at random, so
  /// that acknowledgements for another co-processor on the same link show).
  uint32_t session = 0;
  /// The replayed data's fingerprint (dataset::FingerprintedSource) in the HANDSHAKE, so that a
  /// host replaying other data shows; 0: none (in-process runs).
  uint64_t data_fingerprint = 0;
};

/// Why the co-processor gave up on a scan (split mode). Abandoned scans are never inserted into
/// the map, so the map holds exactly the scans whose STATE_UPDATE arrived.
enum class AbandonReason {
  kNoPoseResponse,  ///< the host answered a later scan first: the POSE_REQUEST or POSE_RESPONSE
                    ///< was lost
  kNoStateUpdate,   ///< the host answered a later scan after the MEASUREMENTS went out: they
                    ///< were lost or timed out at the host, or the STATE_UPDATE was lost
  kPendingLimit,    ///< more than max_pending_scans scans were waiting for the host
  kRunEnded,        ///< still waiting when the driver ended the run (abandon_pending())
};

std::string_view to_string(AbandonReason reason);

/// A scan the co-processor gave up on.
struct AbandonedScan {
  uint32_t scan_id = 0;
  common::Stamp t_k;
  AbandonReason reason = AbandonReason::kNoPoseResponse;
};

/// Wall time per stage of one scan [ms], from the clock the driver supplies.
struct CoprocessorTimes {
  double preprocess_ms = 0, undistort_ms = 0, downsample_ms = 0, association_ms = 0,
         resample_ms = 0, encode_ms = 0, map_insert_ms = 0;
};

/// What happened to one scan on the co-processor.
struct CoprocessorScanReport {
  uint32_t scan_id = 0;
  common::Stamp t_k;
  std::size_t points_in = 0, points_preprocessed = 0, points_downsampled = 0;
  std::size_t matches = 0;        ///< accepted point-to-plane associations
  std::size_t in_range = 0;       ///< of those, with |z| < r_thr
  std::size_t measurements = 0;   ///< sent (after rQ resampling)
  std::size_t groups = 0;         ///< non-empty rQ buckets sent
  std::size_t message_bytes = 0;  ///< the encoded MEASUREMENTS or SCAN_DATA message
  std::size_t points_inserted = 0, map_points = 0;
  CoprocessorTimes times;
};

/// A monotonic clock in seconds supplied by the driver (the core holds none). Empty: times stay 0.
using Clock = std::function<double()>;

/// The co-processor of the paper's Sec. III-A, sans-IO: bytes in, bytes out.
/// 1. on a scan it sends POSE_REQUEST(t_k);
/// 2. on POSE_RESPONSE it undistorts with dT_k (interpolated per point time), associates the
///    downsampled scan with its map (5-NN, plane fit), buckets by rQ vector, resamples, quantizes,
///    group-encodes and sends MEASUREMENTS;
/// 3. on STATE_UPDATE it inserts the scan into the map with the corrected pose.
/// Scans are processed in order. In kScanCodec mode it only preprocesses, encodes and sends
/// SCAN_DATA. Nothing is sent before the host acknowledged the handshake (it does once its IMU is
/// initialized): scans that end earlier are dropped and counted.
///
/// Loss recovery (no clock: the host's answers drive it). The host answers the requests in order,
/// one at a time, and sends scan k's STATE_UPDATE before the POSE_RESPONSE of any later scan. So
/// a POSE_RESPONSE for scan j says the host is done with every earlier scan: each pending scan
/// with an id below j is abandoned (its POSE_REQUEST, POSE_RESPONSE, MEASUREMENTS or STATE_UPDATE
/// was lost, or the host timed it out), counted once (scans_abandoned(), take_abandoned()) and not
/// inserted into the map (which so holds only scans with a host posterior); then j is
/// processed. More than config.max_pending_scans waiting scans: the oldest is abandoned. A
/// message for an abandoned scan that still arrives is rejected and counted.
class Coprocessor {
 public:
  explicit Coprocessor(const CoprocessorConfig& config, Clock clock = {});

  /// The HANDSHAKE that opens the link (quantizer parameters, session, LiDAR extrinsic).
  Bytes handshake();
  /// A scan is complete (at its end stamp).
  std::vector<Bytes> on_scan(const common::LidarScan& scan);
  /// A message from the host. Malformed or unexpected messages are counted and ignored.
  std::vector<Bytes> on_message(std::span<const uint8_t> bytes);

  /// Reports of the scans inserted into the map (or sent, kScanCodec), since the last call.
  std::vector<CoprocessorScanReport> take_reports();
  /// The scans abandoned since the last call, in id order.
  std::vector<AbandonedScan> take_abandoned();
  /// Abandons every scan still waiting for the host (kRunEnded): for a driver that ends the run,
  /// so that every scan ends inserted or abandoned.
  void abandon_pending();

  bool linked() const { return host_session_.has_value(); }
  /// Why this link cannot run, once the host's messages showed it (an acknowledgement of a
  /// second co-processor or from a second host, a second answer to one POSE_REQUEST, or a host
  /// whose LiDAR extrinsic differs); empty while none did.
  /// The first such finding stays; the driver ends the run on it.
  const std::string& conflict() const { return conflict_; }
  int64_t scans_before_link() const { return scans_before_link_; }
  int64_t rejected_messages() const { return rejected_messages_; }
  const std::string& last_error() const { return last_error_; }
  /// Scans abandoned so far (each once), and what the last one was.
  int64_t scans_abandoned() const { return scans_abandoned_; }
  const std::string& last_abandoned() const { return last_abandoned_; }
  /// Scans waiting for the host (split mode).
  std::size_t pending_scans() const { return pending_.size(); }
  const LocalMap& map() const { return map_; }
  const CoprocessorConfig& config() const { return config_; }

 private:
  struct PendingScan {
    uint32_t scan_id = 0;
    common::LidarScan scan;
    std::optional<protocol::PoseResponse> pose;
    bool measurements_sent = false;
  };

  Bytes encode(protocol::Body body, uint32_t scan_id);
  std::vector<Bytes> advance();
  Bytes process_split(PendingScan& pending);
  /// The associations of a scan, with the residuals at the prior, and the pose they were made at.
  struct Associations {
    std::vector<PlaneMatch> matches;
    Eigen::Isometry3d T_world_body = Eigen::Isometry3d::Identity();  ///< refined (or the prior)
  };
  /// The matches of the current scan with their residuals at the prior pose (planes chosen there,
  /// or at the refined pose when config.refine is on).
  Associations associate_at_prior(const Eigen::Isometry3d& T_world_body_prior,
                                  const std::optional<protocol::Matrix6f>& prior_sqrt_cov);
  Bytes process_scan_codec(PendingScan& pending);
  void insert_scan(const Eigen::Isometry3d& T_world_body);
  void reject(std::string error);
  std::vector<Bytes> on_acknowledgement(const protocol::Handshake& ack);
  void set_conflict(std::string why);
  /// Abandons the front pending scan.
  void abandon_front(AbandonReason reason, std::string why);
  double now() const { return clock_ ? clock_() : 0.0; }

  CoprocessorConfig config_;
  Clock clock_;
  LocalMap map_;
  PlaneAssociator associator_;
  std::optional<uint32_t> host_session_;      ///< of the first acknowledgement: linked
  std::optional<uint32_t> last_answered_id_;  ///< the last scan a POSE_RESPONSE answered
  std::string conflict_;
  uint16_t seq_ = 0;
  uint32_t next_scan_id_ = 1;
  std::deque<PendingScan> pending_;
  /// The current scan's downsampled points (LiDAR frame at t_k), kept for the map insertion.
  std::vector<Eigen::Vector3f> scan_points_;
  std::optional<CoprocessorScanReport> current_report_;
  std::vector<CoprocessorScanReport> reports_;
  int64_t scans_before_link_ = 0;
  int64_t rejected_messages_ = 0;
  std::string last_error_;
  std::vector<AbandonedScan> abandoned_;
  int64_t scans_abandoned_ = 0;
  std::string last_abandoned_;
};

}  // namespace qlio::coprocessor
