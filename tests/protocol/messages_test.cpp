#include "protocol/messages.hpp"

#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <numbers>

namespace qlio::protocol {
namespace {

TEST(Messages, TypeOfNamesEveryBody) {
  EXPECT_EQ(type_of(Body{PoseRequest{}}), MessageType::kPoseRequest);
  EXPECT_EQ(type_of(Body{Measurements{}}), MessageType::kMeasurements);
  EXPECT_EQ(type_of(Body{ScanData{}}), MessageType::kScanData);
  EXPECT_EQ(type_of(Body{End{}}), MessageType::kEnd);
  EXPECT_EQ(to_string(MessageType::kStateUpdate), "STATE_UPDATE");
  EXPECT_EQ(to_string(MessageType::kEnd), "END");
  EXPECT_EQ(to_string(ScanCodec::kDraco), "draco");
}

TEST(Messages, ExtrinsicDifferenceIsTheTranslationAndTheRotationAngleBetween) {
  Eigen::Isometry3d ours = Eigen::Isometry3d::Identity();
  ours.linear() = Eigen::AngleAxisd(0.4, Eigen::Vector3d(1, -1, 2).normalized()).matrix();
  ours.translation() = Eigen::Vector3d(0.1, 0.2, -0.3);
  EXPECT_EQ(extrinsic_difference(ours, ours), "");
  // 3-4-5: 5 mm apart; rotated by a further 2 deg about any axis.
  Eigen::Isometry3d theirs = ours;
  theirs.translation() += Eigen::Vector3d(0.003, 0.0, 0.004);
  theirs.linear() = ours.linear() * Eigen::AngleAxisd(2.0 * std::numbers::pi / 180.0,
                                                      Eigen::Vector3d(0, 1, 1).normalized())
                                        .matrix();
  EXPECT_EQ(extrinsic_difference(ours, theirs), "by 5 mm and 2 deg");
  EXPECT_EQ(extrinsic_difference(theirs, ours), "by 5 mm and 2 deg");
  // Below 1e-9 m and 1e-9 rad: one profile parsed twice.
  Eigen::Isometry3d nearly = ours;
  nearly.translation().x() += 1e-12;
  EXPECT_EQ(extrinsic_difference(ours, nearly), "");
  // Differences far below a millimetre are still shown, not rounded to zero.
  nearly.translation().x() += 2e-6;
  EXPECT_EQ(extrinsic_difference(ours, nearly), "by 0.002 mm and 0 deg");
}

TEST(Messages, TheAcknowledgementCarriesTheHostsSessionExtrinsicAndData) {
  QuantizerParams params;
  params.l_z = 3;
  const Handshake received{params, 0xabc, 0, Eigen::Isometry3d::Identity(), 0x1111};
  Eigen::Isometry3d T_host = Eigen::Isometry3d::Identity();
  T_host.translation().z() = 0.1;
  const Handshake ack = acknowledgement(received, 0x77, T_host, 0x2222);
  EXPECT_EQ(ack.params, params);
  EXPECT_EQ(ack.coprocessor_session, 0xabcu);
  EXPECT_EQ(ack.host_session, 0x77u);
  EXPECT_EQ(ack.T_body_lidar.matrix(), T_host.matrix());
  EXPECT_EQ(ack.data_fingerprint, 0x2222u);
}

TEST(Messages, DataDiffersOnlyWhenBothEndsHaveAFingerprint) {
  EXPECT_TRUE(different_data(0x1234, 0x1235));
  EXPECT_FALSE(different_data(0x1234, 0x1234));
  EXPECT_FALSE(different_data(0, 0x1234)) << "0: nothing to compare";
  EXPECT_FALSE(different_data(0x1234, 0));
  EXPECT_FALSE(different_data(0, 0));
}

}  // namespace
}  // namespace qlio::protocol
