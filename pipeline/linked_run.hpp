#pragma once

#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <string_view>
#include <vector>

#include "common/sensor_data.hpp"
#include "coprocessor/coprocessor_node.hpp"
#include "host/host_node.hpp"
#include "pipeline/central_host.hpp"
#include "pipeline/central_odometry.hpp"
#include "pipeline/lio_profile.hpp"
#include "sim_link/link_config.hpp"
#include "sim_link/virtual_link.hpp"

namespace qlio::pipeline {

/// What crosses the link, and who does what (qlio run --mode).
enum class RunMode {
  kCentral,  ///< the whole scan as float32; the host runs the float LIO
  kQlio,     ///< the QLIO split: quantized grouped residuals, quantized MAP on the host
  kRqrs,     ///< the split with rQ resampling, float32 residuals, Gaussian update
  kInt8,     ///< the whole scan, min-max INT8; the host runs the float LIO
  kDraco,    ///< the whole scan, Draco-compressed; the host runs the float LIO
};

std::string_view to_string(RunMode mode);
/// Throws common::InputError for an unknown name.
RunMode parse_run_mode(std::string_view name);
/// True for the modes where the co-processor associates (qlio, rqrs).
bool is_split(RunMode mode);

struct LinkedRunConfig {
  RunMode mode = RunMode::kQlio;
  CentralConfig lio;  ///< estimator, front end, map, extrinsic: shared by every mode
  protocol::QuantizerParams quantizer;
  coprocessor::RqResampleConfig resample;
  coprocessor::AssociationRefineConfig refine;  ///< co-processor re-association (split modes)
  coprocessor::BudgetSelectConfig budget;       ///< MEASUREMENTS byte cap (qlio mode)
  int motion_samples = 0;          ///< host's IMU motion samples per POSE_RESPONSE (split modes)
  bool prior_spread = false;       ///< host sends its prior pose covariance (split modes)
  double host_point_var_m2 = 0.0;  ///< split host's point variance [m^2]; 0: lio's
  double host_acc_cov = 0.0;       ///< split host's accelerometer noise [(m/s^2)^2]; 0: lio's
  /// Split co-processor's plane threshold [m]; 0: lio.association.plane_threshold_m.
  double coprocessor_plane_threshold_m = 0.0;
  host::QuantizedUpdateConfig update;
  protocol::ScanCodecConfig scan_codec;  ///< codec options (the codec follows the mode)
  sim_link::LinkConfig link;
  /// Advance each processor's virtual clock by the measured wall time of its work (so latency
  /// includes compute); false: compute is instantaneous (link time only).
  bool measured_compute = true;
};

/// The co-processor's node configuration for a run (what LinkedRun and the real-time daemons
/// build the node from).
/// The run configuration a profile gives for `mode`: the central settings, the split's quantizer,
/// resampling, re-association, byte cap, motion samples and host variance; the other fields keep
/// their defaults (link ideal, estimator QMAP single pass). One place for `qlio run`, the daemons
/// and the tests, so that a profile setting reaches all of them.
LinkedRunConfig linked_run_config(const LioProfile& profile, RunMode mode);

coprocessor::CoprocessorConfig coprocessor_node_config(const LinkedRunConfig& config);
/// The split host's node configuration for a run (qlio, rqrs modes).
host::HostNodeConfig host_node_config(const LinkedRunConfig& config);

/// One scan as the run saw it, on both ends and on the link.
struct LinkedScan {
  uint32_t scan_id = 0;
  common::Stamp t_k;
  bool fused = false;  ///< the host produced a posterior for it
  /// Split modes: the co-processor gave it up (a lost message, the host's measurement timeout,
  /// the pending bound, or the end of the run): coprocessor::to_string of the reason, else empty.
  std::string abandoned;
  common::StampedPose pose;
  std::size_t points_in = 0, points_preprocessed = 0, points_downsampled = 0;
  /// measurements: split, those sent; scan modes, the points the host's estimator used (the
  /// paper's Table II avg. num), of the points_sent in SCAN_DATA (0 in the split).
  std::size_t matches = 0, in_range = 0, measurements = 0, groups = 0, points_sent = 0;
  std::size_t message_bytes = 0;  ///< the MEASUREMENTS or SCAN_DATA message
  uint64_t wire_bits = 0;         ///< that message on the wire (framing included)
  uint64_t frames = 0;            ///< link frames of that message
  int iterations = 0;
  double coprocessor_ms = 0, host_ms = 0, encode_ms = 0, decode_ms = 0, update_ms = 0;
  double map_insert_ms = 0;
  double link_s = 0;     ///< that message from ready to delivered
  double latency_s = 0;  ///< scan end -> posterior available on the host
  double cycle_s = 0;    ///< scan end -> map updated on the co-processor (split modes)
};

/// Link totals over the run.
struct LinkTotals {
  uint64_t messages = 0, message_bytes = 0, wire_bits = 0, frames = 0;
  double busy_s = 0;
  uint64_t messages_lost = 0;  ///< impairments: sent, never delivered (sim_link::Delivery::lost)
  uint64_t error_frames = 0;   ///< CAN impairments: error frames (each one a retransmission)
};

/// Runs co-processor and host in one process over a virtual link in virtual time: every message
/// is delayed by the link's bit-time model; each processor works one thing at a time, for as long
/// as the work really took (or instantly). Sensor events arrive at their stamps: IMU at the host,
/// scans at the co-processor. Deterministic results: they do not depend on the compute times.
/// The link runs event driven in time order: before a sensor event at t it is advanced event by
/// event up to t, and each delivery's node work runs (submitting its replies, ready at the
/// work's end) before the link goes on; finish() drains it. Both ends' messages share the medium
/// as the link model does (sim_link::VirtualLink: CAN frames interleave by arbitration, SPI
/// transfers carry both directions), whatever order the nodes produced them in.
class LinkedRun {
 public:
  LinkedRun(const LinkedRunConfig& config, StageClock wall_clock);

  /// Feeds the next sensor event (in availability order).
  void add(const common::SensorEvent& event);
  /// Delivers everything still in flight and fuses what is waiting.
  void finish();

  /// Completed scans, in order, since the last call.
  std::vector<LinkedScan> take_scans();

  const LinkTotals& totals() const { return totals_; }
  /// The messages the link lost (CAN loss impairment), in the order they were lost.
  struct LostMessage {
    protocol::MessageType type = protocol::MessageType::kHeartbeat;
    uint32_t scan_id = 0;
  };
  const std::vector<LostMessage>& lost_messages() const { return lost_; }
  /// The link (CAN: its bus model's counters, background traffic included).
  const sim_link::VirtualLink& link() const { return link_; }
  double virtual_time_s() const { return now_s_; }
  int64_t scans_dropped() const;  ///< before the link was up / before the IMU initialization
  int64_t rejected_messages() const;
  /// Split modes: scans the co-processor gave up (each once) and the host's measurement
  /// timeouts (docs/qlio.md, "Lost messages"); 0 otherwise.
  int64_t scans_abandoned() const;
  int64_t scans_timed_out() const;
  std::string last_error() const;
  const LinkedRunConfig& config() const { return config_; }

 private:
  enum class Side { kCoprocessor, kHost };
  /// A message on the link (submitted, not yet delivered), by its link tag.
  struct InFlight {
    Side from = Side::kCoprocessor;
    coprocessor::Bytes bytes;
  };
  struct Timeline {
    double t_k_s = 0, ready_s = 0, delivered_s = 0, host_done_s = -1, cop_done_s = -1;
  };

  double seconds(common::Stamp t) const { return 1e-9 * static_cast<double>(t.ns - t0_ns_); }
  template <typename Work>
  void run_on(Side side, double t_arrival_s, Work&& work);
  void send(Side from, double t_ready_s, std::vector<coprocessor::Bytes> messages);
  /// Runs the link event by event up to t_s, handling each delivery (whose node work may submit
  /// new messages) before going on.
  void deliver_until(double t_s);
  void handle_delivery(const sim_link::Delivery& delivery);
  /// Takes both nodes' new reports; `done_s` is when the work that produced them ended.
  void collect_reports(double done_s);

  LinkedRunConfig config_;
  StageClock wall_;
  std::unique_ptr<coprocessor::Coprocessor> coprocessor_;
  std::unique_ptr<host::HostNode> split_host_;
  std::unique_ptr<CentralHost> central_host_;
  sim_link::VirtualLink link_;
  std::map<uint64_t, InFlight> in_flight_;  ///< by link tag
  uint64_t next_tag_ = 0;
  bool started_ = false;
  int64_t t0_ns_ = 0;
  double now_s_ = 0;
  double busy_until_s_[2] = {0, 0};
  LinkTotals totals_;
  std::vector<LostMessage> lost_;
  std::map<uint32_t, LinkedScan> scans_;
  std::map<uint32_t, Timeline> timelines_;
  uint32_t next_complete_ = 1;  ///< scans are completed in id order
};

}  // namespace qlio::pipeline
