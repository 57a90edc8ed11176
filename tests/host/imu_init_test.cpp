#include "host/imu_init.hpp"

#include <gtest/gtest.h>

namespace qlio::host {
namespace {

common::ImuSample sample(int i, const Eigen::Vector3d& acc, const Eigen::Vector3d& gyro) {
  return {common::Stamp::from_sec(i * 0.0025), acc, gyro};
}

TEST(StaticImuInitializer, AveragesStaticSamplesIntoGravityAndGyroBias) {
  ImuInitConfig config;
  config.min_samples = 10;
  StaticImuInitializer init(config);
  // Body tilted: specific force of a resting IMU is -g in the body frame.
  const Eigen::Vector3d acc(0.5, -0.3, -9.78);
  const Eigen::Vector3d bg(1e-3, -2e-3, 5e-4);
  std::optional<ImuInitResult> result;
  for (int i = 0; i < 10 && !result; ++i) {
    const double wobble = (i % 2 ? 1 : -1) * 0.01;
    result = init.add(sample(i, acc + Eigen::Vector3d::Constant(wobble), bg));
    if (i < 9) {
      EXPECT_FALSE(result) << i;
    }
  }
  ASSERT_TRUE(result);
  EXPECT_NEAR(result->acc_scale, 9.81 / acc.norm(), 1e-12);
  EXPECT_LT((result->belief.x.gravity_mps2 + acc.normalized() * 9.81).norm(), 1e-12);
  EXPECT_LT((result->belief.x.bias_gyro_radps - bg).norm(), 1e-15);
  EXPECT_EQ(result->belief.P(kBg, kBg), config.p0_bias_gyro);
  EXPECT_EQ(result->belief.P(kBa, kBa), config.p0_bias_acc);
  EXPECT_EQ(result->belief.P(kGrav, kGrav), config.p0_gravity);
  EXPECT_EQ(result->belief.P(kPos, kPos), 1.0);
  EXPECT_EQ(result->belief.P(kVel, kVel), 1.0) << "FAST-LIO2's identity unless asked";
}

TEST(StaticImuInitializer, TheVelocityVarianceIsItsOwn) {
  ImuInitConfig config;
  config.min_samples = 3;
  config.p0_velocity = 1e-4;
  StaticImuInitializer init(config);
  std::optional<ImuInitResult> result;
  for (int i = 0; i < 3 && !result; ++i) {
    result = init.add(sample(i, Eigen::Vector3d(0.0, 0.0, -9.81), Eigen::Vector3d::Zero()));
  }
  ASSERT_TRUE(result);
  for (int a = 0; a < 3; ++a) {
    EXPECT_EQ(result->belief.P(kVel + a, kVel + a), 1e-4) << a;
    EXPECT_EQ(result->belief.P(kPos + a, kPos + a), 1.0) << a;
    EXPECT_EQ(result->belief.P(kRot + a, kRot + a), 1.0) << a;
  }
  EXPECT_TRUE(result->belief.P.isDiagonal());
}

TEST(StaticImuInitializer, AccelerometerInGIsRescaled) {
  ImuInitConfig config;
  config.min_samples = 5;
  config.max_acc_deviation_mps2 = 0.05;
  StaticImuInitializer init(config);
  std::optional<ImuInitResult> result;
  for (int i = 0; i < 5; ++i) result = init.add(sample(i, {0, 0, -1.0}, {0, 0, 0}));
  ASSERT_TRUE(result);
  EXPECT_NEAR(result->acc_scale, 9.81, 1e-12);
}

TEST(StaticImuInitializer, MotionRestartsTheAverage) {
  ImuInitConfig config;
  config.min_samples = 5;
  StaticImuInitializer init(config);
  for (int i = 0; i < 4; ++i) EXPECT_FALSE(init.add(sample(i, {0, 0, -9.8}, {0, 0, 0})));
  EXPECT_FALSE(init.add(sample(4, {0, 0, -9.8}, {0, 0, 0.5})));  // turning
  EXPECT_EQ(init.restarts(), 1);
  EXPECT_EQ(init.sample_count(), 0);
  std::optional<ImuInitResult> result;
  for (int i = 5; i < 10; ++i) result = init.add(sample(i, {0, 0, -9.8}, {0, 0, 0}));
  EXPECT_TRUE(result);
}

}  // namespace
}  // namespace qlio::host
