#include "common/geometry.hpp"

#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <cmath>
#include <random>

#include "common/sensor_data.hpp"

namespace qlio::common {
namespace {

TEST(Geometry, HatIsCrossProduct) {
  const Eigen::Vector3d a(0.3, -1.2, 2.0), b(-0.7, 0.4, 1.1);
  EXPECT_NEAR((hat(a) * b - a.cross(b)).norm(), 0.0, 1e-15);
}

TEST(Geometry, ExpMatchesEigenAngleAxisAndLogInverts) {
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> u(-3.0, 3.0);
  for (int i = 0; i < 200; ++i) {
    Eigen::Vector3d w(u(rng), u(rng), u(rng));
    if (w.norm() > 3.1) w *= 3.1 / w.norm();
    const Eigen::Matrix3d R_ref = Eigen::AngleAxisd(w.norm(), w.normalized()).toRotationMatrix();
    EXPECT_NEAR((so3_exp(w) - R_ref).norm(), 0.0, 1e-12);
    EXPECT_NEAR((so3_log(so3_exp(w)) - w).norm(), 0.0, 1e-9);
    EXPECT_NEAR(rotation_angle(so3_exp(w)), w.norm(), 1e-9);
  }
  EXPECT_NEAR((so3_exp(Eigen::Vector3d(1e-10, 0, 0)) - Eigen::Matrix3d::Identity()).norm(), 0,
              1e-9);
}

TEST(Geometry, RightJacobianMatchesFiniteDifference) {
  const Eigen::Vector3d phi(0.4, -0.8, 0.3);
  const Eigen::Matrix3d Jr = so3_right_jacobian(phi);
  const double h = 1e-6;
  for (int k = 0; k < 3; ++k) {
    const Eigen::Vector3d d = Eigen::Vector3d::Unit(k) * h;
    // Exp(phi)^-1 Exp(phi + d) = Exp(Jr d)
    const Eigen::Vector3d col = so3_log(so3_exp(phi).transpose() * so3_exp(phi + d)) / h;
    EXPECT_NEAR((col - Jr.col(k)).norm(), 0.0, 1e-5);
  }
}

TEST(Geometry, NearestRotationOrthonormalizesConfigExtrinsics) {
  Eigen::Matrix3d M;  // MCD Ouster extrinsic as printed (8 digits)
  M << 0.99993466, 0.00347762, -0.01088997, 0.00358714, -0.99994303, 0.01005352, -0.01085439,
      -0.01009192, -0.99989016;
  const Eigen::Matrix3d R = nearest_rotation(M);
  EXPECT_NEAR((R * R.transpose() - Eigen::Matrix3d::Identity()).norm(), 0.0, 1e-12);
  EXPECT_NEAR(R.determinant(), 1.0, 1e-12);
  EXPECT_LT((R - M).norm(), 1e-6);
}

TEST(SensorData, AvailableAtIsScanEnd) {
  LidarScan scan;
  scan.start = Stamp::from_sec(10.0);
  scan.end = Stamp::from_sec(10.1);
  EXPECT_EQ(available_at(SensorEvent{scan}), scan.end);
  ImuSample imu;
  imu.stamp = Stamp::from_ns(42);
  EXPECT_EQ(available_at(SensorEvent{imu}).ns, 42);
  LidarPoint p;
  p.offset_ns = 50'000'000;
  EXPECT_EQ(scan.point_stamp(p), Stamp::from_sec(10.05));
}

}  // namespace
}  // namespace qlio::common
