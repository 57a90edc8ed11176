#include "coprocessor/coprocessor_node.hpp"

#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <array>
#include <cmath>
#include <deque>
#include <functional>
#include <map>
#include <memory>
#include <optional>
#include <random>
#include <set>
#include <stdexcept>
#include <string>
#include <vector>

#include "common/geometry.hpp"
#include "coprocessor/plane_association.hpp"
#include "coprocessor/preprocess.hpp"
#include "coprocessor/undistort.hpp"
#include "coprocessor/voxel_downsample.hpp"
#include "host/host_node.hpp"
#include "protocol/codec.hpp"
#include "protocol/quantizer.hpp"
#include "protocol/scan_codec.hpp"
#include "tests/protocol_test_util.hpp"

namespace qlio::coprocessor {
namespace {

using common::Stamp;
using protocol::MessageType;

// ---------------------------------------------------------------------------------------------
// Wire helpers: what the host would send, and decoding what the co-processor sent.

Bytes host_message(protocol::Body body, uint32_t scan_id, const protocol::QuantizerParams& params,
                   uint16_t seq = 0) {
  return test::encode_message(std::move(body), scan_id, params, seq);
}

protocol::Message decoded(const Bytes& bytes, const protocol::QuantizerParams& params) {
  return test::decode_message(bytes, params);
}

// ---------------------------------------------------------------------------------------------
// The scene: a closed room 14 x 10 x 5 m, rotated so that no wall normal has a component near a
// boundary of the 3-bit rQ axis codes (multiples of 0.25) or near 0 (so the canonical sign and
// the bucket key of each wall are unambiguous), and whose walls do not pass through the origin.

const Eigen::Matrix3d& room_rotation() {
  static const Eigen::Matrix3d R = common::so3_exp(Eigen::Vector3d(-0.44, -0.01, -0.41));
  return R;
}
const Eigen::Vector3d kRoomCentre(1.0, 0.5, 0.3);
const Eigen::Vector3d kRoomHalf(7.0, 5.0, 2.5);

/// The canonical unit normal of the walls orthogonal to room axis `axis` (world frame).
Eigen::Vector3d wall_normal(int axis) {
  Eigen::Vector3d u = room_rotation().col(axis);
  double z = 0.0;
  protocol::canonical_normal(u, z);
  return u;
}

/// Points on the six walls (world frame): a grid of `spacing_m` jittered in the wall plane by up
/// to `jitter_m`, kept `margin_m` away from the wall edges.
std::vector<Eigen::Vector3d> room_points(double spacing_m, double jitter_m, double margin_m,
                                         uint32_t seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> jitter(-jitter_m, jitter_m);
  std::vector<Eigen::Vector3d> points;
  for (int axis = 0; axis < 3; ++axis) {
    const int a = (axis + 1) % 3, b = (axis + 2) % 3;
    const double a_max = kRoomHalf[a] - margin_m, b_max = kRoomHalf[b] - margin_m;
    const int na = static_cast<int>(std::floor(2.0 * a_max / spacing_m + 1e-9));
    const int nb = static_cast<int>(std::floor(2.0 * b_max / spacing_m + 1e-9));
    for (double side : {-1.0, 1.0}) {
      for (int ia = 0; ia <= na; ++ia) {
        for (int ib = 0; ib <= nb; ++ib) {
          Eigen::Vector3d p_room;
          p_room[axis] = side * kRoomHalf[axis];
          p_room[a] = std::clamp(-a_max + ia * spacing_m + jitter(rng), -a_max, a_max);
          p_room[b] = std::clamp(-b_max + ib * spacing_m + jitter(rng), -b_max, b_max);
          points.push_back(room_rotation() * p_room + kRoomCentre);
        }
      }
    }
  }
  return points;
}

/// Distance of a world point from the nearest wall of the room, and that wall's axis.
std::pair<double, int> wall_distance(const Eigen::Vector3d& p_world) {
  const Eigen::Vector3d p_room = room_rotation().transpose() * (p_world - kRoomCentre);
  double best = 1e9;
  int best_axis = -1;
  for (int axis = 0; axis < 3; ++axis) {
    const double d = std::abs(std::abs(p_room[axis]) - kRoomHalf[axis]);
    if (d < best) best = d, best_axis = axis;
  }
  return {best, best_axis};
}

constexpr int64_t kScanPeriod_ns = 100'000'000;  // 10 Hz
const Stamp kT1 = Stamp::from_ns(10'000'000'000);
const Stamp kT2 = kT1.plus_ns(kScanPeriod_ns);

/// A sweep from end - 100 ms to end of the world points, point j seen at a pseudo-random time in
/// the sweep from the LiDAR pose T_world_lidar_at(t - end).
common::LidarScan make_scan(const std::vector<Eigen::Vector3d>& p_world, Stamp end,
                            const std::function<Eigen::Isometry3d(double)>& T_world_lidar_at) {
  common::LidarScan scan;
  scan.start = end.plus_ns(-kScanPeriod_ns);
  scan.end = end;
  for (std::size_t j = 0; j < p_world.size(); ++j) {
    common::LidarPoint point;
    point.offset_ns = static_cast<uint32_t>((j * 2654435761ull) % (kScanPeriod_ns + 1));
    const double t_rel_end_s = (static_cast<double>(point.offset_ns) - kScanPeriod_ns) * 1e-9;
    point.p_lidar = (T_world_lidar_at(t_rel_end_s).inverse() * p_world[j]).cast<float>();
    point.range_mm = static_cast<uint32_t>(1e3 * point.p_lidar.norm());
    scan.points.push_back(point);
  }
  return scan;
}

/// The body pose at t_rel_end in the body frame at the end of a sweep that moved by T_prev_k over
/// dt_s, at constant velocity: SLERP of the rotation and linear translation from T_prev_k^-1 at
/// -dt to identity at 0 (written independently of coprocessor/undistort.cpp).
Eigen::Isometry3d end_body(const Eigen::Isometry3d& T_prev_k, double dt_s, double t_rel_end_s) {
  const Eigen::Isometry3d start = T_prev_k.inverse();
  const double a = (t_rel_end_s + dt_s) / dt_s;
  const Eigen::Quaterniond q =
      Eigen::Quaterniond(start.linear()).slerp(a, Eigen::Quaterniond::Identity());
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.linear() = q.toRotationMatrix();
  T.translation() = (1.0 - a) * start.translation();
  return T;
}

/// One accepted association as the measurements should carry it.
struct Expected {
  uint32_t key = 0;
  double z_m = 0.0;              ///< canonical signed residual
  Eigen::Vector3d normal_world;  ///< canonical unit normal
  Eigen::Vector3d p_lidar;
};

using GroupsByKey = std::map<uint32_t, std::vector<protocol::QuantizedMember>>;

/// The member a residual z at point p_lidar is coded as.
protocol::QuantizedMember member_of(const protocol::Quantizer& q, double z_m,
                                    const Eigen::Vector3d& p_lidar) {
  protocol::QuantizedMember member;
  member.z_code = q.residual_code(z_m);
  for (int axis = 0; axis < 3; ++axis) member.p_code[axis] = q.point_code(p_lidar[axis]);
  return member;
}

/// meas's groups are exactly `expected`: the same keys in order, the same members in order.
void expect_groups(const protocol::Measurements& meas, const GroupsByKey& expected) {
  ASSERT_EQ(expected.size(), meas.groups.size());
  std::size_t g = 0;
  for (const auto& [key, members] : expected) {
    EXPECT_EQ(meas.groups[g].key, key);
    EXPECT_EQ(meas.groups[g].members, members) << "group " << g;
    ++g;
  }
}

/// The two-scan scenario. Scan 1 (at kT1, sensor at rest at T1_) builds the map; scan 2 (at kT2,
/// the body moved by T_rel_ during the sweep) is associated with it. The host's pose response for
/// scan 2 gets the relative motion right but its previous posterior off by dp_world_, so every
/// scan-2 point lands dp_world_ from its wall and the canonical residual is u . dp_world_.
class CoprocessorRoom : public ::testing::Test {
 protected:
  CoprocessorRoom() {
    config_.T_body_lidar = common::make_pose(common::so3_exp(Eigen::Vector3d(0.02, -0.03, 0.05)),
                                             Eigen::Vector3d(0.1, -0.05, 0.2));
    config_.resample.enabled = false;
    T1_ = common::make_pose(common::so3_exp(Eigen::Vector3d(0.05, -0.02, 0.4)),
                            kRoomCentre + room_rotation() * Eigen::Vector3d(0.5, -0.4, 0.2));
    T_rel_ = common::make_pose(common::so3_exp(Eigen::Vector3d(0.01, 0.02, 0.08)),
                               Eigen::Vector3d(0.4, 0.15, -0.05));
    dp_world_ = room_rotation() * Eigen::Vector3d(0.03, -0.02, 0.01);
    const Eigen::Isometry3d T_bl = config_.T_body_lidar;
    scan1_ = make_scan(room_points(0.15, 0.0, 0.5, 1), kT1, [&](double) { return T1_ * T_bl; });
    const Eigen::Isometry3d T2 = T1_ * T_rel_;
    scan2_ = make_scan(room_points(0.3, 0.1, 1.5, 2), kT2, [&](double t_rel_end_s) {
      return T2 * end_body(T_rel_, kScanPeriod_ns * 1e-9, t_rel_end_s) * T_bl;
    });
  }

  const protocol::QuantizerParams& params() const { return config_.quantizer; }

  /// The host's acknowledgement of config_'s HANDSHAKE: its session echoed, the host's own.
  Bytes ack(const protocol::QuantizerParams& params, uint32_t host_session = kHostSession) const {
    return host_message(
        protocol::Handshake{params, config_.session, host_session, config_.T_body_lidar}, 0,
        params);
  }
  Bytes ack() const { return ack(params()); }
  static constexpr uint32_t kHostSession = 0x5eed;

  protocol::PoseResponse response1() const {
    protocol::PoseResponse r;
    r.t_k = kT1;
    r.t_prev = kT1;
    r.T_world_body_prev = T1_;
    return r;
  }
  protocol::PoseResponse response2() const {
    protocol::PoseResponse r;
    r.t_k = kT2;
    r.t_prev = kT1;
    r.T_prev_k = T_rel_;
    r.T_world_body_prev = Eigen::Translation3d(dp_world_) * T1_;
    r.motion = motion2_;
    return r;
  }

  /// The preprocessed, undistorted (with the motion a pose response describes) and downsampled
  /// scan, recomputed from the library stages.
  std::vector<Eigen::Vector3f> front_end(const common::LidarScan& scan,
                                         const protocol::PoseResponse& pose) const {
    TimedCloud cloud = preprocess(scan, config_.preprocess);
    IntraScanMotion motion;
    const double dt_s = pose.t_prev.sec_since(pose.t_k);
    if (dt_s < 0.0) motion.push_back({dt_s, pose.T_prev_k.inverse()});
    motion.push_back({0.0, Eigen::Isometry3d::Identity()});
    undistort(cloud, motion, config_.T_body_lidar);
    std::vector<Eigen::Vector3f> out;
    for (const TimedPoint& p : voxel_downsample(cloud, config_.scan_voxel_m))
      out.push_back(p.p_lidar);
    return out;
  }

  /// Recomputes scan 2's measurements: the map from scan 1 inserted at the (decoded) state update
  /// pose, the PlaneAssociator's matches at the pose response's pose, gated |z| < r_thr, with the
  /// canonical normal and its bucket key; in match (= point index) order.
  std::vector<Expected> expected_scan2(const Eigen::Isometry3d& T_world_body1,
                                       const protocol::PoseResponse& pose2,
                                       std::size_t* matches_out = nullptr) const {
    LocalMap map(config_.map);
    const Eigen::Isometry3f T_world_lidar1 = (T_world_body1 * config_.T_body_lidar).cast<float>();
    std::vector<Eigen::Vector3f> p_world;
    for (const auto& p : front_end(scan1_, response1())) p_world.push_back(T_world_lidar1 * p);
    map.add_points(p_world);
    PlaneAssociator associator(config_.association);
    associator.reset(front_end(scan2_, pose2));
    const Eigen::Isometry3d T_world_lidar =
        pose2.T_world_body_prev * pose2.T_prev_k * config_.T_body_lidar;
    const std::vector<PlaneMatch> matches = associator.associate(map, T_world_lidar, true);
    if (matches_out) *matches_out = matches.size();
    const protocol::Quantizer quantizer(params());
    std::vector<Expected> out;
    for (const PlaneMatch& m : matches) {
      if (!quantizer.accepts_residual(m.residual_m)) continue;
      Expected e;
      e.normal_world = m.normal_world;
      e.z_m = m.residual_m;
      protocol::canonical_normal(e.normal_world, e.z_m);
      e.key = quantizer.bucket_key(e.normal_world);
      e.p_lidar = m.p_lidar;
      out.push_back(e);
    }
    return out;
  }

  /// Links, runs scan 1 through (empty map) and its state update, sends scan 2 and its pose
  /// response (response2(), or `pose2`); returns scan 2's MEASUREMENTS message.
  protocol::Message run_two_scans(Coprocessor& node) { return run_two_scans(node, response2()); }
  protocol::Message run_two_scans(Coprocessor& node, const protocol::PoseResponse& pose2) {
    node.on_message(ack());
    EXPECT_TRUE(node.linked());
    EXPECT_EQ(node.on_scan(scan1_).size(), 1u);
    EXPECT_EQ(node.on_message(host_message(response1(), 1, params())).size(), 1u);
    EXPECT_TRUE(
        node.on_message(host_message(protocol::StateUpdate{kT1, T1_}, 1, params())).empty());
    EXPECT_EQ(node.take_reports().size(), 1u) << "scan 1";
    EXPECT_EQ(node.on_scan(scan2_).size(), 1u);
    const std::vector<Bytes> out = node.on_message(host_message(pose2, 2, params()));
    EXPECT_EQ(node.rejected_messages(), 0) << node.last_error();
    if (out.size() != 1) throw std::runtime_error("no MEASUREMENTS for scan 2");
    return decoded(out.front(), params());
  }

  /// The decoded form of a pose as it crossed the link (a quaternion).
  Eigen::Isometry3d over_the_wire(const Eigen::Isometry3d& T) const {
    const auto m = decoded(host_message(protocol::StateUpdate{kT1, T}, 1, params()), params());
    return std::get<protocol::StateUpdate>(m.body).T_world_body;
  }
  protocol::PoseResponse over_the_wire(const protocol::PoseResponse& r) const {
    return std::get<protocol::PoseResponse>(decoded(host_message(r, 2, params()), params()).body);
  }

  CoprocessorConfig config_;
  Eigen::Isometry3d T1_, T_rel_;
  Eigen::Vector3d dp_world_;
  common::LidarScan scan1_, scan2_;
  std::vector<protocol::MotionSample> motion2_;  ///< response2()'s motion samples
};

TEST_F(CoprocessorRoom, HandshakeCarriesTheConfiguredParameters) {
  config_.quantizer.l_p = 10;
  config_.quantizer.l_z = 3;
  config_.quantizer.r_thr_m = 0.05;
  config_.quantizer.mode = protocol::RqMode::kResidualVector;
  Coprocessor node(config_);
  const protocol::Message m = decoded(node.handshake(), protocol::QuantizerParams{});
  EXPECT_EQ(m.header.type, MessageType::kHandshake);
  EXPECT_EQ(m.header.scan_id, 0u);
  ASSERT_TRUE(std::holds_alternative<protocol::Handshake>(m.body));
  EXPECT_EQ(std::get<protocol::Handshake>(m.body).params, config_.quantizer);
  EXPECT_NE(std::get<protocol::Handshake>(m.body).params, protocol::QuantizerParams{});
  EXPECT_FALSE(node.linked());
}

TEST_F(CoprocessorRoom, HandshakeCarriesTheSessionAndTheExtrinsic) {
  config_.session = 0xa1b2c3d4;
  Coprocessor node(config_);
  const auto hs = std::get<protocol::Handshake>(decoded(node.handshake(), params()).body);
  EXPECT_EQ(hs.coprocessor_session, 0xa1b2c3d4u);
  EXPECT_EQ(hs.host_session, 0u) << "0 marks the co-processor's own HANDSHAKE";
  EXPECT_EQ(hs.T_body_lidar.matrix(), config_.T_body_lidar.matrix()) << "exact on the wire";
  EXPECT_FALSE(config_.T_body_lidar.isApprox(Eigen::Isometry3d::Identity())) << "a real test";
}

TEST_F(CoprocessorRoom, AcknowledgementsShowingASecondNodeOrAnotherSetUpAreConflicts) {
  config_.session = 0x1111;
  const auto conflict_of = [&](const std::vector<Bytes>& messages) {
    Coprocessor node(config_);
    for (const Bytes& b : messages) EXPECT_TRUE(node.on_message(b).empty());
    return std::pair{node.conflict(), node.linked()};
  };
  // The host's ack of this session links, without conflict.
  EXPECT_EQ(conflict_of({ack()}), std::pair(std::string(), true));
  EXPECT_EQ(conflict_of({ack(), ack()}), std::pair(std::string(), true)) << "a retry's ack";

  // Another co-processor's own HANDSHAKE (host session 0) on the link.
  protocol::Handshake other_cop{params(), 0x2222, 0, config_.T_body_lidar};
  auto [why, linked] = conflict_of({host_message(other_cop, 0, params())});
  EXPECT_FALSE(linked);
  EXPECT_NE(why.find("session 00002222 (ours: 00001111): a second co-processor"), std::string::npos)
      << why;

  // The host acknowledging another co-processor's session.
  protocol::Handshake theirs{params(), 0x2222, kHostSession, config_.T_body_lidar};
  std::tie(why, linked) = conflict_of({host_message(theirs, 0, params())});
  EXPECT_FALSE(linked);
  EXPECT_NE(why.find("acknowledged co-processor session 00002222, not ours (00001111)"),
            std::string::npos)
      << why;

  // Two hosts acknowledging: the first links, the second is the conflict.
  std::tie(why, linked) = conflict_of({ack(params(), 0xaaaa), ack(params(), 0xbbbb)});
  EXPECT_TRUE(linked);
  EXPECT_NE(why.find("host sessions 0000aaaa and 0000bbbb): two hosts"), std::string::npos) << why;

  // A host whose LiDAR extrinsic differs by 12 mm along x and 0.5 deg about z.
  Eigen::Isometry3d T_other = config_.T_body_lidar;
  T_other.translation().x() += 0.012;
  T_other.linear() =
      T_other.linear() * Eigen::AngleAxisd(0.5 * M_PI / 180.0, Eigen::Vector3d::UnitZ()).matrix();
  protocol::Handshake moved{params(), 0x1111, kHostSession, T_other};
  std::tie(why, linked) = conflict_of({host_message(moved, 0, params())});
  EXPECT_FALSE(linked);
  EXPECT_NE(why.find("T_body_lidar differs from ours by 12 mm and 0.5 deg"), std::string::npos)
      << why;

  // A host replaying other data; a host with no fingerprint is not compared.
  config_.data_fingerprint = 0xd02;
  protocol::Handshake elsewhere{params(), 0x1111, kHostSession, config_.T_body_lidar, 0xd10};
  std::tie(why, linked) = conflict_of({host_message(elsewhere, 0, params())});
  EXPECT_FALSE(linked);
  EXPECT_NE(why.find("the host replays other data (fingerprint 0000000000000d10; ours: "
                     "0000000000000d02): the two ends were given different bags or sequences"),
            std::string::npos)
      << why;
  elsewhere.data_fingerprint = 0xd02;
  EXPECT_EQ(conflict_of({host_message(elsewhere, 0, params())}), std::pair(std::string(), true));
  elsewhere.data_fingerprint = 0;
  EXPECT_EQ(conflict_of({host_message(elsewhere, 0, params())}), std::pair(std::string(), true));
  const protocol::DecodeResult ours = protocol::decode(Coprocessor(config_).handshake(), {});
  ASSERT_TRUE(ours) << ours.error;
  EXPECT_EQ(std::get<protocol::Handshake>(ours.message->body).data_fingerprint, 0xd02u)
      << "our HANDSHAKE carries ours";
}

TEST_F(CoprocessorRoom, ASecondAnswerToOneRequestIsASecondHost) {
  Coprocessor node(config_);
  node.on_message(ack());
  ASSERT_EQ(node.on_scan(scan1_).size(), 1u);
  ASSERT_EQ(node.on_message(host_message(response1(), 1, params())).size(), 1u);
  EXPECT_TRUE(node.conflict().empty());
  // The same answer again, as a second host on the bus sends it.
  EXPECT_TRUE(node.on_message(host_message(response1(), 1, params())).empty());
  EXPECT_NE(node.conflict().find("a second POSE_RESPONSE for scan 1 (answered up to scan 1): a "
                                 "second host"),
            std::string::npos)
      << node.conflict();
}

TEST_F(CoprocessorRoom, NothingIsSentBeforeTheAckAndOtherParametersAreRejected) {
  Coprocessor node(config_);
  EXPECT_TRUE(node.on_scan(scan1_).empty());
  EXPECT_TRUE(node.on_scan(scan2_).empty());
  EXPECT_EQ(node.scans_before_link(), 2);
  EXPECT_FALSE(node.linked());

  protocol::QuantizerParams other = params();
  other.l_z = 3;
  EXPECT_TRUE(node.on_message(ack(other)).empty());
  EXPECT_EQ(node.rejected_messages(), 1);
  EXPECT_NE(node.last_error().find("quantizer parameters"), std::string::npos) << node.last_error();
  EXPECT_FALSE(node.linked());
  EXPECT_TRUE(node.on_scan(scan1_).empty()) << "still not linked";
  EXPECT_EQ(node.scans_before_link(), 3);
  // A pose response for a scan that was dropped before the link is unknown.
  EXPECT_TRUE(node.on_message(host_message(response1(), 1, params())).empty());
  EXPECT_EQ(node.rejected_messages(), 2);

  EXPECT_TRUE(node.on_message(ack()).empty());
  EXPECT_TRUE(node.linked());
  EXPECT_EQ(node.rejected_messages(), 2);
  const std::vector<Bytes> out = node.on_scan(scan1_);
  ASSERT_EQ(out.size(), 1u);
  const protocol::Message m = decoded(out[0], params());
  EXPECT_EQ(m.header.type, MessageType::kPoseRequest);
  EXPECT_EQ(node.scans_before_link(), 3);
  EXPECT_TRUE(node.take_reports().empty());
}

TEST_F(CoprocessorRoom, PoseRequestMeasurementsStateUpdateInOrder) {
  Coprocessor node(config_);
  node.on_message(ack());

  // Scan 1: one POSE_REQUEST(t_k = scan end).
  std::vector<Bytes> out = node.on_scan(scan1_);
  ASSERT_EQ(out.size(), 1u);
  protocol::Message m = decoded(out[0], params());
  ASSERT_EQ(m.header.type, MessageType::kPoseRequest);
  EXPECT_EQ(std::get<protocol::PoseRequest>(m.body).t_k, scan1_.end);
  const uint32_t id1 = m.header.scan_id;
  EXPECT_NE(id1, 0u);

  // Its pose response: one MEASUREMENTS, no groups (the map is empty).
  out = node.on_message(host_message(response1(), id1, params()));
  ASSERT_EQ(out.size(), 1u);
  const std::size_t measurements1_bytes = out[0].size();
  m = decoded(out[0], params());
  ASSERT_EQ(m.header.type, MessageType::kMeasurements);
  EXPECT_EQ(m.header.scan_id, id1);
  const auto& empty = std::get<protocol::Measurements>(m.body);
  EXPECT_EQ(empty.t_k, kT1);
  EXPECT_TRUE(empty.groups.empty());
  EXPECT_TRUE(empty.floats.empty());
  EXPECT_EQ(node.map().point_count(), 0u);
  EXPECT_TRUE(node.take_reports().empty()) << "the report comes with the state update";

  // Scan 2 before scan 1's state update: its request goes out, scan 1 still waits.
  out = node.on_scan(scan2_);
  ASSERT_EQ(out.size(), 1u);
  m = decoded(out[0], params());
  ASSERT_EQ(m.header.type, MessageType::kPoseRequest);
  EXPECT_EQ(std::get<protocol::PoseRequest>(m.body).t_k, scan2_.end);
  const uint32_t id2 = m.header.scan_id;
  EXPECT_NE(id2, id1);
  EXPECT_EQ(node.pending_scans(), 2u);

  // Scan 1's state update: the map gets scan 1's downsampled points; nothing to send yet.
  out = node.on_message(host_message(protocol::StateUpdate{kT1, T1_}, id1, params()));
  EXPECT_TRUE(out.empty());
  EXPECT_EQ(node.pending_scans(), 1u);
  const std::size_t down1 = front_end(scan1_, response1()).size();
  ASSERT_GT(down1, 1000u);
  EXPECT_EQ(node.map().point_count(), down1);
  std::vector<CoprocessorScanReport> reports = node.take_reports();
  ASSERT_EQ(reports.size(), 1u);
  EXPECT_EQ(reports[0].scan_id, id1);
  EXPECT_EQ(reports[0].t_k, kT1);
  EXPECT_EQ(reports[0].points_in, scan1_.points.size());
  EXPECT_EQ(reports[0].points_preprocessed, scan1_.points.size());
  EXPECT_EQ(reports[0].points_downsampled, down1);
  EXPECT_EQ(reports[0].points_inserted, down1);
  EXPECT_EQ(reports[0].map_points, down1);
  EXPECT_EQ(reports[0].measurements, 0u);
  EXPECT_EQ(reports[0].groups, 0u);
  EXPECT_EQ(reports[0].message_bytes, measurements1_bytes);
  EXPECT_TRUE(node.take_reports().empty());

  // Scan 2's response: its MEASUREMENTS.
  out = node.on_message(host_message(response2(), id2, params()));
  EXPECT_EQ(node.rejected_messages(), 0) << node.last_error();
  ASSERT_EQ(out.size(), 1u);
  m = decoded(out[0], params());
  ASSERT_EQ(m.header.type, MessageType::kMeasurements);
  EXPECT_EQ(m.header.scan_id, id2);
  const auto& meas = std::get<protocol::Measurements>(m.body);
  EXPECT_EQ(meas.t_k, kT2);
  EXPECT_FALSE(meas.groups.empty());

  // Scan 2's state update: inserted, reported.
  out = node.on_message(host_message(protocol::StateUpdate{kT2, T1_ * T_rel_}, id2, params()));
  EXPECT_TRUE(out.empty());
  reports = node.take_reports();
  ASSERT_EQ(reports.size(), 1u);
  EXPECT_EQ(reports[0].scan_id, id2);
  EXPECT_EQ(reports[0].measurements, protocol::measurement_count(meas));
  EXPECT_EQ(reports[0].groups, meas.groups.size());
  EXPECT_GT(reports[0].map_points, down1);
  EXPECT_EQ(reports[0].map_points, node.map().point_count());
  EXPECT_EQ(reports[0].map_points, down1 + reports[0].points_inserted);
  EXPECT_EQ(node.rejected_messages(), 0) << node.last_error();
  EXPECT_EQ(node.scans_abandoned(), 0);
  EXPECT_TRUE(node.take_abandoned().empty());
  EXPECT_EQ(node.pending_scans(), 0u);
}

TEST_F(CoprocessorRoom, QuantizedMeasurementsMatchAnIndependentRecomputation) {
  Coprocessor node(config_);
  const protocol::Message m = run_two_scans(node);
  const auto& meas = std::get<protocol::Measurements>(m.body);
  EXPECT_TRUE(meas.floats.empty());

  std::size_t match_count = 0;
  const std::vector<Expected> expected =
      expected_scan2(over_the_wire(T1_), over_the_wire(response2()), &match_count);
  const std::size_t down2 = front_end(scan2_, over_the_wire(response2())).size();
  ASSERT_GT(down2, 1000u);
  EXPECT_GT(expected.size(), down2 * 9 / 10) << "nearly every point lies on a wall of the map";

  // Geometry, independent of the association code: every match is on one of the room's walls
  // (after undistortion with the true motion), its canonical normal is that wall's, and its
  // residual is the posterior's error dp along it.
  const Eigen::Isometry3d T2 = T1_ * T_rel_;
  for (const Expected& e : expected) {
    const auto [distance_m, axis] = wall_distance(T2 * config_.T_body_lidar * e.p_lidar);
    EXPECT_LT(distance_m, 1e-3);
    EXPECT_GT(e.normal_world.dot(wall_normal(axis)), 1.0 - 1e-6);
    EXPECT_NEAR(e.z_m, wall_normal(axis).dot(dp_world_), 2e-4);
  }

  // The groups: sorted by key, no duplicates, exactly the three wall orientations, one residual
  // code each (u . dp is 0.01 m or more from every code boundary).
  const protocol::Quantizer quantizer(params());
  ASSERT_EQ(meas.groups.size(), 3u);
  for (std::size_t g = 1; g < meas.groups.size(); ++g) {
    EXPECT_LT(meas.groups[g - 1].key, meas.groups[g].key) << "sorted, unique keys";
  }
  std::map<uint32_t, int> wall_of_key;
  for (int axis = 0; axis < 3; ++axis) wall_of_key[quantizer.bucket_key(wall_normal(axis))] = axis;
  ASSERT_EQ(wall_of_key.size(), 3u);
  std::size_t members = 0;
  for (const auto& group : meas.groups) {
    ASSERT_TRUE(wall_of_key.count(group.key)) << group.key;
    const int axis = wall_of_key[group.key];
    const double z = wall_normal(axis).dot(dp_world_);
    ASSERT_GT(std::abs(z), 0.009);
    for (const auto& member : group.members) {
      EXPECT_EQ(member.z_code, quantizer.residual_code(z)) << axis;
    }
    members += group.members.size();
  }

  // Exactly the recomputation, member by member (resampling off: every in-range match, grouped
  // by key, in point order).
  GroupsByKey by_key;
  for (const Expected& e : expected)
    by_key[e.key].push_back(member_of(quantizer, e.z_m, e.p_lidar));
  expect_groups(meas, by_key);
  EXPECT_EQ(members, expected.size());
  EXPECT_EQ(protocol::measurement_count(meas), expected.size());

  // The report agrees once scan 2 is inserted.
  node.on_message(host_message(protocol::StateUpdate{kT2, T2}, m.header.scan_id, params()));
  const std::vector<CoprocessorScanReport> reports = node.take_reports();
  ASSERT_EQ(reports.size(), 1u);
  EXPECT_EQ(reports[0].points_downsampled, down2);
  EXPECT_EQ(reports[0].matches, match_count);
  EXPECT_EQ(reports[0].in_range, expected.size());
  EXPECT_EQ(reports[0].measurements, expected.size());
  EXPECT_EQ(reports[0].groups, 3u);
}

// The residual-vector mode (the paper's text): a member's key is that of n = z u, its code that
// of |z|. Geometrically, each group's reconstructed vector lies within half an axis cell of one
// wall's (u . dp) u and its members' cells hold |u . dp| (one component, 0.02 m, is on a cell
// edge); member by member the stream is the independent recomputation's.
TEST_F(CoprocessorRoom, ResidualVectorModeKeysTheResidualVector) {
  config_.quantizer.mode = protocol::RqMode::kResidualVector;
  Coprocessor node(config_);
  const protocol::Message m = run_two_scans(node);
  const auto& meas = std::get<protocol::Measurements>(m.body);
  const std::vector<Expected> expected =
      expected_scan2(over_the_wire(T1_), over_the_wire(response2()));
  ASSERT_GT(expected.size(), 1000u);

  const protocol::Quantizer quantizer(params());
  const double half_axis_cell_m = params().r_thr_m / (1 << params().l_n);  // 2 r_thr / 2^l_n / 2
  ASSERT_EQ(meas.groups.size(), 3u) << "one key per wall: dp's three components";
  for (const auto& group : meas.groups) {
    const Eigen::Vector3d n_key = quantizer.bucket_vector(group.key);
    int walls = 0;
    for (int axis = 0; axis < 3; ++axis) {
      const Eigen::Vector3d u = wall_normal(axis);
      const double z = u.dot(dp_world_);
      if ((n_key - z * u).cwiseAbs().maxCoeff() > half_axis_cell_m) continue;
      ++walls;
      for (const auto& member : group.members) {  // 2e-4 m: the residuals' error (above)
        const protocol::Interval cell = quantizer.residual_interval(member.z_code);
        EXPECT_LE(cell.lo_m, std::abs(z) + 2e-4);
        EXPECT_GE(cell.hi_m, std::abs(z) - 2e-4);
      }
    }
    EXPECT_EQ(walls, 1) << "key " << group.key;
  }

  GroupsByKey by_key;
  for (const Expected& e : expected) {
    const uint32_t key = quantizer.bucket_key(quantizer.residual_in_range(e.z_m) * e.normal_world);
    by_key[key].push_back(member_of(quantizer, std::abs(e.z_m), e.p_lidar));
  }
  expect_groups(meas, by_key);
}

TEST_F(CoprocessorRoom, ResidualsOutsideTheRangeAreGatedOut) {
  // r_thr below two of the three |u . dp| (0.03, 0.02, 0.01): only the 0.01 m wall survives.
  config_.quantizer.r_thr_m = 0.015;
  Coprocessor node(config_);
  const protocol::Message m = run_two_scans(node);
  const auto& meas = std::get<protocol::Measurements>(m.body);
  const std::vector<Expected> expected =
      expected_scan2(over_the_wire(T1_), over_the_wire(response2()));
  ASSERT_FALSE(expected.empty());
  const protocol::Quantizer quantizer(params());
  ASSERT_EQ(meas.groups.size(), 1u);
  int kept_axis = -1;
  for (int axis = 0; axis < 3; ++axis) {
    if (std::abs(wall_normal(axis).dot(dp_world_)) < 0.015) kept_axis = axis;
  }
  ASSERT_GE(kept_axis, 0);
  EXPECT_EQ(meas.groups[0].key, quantizer.bucket_key(wall_normal(kept_axis)));
  EXPECT_EQ(meas.groups[0].members.size(), expected.size());
  for (const Expected& e : expected) EXPECT_LT(std::abs(e.z_m), 0.015);
}

TEST_F(CoprocessorRoom, ResamplingKeepsASubsetOfEachBucket) {
  config_.resample.enabled = true;
  Coprocessor node(config_);
  const protocol::Message m = run_two_scans(node);
  const auto& meas = std::get<protocol::Measurements>(m.body);
  const std::vector<Expected> expected =
      expected_scan2(over_the_wire(T1_), over_the_wire(response2()));
  const protocol::Quantizer quantizer(params());
  std::map<uint32_t, std::vector<protocol::QuantizedMember>> by_key;
  for (const Expected& e : expected) {
    protocol::QuantizedMember member;
    member.z_code = quantizer.residual_code(e.z_m);
    for (int axis = 0; axis < 3; ++axis)
      member.p_code[axis] = quantizer.point_code(e.p_lidar[axis]);
    by_key[e.key].push_back(member);
  }
  ASSERT_EQ(meas.groups.size(), by_key.size());
  const std::size_t sent = protocol::measurement_count(meas);
  EXPECT_GT(sent, 0u);
  EXPECT_LT(sent, expected.size() / 2) << "voxels of >= 0.8 m thin a 0.3 m grid";
  for (const auto& group : meas.groups) {
    ASSERT_TRUE(by_key.count(group.key));
    const auto& pool = by_key[group.key];
    for (const auto& member : group.members) {
      EXPECT_NE(std::find(pool.begin(), pool.end(), member), pool.end());
    }
  }
}

TEST_F(CoprocessorRoom, MotionSamplesUndistortASweepThatIsNotAtConstantVelocity) {
  // Scan 2's sweep wobbles: on top of the constant-velocity motion, a rotation about the body's
  // x axis by 0.02 sin(pi s) rad, s = 0 at the sweep start and 1 at its end, so dT_k is unchanged
  // and the constant-velocity interpolation misses the wobble (0.02 rad mid-sweep, centimetres on
  // the walls). With the true motion sampled at four times, the residuals are the posterior's
  // error u . dp again, up to the piecewise-linear interpolation of the wobble (~1e-3 rad).
  config_.quantizer.encoding = protocol::MeasurementEncoding::kFloat32;
  config_.quantizer.r_thr_m = 0.5;  // keep the constant-velocity run's large residuals too
  const double dt_s = kScanPeriod_ns * 1e-9;
  const auto T_end_body = [&](double t_rel_end_s) {
    const double s = (t_rel_end_s + dt_s) / dt_s;
    return end_body(T_rel_, dt_s, t_rel_end_s) *
           Eigen::Isometry3d(
               Eigen::AngleAxisd(0.02 * std::sin(M_PI * s), Eigen::Vector3d::UnitX()));
  };
  const Eigen::Isometry3d T2 = T1_ * T_rel_;
  scan2_ = make_scan(room_points(0.3, 0.1, 1.5, 2), kT2,
                     [&](double t) { return T2 * T_end_body(t) * config_.T_body_lidar; });
  const auto residual_errors = [&] {
    Coprocessor node(config_);
    const auto meas = std::get<protocol::Measurements>(run_two_scans(node).body);
    std::vector<double> errors;
    for (const protocol::FloatMeasurement& f : meas.floats) {
      const int axis = wall_distance(T2 * config_.T_body_lidar * f.p_lidar.cast<double>()).second;
      errors.push_back(std::abs(f.residual_m - wall_normal(axis).dot(dp_world_)));
    }
    std::sort(errors.begin(), errors.end());
    return errors;
  };
  const std::vector<double> constant_velocity = residual_errors();
  for (const uint32_t before_us : {80'000u, 60'000u, 40'000u, 20'000u}) {
    const Eigen::Isometry3d T = T_end_body(-1e-6 * before_us);
    motion2_.push_back(
        {before_us, common::so3_log(T.linear()).cast<float>(), T.translation().cast<float>()});
  }
  const std::vector<double> sampled = residual_errors();
  ASSERT_GT(constant_velocity.size(), 1000u);
  ASSERT_GT(sampled.size(), 1000u);
  const auto percentile = [](const std::vector<double>& e, double q) {
    return e[static_cast<std::size_t>(q * (e.size() - 1))];
  };
  EXPECT_LT(percentile(sampled, 0.95), 0.004);
  EXPECT_GT(percentile(constant_velocity, 0.5), 0.01) << "the wobble is visible without samples";
}

TEST_F(CoprocessorRoom, AHostPriorSpreadRegularizesTheReAssociation) {
  // Scan 2's prior is 3.7 cm off. Re-association moves the planes' pose towards the truth; a
  // spread from the host that pins the pose (10 um, 1 urad) keeps them at the prior, as with no
  // re-association at all. The message is the co-processor's only output, so compare it.
  const auto scan2_measurements = [&](const CoprocessorConfig& config,
                                      const std::optional<protocol::Matrix6f>& spread) {
    Coprocessor node(config);
    protocol::PoseResponse r2 = response2();
    r2.prior_pose_sqrt_cov = spread;
    return std::get<protocol::Measurements>(run_two_scans(node, r2).body);
  };
  protocol::Matrix6f pinned = protocol::Matrix6f::Zero();
  pinned.diagonal() << 1e-5f, 1e-5f, 1e-5f, 1e-6f, 1e-6f, 1e-6f;
  CoprocessorConfig at_prior = config_;
  at_prior.refine.iterations = 0;
  CoprocessorConfig refined = config_;
  refined.refine.iterations = 5;
  const protocol::Measurements reference = scan2_measurements(at_prior, std::nullopt);
  ASSERT_GT(protocol::measurement_count(reference), 100u);
  EXPECT_EQ(scan2_measurements(refined, pinned), reference);
  EXPECT_NE(scan2_measurements(refined, std::nullopt), reference) << "re-association matters here";
  refined.refine.use_host_prior = false;
  EXPECT_NE(scan2_measurements(refined, pinned), reference) << "the spread ignored when asked";
}

TEST_F(CoprocessorRoom, ResidualsAnchoredAtTheRefinedPoseAreExactForTheHostAtThatPose) {
  // Scan 2's prior is 3.7 cm off; the re-association converges to the true pose T2 (a noise-free
  // room of ~1000 points against a 5 cm prior). The host models a measurement as
  // z + n_b . (T p_q - T_prior p_q) with its bucket normal n_b and dequantized point p_q. With the
  // residual anchored at the refined pose that model is exact at T2 (the true residual there is
  // 0): 0 lies in every interval. Anchored at the prior, the error is (u - n_b) . dp, almost 2 mm
  // for these walls' codes, three cells of l_z = 8 bits (0.6 mm).
  config_.quantizer.l_z = 8;
  config_.refine.iterations = 5;
  const Eigen::Isometry3d T2 = T1_ * T_rel_;
  const protocol::PoseResponse r2 = over_the_wire(response2());
  const Eigen::Isometry3d T_prior = r2.T_world_body_prev * r2.T_prev_k;
  const auto worst_error_at_truth = [&](ResidualAnchor anchor) {
    config_.refine.anchor = anchor;
    Coprocessor node(config_);
    const protocol::Message message = run_two_scans(node);
    const auto residuals =
        host::dequantize_measurements(std::get<protocol::Measurements>(message.body), params(),
                                      config_.T_body_lidar, message.header.scan_id);
    EXPECT_GT(residuals.size(), 900u);
    double worst_m = 0.0;
    for (const host::QuantizedResidual& m : residuals) {
      const double change = m.normal_world.dot(T2 * m.p_body - T_prior * m.p_body);
      const double lo = m.z_lo_m + change, hi = m.z_hi_m + change;  // where z lies at T2
      worst_m = std::max(worst_m, std::max(lo, -hi));               // 0 when 0 is inside
    }
    return worst_m;
  };
  EXPECT_LT(worst_error_at_truth(ResidualAnchor::kRefined), 2e-4);
  EXPECT_GT(worst_error_at_truth(ResidualAnchor::kPrior), 1e-3);
}

// With the dither on, the co-processor codes each residual with its member's dither and the
// host's dequantization takes it off again: every interval holds the residual the float32
// encoding sends for the same member (the same associations in the same order), and the codes
// differ from the undithered ones on a good share of the members.
TEST_F(CoprocessorRoom, DitheredCodesDequantizeToIntervalsHoldingTheResiduals) {
  config_.quantizer.r_thr_m = 0.04;  // l_z = 2: cells of 2 cm
  config_.quantizer.r_gate_m = 0.3;
  const auto measurements_of = [&](bool dither, protocol::MeasurementEncoding encoding) {
    config_.quantizer.dither = dither;
    config_.quantizer.encoding = encoding;
    Coprocessor node(config_);
    const protocol::Message message = run_two_scans(node);
    return std::pair{std::get<protocol::Measurements>(message.body), message.header.scan_id};
  };
  const auto [floats, float_scan] = measurements_of(false, protocol::MeasurementEncoding::kFloat32);
  const auto [plain, plain_scan] =
      measurements_of(false, protocol::MeasurementEncoding::kQuantized);
  const auto [dithered, scan_id] = measurements_of(true, protocol::MeasurementEncoding::kQuantized);
  const auto intervals =
      host::dequantize_measurements(dithered, params(), config_.T_body_lidar, scan_id);
  ASSERT_GT(intervals.size(), 500u);
  ASSERT_EQ(floats.floats.size(), intervals.size());
  for (std::size_t i = 0; i < intervals.size(); ++i) {
    const double z = floats.floats[i].residual_m;  // float32: within 1e-8 m of the coded value
    EXPECT_LE(intervals[i].z_lo_m, z + 1e-7) << i;
    EXPECT_GE(intervals[i].z_hi_m, z - 1e-7) << i;
  }
  // Member i's code is that of its residual plus the dither of (scan_id, i), in stream order.
  const protocol::Quantizer q(params());
  std::size_t changed = 0, mismatched = 0;
  uint32_t i = 0;
  for (std::size_t g = 0; g < plain.groups.size(); ++g) {
    for (std::size_t j = 0; j < plain.groups[g].members.size(); ++j, ++i) {
      const uint32_t code = dithered.groups[g].members[j].z_code;
      changed += plain.groups[g].members[j].z_code != code;
      mismatched += q.dithered_residual_code(floats.floats[i].residual_m, scan_id, i) != code;
    }
  }
  EXPECT_EQ(i, intervals.size());
  EXPECT_LE(mismatched, 2u) << "only where float32 rounding crosses a cell edge";
  EXPECT_GT(changed, 50u) << "the dither moves codes";
}

TEST_F(CoprocessorRoom, UnderACapTheFloatBaselineSendsTheMeasurementsQlioWould) {
  config_.budget.max_message_bytes = 600;  // well below the scan's ~1000 associations
  Coprocessor quantized_node(config_);
  const auto quantized = std::get<protocol::Measurements>(run_two_scans(quantized_node).body);
  config_.quantizer.encoding = protocol::MeasurementEncoding::kFloat32;
  Coprocessor float_node(config_);
  const auto floats = std::get<protocol::Measurements>(run_two_scans(float_node).body);
  ASSERT_TRUE(floats.groups.empty());
  // The quantized members in message order (by key, then point order), as the float ones are.
  std::vector<std::array<uint32_t, 3>> codes;
  for (const auto& group : quantized.groups) {
    for (const auto& member : group.members) {
      codes.push_back({member.p_code[0], member.p_code[1], member.p_code[2]});
    }
  }
  ASSERT_GT(codes.size(), 50u);
  ASSERT_EQ(floats.floats.size(), codes.size());
  const protocol::Quantizer q(config_.quantizer);
  for (std::size_t i = 0; i < codes.size(); ++i) {
    const Eigen::Vector3f& p = floats.floats[i].p_lidar;
    EXPECT_EQ(
        (std::array<uint32_t, 3>{q.point_code(p.x()), q.point_code(p.y()), q.point_code(p.z())}),
        codes[i])
        << i;
  }
}

TEST_F(CoprocessorRoom, Float32MeasurementsCarryTheMatches) {
  config_.quantizer.encoding = protocol::MeasurementEncoding::kFloat32;
  Coprocessor node(config_);
  const protocol::Message m = run_two_scans(node);
  const auto& meas = std::get<protocol::Measurements>(m.body);
  EXPECT_TRUE(meas.groups.empty());
  std::vector<Expected> expected = expected_scan2(over_the_wire(T1_), over_the_wire(response2()));
  ASSERT_GT(expected.size(), 1000u);
  // Bucket order: by key, then point order.
  std::stable_sort(expected.begin(), expected.end(),
                   [](const Expected& a, const Expected& b) { return a.key < b.key; });
  ASSERT_EQ(meas.floats.size(), expected.size());
  for (std::size_t i = 0; i < expected.size(); ++i) {
    const protocol::FloatMeasurement& f = meas.floats[i];
    const Expected& e = expected[i];
    EXPECT_EQ(f.p_lidar, e.p_lidar.cast<float>()) << i;
    EXPECT_LT((f.normal_world.cast<double>() - e.normal_world).cwiseAbs().maxCoeff(), 1e-7) << i;
    EXPECT_NEAR(f.residual_m, e.z_m, 1e-8) << i;
    // And the geometry: the wall's canonical normal, the residual u . dp.
    const int axis = wall_distance((T1_ * T_rel_) * config_.T_body_lidar * e.p_lidar).second;
    EXPECT_GT(f.normal_world.cast<double>().dot(wall_normal(axis)), 1.0 - 1e-6);
    EXPECT_NEAR(f.residual_m, wall_normal(axis).dot(dp_world_), 2e-4);
  }
}

TEST_F(CoprocessorRoom, MalformedAndUnexpectedMessagesAreRejectedWithoutEffect) {
  Coprocessor node(config_);
  node.on_message(ack());
  const std::vector<Bytes> request = node.on_scan(scan1_);
  ASSERT_EQ(request.size(), 1u);
  const uint32_t id = decoded(request[0], params()).header.scan_id;
  const Bytes response = host_message(response1(), id, params());

  std::mt19937 rng(7);
  Bytes garbage(64);
  for (auto& b : garbage) b = static_cast<uint8_t>(rng());
  garbage[0] = 0xee;  // not the protocol version
  Bytes trailing = response;
  trailing.push_back(0);
  Bytes wrong_version = response;
  wrong_version[0] = protocol::kProtocolVersion + 1;
  const std::vector<Bytes> bad = {Bytes{},
                                  Bytes(response.begin(), response.begin() + 5),
                                  Bytes(response.begin(), response.end() - 1),
                                  garbage,
                                  trailing,
                                  wrong_version};
  int64_t rejected = 0;
  for (const Bytes& bytes : bad) {
    EXPECT_TRUE(node.on_message(bytes).empty());
    EXPECT_EQ(node.rejected_messages(), ++rejected);
    EXPECT_NE(node.last_error().find("co-processor: "), std::string::npos);
    EXPECT_TRUE(node.linked());
  }
  // Unexpected: a STATE_UPDATE before the scan's measurements, one for an unknown scan, a pose
  // response for an unknown scan, a message type the host never sends.
  EXPECT_TRUE(node.on_message(host_message(protocol::StateUpdate{kT1, T1_}, id, params())).empty());
  EXPECT_EQ(node.rejected_messages(), ++rejected);
  EXPECT_NE(node.last_error().find("STATE_UPDATE"), std::string::npos) << node.last_error();
  EXPECT_TRUE(node.on_message(host_message(protocol::PoseRequest{kT1}, id, params())).empty());
  EXPECT_EQ(node.rejected_messages(), ++rejected);
  EXPECT_TRUE(node.on_message(host_message(response1(), id + 5, params())).empty());
  EXPECT_EQ(node.rejected_messages(), ++rejected);
  EXPECT_NE(node.last_error().find("POSE_RESPONSE"), std::string::npos) << node.last_error();
  protocol::PoseResponse wrong_time = response1();
  wrong_time.t_k = kT1.plus_ns(1);
  EXPECT_TRUE(node.on_message(host_message(wrong_time, id, params())).empty());
  EXPECT_EQ(node.rejected_messages(), ++rejected);
  // A heartbeat is fine and does nothing.
  EXPECT_TRUE(node.on_message(host_message(protocol::Heartbeat{kT1}, 0, params())).empty());
  EXPECT_EQ(node.rejected_messages(), rejected);
  EXPECT_EQ(node.map().point_count(), 0u);

  // The intact response still works: the state did not change.
  std::vector<Bytes> out = node.on_message(response);
  ASSERT_EQ(out.size(), 1u);
  EXPECT_EQ(decoded(out[0], params()).header.type, MessageType::kMeasurements);
  EXPECT_TRUE(node.on_message(response).empty()) << "a second response for the scan";
  EXPECT_EQ(node.rejected_messages(), ++rejected);
  // A STATE_UPDATE for an unknown scan (the measurements are out now) is still rejected, and the
  // map stays empty until the right one.
  EXPECT_TRUE(
      node.on_message(host_message(protocol::StateUpdate{kT1, T1_}, id + 1, params())).empty());
  EXPECT_EQ(node.rejected_messages(), ++rejected);
  EXPECT_NE(node.last_error().find("STATE_UPDATE"), std::string::npos) << node.last_error();
  EXPECT_TRUE(node.on_message(host_message(protocol::StateUpdate{kT2, T1_}, id, params())).empty());
  EXPECT_EQ(node.rejected_messages(), ++rejected) << "wrong t_k";
  EXPECT_EQ(node.map().point_count(), 0u);
  EXPECT_TRUE(node.take_reports().empty());
  node.on_message(host_message(protocol::StateUpdate{kT1, T1_}, id, params()));
  EXPECT_EQ(node.rejected_messages(), rejected);
  EXPECT_EQ(node.map().point_count(), front_end(scan1_, response1()).size());
  EXPECT_EQ(node.take_reports().size(), 1u);
}

TEST_F(CoprocessorRoom, APoseResponseAbandonsEveryEarlierScan) {
  Coprocessor node(config_);
  node.on_message(ack());
  // Scan 1 got no answer (its request or response was lost); the host answers scan 2.
  const uint32_t id1 = decoded(node.on_scan(scan1_).at(0), params()).header.scan_id;
  const uint32_t id2 = decoded(node.on_scan(scan2_).at(0), params()).header.scan_id;
  std::vector<Bytes> out = node.on_message(host_message(response2(), id2, params()));
  ASSERT_EQ(out.size(), 1u);
  protocol::Message m = decoded(out[0], params());
  EXPECT_EQ(m.header.type, MessageType::kMeasurements);
  EXPECT_EQ(m.header.scan_id, id2);
  EXPECT_TRUE(std::get<protocol::Measurements>(m.body).groups.empty()) << "scan 1 is not mapped";
  EXPECT_EQ(node.scans_abandoned(), 1);
  std::vector<AbandonedScan> abandoned = node.take_abandoned();
  ASSERT_EQ(abandoned.size(), 1u);
  EXPECT_EQ(abandoned[0].scan_id, id1);
  EXPECT_EQ(abandoned[0].t_k, kT1);
  EXPECT_EQ(abandoned[0].reason, AbandonReason::kNoPoseResponse);
  EXPECT_NE(node.last_abandoned().find("no_pose_response"), std::string::npos)
      << node.last_abandoned();
  EXPECT_EQ(node.rejected_messages(), 0) << node.last_error();
  // Scan 1's response or state update after all: rejected, never inserted.
  EXPECT_TRUE(node.on_message(host_message(response1(), id1, params())).empty());
  EXPECT_TRUE(
      node.on_message(host_message(protocol::StateUpdate{kT1, T1_}, id1, params())).empty());
  EXPECT_EQ(node.rejected_messages(), 2);
  EXPECT_EQ(node.map().point_count(), 0u);
  // Scan 2 goes on.
  EXPECT_TRUE(node.on_message(host_message(protocol::StateUpdate{kT2, T1_ * T_rel_}, id2, params()))
                  .empty());
  const std::vector<CoprocessorScanReport> reports = node.take_reports();
  ASSERT_EQ(reports.size(), 1u);
  EXPECT_EQ(reports[0].scan_id, id2);
  EXPECT_EQ(node.map().point_count(), reports[0].points_inserted);
  EXPECT_EQ(node.scans_abandoned(), 1);
  EXPECT_EQ(node.pending_scans(), 0u);
}

TEST_F(CoprocessorRoom, AScanWhoseStateUpdateDoesNotComeIsAbandonedUnmapped) {
  Coprocessor node(config_);
  node.on_message(ack());
  const uint32_t id1 = decoded(node.on_scan(scan1_).at(0), params()).header.scan_id;
  ASSERT_EQ(node.on_message(host_message(response1(), id1, params())).size(), 1u);
  const uint32_t id2 = decoded(node.on_scan(scan2_).at(0), params()).header.scan_id;
  // Scan 1's STATE_UPDATE was lost (or the host timed its MEASUREMENTS out): scan 2 is answered.
  const std::vector<Bytes> out = node.on_message(host_message(response2(), id2, params()));
  ASSERT_EQ(out.size(), 1u);
  EXPECT_TRUE(std::get<protocol::Measurements>(decoded(out[0], params()).body).groups.empty());
  const std::vector<AbandonedScan> abandoned = node.take_abandoned();
  ASSERT_EQ(abandoned.size(), 1u);
  EXPECT_EQ(abandoned[0].scan_id, id1);
  EXPECT_EQ(abandoned[0].reason, AbandonReason::kNoStateUpdate);
  EXPECT_TRUE(node.take_reports().empty()) << "scan 1's report is never produced";
  EXPECT_TRUE(
      node.on_message(host_message(protocol::StateUpdate{kT1, T1_}, id1, params())).empty());
  EXPECT_EQ(node.rejected_messages(), 1);
  EXPECT_EQ(node.map().point_count(), 0u);
}

TEST_F(CoprocessorRoom, PendingScansAreBoundedAndAbandonedOldestFirst) {
  config_.max_pending_scans = 4;
  Coprocessor node(config_);
  node.on_message(ack());
  std::vector<uint32_t> ids;
  for (int i = 0; i < 10; ++i) {
    const std::vector<Bytes> out = node.on_scan(i % 2 == 0 ? scan1_ : scan2_);
    ASSERT_EQ(out.size(), 1u) << "the request";
    ids.push_back(decoded(out[0], params()).header.scan_id);
    EXPECT_EQ(node.pending_scans(), std::min<std::size_t>(i + 1, 4));
  }
  std::vector<AbandonedScan> abandoned = node.take_abandoned();
  ASSERT_EQ(abandoned.size(), 6u);
  for (std::size_t i = 0; i < abandoned.size(); ++i) {
    EXPECT_EQ(abandoned[i].scan_id, ids[i]);
    EXPECT_EQ(abandoned[i].reason, AbandonReason::kPendingLimit);
  }
  // The newest four still wait: the host may answer the newest.
  node.abandon_pending();
  abandoned = node.take_abandoned();
  ASSERT_EQ(abandoned.size(), 4u);
  for (std::size_t i = 0; i < abandoned.size(); ++i) {
    EXPECT_EQ(abandoned[i].scan_id, ids[6 + i]);
    EXPECT_EQ(abandoned[i].reason, AbandonReason::kRunEnded);
  }
  EXPECT_EQ(node.scans_abandoned(), 10);
  EXPECT_EQ(node.pending_scans(), 0u);
  EXPECT_EQ(node.map().point_count(), 0u);

  config_.max_pending_scans = 0;
  EXPECT_THROW(Coprocessor bad(config_), std::invalid_argument);
}

// ---------------------------------------------------------------------------------------------
// A real Coprocessor and a real HostNode wired together, the test's link between them dropping
// chosen messages. The sensor rests in the room (body at the host's world origin: a static,
// gravity-aligned start), IMU at 200 Hz, a scan every 100 ms on an IMU stamp. Delivery is
// instantaneous and in order.

constexpr int64_t kImuPeriod_ns = 5'000'000;
constexpr int kSamplesPerScan = static_cast<int>(kScanPeriod_ns / kImuPeriod_ns);
const Stamp kImuStart = Stamp::from_ns(100'000'000'000);

struct Dropped {
  MessageType type;
  uint32_t scan_id;
};

class WiredNodes : public CoprocessorRoom {
 protected:
  using Drop = std::function<bool(const protocol::Header&)>;

  WiredNodes() {
    host_config_.T_body_lidar = config_.T_body_lidar;
    const Eigen::Isometry3d T_world_lidar = config_.T_body_lidar;
    scan_ = make_scan(room_points(0.3, 0.1, 0.5, 3), kT1, [&](double) { return T_world_lidar; });
  }

  /// Runs `scans` scans (the first at 0.2 s, after the IMU initialization) and `tail_s` of IMU
  /// after the last, dropping the messages `drop` selects (never the handshakes).
  void run(int scans, double tail_s, const Drop& drop) {
    cop_ = std::make_unique<Coprocessor>(config_);
    host_ = std::make_unique<host::HostNode>(host_config_);
    deliver(true, {cop_->handshake()}, drop);
    const int first = 2 * kSamplesPerScan;
    const int last = first + (scans - 1) * kSamplesPerScan;
    const int end = last + static_cast<int>(tail_s * 1e9 / kImuPeriod_ns);
    for (int i = 0; i <= end; ++i) {
      common::ImuSample imu;
      imu.stamp = kImuStart.plus_ns(i * kImuPeriod_ns);
      imu.acc_mps2 = {0.0, 0.0, 9.81};
      deliver(false, host_->on_imu(imu), drop);
      if (i >= first && i <= last && (i - first) % kSamplesPerScan == 0) {
        common::LidarScan scan = scan_;
        scan.end = imu.stamp;
        scan.start = imu.stamp.plus_ns(-kScanPeriod_ns);
        deliver(true, cop_->on_scan(scan), drop);
        ++scans_sent_;
      }
    }
    ASSERT_TRUE(cop_->linked());
    ASSERT_EQ(cop_->scans_before_link(), 0);
    for (auto& r : cop_->take_reports()) inserted_.push_back(r);
    for (auto& r : host_->take_reports()) fused_.push_back(r);
  }

  /// Delivers messages (and the answers they cause) in order; `to_host`: the co-processor sent
  /// `messages`.
  void deliver(bool to_host, std::vector<Bytes> messages, const Drop& drop) {
    std::deque<std::pair<bool, Bytes>> queue;
    for (auto& m : messages) queue.emplace_back(to_host, std::move(m));
    while (!queue.empty()) {
      auto [to_h, bytes] = std::move(queue.front());
      queue.pop_front();
      const std::optional<protocol::Header> h = protocol::decode_header(bytes);
      ASSERT_TRUE(h);
      if (h->type != MessageType::kHandshake && drop(*h)) {
        dropped_.push_back({h->type, h->scan_id});
        continue;
      }
      for (auto& answer : to_h ? host_->on_message(bytes) : cop_->on_message(bytes)) {
        queue.emplace_back(!to_h, std::move(answer));
      }
    }
  }

  /// Drops the one message of `type` for scan `scan_id`.
  static Drop drop_one(MessageType type, uint32_t scan_id) {
    return [=](const protocol::Header& h) { return h.type == type && h.scan_id == scan_id; };
  }

  static std::set<uint32_t> ids_of(const auto& items) {
    std::set<uint32_t> ids;
    for (const auto& item : items) ids.insert(item.scan_id);
    return ids;
  }
  std::set<uint32_t> all_ids() const {
    std::set<uint32_t> ids;
    for (uint32_t id = 1; id <= static_cast<uint32_t>(scans_sent_); ++id) ids.insert(id);
    return ids;
  }

  /// The map holds exactly what the inserted scans' reports say they added.
  void expect_map_of_inserted_scans() const {
    std::size_t points = 0;
    for (const auto& r : inserted_) points += r.points_inserted;
    EXPECT_EQ(cop_->map().point_count(), points);
    ASSERT_FALSE(inserted_.empty());
    EXPECT_EQ(inserted_.back().map_points, points);
  }

  /// One lost message of `type` for scan kLost: the run goes on, the scan is counted once.
  void run_with_one_loss(MessageType type) {
    run(30, 1.0, drop_one(type, kLost));
    ASSERT_EQ(dropped_.size(), 1u) << "the test's own record";
    EXPECT_EQ(dropped_[0].type, type);
    EXPECT_EQ(dropped_[0].scan_id, kLost);
    EXPECT_EQ(cop_->rejected_messages(), 0) << cop_->last_error();
    EXPECT_EQ(host_->rejected_messages(), 0) << host_->last_error();
    EXPECT_EQ(cop_->pending_scans(), 0u);

    // The co-processor: every scan inserted but the lost one, abandoned once.
    std::set<uint32_t> others = all_ids();
    others.erase(kLost);
    EXPECT_EQ(ids_of(inserted_), others);
    EXPECT_EQ(cop_->scans_abandoned(), static_cast<int64_t>(dropped_.size()));
    const std::vector<AbandonedScan> abandoned = cop_->take_abandoned();
    ASSERT_EQ(abandoned.size(), 1u);
    EXPECT_EQ(abandoned[0].scan_id, kLost);
    const bool before_measurements =
        type == MessageType::kPoseRequest || type == MessageType::kPoseResponse;
    EXPECT_EQ(abandoned[0].reason,
              before_measurements ? AbandonReason::kNoPoseResponse : AbandonReason::kNoStateUpdate);
    expect_map_of_inserted_scans();

    // The host: the lost scan is fused only when just its STATE_UPDATE was lost; it waited for
    // MEASUREMENTS in vain (timed out) when they or the POSE_RESPONSE were lost.
    const bool host_fused = type == MessageType::kStateUpdate;
    EXPECT_EQ(ids_of(fused_), host_fused ? all_ids() : others);
    const bool host_waited =
        type == MessageType::kPoseResponse || type == MessageType::kMeasurements;
    EXPECT_EQ(host_->scans_timed_out(), host_waited ? 1 : 0) << host_->last_timeout();
    for (const auto& r : fused_) {
      if (r.scan_id > 1) {
        EXPECT_TRUE(r.applied) << "scan " << r.scan_id << " fused its matches";
      }
    }
  }

  static constexpr uint32_t kLost = 10;
  host::HostNodeConfig host_config_;
  common::LidarScan scan_;
  std::unique_ptr<Coprocessor> cop_;
  std::unique_ptr<host::HostNode> host_;
  int scans_sent_ = 0;
  std::vector<Dropped> dropped_;
  std::vector<CoprocessorScanReport> inserted_;
  std::vector<host::HostScanReport> fused_;
};

TEST_F(WiredNodes, WithoutLossEveryScanIsFusedAndInserted) {
  run(12, 0.3, [](const protocol::Header&) { return false; });
  EXPECT_EQ(ids_of(inserted_), all_ids());
  EXPECT_EQ(ids_of(fused_), all_ids());
  EXPECT_EQ(cop_->scans_abandoned(), 0);
  EXPECT_EQ(host_->scans_timed_out(), 0);
  EXPECT_EQ(cop_->rejected_messages() + host_->rejected_messages(), 0);
  expect_map_of_inserted_scans();
}

TEST_F(WiredNodes, ALostPoseRequestIsAbandonedByTheCoprocessor) {
  run_with_one_loss(MessageType::kPoseRequest);
}
TEST_F(WiredNodes, ALostPoseResponseTimesOutAtTheHost) {
  run_with_one_loss(MessageType::kPoseResponse);
}
TEST_F(WiredNodes, LostMeasurementsTimeOutAtTheHost) {
  run_with_one_loss(MessageType::kMeasurements);
}
TEST_F(WiredNodes, ALostStateUpdateLeavesTheScanOutOfTheMap) {
  run_with_one_loss(MessageType::kStateUpdate);
}

TEST_F(WiredNodes, RandomLossesEndEveryScanFusedOrCounted) {
  std::mt19937 rng(20261214);
  std::bernoulli_distribution lose(0.05);
  run(100, 1.0, [&](const protocol::Header&) { return lose(rng); });
  ASSERT_GE(dropped_.size(), 10u);
  EXPECT_EQ(cop_->rejected_messages(), 0) << cop_->last_error();
  EXPECT_EQ(host_->rejected_messages(), 0) << host_->last_error();

  // The oracle: what the test dropped, per scan.
  std::map<uint32_t, std::set<MessageType>> lost;
  for (const Dropped& d : dropped_) lost[d.scan_id].insert(d.type);
  for (const auto type : {MessageType::kPoseRequest, MessageType::kPoseResponse,
                          MessageType::kMeasurements, MessageType::kStateUpdate}) {
    EXPECT_TRUE(std::any_of(dropped_.begin(), dropped_.end(),
                            [&](const Dropped& d) { return d.type == type; }))
        << "the seed drops each kind: " << protocol::to_string(type);
  }
  // Scans still waiting at the end are the newest (nothing later was answered); the driver
  // abandons them when the run ends.
  const std::size_t pending = cop_->pending_scans();
  std::vector<AbandonedScan> abandoned = cop_->take_abandoned();
  cop_->abandon_pending();
  for (const auto& a : cop_->take_abandoned()) {
    EXPECT_EQ(a.reason, AbandonReason::kRunEnded);
    EXPECT_GT(a.scan_id, static_cast<uint32_t>(scans_sent_ - pending));
    abandoned.push_back(a);
  }

  std::set<uint32_t> expect_inserted, expect_abandoned, expect_fused;
  int64_t expect_timed_out = 0;
  for (const uint32_t id : all_ids()) {
    const auto it = lost.find(id);
    const bool pending_at_end = id > static_cast<uint32_t>(scans_sent_ - pending);
    (it == lost.end() && !pending_at_end ? expect_inserted : expect_abandoned).insert(id);
    const auto was_lost = [&](MessageType t) { return it != lost.end() && it->second.count(t); };
    if (was_lost(MessageType::kPoseRequest)) continue;
    if (was_lost(MessageType::kPoseResponse) || was_lost(MessageType::kMeasurements)) {
      ++expect_timed_out;
    } else {
      expect_fused.insert(id);
    }
  }
  EXPECT_EQ(ids_of(inserted_), expect_inserted);
  EXPECT_EQ(ids_of(abandoned), expect_abandoned);
  EXPECT_EQ(abandoned.size(), expect_abandoned.size()) << "each abandoned once";
  EXPECT_EQ(cop_->scans_abandoned(), static_cast<int64_t>(abandoned.size()));
  EXPECT_EQ(inserted_.size() + abandoned.size(), static_cast<std::size_t>(scans_sent_))
      << "none vanished";
  EXPECT_EQ(ids_of(fused_), expect_fused);
  EXPECT_EQ(host_->scans_timed_out(), expect_timed_out);
  for (const auto& a : abandoned) {
    if (a.reason == AbandonReason::kRunEnded) continue;
    const auto& types = lost.at(a.scan_id);
    const bool before =
        types.count(MessageType::kPoseRequest) || types.count(MessageType::kPoseResponse);
    EXPECT_EQ(a.reason, before ? AbandonReason::kNoPoseResponse : AbandonReason::kNoStateUpdate)
        << a.scan_id;
  }
  expect_map_of_inserted_scans();
}

TEST(CoprocessorScanCodec, SendsOneScanDataWithThePreprocessedPoints) {
  CoprocessorConfig config;
  config.mode = FrontEndMode::kScanCodec;
  config.scan_codec.codec = protocol::ScanCodec::kFloat32;
  Coprocessor node(config);
  node.on_message(
      host_message(protocol::Handshake{config.quantizer, config.session, 9}, 0, config.quantizer));
  ASSERT_TRUE(node.linked());

  // A scan stored out of time order, with no-returns, blind and far points.
  common::LidarScan scan;
  scan.start = Stamp::from_ns(5'000'000'000);
  scan.end = scan.start.plus_ns(kScanPeriod_ns);
  std::mt19937 rng(3);
  std::uniform_real_distribution<double> coord(-30.0, 30.0);
  std::uniform_int_distribution<uint32_t> offset(0, kScanPeriod_ns);
  for (int i = 0; i < 500; ++i) {
    common::LidarPoint p;
    p.offset_ns = offset(rng);
    if (i % 10 == 3) {
      p.p_lidar.setZero();  // no return
    } else if (i % 10 == 5) {
      p.p_lidar = {0.1f, 0.2f, -0.1f};  // blind
    } else if (i % 10 == 7) {
      p.p_lidar = {200.f, 10.f, 0.f};  // beyond max range
    } else {
      p.p_lidar = Eigen::Vector3d(coord(rng), coord(rng), coord(rng)).cast<float>();
    }
    scan.points.push_back(p);
  }
  // The oracle: the valid returns, by time (stable), t = start + offset - end.
  std::vector<common::LidarPoint> valid;
  for (const auto& p : scan.points) {
    const double r = p.p_lidar.cast<double>().norm();
    if (r >= config.preprocess.blind_m && r <= config.preprocess.max_range_m) valid.push_back(p);
  }
  ASSERT_EQ(valid.size(), 350u);
  std::stable_sort(valid.begin(), valid.end(),
                   [](const auto& a, const auto& b) { return a.offset_ns < b.offset_ns; });

  const std::vector<Bytes> out = node.on_scan(scan);
  ASSERT_EQ(out.size(), 1u);
  const protocol::Message m = decoded(out[0], config.quantizer);
  EXPECT_EQ(m.header.type, MessageType::kScanData);
  EXPECT_NE(m.header.scan_id, 0u);
  const auto& data = std::get<protocol::ScanData>(m.body);
  EXPECT_EQ(data.start, scan.start);
  EXPECT_EQ(data.end, scan.end);
  EXPECT_EQ(data.codec, protocol::ScanCodec::kFloat32);
  const protocol::ScanDecodeResult points = protocol::decode_scan(data.payload, data.codec);
  ASSERT_TRUE(points.ok()) << points.error;
  ASSERT_EQ(points.points.size(), valid.size());
  for (std::size_t i = 0; i < valid.size(); ++i) {
    EXPECT_EQ(points.points[i].p_m, valid[i].p_lidar) << i;
    const double t_s = (static_cast<double>(valid[i].offset_ns) - kScanPeriod_ns) * 1e-9;
    EXPECT_EQ(points.points[i].t_rel_end_s, static_cast<float>(t_s)) << i;
  }
  const std::vector<CoprocessorScanReport> reports = node.take_reports();
  ASSERT_EQ(reports.size(), 1u);
  EXPECT_EQ(reports[0].points_in, 500u);
  EXPECT_EQ(reports[0].points_preprocessed, valid.size());
  EXPECT_EQ(reports[0].message_bytes, out[0].size());
  EXPECT_EQ(node.map().point_count(), 0u);
}

}  // namespace
}  // namespace qlio::coprocessor
