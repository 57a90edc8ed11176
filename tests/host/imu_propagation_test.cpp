#include "host/imu_propagation.hpp"

#include <gtest/gtest.h>

#include <Eigen/Cholesky>

#include "common/geometry.hpp"
#include "dataset/sim_sensors.hpp"
#include "dataset/sim_trajectory.hpp"
#include "host/estimator.hpp"

namespace qlio::host {
namespace {

NavState random_state(uint32_t seed) {
  std::srand(seed);
  NavState x;
  x.R_world_body = common::so3_exp(Eigen::Vector3d::Random() * 2.0);
  x.p_world_m = Eigen::Vector3d::Random() * 10.0;
  x.v_world_mps = Eigen::Vector3d::Random() * 5.0;
  x.bias_gyro_radps = Eigen::Vector3d::Random() * 0.05;
  x.bias_acc_mps2 = Eigen::Vector3d::Random() * 0.2;
  x.gravity_mps2 = Eigen::Vector3d(0.3, -0.2, -9.8);
  return x;
}

ImuInput random_input() {
  return ImuInput{Eigen::Vector3d(1.0, -2.0, 9.5) + Eigen::Vector3d::Random(),
                  Eigen::Vector3d::Random() * 1.5};
}

// Central finite differences of integrate_step with respect to the error state: column i is
// (f(x [+] h e_i) [-] f(x [+] -h e_i)) / 2h.
TEST(ImuPropagation, StateJacobianMatchesFiniteDifferences) {
  for (uint32_t seed : {1u, 2u, 3u}) {
    const NavState x = random_state(seed);
    const ImuInput u = random_input();
    const double dt = 0.05;  // long enough for the second-order terms to matter
    const StepJacobians J = step_jacobians(x, u, dt);
    const NavState fx = integrate_step(x, u, dt);
    const double h = 1e-6;
    StateMatrix F_fd;
    for (int i = 0; i < kStateDim; ++i) {
      StateVector e = StateVector::Zero();
      e[i] = h;
      const StateVector plus = boxminus(integrate_step(boxplus(x, e), u, dt), fx);
      const StateVector minus = boxminus(integrate_step(boxplus(x, -e), u, dt), fx);
      F_fd.col(i) = (plus - minus) / (2 * h);
    }
    EXPECT_LT((J.F - F_fd).cwiseAbs().maxCoeff(), 1e-6) << "seed " << seed << "\nanalytic\n"
                                                        << J.F << "\nnumeric\n"
                                                        << F_fd;
    // The position and attitude blocks are not trivially identity.
    EXPECT_GT((J.F.block<3, 3>(kPos, kRot)).norm(), 1e-3);
    EXPECT_GT((J.F.block<3, 3>(kRot, kRot) - Eigen::Matrix3d::Identity()).norm(), 1e-3);
  }
}

// The noise Jacobian: the measured input is the true one plus noise, so a noise n on the gyro
// acts like an input gyro - n (and the same for the accelerometer).
TEST(ImuPropagation, NoiseJacobianMatchesFiniteDifferences) {
  const NavState x = random_state(7);
  const ImuInput u = random_input();
  const double dt = 0.05, h = 1e-6;
  const StepJacobians J = step_jacobians(x, u, dt);
  const NavState fx = integrate_step(x, u, dt);
  for (int axis = 0; axis < 3; ++axis) {
    ImuInput up = u, um = u;
    up.gyro_radps[axis] -= h;
    um.gyro_radps[axis] += h;
    StateVector col =
        (boxminus(integrate_step(x, up, dt), fx) - boxminus(integrate_step(x, um, dt), fx)) /
        (2 * h);
    EXPECT_LT((J.G.col(axis) - col).cwiseAbs().maxCoeff(), 1e-6);
    up = u;
    um = u;
    up.acc_mps2[axis] -= h;
    um.acc_mps2[axis] += h;
    col = (boxminus(integrate_step(x, up, dt), fx) - boxminus(integrate_step(x, um, dt), fx)) /
          (2 * h);
    EXPECT_LT((J.G.col(3 + axis) - col).cwiseAbs().maxCoeff(), 1e-6);
  }
  EXPECT_DOUBLE_EQ(J.G(kBg, 6), dt);
  EXPECT_DOUBLE_EQ(J.G(kBa + 2, 11), dt);
}

TEST(ImuPropagation, BoxplusBoxminusRoundTrip) {
  const NavState x = random_state(11);
  StateVector dx = StateVector::Random() * 0.3;
  const StateVector back = boxminus(boxplus(x, dx), x);
  EXPECT_LT((back - dx).cwiseAbs().maxCoeff(), 1e-12);
}

bool symmetric_positive_definite(const StateMatrix& P) {
  if ((P - P.transpose()).cwiseAbs().maxCoeff() > 1e-12 * P.cwiseAbs().maxCoeff()) return false;
  return Eigen::LLT<StateMatrix>(P).info() == Eigen::Success;
}

// Noise-free IMU of a simulated ATV run through the filter (no LiDAR): the dead-reckoned pose
// tracks the ground truth (expressed in the frame of the body at initialization), and the
// covariance stays symmetric positive definite and grows in position.
TEST(ImuPropagation, NoiseFreeImuTracksGroundTruth) {
  constexpr double kDuration_s = 20.0;
  const dataset::SimTrajectory trajectory(dataset::make_sequence_spec("day02", 0), kDuration_s);
  dataset::ImuConfig imu_config;
  imu_config.noise = false;
  dataset::ImuSimulator imu(trajectory, imu_config, 1);
  const common::Stamp t0 = common::Stamp::from_sec(1000.0);

  Estimator estimator;
  std::optional<Eigen::Isometry3d> T_world_init;  // ground truth at the initialization
  double max_pos_err_m = 0.0, max_rot_err_deg = 0.0, prev_pos_var = 0.0;
  const auto n = static_cast<int64_t>(kDuration_s * imu_config.rate_hz);
  for (int64_t i = 0; i < n; ++i) {
    const common::ImuSample sample = imu.sample(i, t0);
    estimator.add_imu(sample);
    if (!estimator.initialized()) continue;
    const auto truth = trajectory.state(sample.stamp.sec_since(t0));
    const Eigen::Isometry3d T_world_body = common::make_pose(truth.R_world_body, truth.p_world_m);
    if (!T_world_init) T_world_init = T_world_body;
    const Eigen::Isometry3d T_expected = T_world_init->inverse() * T_world_body;
    const Eigen::Isometry3d T_est = estimator.belief().x.T_world_body();
    max_pos_err_m =
        std::max(max_pos_err_m, (T_est.translation() - T_expected.translation()).norm());
    max_rot_err_deg = std::max(
        max_rot_err_deg,
        common::rotation_angle(T_expected.linear().transpose() * T_est.linear()) * 180 / M_PI);
    if (i % 40 == 0) {
      const StateMatrix& P = estimator.belief().P;
      ASSERT_TRUE(symmetric_positive_definite(P)) << "sample " << i;
      const double pos_var = P.block<3, 3>(kPos, kPos).trace();
      EXPECT_GE(pos_var, prev_pos_var);
      prev_pos_var = pos_var;
    }
  }
  ASSERT_TRUE(estimator.initialized());
  const double path_m =
      (trajectory.state(kDuration_s).p_world_m - trajectory.state(0).p_world_m).norm();
  EXPECT_GT(path_m, 20.0);  // the vehicle really moved
  EXPECT_LT(max_pos_err_m, 0.05);
  EXPECT_LT(max_rot_err_deg, 0.01);
}

// Stopping at a scan end between two samples and going on loses nothing: with a constant input
// the state after the split equals the state after one unsplit step.
TEST(Estimator, PropagateToBetweenSamplesSplitsTheStepExactly) {
  EstimatorConfig config;
  config.init.min_samples = 2;
  auto resting = [](double t) {
    return common::ImuSample{common::Stamp::from_sec(t), {0.0, 0.0, -9.81}, {0.0, 0.0, 0.0}};
  };
  auto accelerating = [](double t) {
    return common::ImuSample{common::Stamp::from_sec(t), {1.5, -0.5, -9.81}, {0.0, 0.0, 0.0}};
  };
  Estimator unsplit(config), split(config);
  for (double t : {10.0, 10.0025}) {
    unsplit.add_imu(resting(t));
    split.add_imu(resting(t));
  }
  // Accelerating from here on; both see the same samples, one also stops at a scan end.
  for (Estimator* e : {&unsplit, &split}) e->add_imu(accelerating(10.005));
  split.propagate_to(common::Stamp::from_sec(10.0061), accelerating(10.0075));
  EXPECT_EQ(split.stamp(), common::Stamp::from_sec(10.0061));
  unsplit.add_imu(accelerating(10.0075));
  split.add_imu(accelerating(10.0075));
  const NavState& a = unsplit.belief().x;
  const NavState& b = split.belief().x;
  EXPECT_LT((a.p_world_m - b.p_world_m).norm(), 1e-12);
  EXPECT_LT((a.v_world_mps - b.v_world_mps).norm(), 1e-12);
  EXPECT_GT(a.v_world_mps.norm(), 1e-3);  // it did accelerate
  // The split left a pose at the scan end in the history, between the two samples' poses.
  ASSERT_TRUE(split.history().pose_at(common::Stamp::from_sec(10.0061)));
}

}  // namespace
}  // namespace qlio::host
