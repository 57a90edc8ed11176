#include "host/iterated_update.hpp"

#include <gtest/gtest.h>

#include <random>

#include "common/geometry.hpp"

namespace qlio::host {
namespace {

Belief prior_belief() {
  Belief b;
  b.x.p_world_m = {1.0, 2.0, 3.0};
  b.x.R_world_body = common::so3_exp({0.1, -0.2, 0.3});
  b.x.v_world_mps = {0.5, 0.0, -0.1};
  std::mt19937 rng(42);
  std::uniform_real_distribution<double> u(-0.1, 0.1);
  const StateMatrix L = StateMatrix::NullaryExpr([&] { return u(rng); });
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

// A nonlinear attitude measurement (world directions seen in the body), noisy enough that the
// prior matters: the iterations converge to the minimum of the full MAP cost, where its gradient
// (by central differences over the error state) vanishes.
TEST(IteratedUpdate, NonlinearAttitudeMeasurementConvergesToMapOptimum) {
  Belief prior;
  prior.P = StateMatrix::Identity() * 0.01;
  prior.P.block<3, 3>(kRot, kRot) = Eigen::Matrix3d::Identity() * 0.2;
  const Eigen::Matrix3d R_true = common::so3_exp({0.4, -0.3, 0.2});
  const std::vector<Eigen::Vector3d> dirs = {{1, 0, 0}, {0, 1, 0}, {0, 0, 1}, {1, 1, 0}};
  const double var = 0.05;
  auto residuals = [&](const NavState& x) {
    std::vector<double> r;
    for (const auto& d : dirs) {
      const Eigen::Vector3d pred = x.R_world_body.transpose() * d.normalized();
      const Eigen::Vector3d meas = R_true.transpose() * d.normalized();
      for (int k = 0; k < 3; ++k) r.push_back(pred[k] - meas[k]);
    }
    return r;
  };
  // r = R^T d - b; d(R Exp(t))^T d / dt = hat(R^T d).
  const MeasurementModel model = [&](const NavState& x, bool) {
    PoseInformation info;
    const std::vector<double> r = residuals(x);
    for (size_t i = 0; i < dirs.size(); ++i) {
      const Eigen::Matrix3d J = common::hat(x.R_world_body.transpose() * dirs[i].normalized());
      for (int k = 0; k < 3; ++k) {
        PoseJacobian H = PoseJacobian::Zero();
        H.block<1, 3>(0, 3) = J.row(k);
        info.add(H, r[3 * i + static_cast<size_t>(k)], var);
      }
    }
    return info;
  };
  Belief post = prior;
  IteratedUpdateConfig config;
  config.max_iterations = 20;
  config.convergence_eps = 1e-10;
  const UpdateResult result = iterated_update(post, model, config);
  ASSERT_TRUE(result.applied);
  EXPECT_TRUE(result.converged);
  EXPECT_GT(result.iterations, 2);  // one linearization is not enough for 0.54 rad

  const StateMatrix P_inv = prior.P.inverse();
  auto cost = [&](const NavState& x) {
    double c = 0;
    for (double r : residuals(x)) c += r * r / var;
    const StateVector e = boxminus(x, prior.x);
    return c + e.dot(P_inv * e);
  };
  const double h = 1e-6;
  double max_grad = 0, max_term = 0;
  for (int i = kRot; i < kRot + 3; ++i) {
    StateVector e = StateVector::Zero();
    e[i] = h;
    max_grad = std::max(max_grad,
                        std::abs(cost(boxplus(post.x, e)) - cost(boxplus(post.x, -e))) / (2 * h));
    max_term = std::max(max_term,
                        std::abs(cost(boxplus(prior.x, e)) - cost(boxplus(prior.x, -e))) / (2 * h));
  }
  EXPECT_GT(max_term, 1.0);  // the cost is far from flat at the prior
  EXPECT_LT(max_grad, 1e-5 * max_term) << max_grad;
  // The prior pulls the estimate away from the measurement-only answer R_true.
  const double to_truth = common::rotation_angle(R_true.transpose() * post.x.R_world_body);
  EXPECT_GT(to_truth, 1e-3);
  EXPECT_LT(to_truth, 0.2);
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

/// One direct measurement of the x position: r = x - target.
PoseInformation x_position_measurement(const NavState& x, double target, double var) {
  PoseInformation info;
  PoseJacobian H = PoseJacobian::Zero();
  H(0, 0) = 1.0;
  info.add(H, x.p_world_m.x() - target, var);
  return info;
}

// FAST-LIO2's schedule: search on the first iteration, after converged ones, and forced on the
// second-to-last; stop after two converged iterations.
TEST(IteratedUpdate, SearchScheduleFollowsFastLio) {
  std::vector<bool> searches;
  Belief b = prior_belief();
  const MeasurementModel model = [&](const NavState& x, bool search) {
    searches.push_back(search);
    return x_position_measurement(x, 3.0, 1e-2);  // prior at 1 m: a big first step
  };
  IteratedUpdateConfig config;
  config.max_iterations = 4;
  const UpdateResult result = iterated_update(b, model, config);
  // Linear: iteration 0 moves, iteration 1 converges (step 0), iteration 2 converges again.
  EXPECT_EQ(result.iterations, 3);
  EXPECT_EQ(searches, (std::vector<bool>{true, false, true}));
  EXPECT_EQ(result.searches, 2);
}

// A model that never lets the steps converge: FAST-LIO2's max_iteration + 1 linearizations, the
// search forced on the last one.
TEST(IteratedUpdate, NeverConvergingRunsMaxPlusOneIterationsWithAForcedLastSearch) {
  std::vector<bool> searches;
  Belief b = prior_belief();
  const MeasurementModel model = [&](const NavState& x, bool search) {
    searches.push_back(search);
    const double target = searches.size() % 2 ? 5.0 : -5.0;  // jumps every call
    return x_position_measurement(x, target, 1e-2);
  };
  IteratedUpdateConfig config;
  config.max_iterations = 3;
  const UpdateResult result = iterated_update(b, model, config);
  EXPECT_EQ(result.iterations, 4);
  EXPECT_EQ(searches, (std::vector<bool>{true, false, false, true}));
  EXPECT_FALSE(result.converged);
  EXPECT_TRUE(result.applied);
}

// A re-search that finds nothing ends the update at the state the earlier iterations reached
// (it does not throw them away).
TEST(IteratedUpdate, LaterEmptyLinearizationKeepsEarlierIterations) {
  const Belief prior = prior_belief();
  int calls = 0;
  const MeasurementModel model = [&](const NavState& x, bool) {
    if (++calls > 1) return PoseInformation{};
    return x_position_measurement(x, 3.0, 1e-4);
  };
  Belief post = prior;
  const UpdateResult result = iterated_update(post, model, {});
  EXPECT_TRUE(result.applied);
  EXPECT_EQ(result.iterations, 2);
  EXPECT_NEAR(post.x.p_world_m.x(), 3.0, 0.01);  // the first step was kept
  EXPECT_LT(post.P(kPos, kPos), prior.P(kPos, kPos));
}

}  // namespace
}  // namespace qlio::host
