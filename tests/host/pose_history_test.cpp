#include "host/pose_history.hpp"

#include <gtest/gtest.h>

#include "common/geometry.hpp"

namespace qlio::host {
namespace {

// Constant-rate screw motion: rotation about a fixed axis at a constant rate and constant
// velocity, for which SLERP + linear interpolation is exact.
Eigen::Isometry3d screw(double t) {
  const Eigen::Vector3d axis = Eigen::Vector3d(0.2, -0.5, 1.0).normalized();
  return common::make_pose(common::so3_exp(axis * 0.8 * t), Eigen::Vector3d(2.0, -1.0, 0.5) * t);
}

PoseHistory screw_history(double dt, int n, double window_s = 100.0) {
  PoseHistory history(window_s);
  for (int i = 0; i < n; ++i) {
    const double t = i * dt;
    EXPECT_TRUE(history.add({common::Stamp::from_sec(10.0 + t), screw(t)}));
  }
  return history;
}

TEST(PoseHistory, InterpolationIsExactForConstantRateMotion) {
  const PoseHistory history = screw_history(0.1, 11);
  for (double t : {0.0, 0.03, 0.25, 0.5, 0.777, 1.0}) {
    const auto pose = history.pose_at(common::Stamp::from_sec(10.0 + t));
    ASSERT_TRUE(pose) << t;
    EXPECT_LT((pose->matrix() - screw(t).matrix()).cwiseAbs().maxCoeff(), 1e-9) << t;
  }
  EXPECT_FALSE(history.pose_at(common::Stamp::from_sec(9.99)));
  EXPECT_FALSE(history.pose_at(common::Stamp::from_sec(11.01)));
}

TEST(PoseHistory, RelativePoseMapsBodyAtTbIntoBodyAtTa) {
  const PoseHistory history = screw_history(0.05, 21);
  const auto T_a_b =
      history.relative_pose(common::Stamp::from_sec(10.12), common::Stamp::from_sec(10.81));
  ASSERT_TRUE(T_a_b);
  const Eigen::Isometry3d expected = screw(0.12).inverse() * screw(0.81);
  EXPECT_LT((T_a_b->matrix() - expected.matrix()).cwiseAbs().maxCoeff(), 1e-9);
}

TEST(PoseHistory, SameStampReplacesAndOlderStampIsRejected) {
  PoseHistory history;
  const auto t1 = common::Stamp::from_sec(1.0), t2 = common::Stamp::from_sec(2.0);
  history.add({t1, screw(0.0)});
  history.add({t2, screw(1.0)});
  EXPECT_TRUE(history.add({t2, screw(2.0)}));  // the posterior replaces the prediction
  EXPECT_EQ(history.size(), 2u);
  EXPECT_TRUE(history.newest().T_world_body.isApprox(screw(2.0)));
  EXPECT_FALSE(history.add({t1, screw(0.5)}));
  EXPECT_EQ(history.size(), 2u);
}

TEST(PoseHistory, WindowBoundsTheMemory) {
  const PoseHistory history = screw_history(0.01, 1000, /*window_s=*/1.0);
  EXPECT_LE(history.size(), 102u);
  EXPECT_GE(history.newest().stamp.sec_since(history.oldest().stamp), 1.0);
  EXPECT_LT(history.newest().stamp.sec_since(history.oldest().stamp), 1.02);
}

}  // namespace
}  // namespace qlio::host
