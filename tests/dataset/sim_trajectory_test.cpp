#include "dataset/sim_trajectory.hpp"

#include <gtest/gtest.h>

#include <cmath>

#include "common/geometry.hpp"
#include "dataset/sim_source.hpp"

namespace qlio::dataset {
namespace {

constexpr double kGravity = 9.81;

class SequenceTest : public testing::TestWithParam<std::string> {};

// Integrating the noise-free IMU from the true initial state reproduces the true trajectory:
// the IMU readings are exact derivatives of the ground truth. Midpoint rotation and trapezoidal
// velocity/position at 400 Hz are second order, well inside the 1 mm bound over 10 s.
TEST_P(SequenceTest, NoiseFreeImuIntegratesToGroundTruth) {
  SimConfig config;
  config.sequence = GetParam();
  config.duration_s = 10.0;
  config.noise = false;
  config.lidar = common::LidarKind::kLivox;  // sweeps are not needed; Livox builds fastest
  SimSource source(config);
  const SimTrajectory& traj = source.trajectory();
  ImuConfig exact;
  exact.noise = false;
  ImuSimulator imu(traj, exact, 1);

  const double dt = imu.period_s();
  const auto n = static_cast<int64_t>(std::llround(config.duration_s / dt));
  const KinematicState s0 = traj.state(0.0);
  Eigen::Matrix3d R = s0.R_world_body;
  Eigen::Vector3d p = s0.p_world_m, v = s0.v_world_mps;
  const Eigen::Vector3d g(0.0, 0.0, -kGravity);
  common::ImuSample prev = imu.sample(0, source.t0());
  double max_err_m = 0.0, max_rot_err_rad = 0.0;
  for (int64_t i = 1; i <= n; ++i) {
    const common::ImuSample cur = imu.sample(i, source.t0());
    const Eigen::Vector3d a0 = R * prev.acc_mps2 + g;
    const Eigen::Matrix3d R1 = R * common::so3_exp(0.5 * (prev.gyro_radps + cur.gyro_radps) * dt);
    const Eigen::Vector3d a1 = R1 * cur.acc_mps2 + g;
    p += v * dt + (2.0 * a0 + a1) / 6.0 * dt * dt;
    v += 0.5 * (a0 + a1) * dt;
    R = R1;
    prev = cur;
    const KinematicState truth = traj.state(static_cast<double>(i) * dt);
    max_err_m = std::max(max_err_m, (p - truth.p_world_m).norm());
    max_rot_err_rad =
        std::max(max_rot_err_rad, common::rotation_angle(R.transpose() * truth.R_world_body));
  }
  EXPECT_LT(max_err_m, 1e-3) << "position drift of integrated exact IMU";
  EXPECT_LT(max_rot_err_rad, 1e-4);
  // And it really moved: the check is not vacuous.
  EXPECT_GT((traj.state(config.duration_s).p_world_m - s0.p_world_m).norm(), 15.0);
}

// Velocity, acceleration and body rate are the derivatives of position and attitude.
TEST_P(SequenceTest, DerivativesMatchFiniteDifferences) {
  const SequenceSpec spec = make_sequence_spec(GetParam());
  const SimTrajectory traj(spec, 60.0);
  const double h = 1e-4;
  for (double t = 0.5; t < 59.0; t += 0.37) {
    const KinematicState s = traj.state(t), sp = traj.state(t + h), sm = traj.state(t - h);
    const Eigen::Vector3d v_fd = (sp.p_world_m - sm.p_world_m) / (2 * h);
    const Eigen::Vector3d a_fd = (sp.v_world_mps - sm.v_world_mps) / (2 * h);
    const Eigen::Vector3d w_fd =
        common::so3_log(sm.R_world_body.transpose() * sp.R_world_body) / (2 * h);
    ASSERT_NEAR((v_fd - s.v_world_mps).norm(), 0.0, 1e-5) << "t=" << t;
    ASSERT_NEAR((a_fd - s.a_world_mps2).norm(), 0.0, 1e-3) << "t=" << t;
    ASSERT_NEAR((w_fd - s.omega_body_radps).norm(), 0.0, 1e-4) << "t=" << t;
  }
}

// ATV-like motion: still at the start (for IMU initialization), then 2-6 m/s.
TEST_P(SequenceTest, MotionIsAtvLike) {
  const SequenceSpec spec = make_sequence_spec(GetParam());
  const SimTrajectory traj(spec, 60.0);
  for (double t = 0.0; t < spec.speed.static_s; t += 0.05) {
    const KinematicState s = traj.state(t);
    EXPECT_LT(s.v_world_mps.norm(), 1e-12);
    EXPECT_LT(s.omega_body_radps.norm(), 1e-12);
  }
  double min_speed = 1e9, max_speed = 0.0, max_yaw_rate = 0.0;
  for (double t = spec.speed.static_s + spec.speed.ramp_s; t < 60.0; t += 0.05) {
    const KinematicState s = traj.state(t);
    const double speed = s.v_world_mps.head<2>().norm();
    min_speed = std::min(min_speed, speed);
    max_speed = std::max(max_speed, speed);
    max_yaw_rate = std::max(max_yaw_rate, std::abs(s.omega_body_radps.z()));
  }
  EXPECT_GE(min_speed, 2.0);
  EXPECT_LE(max_speed, 6.0);
  if (GetParam() == "night13") {
    EXPECT_GT(max_yaw_rate, 3.0) << "night13 must include rapid 180-degree turns";
  } else {
    EXPECT_LT(max_yaw_rate, 1.5);
  }
}

INSTANTIATE_TEST_SUITE_P(Sim, SequenceTest, testing::ValuesIn(sequence_names()));

TEST(SimSequences, NamesAreTheSixOfThePaperAndUnknownNamesAreRejected) {
  EXPECT_EQ(sequence_names().size(), 6u);
  EXPECT_THROW(make_sequence_spec("day99"), std::runtime_error);
  // Different sequences are different routes.
  EXPECT_NE(make_sequence_spec("day01").route.radius_m, make_sequence_spec("day02").route.radius_m);
}

TEST(SimSequences, Night13FlipsTurnTheBodyHalfWay) {
  const SequenceSpec spec = make_sequence_spec("night13");
  ASSERT_FALSE(spec.flips.empty());
  const SimTrajectory traj(spec, 60.0);
  const YawFlip& f = spec.flips.front();
  // Across one flip, heading changes by ~180 deg more than the route's own turning.
  const KinematicState a = traj.state(f.start_s - 0.01), b = traj.state(f.start_s + f.duration_s);
  const Eigen::Vector3d fwd_a = a.R_world_body.col(0), fwd_b = b.R_world_body.col(0);
  EXPECT_LT(fwd_a.head<2>().normalized().dot(fwd_b.head<2>().normalized()), -0.8);
}

}  // namespace
}  // namespace qlio::dataset
