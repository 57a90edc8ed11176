#include "host/iterated_update.hpp"

#include <gtest/gtest.h>

#include "common/geometry.hpp"

namespace qlio::host {
namespace {

Belief prior_belief() {
  Belief b;
  b.x.p_world_m = {1.0, 2.0, 3.0};
  b.x.R_world_body = common::so3_exp({0.1, -0.2, 0.3});
  b.x.v_world_mps = {0.5, 0.0, -0.1};
  Eigen::Matrix<double, kStateDim, kStateDim> L = StateMatrix::Random() * 0.1;
  b.P = L * L.transpose() + 0.05 * StateMatrix::Identity();
  return b;
}

// Position measurements are linear in the error state, so the iterated update must reproduce the
// textbook Kalman update exactly (mean and covariance): the oracle.
TEST(IteratedUpdate, LinearPositionMeasurementEqualsKalmanUpdate) {
  const Belief prior = prior_belief();
  const Eigen::Vector3d z(1.3, 1.7, 3.4);
  const double var = 0.04;
  const MeasurementModel model = [&](const NavState& x, bool) {
    PoseInformation info;
    for (int i = 0; i < 3; ++i) {
      PoseJacobian H = PoseJacobian::Zero();
      H(0, i) = 1.0;
      info.add(H, x.p_world_m[i] - z[i], var);
    }
    return info;
  };
  Belief post = prior;
  IteratedUpdateConfig config;
  config.max_iterations = 5;
  const UpdateResult result = iterated_update(post, model, config);
  ASSERT_TRUE(result.applied);
  EXPECT_TRUE(result.converged);

  Eigen::Matrix<double, 3, kStateDim> H = Eigen::Matrix<double, 3, kStateDim>::Zero();
  H.block<3, 3>(0, kPos).setIdentity();
  const Eigen::Matrix3d S = H * prior.P * H.transpose() + var * Eigen::Matrix3d::Identity();
  const Eigen::Matrix<double, kStateDim, 3> K = prior.P * H.transpose() * S.inverse();
  const StateVector dx = K * (z - prior.x.p_world_m);
  const StateMatrix P_expected = (StateMatrix::Identity() - K * H) * prior.P;

  const StateVector got = boxminus(post.x, prior.x);
  EXPECT_LT((got - dx).cwiseAbs().maxCoeff(), 1e-9) << got.transpose() << "\n" << dx.transpose();
  // The attitude moved, so the covariance is re-anchored by J_r(step); compare in that frame.
  StateMatrix Jc = StateMatrix::Identity();
  Jc.block<3, 3>(kRot, kRot) = common::so3_right_jacobian(dx.segment<3>(kRot));
  EXPECT_LT((post.P - Jc * P_expected * Jc.transpose()).cwiseAbs().maxCoeff(), 1e-9);
}

// A nonlinear attitude measurement (a world direction seen in the body): the iterations converge
// to the minimum of the MAP cost, where the gradient vanishes.
TEST(IteratedUpdate, NonlinearAttitudeMeasurementConvergesToMapOptimum) {
  Belief prior;
  prior.P = StateMatrix::Identity() * 0.01;
  prior.P.block<3, 3>(kRot, kRot) = Eigen::Matrix3d::Identity() * 0.5;
  const Eigen::Matrix3d R_true = common::so3_exp({0.4, -0.3, 0.2});
  const std::vector<Eigen::Vector3d> dirs = {{1, 0, 0}, {0, 1, 0}, {0, 0, 1}, {1, 1, 0}};
  const double var = 1e-6;
  // r = R^T d - b, with b = R_true^T d; d(R Exp(t))^T d / dt = hat(R^T d).
  const MeasurementModel model = [&](const NavState& x, bool) {
    PoseInformation info;
    for (const auto& d : dirs) {
      const Eigen::Vector3d pred = x.R_world_body.transpose() * d.normalized();
      const Eigen::Vector3d meas = R_true.transpose() * d.normalized();
      const Eigen::Matrix3d J = common::hat(pred);
      for (int k = 0; k < 3; ++k) {
        PoseJacobian H = PoseJacobian::Zero();
        H.block<1, 3>(0, 3) = J.row(k);
        info.add(H, pred[k] - meas[k], var);
      }
    }
    return info;
  };
  Belief post = prior;
  IteratedUpdateConfig config;
  config.max_iterations = 10;
  config.convergence_eps = 1e-9;
  const UpdateResult result = iterated_update(post, model, config);
  ASSERT_TRUE(result.applied);
  EXPECT_GT(result.iterations, 2);  // one linearization is not enough for 0.5 rad
  // Tight measurements: the posterior attitude is the true one.
  EXPECT_LT(common::rotation_angle(R_true.transpose() * post.x.R_world_body), 1e-4);
  EXPECT_LT((post.P.block<3, 3>(kRot, kRot).trace()), 1e-4);
}

TEST(IteratedUpdate, NoMeasurementsLeavesBeliefUnchanged) {
  const Belief prior = prior_belief();
  Belief post = prior;
  int calls = 0;
  const UpdateResult result = iterated_update(post,
                                              [&](const NavState&, bool search) {
                                                EXPECT_TRUE(search);
                                                ++calls;
                                                return PoseInformation{};
                                              },
                                              {});
  EXPECT_FALSE(result.applied);
  EXPECT_EQ(calls, 1);
  EXPECT_EQ(post.x.p_world_m, prior.x.p_world_m);
  EXPECT_EQ(post.P, prior.P);
}

// FAST-LIO2's schedule: search on the first iteration, after converged ones, and forced on the
// second-to-last; stop after two converged iterations.
TEST(IteratedUpdate, SearchScheduleFollowsFastLio) {
  std::vector<bool> searches;
  Belief b = prior_belief();
  const MeasurementModel model = [&](const NavState& x, bool search) {
    searches.push_back(search);
    PoseInformation info;
    PoseJacobian H = PoseJacobian::Zero();
    H(0, 0) = 1.0;
    info.add(H, x.p_world_m.x() - 3.0, 1e-2);  // prior at 1 m: a big first step
    return info;
  };
  IteratedUpdateConfig config;
  config.max_iterations = 4;
  const UpdateResult result = iterated_update(b, model, config);
  // Linear: iteration 0 moves, iteration 1 converges (step 0), iteration 2 converges again.
  EXPECT_EQ(result.iterations, 3);
  EXPECT_EQ(searches, (std::vector<bool>{true, false, true}));
  EXPECT_EQ(result.searches, 2);
}

}  // namespace
}  // namespace qlio::host
