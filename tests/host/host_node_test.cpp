#include "host/host_node.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <random>
#include <stdexcept>
#include <string>
#include <vector>

#include "common/geometry.hpp"
#include "host/estimator.hpp"
#include "protocol/codec.hpp"
#include "protocol/quantizer.hpp"
#include "tests/host/imu_test_util.hpp"
#include "tests/protocol_test_util.hpp"

namespace qlio::host {
namespace {

using common::Stamp;
using protocol::MessageType;

using test::imu_sample;
using test::imu_stamp;
using test::kStaticSamples;
using test::kT0_ns;

Bytes coprocessor_message(protocol::Body body, uint32_t scan_id,
                          const protocol::QuantizerParams& params, uint16_t seq = 0) {
  return test::encode_message(std::move(body), scan_id, params, seq);
}

protocol::Message decoded(const Bytes& bytes, const protocol::QuantizerParams& params) {
  return test::decode_message(bytes, params);
}

double pose_diff(const Eigen::Isometry3d& a, const Eigen::Isometry3d& b) {
  return (a.matrix() - b.matrix()).cwiseAbs().maxCoeff();
}

const Eigen::Isometry3d& body_lidar() {
  static const Eigen::Isometry3d T = common::make_pose(
      common::so3_exp(Eigen::Vector3d(0.03, -0.02, 0.1)), Eigen::Vector3d(0.2, -0.1, 0.05));
  return T;
}

// ---------------------------------------------------------------------------------------------
// dequantize_measurements against the quantizer formulas of protocol/quantizer.hpp, written out.

/// The scan id for dequantize_measurements where the quantizer has no dither (it then reads none).
constexpr uint32_t kNoDitherScan = 0;

/// Midpoint of code c of the uniform quantizer over [lo, hi) with `bits` bits.
double midpoint(double lo, double hi, int bits, uint32_t c) {
  return lo + (c + 0.5) * (hi - lo) / std::ldexp(1.0, bits);
}

TEST(DequantizeMeasurements, QuantizedMembersBecomeBodyPointsBucketNormalsAndIntervals) {
  for (const auto mode : {protocol::RqMode::kNormal, protocol::RqMode::kResidualVector}) {
    protocol::QuantizerParams params;
    params.l_p = 11;
    params.l_n = 3;
    params.l_z = 2;
    params.r_max_m = 120.0;
    params.r_thr_m = 0.1;
    params.mode = mode;
    protocol::Measurements m;
    m.t_k = Stamp::from_ns(5);
    const uint32_t keys[3] = {(7u << 6) | (3u << 3) | 5u, 0u, 511u};
    std::mt19937 rng(11);
    std::uniform_int_distribution<uint32_t> p_code(0, 2047), z_code(0, 3);
    for (const uint32_t key : keys) {
      protocol::MeasurementGroup group;
      group.key = key;
      for (int i = 0; i < 4; ++i) {
        group.members.push_back({z_code(rng), {p_code(rng), p_code(rng), p_code(rng)}});
      }
      group.members.push_back({3, {0, 2047, 1024}});  // the end codes
      m.groups.push_back(group);
    }
    const std::vector<QuantizedResidual> residuals =
        dequantize_measurements(m, params, body_lidar(), kNoDitherScan);
    ASSERT_EQ(residuals.size(), 15u);
    std::size_t i = 0;
    for (const auto& group : m.groups) {
      const double axis_range = mode == protocol::RqMode::kNormal ? 1.0 : params.r_thr_m;
      Eigen::Vector3d normal;
      for (int a = 0; a < 3; ++a) {
        const uint32_t c = (group.key >> (3 * (2 - a))) & 7u;
        normal[a] = midpoint(-axis_range, axis_range, 3, c);
      }
      normal.normalize();
      for (const auto& member : group.members) {
        const QuantizedResidual& r = residuals[i++];
        Eigen::Vector3d p_lidar;
        for (int a = 0; a < 3; ++a) {
          p_lidar[a] = midpoint(-params.r_max_m, params.r_max_m, params.l_p, member.p_code[a]);
        }
        EXPECT_LT((r.p_body - body_lidar() * p_lidar).cwiseAbs().maxCoeff(), 1e-12);
        EXPECT_LT((r.normal_world - normal).cwiseAbs().maxCoeff(), 1e-12) << group.key;
        const double z_lo = mode == protocol::RqMode::kNormal ? -params.r_thr_m : 0.0;
        const double z_step = (params.r_thr_m - z_lo) / 4.0;
        EXPECT_NEAR(r.z_lo_m, z_lo + member.z_code * z_step, 1e-15);
        EXPECT_NEAR(r.z_hi_m, z_lo + (member.z_code + 1) * z_step, 1e-15);
      }
    }
  }
}

TEST(DequantizeMeasurements, FloatsPassThrough) {
  protocol::QuantizerParams params;
  params.encoding = protocol::MeasurementEncoding::kFloat32;
  protocol::Measurements m;
  m.floats.push_back({Eigen::Vector3f(1.5f, -2.25f, 3.f), Eigen::Vector3f(0.f, 3.f, 4.f), 0.0125f});
  m.floats.push_back({Eigen::Vector3f(-10.f, 0.5f, 7.f), Eigen::Vector3f(1.f, 0.f, 0.f), -0.5f});
  const std::vector<QuantizedResidual> residuals =
      dequantize_measurements(m, params, body_lidar(), kNoDitherScan);
  ASSERT_EQ(residuals.size(), 2u);
  EXPECT_LT((residuals[0].p_body - body_lidar() * Eigen::Vector3d(1.5, -2.25, 3.0)).norm(), 1e-12);
  EXPECT_LT((residuals[0].normal_world - Eigen::Vector3d(0.0, 0.6, 0.8)).norm(), 1e-7);
  EXPECT_EQ(residuals[0].z_lo_m, static_cast<double>(0.0125f));
  EXPECT_EQ(residuals[0].z_hi_m, residuals[0].z_lo_m);
  EXPECT_LT((residuals[1].p_body - body_lidar() * Eigen::Vector3d(-10.0, 0.5, 7.0)).norm(), 1e-12);
  EXPECT_EQ(residuals[1].normal_world, Eigen::Vector3d::UnitX());
  EXPECT_EQ(residuals[1].z_lo_m, -0.5);
  EXPECT_EQ(residuals[1].z_hi_m, -0.5);
  EXPECT_TRUE(dequantize_measurements(protocol::Measurements{}, params, body_lidar(), kNoDitherScan)
                  .empty());
}

// ---------------------------------------------------------------------------------------------
// HostNode: hand-made co-processor messages against a static-start IMU stream.

class HostNodeFlow : public ::testing::Test {
 protected:
  HostNodeFlow() {
    config_.T_body_lidar = body_lidar();
    params_.l_p = 12;
    params_.r_thr_m = 0.08;
  }

  /// A co-processor's HANDSHAKE with these parameters, this session and config_'s extrinsic.
  Bytes handshake(const protocol::QuantizerParams& params, uint32_t session = kSession) const {
    return coprocessor_message(protocol::Handshake{params, session, 0, config_.T_body_lidar}, 0,
                               params);
  }
  Bytes handshake() const { return handshake(params_); }
  static constexpr uint32_t kSession = 0xc0ffee;

  /// Feeds IMU samples [from, to] and returns everything the node sent.
  std::vector<Bytes> feed(HostNode& node, int from, int to) {
    std::vector<Bytes> out;
    for (int i = from; i <= to; ++i) {
      for (auto& b : node.on_imu(imu_sample(i))) out.push_back(std::move(b));
    }
    return out;
  }

  /// Scan 1 ends at t1_ (between IMU samples 120 and 121), scan 2 at t2_ (sample 160).
  const Stamp t1_ = imu_stamp(120).plus_ns(1'000'000), t2_ = imu_stamp(160);

  /// Two scans through a linked node: both requested, scan 1's POSE_RESPONSE, scan 1's
  /// measurements(t1_) (STATE_UPDATE, then scan 2's POSE_RESPONSE).
  struct TwoScans {
    protocol::PoseResponse response1, response2;
    protocol::Measurements measurements1;
  };
  TwoScans two_scans(HostNode& node) {
    TwoScans scans;
    node.on_message(handshake());
    EXPECT_EQ(feed(node, 0, 100).size(), 1u);
    node.on_message(coprocessor_message(protocol::PoseRequest{t1_}, 1, params_));
    std::vector<Bytes> out = feed(node, 101, 121);
    EXPECT_EQ(out.size(), 1u);
    scans.response1 = std::get<protocol::PoseResponse>(decoded(out.at(0), params_).body);
    node.on_message(coprocessor_message(protocol::PoseRequest{t2_}, 2, params_));
    feed(node, 122, 170);
    scans.measurements1 = measurements(t1_);
    out = node.on_message(coprocessor_message(scans.measurements1, 1, params_));
    EXPECT_EQ(out.size(), 2u);
    scans.response2 = std::get<protocol::PoseResponse>(decoded(out.at(1), params_).body);
    return scans;
  }

  /// The oracle for two_scans: an Estimator fed the same samples, stopped at t1_ and (with
  /// `update`) updated there with measurements(t1_).
  Estimator oracle_at_t1(bool update) const {
    Estimator e(config_.estimator);
    for (int i = 0; i <= 120; ++i) e.add_imu(imu_sample(i));
    e.propagate_to(t1_, imu_sample(121));
    if (update) {
      e.apply_update([&](Belief& belief) {
        return quantized_update(
            belief,
            dequantize_measurements(measurements(t1_), params_, body_lidar(), kNoDitherScan),
            config_.update);
      });
    }
    return e;
  }

  /// A quantized scan: three buckets (normals near x, y and z), 20 members each around the body,
  /// residual codes off zero, so that the update moves the pose.
  protocol::Measurements measurements(Stamp t_k) const {
    protocol::Measurements m;
    m.t_k = t_k;
    std::mt19937 rng(5);
    std::uniform_int_distribution<int> spread(-80, 80);  // +-8 m at 0.098 m per code
    const uint32_t keys[3] = {(4u << 6) | (4u << 3) | 7u, (4u << 6) | (7u << 3) | 3u,
                              (7u << 6) | (3u << 3) | 4u};
    for (const uint32_t key : keys) {
      protocol::MeasurementGroup group;
      group.key = key;
      for (int i = 0; i < 20; ++i) {
        protocol::QuantizedMember member;
        member.z_code = i % 2 == 0 ? 3 : 2;
        for (auto& c : member.p_code) c = static_cast<uint32_t>(2048 + spread(rng));
        group.members.push_back(member);
      }
      m.groups.push_back(group);
    }
    return m;
  }

  HostNodeConfig config_;
  protocol::QuantizerParams params_;
};

TEST_F(HostNodeFlow, HandshakeIsAcknowledgedOnceTheImuIsInitialized) {
  HostNode node(config_);
  EXPECT_TRUE(node.on_message(handshake()).empty()) << "the IMU is not initialized yet";
  EXPECT_FALSE(node.linked());
  int acks = 0, init_sample = -1;
  for (int i = 0; i < 60; ++i) {
    const std::vector<Bytes> out = node.on_imu(imu_sample(i));
    if (node.filter().initialized() && init_sample < 0) init_sample = i;
    if (i != init_sample) {
      EXPECT_TRUE(out.empty()) << i;
    }
    for (const Bytes& b : out) {
      const protocol::Message m = decoded(b, params_);
      ASSERT_EQ(m.header.type, MessageType::kHandshake);
      EXPECT_EQ(std::get<protocol::Handshake>(m.body).params, params_);
      EXPECT_EQ(i, init_sample) << "acknowledged from the initializing sample";
      ++acks;
    }
  }
  // The static initializer needs 20 samples.
  EXPECT_EQ(init_sample, config_.estimator.init.min_samples - 1);
  EXPECT_EQ(acks, 1);
  EXPECT_TRUE(node.linked());
  EXPECT_EQ(node.rejected_messages(), 0);

  // A new handshake once initialized is acknowledged at once, with its parameters.
  protocol::QuantizerParams other = params_;
  other.l_z = 4;
  const std::vector<Bytes> out = node.on_message(handshake(other));
  ASSERT_EQ(out.size(), 1u);
  EXPECT_EQ(std::get<protocol::Handshake>(decoded(out[0], other).body).params, other);
  EXPECT_TRUE(feed(node, 60, 65).empty());
}

TEST_F(HostNodeFlow, TheAcknowledgementCarriesBothSessionsAndTheHostsExtrinsic) {
  config_.session = 0xfeed;
  HostNode node(config_);
  node.on_message(handshake());
  const std::vector<Bytes> out = feed(node, 0, 100);
  ASSERT_EQ(out.size(), 1u);
  const auto ack = std::get<protocol::Handshake>(decoded(out[0], params_).body);
  EXPECT_EQ(ack.coprocessor_session, kSession);
  EXPECT_EQ(ack.host_session, 0xfeedu);
  EXPECT_EQ(ack.T_body_lidar.matrix(), config_.T_body_lidar.matrix());
  EXPECT_TRUE(node.conflict().empty());
  config_.session = 0;
  EXPECT_THROW(HostNode{config_}, std::invalid_argument) << "0 marks a co-processor";
}

TEST_F(HostNodeFlow, HandshakesShowingASecondNodeOrAnotherSetUpAreConflicts) {
  config_.session = 0xfeed;
  {  // A second co-processor session: not acknowledged, and the node answers nothing more.
    HostNode node(config_);
    node.on_message(handshake());
    ASSERT_EQ(feed(node, 0, 100).size(), 1u);
    EXPECT_TRUE(node.on_message(handshake(params_, 0xbad)).empty());
    EXPECT_NE(node.conflict().find("session 00000bad while session 00c0ffee runs: two "
                                   "co-processors"),
              std::string::npos)
        << node.conflict();
    EXPECT_TRUE(node.on_message(handshake()).empty()) << "nothing more once in conflict";
  }
  {  // Another host's acknowledgement on the link.
    HostNode node(config_);
    const Bytes other_ack = coprocessor_message(
        protocol::Handshake{params_, kSession, 0xbeef, config_.T_body_lidar}, 0, params_);
    EXPECT_TRUE(node.on_message(other_ack).empty());
    EXPECT_NE(node.conflict().find("host session 0000beef; ours: 0000feed"), std::string::npos)
        << node.conflict();
  }
  {  // A co-processor with another LiDAR extrinsic: acknowledged with ours, so it names it too.
    HostNode node(config_);
    Eigen::Isometry3d T_other = config_.T_body_lidar;
    T_other.translation().z() -= 0.25;
    const std::vector<Bytes> out = node.on_message(
        coprocessor_message(protocol::Handshake{params_, kSession, 0, T_other}, 0, params_));
    ASSERT_EQ(out.size(), 1u) << "acknowledged before the IMU is up: the run cannot go on";
    const auto ack = std::get<protocol::Handshake>(decoded(out[0], params_).body);
    EXPECT_EQ(ack.T_body_lidar.matrix(), config_.T_body_lidar.matrix());
    EXPECT_NE(node.conflict().find("T_body_lidar differs from this host's by 250 mm and 0 deg"),
              std::string::npos)
        << node.conflict();
    EXPECT_TRUE(feed(node, 0, 100).empty()) << "no second acknowledgement";
  }
  {  // A co-processor replaying other data: acknowledged with ours, so it names it too.
    config_.data_fingerprint = 0xd02;
    HostNode node(config_);
    const std::vector<Bytes> out = node.on_message(coprocessor_message(
        protocol::Handshake{params_, kSession, 0, config_.T_body_lidar, 0xd10}, 0, params_));
    ASSERT_EQ(out.size(), 1u);
    EXPECT_EQ(std::get<protocol::Handshake>(decoded(out[0], params_).body).data_fingerprint,
              0xd02u);
    EXPECT_NE(node.conflict().find("co-processor replays other data (fingerprint "
                                   "0000000000000d10; this host's: 0000000000000d02)"),
              std::string::npos)
        << node.conflict();
    EXPECT_TRUE(feed(node, 0, 100).empty()) << "no second acknowledgement";
  }
  for (const uint64_t theirs : {uint64_t{0xd02}, uint64_t{0}}) {  // the same data, or none sent
    HostNode node(config_);
    node.on_message(coprocessor_message(
        protocol::Handshake{params_, kSession, 0, config_.T_body_lidar, theirs}, 0, params_));
    ASSERT_EQ(feed(node, 0, 100).size(), 1u) << std::hex << theirs;
    EXPECT_EQ(node.conflict(), "") << std::hex << theirs;
    EXPECT_TRUE(node.linked());
  }
}

TEST_F(HostNodeFlow, PoseRequestsUpdatesAndStateUpdatesInOrder) {
  HostNode node(config_);
  node.on_message(handshake());
  ASSERT_EQ(feed(node, 0, 100).size(), 1u);  // the ack
  ASSERT_TRUE(node.linked());

  // Scan 1 ends between samples 120 and 121: answered only once sample 121 is in.
  const Stamp t1 = imu_stamp(120).plus_ns(1'000'000);
  EXPECT_TRUE(node.on_message(coprocessor_message(protocol::PoseRequest{t1}, 1, params_)).empty());
  EXPECT_TRUE(feed(node, 101, 120).empty());
  std::vector<Bytes> out = feed(node, 121, 121);
  ASSERT_EQ(out.size(), 1u);
  protocol::Message m = decoded(out[0], params_);
  ASSERT_EQ(m.header.type, MessageType::kPoseResponse);
  EXPECT_EQ(m.header.scan_id, 1u);
  const auto response1 = std::get<protocol::PoseResponse>(m.body);
  EXPECT_EQ(response1.t_k, t1);
  EXPECT_EQ(response1.t_prev, t1) << "the first scan";
  EXPECT_LT(pose_diff(response1.T_prev_k, Eigen::Isometry3d::Identity()), 1e-12);
  const std::optional<Belief> prior1 = node.filter().prior_at(t1);
  ASSERT_TRUE(prior1);
  EXPECT_LT(pose_diff(response1.T_world_body_prev * response1.T_prev_k, prior1->x.T_world_body()),
            1e-9);
  // Independently: an Estimator fed the same samples and stopped at t1.
  Estimator in_order(config_.estimator);
  for (int i = 0; i <= 120; ++i) in_order.add_imu(imu_sample(i));
  in_order.propagate_to(t1, imu_sample(121));
  EXPECT_LT(pose_diff(response1.T_world_body_prev, in_order.belief().x.T_world_body()), 1e-9);
  EXPECT_GT(pose_diff(response1.T_world_body_prev, Eigen::Isometry3d::Identity()), 1e-2)
      << "it turned";

  // Scan 2 (t2 on a sample's stamp): not answered while scan 1's measurements are out.
  const Stamp t2 = imu_stamp(160);
  EXPECT_TRUE(node.on_message(coprocessor_message(protocol::PoseRequest{t2}, 2, params_)).empty());
  EXPECT_TRUE(feed(node, 122, 170).empty());

  // Scan 1's measurements: a STATE_UPDATE with the posterior, then scan 2's response.
  const protocol::Measurements meas1 = measurements(t1);
  const Bytes meas1_bytes = coprocessor_message(meas1, 1, params_);
  out = node.on_message(meas1_bytes);
  EXPECT_EQ(node.rejected_messages(), 0) << node.last_error();
  ASSERT_EQ(out.size(), 2u);
  m = decoded(out[0], params_);
  ASSERT_EQ(m.header.type, MessageType::kStateUpdate);
  EXPECT_EQ(m.header.scan_id, 1u);
  const auto state1 = std::get<protocol::StateUpdate>(m.body);
  EXPECT_EQ(state1.t_k, t1);
  EXPECT_LT(pose_diff(state1.T_world_body, node.filter().posterior_pose(t1)), 1e-9);
  // The oracle: the quantized update of the dequantized scan on the prior at t1.
  Belief posterior1 = *prior1;
  const UpdateResult result1 = quantized_update(
      posterior1, dequantize_measurements(meas1, params_, body_lidar(), kNoDitherScan),
      config_.update);
  ASSERT_TRUE(result1.applied);
  EXPECT_LT(pose_diff(state1.T_world_body, posterior1.x.T_world_body()), 1e-9);
  EXPECT_GT(pose_diff(state1.T_world_body, prior1->x.T_world_body()), 1e-3) << "the update moved";
  std::vector<HostScanReport> reports = node.take_reports();
  ASSERT_EQ(reports.size(), 1u);
  EXPECT_EQ(reports[0].scan_id, 1u);
  EXPECT_EQ(reports[0].t_k, t1);
  EXPECT_TRUE(reports[0].applied);
  EXPECT_EQ(reports[0].measurements, 60u);
  EXPECT_EQ(reports[0].groups, 3u);
  EXPECT_EQ(reports[0].message_bytes, meas1_bytes.size());
  EXPECT_LT(pose_diff(reports[0].pose.T_world_body, posterior1.x.T_world_body()), 1e-9);

  m = decoded(out[1], params_);
  ASSERT_EQ(m.header.type, MessageType::kPoseResponse);
  EXPECT_EQ(m.header.scan_id, 2u);
  const auto response2 = std::get<protocol::PoseResponse>(m.body);
  EXPECT_EQ(response2.t_k, t2);
  EXPECT_EQ(response2.t_prev, t1);
  EXPECT_LT(pose_diff(response2.T_world_body_prev, state1.T_world_body), 1e-9);
  const std::optional<Belief> prior2 = node.filter().prior_at(t2);
  ASSERT_TRUE(prior2);
  EXPECT_LT(pose_diff(response2.T_world_body_prev * response2.T_prev_k, prior2->x.T_world_body()),
            1e-9);
  // Independently: the in-order estimator updated at t1 and propagated on to t2.
  in_order.apply_update([&](Belief& belief) {
    return quantized_update(belief,
                            dequantize_measurements(meas1, params_, body_lidar(), kNoDitherScan),
                            config_.update);
  });
  for (int i = 121; i <= 160; ++i) in_order.add_imu(imu_sample(i));
  EXPECT_LT(pose_diff(response2.T_world_body_prev * response2.T_prev_k,
                      in_order.belief().x.T_world_body()),
            1e-9);

  // Measurements for another scan, or for scan 2 at the wrong time, are rejected.
  EXPECT_TRUE(node.on_message(coprocessor_message(measurements(t2), 7, params_)).empty());
  EXPECT_EQ(node.rejected_messages(), 1);
  EXPECT_NE(node.last_error().find("MEASUREMENTS"), std::string::npos) << node.last_error();
  EXPECT_TRUE(node.on_message(coprocessor_message(measurements(t1), 1, params_)).empty())
      << "scan 1 again";
  EXPECT_EQ(node.rejected_messages(), 2);
  EXPECT_TRUE(
      node.on_message(coprocessor_message(measurements(t2.plus_ns(1)), 2, params_)).empty());
  EXPECT_EQ(node.rejected_messages(), 3);
  EXPECT_TRUE(node.take_reports().empty());

  // Scan 2 without measurements: a STATE_UPDATE at the prior pose, no update applied.
  protocol::Measurements empty;
  empty.t_k = t2;
  out = node.on_message(coprocessor_message(empty, 2, params_));
  ASSERT_EQ(out.size(), 1u);
  m = decoded(out[0], params_);
  ASSERT_EQ(m.header.type, MessageType::kStateUpdate);
  EXPECT_EQ(m.header.scan_id, 2u);
  const auto state2 = std::get<protocol::StateUpdate>(m.body);
  EXPECT_EQ(state2.t_k, t2);
  EXPECT_LT(pose_diff(state2.T_world_body, prior2->x.T_world_body()), 1e-9);
  EXPECT_LT(pose_diff(state2.T_world_body, node.filter().posterior_pose(t2)), 1e-9);
  reports = node.take_reports();
  ASSERT_EQ(reports.size(), 1u);
  EXPECT_FALSE(reports[0].applied);
  EXPECT_EQ(reports[0].measurements, 0u);
  EXPECT_EQ(node.rejected_messages(), 3);

  // Scan 3, already passed by the IMU: answered at once, relative to scan 2's posterior.
  const Stamp t3 = imu_stamp(165).plus_ns(500'000);
  out = node.on_message(coprocessor_message(protocol::PoseRequest{t3}, 3, params_));
  ASSERT_EQ(out.size(), 1u);
  const auto response3 = std::get<protocol::PoseResponse>(decoded(out[0], params_).body);
  EXPECT_EQ(response3.t_prev, t2);
  EXPECT_LT(pose_diff(response3.T_world_body_prev, state2.T_world_body), 1e-9);
  EXPECT_LT(pose_diff(response3.T_world_body_prev * response3.T_prev_k,
                      node.filter().prior_at(t3)->x.T_world_body()),
            1e-9);
}

TEST_F(HostNodeFlow, MotionSamplesAreTheImuPosesInsideTheSweepRelativeToThePrior) {
  config_.motion_samples = 17;
  EXPECT_THROW(HostNode{config_}, std::invalid_argument) << "at most kMaxMotionSamples";
  config_.motion_samples = 4;
  HostNode node(config_);
  const TwoScans scans = two_scans(node);
  EXPECT_TRUE(scans.response1.motion.empty()) << "the first scan has no sweep start";
  const protocol::PoseResponse& response2 = scans.response2;
  ASSERT_EQ(response2.t_prev, t1_);
  ASSERT_EQ(response2.motion.size(), 4u);
  const Eigen::Isometry3d T_world_body_k = response2.T_world_body_prev * response2.T_prev_k;

  // The oracle: an estimator fed the same samples, updated at t1, stopped at each sample's time.
  const auto pose_at = [&](Stamp t) {
    Estimator e = oracle_at_t1(true);
    int i = 121;
    for (; imu_stamp(i) <= t; ++i) e.add_imu(imu_sample(i));
    e.propagate_to(t, imu_sample(i));
    return e.belief().x.T_world_body();
  };
  const int64_t span_us = (t2_.ns - t1_.ns) / 1000;
  for (int j = 0; j < 4; ++j) {
    const protocol::MotionSample& s = response2.motion[j];
    EXPECT_EQ(s.before_us, static_cast<uint32_t>(span_us * (4 - j) / 5)) << "evenly spaced";
    const Eigen::Isometry3d T_k_body =
        T_world_body_k.inverse() * pose_at(t2_.plus_ns(-int64_t{s.before_us} * 1000));
    EXPECT_LT((s.rotation_rad.cast<double>() - common::so3_log(T_k_body.linear())).norm(), 1e-6)
        << j;
    EXPECT_LT((s.translation_m.cast<double>() - T_k_body.translation()).norm(), 1e-6) << j;
    // It turned at about 0.37 rad/s, so the samples are not the identity.
    EXPECT_NEAR(s.rotation_rad.norm(), 0.374 * 1e-6 * s.before_us, 2e-3) << j;
  }
}

TEST_F(HostNodeFlow, ThePriorSpreadIsTheFactorOfThePriorsPoseCovariance) {
  {
    HostNode node(config_);  // off by default: no spread
    const TwoScans scans = two_scans(node);
    EXPECT_FALSE(scans.response1.prior_pose_sqrt_cov);
    EXPECT_FALSE(scans.response2.prior_pose_sqrt_cov);
  }
  config_.send_prior_spread = true;
  HostNode node(config_);
  const TwoScans scans = two_scans(node);
  // The oracle: an estimator fed the same samples, stopped at t1 (and at t2 after the update).
  const Matrix6d P1 = oracle_at_t1(false).belief().P.block<6, 6>(kPos, kPos);
  Estimator e = oracle_at_t1(true);
  for (int i = 121; i <= 160; ++i) e.add_imu(imu_sample(i));
  e.propagate_to(t2_, imu_sample(161));
  const Matrix6d P2 = e.belief().P.block<6, 6>(kPos, kPos);
  for (const auto& [response, P] :
       {std::pair{scans.response1, P1}, std::pair{scans.response2, P2}}) {
    ASSERT_TRUE(response.prior_pose_sqrt_cov);
    const Matrix6d L = response.prior_pose_sqrt_cov->cast<double>();
    EXPECT_TRUE(L.isLowerTriangular(0.0));
    // f32 entries: L L^T matches P to a few f32 ulps of its largest entry.
    EXPECT_LT((L * L.transpose() - P).cwiseAbs().maxCoeff(), 1e-6 * P.cwiseAbs().maxCoeff());
  }
  // The update shrank the pose covariance that the second response carries.
  EXPECT_LT(P2.trace(), 0.5 * P1.trace());
}

TEST_F(HostNodeFlow, ARequestOlderThanTheLastUpdateIsAnsweredAndItsMeasurementsRefused) {
  HostNode node(config_);
  node.on_message(handshake());
  feed(node, 0, 130);
  const Stamp t1 = imu_stamp(120);
  ASSERT_EQ(node.on_message(coprocessor_message(protocol::PoseRequest{t1}, 1, params_)).size(), 1u);
  ASSERT_EQ(node.on_message(coprocessor_message(measurements(t1), 1, params_)).size(), 1u);
  // Scan 2 claims to end before scan 1: the filter cannot update there, but the request must not
  // block the ones after it. It is answered from the pose database...
  const Stamp t_old = imu_stamp(110);
  std::vector<Bytes> out =
      node.on_message(coprocessor_message(protocol::PoseRequest{t_old}, 2, params_));
  ASSERT_EQ(out.size(), 1u);
  const auto response = std::get<protocol::PoseResponse>(decoded(out[0], params_).body);
  EXPECT_EQ(response.t_k, t_old);
  EXPECT_LT(pose_diff(response.T_world_body_prev * response.T_prev_k,
                      *node.filter().history().pose_at(t_old)),
            1e-9);
  // ...its measurements are refused (counted) with a STATE_UPDATE at that pose...
  const int64_t rejected = node.rejected_messages();
  out = node.on_message(coprocessor_message(measurements(t_old), 2, params_));
  ASSERT_EQ(out.size(), 1u);
  EXPECT_EQ(node.rejected_messages(), rejected + 1);
  const auto state = std::get<protocol::StateUpdate>(decoded(out[0], params_).body);
  EXPECT_LT(pose_diff(state.T_world_body, response.T_world_body_prev * response.T_prev_k), 1e-9);
  // ...and the next request is answered as usual.
  feed(node, 131, 150);
  out = node.on_message(coprocessor_message(protocol::PoseRequest{imu_stamp(145)}, 3, params_));
  ASSERT_EQ(out.size(), 1u);
  EXPECT_EQ(decoded(out[0], params_).header.scan_id, 3u);
}

TEST_F(HostNodeFlow, MeasurementsThatDoNotComeAreGivenUpAfterTheTimeout) {
  config_.measurement_timeout_s = 0.1;  // 40 IMU samples at 400 Hz
  HostNode node(config_);
  node.on_message(handshake());
  feed(node, 0, 100);
  const Stamp t1 = imu_stamp(120), t2 = imu_stamp(130);
  EXPECT_TRUE(node.on_message(coprocessor_message(protocol::PoseRequest{t1}, 1, params_)).empty());
  EXPECT_TRUE(node.on_message(coprocessor_message(protocol::PoseRequest{t2}, 2, params_)).empty());
  std::vector<Bytes> out = feed(node, 101, 130);
  ASSERT_EQ(out.size(), 1u);
  EXPECT_EQ(decoded(out[0], params_).header.scan_id, 1u);
  // Scan 1's MEASUREMENTS never come: nothing through sample 159 (t1 + 39 samples)...
  EXPECT_TRUE(feed(node, 131, 159).empty());
  EXPECT_EQ(node.scans_timed_out(), 0);
  // ...past t1 + 0.1 s scan 1 is given up and scan 2 (whose deadline is 10 samples later) answered.
  out = feed(node, 160, 161);
  ASSERT_EQ(out.size(), 1u);
  protocol::Message m = decoded(out[0], params_);
  EXPECT_EQ(m.header.type, MessageType::kPoseResponse);
  EXPECT_EQ(m.header.scan_id, 2u);
  EXPECT_EQ(std::get<protocol::PoseResponse>(m.body).t_k, t2);
  EXPECT_EQ(std::get<protocol::PoseResponse>(m.body).t_prev, t2) << "no posterior yet";
  EXPECT_EQ(node.scans_timed_out(), 1);
  EXPECT_NE(node.last_timeout().find("scan 1"), std::string::npos) << node.last_timeout();
  EXPECT_EQ(node.rejected_messages(), 0);
  // Scan 1's MEASUREMENTS after all: refused and counted, no STATE_UPDATE.
  EXPECT_TRUE(node.on_message(coprocessor_message(measurements(t1), 1, params_)).empty());
  EXPECT_EQ(node.rejected_messages(), 1);
  EXPECT_NE(node.last_error().find("given up"), std::string::npos) << node.last_error();
  // Scan 2 is fused as usual.
  out = node.on_message(coprocessor_message(measurements(t2), 2, params_));
  ASSERT_EQ(out.size(), 1u);
  EXPECT_EQ(decoded(out[0], params_).header.type, MessageType::kStateUpdate);
  std::vector<HostScanReport> reports = node.take_reports();
  ASSERT_EQ(reports.size(), 1u);
  EXPECT_EQ(reports[0].scan_id, 2u);
  EXPECT_TRUE(reports[0].applied);

  // A request that comes when its deadline has passed (a late POSE_REQUEST) is given up
  // unanswered; the next one is answered at once.
  feed(node, 162, 300);
  const Stamp t3 = imu_stamp(250), t4 = imu_stamp(290);
  EXPECT_TRUE(node.on_message(coprocessor_message(protocol::PoseRequest{t3}, 3, params_)).empty());
  EXPECT_EQ(node.scans_timed_out(), 2);
  EXPECT_NE(node.last_timeout().find("scan 3"), std::string::npos) << node.last_timeout();
  out = node.on_message(coprocessor_message(protocol::PoseRequest{t4}, 4, params_));
  ASSERT_EQ(out.size(), 1u);
  m = decoded(out[0], params_);
  EXPECT_EQ(m.header.scan_id, 4u);
  EXPECT_EQ(std::get<protocol::PoseResponse>(m.body).t_prev, t2) << "relative to scan 2";
  EXPECT_EQ(node.scans_timed_out(), 2);
  EXPECT_EQ(node.rejected_messages(), 1);
}

TEST_F(HostNodeFlow, TheMeasurementTimeoutMustBePositive) {
  for (const double timeout_s : {0.0, -0.5, std::nan(""), HUGE_VAL}) {
    config_.measurement_timeout_s = timeout_s;
    try {
      HostNode node(config_);
      ADD_FAILURE() << timeout_s << " accepted";
    } catch (const std::invalid_argument& e) {
      EXPECT_NE(std::string(e.what()).find("measurement_timeout_s"), std::string::npos);
    }
  }
}

TEST_F(HostNodeFlow, MalformedAndEarlyMessagesAreRejectedAndCounted) {
  HostNode node(config_);
  feed(node, 0, 40);
  // Before the handshake: a pose request and measurements are rejected, nothing is queued.
  EXPECT_TRUE(node.on_message(coprocessor_message(protocol::PoseRequest{imu_stamp(30)}, 1,
                                                  protocol::QuantizerParams{}))
                  .empty());
  EXPECT_EQ(node.rejected_messages(), 1);
  EXPECT_NE(node.last_error().find("before the handshake"), std::string::npos) << node.last_error();
  protocol::Measurements early;
  early.t_k = imu_stamp(30);
  EXPECT_TRUE(node.on_message(coprocessor_message(early, 1, protocol::QuantizerParams{})).empty());
  EXPECT_EQ(node.rejected_messages(), 2);
  EXPECT_FALSE(node.linked());

  // Malformed bytes.
  const Bytes request = coprocessor_message(protocol::PoseRequest{imu_stamp(45)}, 1, params_);
  std::mt19937 rng(9);
  Bytes garbage(40);
  for (auto& b : garbage) b = static_cast<uint8_t>(rng());
  garbage[0] = 0x7f;
  Bytes trailing = request;
  trailing.push_back(1);
  Bytes bad_type = request;
  bad_type[1] = 0xff;
  int64_t rejected = 2;
  for (const Bytes& bytes :
       {Bytes{}, Bytes(request.begin(), request.begin() + 3),
        Bytes(request.begin(), request.end() - 1), garbage, trailing, bad_type}) {
    EXPECT_TRUE(node.on_message(bytes).empty());
    EXPECT_EQ(node.rejected_messages(), ++rejected);
    EXPECT_EQ(node.last_error().rfind("host: ", 0), 0u) << node.last_error();
  }
  EXPECT_FALSE(node.linked());

  // After the handshake, messages only the host sends are unexpected; a heartbeat is fine.
  ASSERT_EQ(node.on_message(handshake()).size(), 1u) << "initialized: acknowledged at once";
  EXPECT_TRUE(
      node
          .on_message(coprocessor_message(
              protocol::StateUpdate{imu_stamp(30), Eigen::Isometry3d::Identity()}, 1, params_))
          .empty());
  EXPECT_EQ(node.rejected_messages(), ++rejected);
  EXPECT_NE(node.last_error().find("unexpected"), std::string::npos) << node.last_error();
  EXPECT_TRUE(node.on_message(coprocessor_message(protocol::PoseResponse{}, 1, params_)).empty());
  EXPECT_EQ(node.rejected_messages(), ++rejected);
  EXPECT_TRUE(
      node.on_message(coprocessor_message(protocol::Heartbeat{imu_stamp(30)}, 0, params_)).empty());
  EXPECT_EQ(node.rejected_messages(), rejected);
  // Measurements nobody asked for.
  protocol::Measurements unasked;
  unasked.t_k = imu_stamp(30);
  EXPECT_TRUE(node.on_message(coprocessor_message(unasked, 1, params_)).empty());
  EXPECT_EQ(node.rejected_messages(), ++rejected);
  EXPECT_TRUE(node.take_reports().empty());

  // Nothing was queued by the rejected requests: the intact one is the first answered.
  EXPECT_TRUE(feed(node, 41, 50).empty());
  const std::vector<Bytes> out = node.on_message(request);
  ASSERT_EQ(out.size(), 1u);
  const protocol::Message m = decoded(out[0], params_);
  EXPECT_EQ(m.header.type, MessageType::kPoseResponse);
  EXPECT_EQ(std::get<protocol::PoseResponse>(m.body).t_k, imu_stamp(45));
  EXPECT_EQ(node.rejected_messages(), rejected);
}

}  // namespace
}  // namespace qlio::host
