#include "host/quantized_update.hpp"

#include <gtest/gtest.h>

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>
#include <numbers>
#include <random>

#include "common/geometry.hpp"
#include "protocol/quantizer.hpp"

namespace qlio::host {
namespace {

constexpr double kInf = std::numeric_limits<double>::infinity();

/// ln Z, mean and variance of N(mean, var) on [lo, hi] by composite Simpson (20k intervals). An
/// infinite edge is cut 40 sd beyond the other edge (or the mean); the density is scaled by its
/// value at the edge nearest the mean so that far-tail intervals do not underflow.
struct Simpson {
  double log_z, mean, variance;
};
Simpson simpson_moments(double mean, double var, double lo, double hi) {
  const double sd = std::sqrt(var);
  double a = (lo - mean) / sd, b = (hi - mean) / sd;
  if (std::isinf(a)) a = std::min(b, 0.0) - 40.0;
  if (std::isinf(b)) b = std::max(a, 0.0) + 40.0;
  const double ref = (a > 0) ? a : (b < 0 ? b : 0.0);
  const int n = 20000;
  const double h = (b - a) / n;
  double i0 = 0, i1 = 0;
  std::vector<double> t(n + 1), w(n + 1);
  for (int k = 0; k <= n; ++k) {
    t[k] = a + k * h;
    w[k] = (k == 0 || k == n ? 1.0 : (k % 2 ? 4.0 : 2.0)) * h / 3.0 *
           std::exp(-0.5 * (t[k] - ref) * (t[k] + ref));
    i0 += w[k];
    i1 += w[k] * t[k];
  }
  const double m = i1 / i0;
  double i2 = 0;
  for (int k = 0; k <= n; ++k) i2 += w[k] * (t[k] - m) * (t[k] - m);
  return {-0.5 * ref * ref - 0.5 * std::log(2 * std::numbers::pi) + std::log(i0), mean + sd * m,
          var * i2 / i0};
}

struct Interval {
  double lo, hi;  // in units of sd around the mean
};
const std::vector<Interval> kIntervals = {
    {-1.0, 1.0},   {-0.3, 0.7},   {0.2, 0.5},      {5.0, 6.0},     {-6.0, -5.0},
    {-kInf, -1.0}, {2.0, kInf},   {-kInf, 3.0},    {-kInf, -10.0}, {12.0, kInf},
    {30.0, 31.0},  {-3.0, 8.0},   {8.0, 8.001},    {-0.1, 0.1},    {-2.6, -2.5},
    {0.5, 4.0},    {-kInf, kInf}, {3.0, 3.000001}, {40.0, 40.5},   {1.9, 2.95},
};

TEST(TruncatedNormalMoments, MatchNumericalIntegration) {
  const double mean = 0.3, var = 0.04, sd = 0.2;
  for (const Interval& iv : kIntervals) {
    const double lo = mean + sd * iv.lo, hi = mean + sd * iv.hi;
    const TruncatedMoments got = truncated_normal_moments(mean, var, lo, hi);
    const Simpson want = simpson_moments(mean, var, lo, hi);
    EXPECT_NEAR(got.mean, want.mean, 1e-9 * sd) << iv.lo << " " << iv.hi;
    EXPECT_NEAR(got.variance, want.variance, 1e-7 * want.variance + 1e-15) << iv.lo << " " << iv.hi;
    // The mean lies inside the interval, the variance below the untruncated one.
    EXPECT_GE(got.mean, lo);
    EXPECT_LE(got.mean, hi);
    EXPECT_LE(got.variance, var);
  }
}

TEST(TruncatedNormalMoments, DegenerateAndInvalidIntervals) {
  const TruncatedMoments point = truncated_normal_moments(0.0, 1.0, 0.7, 0.7);
  EXPECT_EQ(point.mean, 0.7);
  EXPECT_EQ(point.variance, 0.0);
  EXPECT_THROW(truncated_normal_moments(0.0, 1.0, 1.0, 0.0), std::invalid_argument);
  EXPECT_THROW(truncated_normal_moments(0.0, 0.0, 0.0, 1.0), std::invalid_argument);
  EXPECT_THROW(truncated_normal_moments(0.0, 1.0, std::nan(""), 1.0), std::invalid_argument);
}

TEST(IntervalNll, ValueMatchesIntegralAndDerivativesMatchFiniteDifferences) {
  const double sigma = 0.05;
  for (const Interval& iv : kIntervals) {
    if (std::isinf(iv.lo) && std::isinf(iv.hi)) continue;  // flat: l = 0
    const double lo = sigma * iv.lo, hi = sigma * iv.hi;
    for (double eta : {-0.03, 0.0, 0.011}) {
      const IntervalDerivatives d = interval_nll(eta, sigma, lo, hi);
      // l(eta) = -ln Pr(w in [lo + eta, hi + eta]), w ~ N(0, sigma^2).
      const Simpson s = simpson_moments(0.0, sigma * sigma, lo + eta, hi + eta);
      EXPECT_NEAR(d.nll, -s.log_z, 1e-8 * std::max(1.0, std::abs(s.log_z)));
      const double h = 1e-4 * sigma;
      const double lp = interval_nll(eta + h, sigma, lo, hi).nll;
      const double lm = interval_nll(eta - h, sigma, lo, hi).nll;
      const double gp = interval_nll(eta + h, sigma, lo, hi).gradient;
      const double gm = interval_nll(eta - h, sigma, lo, hi).gradient;
      const double scale = 1.0 / (sigma * sigma);
      EXPECT_NEAR(d.gradient, (lp - lm) / (2 * h), 1e-5 * std::max(std::abs(d.gradient), 1 / sigma))
          << iv.lo << " " << iv.hi << " eta " << eta;
      EXPECT_NEAR(d.curvature, (gp - gm) / (2 * h), 1e-5 * scale)
          << iv.lo << " " << iv.hi << " eta " << eta;
      EXPECT_GT(d.curvature, 0.0);
      EXPECT_LE(d.curvature, scale * (1 + 1e-12));
    }
  }
  // A point "interval" is the Gaussian density.
  const IntervalDerivatives p = interval_nll(0.01, sigma, 0.02, 0.02);
  EXPECT_NEAR(p.gradient, 0.03 / (sigma * sigma), 1e-9);
  EXPECT_NEAR(p.curvature, 1 / (sigma * sigma), 1e-9);
}

Belief random_prior(unsigned seed) {
  Belief b;
  b.x.p_world_m = {1.0, 2.0, 3.0};
  b.x.R_world_body = common::so3_exp({0.1, -0.2, 0.3});
  b.x.v_world_mps = {0.5, 0.0, -0.1};
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> u(-0.1, 0.1);
  const StateMatrix L = StateMatrix::NullaryExpr([&] { return u(rng); });
  StateVector scale = StateVector::Ones();
  scale.segment<3>(kRot).setConstant(0.3);  // attitude prior of a few degrees
  b.P = scale.asDiagonal() * (L * L.transpose() + 0.01 * StateMatrix::Identity()) *
        scale.asDiagonal();
  return b;
}

/// The covariance the update returns is re-anchored at the posterior (J_r of the attitude step).
StateMatrix reanchored(const StateMatrix& P, const StateVector& step) {
  StateMatrix Jc = StateMatrix::Identity();
  Jc.block<3, 3>(kRot, kRot) = common::so3_right_jacobian(step.segment<3>(kRot));
  return Jc * P * Jc.transpose();
}

// One scalar measurement, H only on position (p_body = 0: linear in the state), Gaussian prior:
// the single QMAP pass is the exact posterior of a Gaussian prior under an interval measurement
// (the truncated Gaussian), with its mean E and variance V from numerical integration: x+ = x + P
// H'^T S^-1 E, P+ = P - P H'^T S^-1 (1 - V/S) H' P, H' = -H.
TEST(QuantizedUpdate, ScalarQmapEqualsClosedFormTruncatedGaussianPosterior) {
  const Belief prior = random_prior(7);
  QuantizedUpdateConfig config;
  config.sigma2_m2 = 0.002;
  const Eigen::Vector3d u = Eigen::Vector3d(0.3, -0.5, 0.8).normalized();
  Eigen::Matrix<double, 1, kStateDim> H = Eigen::Matrix<double, 1, kStateDim>::Zero();
  H.segment<3>(kPos) = u.transpose();
  const double S = (H * prior.P * H.transpose())(0) + config.sigma2_m2;
  const double sd = std::sqrt(S);
  for (const Interval& iv : std::vector<Interval>{
           {-0.5, 0.25}, {0.2, 0.9}, {1.5, 2.5}, {-kInf, -0.4}, {0.7, kInf}, {-3.0, -2.0}}) {
    QuantizedResidual m;
    m.p_body.setZero();
    m.normal_world = u;
    m.z_lo_m = sd * iv.lo;
    m.z_hi_m = sd * iv.hi;
    Belief post = prior;
    const UpdateResult result = quantized_update(post, {m}, config);
    ASSERT_TRUE(result.applied);
    EXPECT_EQ(result.iterations, 1);

    const Simpson tm = simpson_moments(0.0, S, m.z_lo_m, m.z_hi_m);
    const Eigen::Matrix<double, 1, kStateDim> Hp = -H;
    const StateVector dx = prior.P * Hp.transpose() * (tm.mean / S);
    const StateMatrix P_exp =
        prior.P - prior.P * Hp.transpose() * ((1 - tm.variance / S) / S) * Hp * prior.P;
    const StateVector got = boxminus(post.x, prior.x);
    EXPECT_LT((got - dx).cwiseAbs().maxCoeff(), 1e-9) << iv.lo << " " << iv.hi;
    EXPECT_LT((post.P - reanchored(P_exp, dx)).cwiseAbs().maxCoeff(), 1e-9) << iv.lo;
  }
}

/// A scan's worth of quantized residuals: planes through a true state near the prior, residual at
/// the prior r = -eta(x_true) + noise, quantized to cells of `step_m`.
std::vector<QuantizedResidual> random_scan(const Belief& prior, int n, double step_m, double sigma,
                                           unsigned seed, NavState* x_true_out) {
  std::mt19937 rng(seed);
  std::normal_distribution<double> g(0.0, 1.0);
  std::uniform_real_distribution<double> u(-8.0, 8.0);
  const Eigen::LLT<StateMatrix> llt(prior.P);
  StateVector z;
  for (int i = 0; i < kStateDim; ++i) z[i] = g(rng);
  const NavState x_true = boxplus(prior.x, llt.matrixL() * z);
  if (x_true_out) *x_true_out = x_true;
  std::vector<QuantizedResidual> out;
  for (int i = 0; i < n; ++i) {
    QuantizedResidual m;
    m.p_body = {u(rng), u(rng), 0.2 * u(rng)};
    m.normal_world = Eigen::Vector3d(g(rng), g(rng), g(rng)).normalized();
    const double r = -predicted_residual_change(m, x_true, prior.x) + sigma * g(rng);
    m.z_lo_m = step_m * std::floor(r / step_m);
    m.z_hi_m = m.z_lo_m + step_m;
    out.push_back(m);
  }
  return out;
}

// With further Newton steps the result is a stationary point of the exact MAP cost eq_QMAP (its
// numerical gradient over the full error state vanishes), and the cost there is below the
// single-pass and the midpoint results.
TEST(QuantizedUpdate, NewtonStepsReachTheExactMapOptimum) {
  const Belief prior = random_prior(11);
  QuantizedUpdateConfig config;
  const double sigma = std::sqrt(config.sigma2_m2);
  const std::vector<QuantizedResidual> scan = random_scan(prior, 40, 0.2, sigma, 3, nullptr);

  Belief single = prior, newton = prior, midpoint = prior;
  ASSERT_TRUE(quantized_update(single, scan, config).applied);
  QuantizedUpdateConfig newton_config = config;
  newton_config.newton_steps = 20;
  newton_config.convergence_eps = 1e-10;
  const UpdateResult result = quantized_update(newton, scan, newton_config);
  ASSERT_TRUE(result.applied);
  EXPECT_TRUE(result.converged);
  EXPECT_GT(result.iterations, 2);
  QuantizedUpdateConfig mid_config = config;
  mid_config.method = QuantizedUpdateMethod::kMidpoint;
  ASSERT_TRUE(quantized_update(midpoint, scan, mid_config).applied);

  auto cost = [&](const NavState& x) {
    return quantized_map_cost(prior, scan, config.sigma2_m2, x);
  };
  auto gradient = [&](const NavState& x) {
    StateVector grad;
    const double h = 1e-6;
    for (int i = 0; i < kStateDim; ++i) {
      StateVector e = StateVector::Zero();
      e[i] = h;
      grad[i] = (cost(boxplus(x, e)) - cost(boxplus(x, -e))) / (2 * h);
    }
    return grad;
  };
  const double grad_prior = gradient(prior.x).cwiseAbs().maxCoeff();
  const double grad_single = gradient(single.x).cwiseAbs().maxCoeff();
  const double grad_newton = gradient(newton.x).cwiseAbs().maxCoeff();
  EXPECT_GT(grad_prior, 100.0);
  EXPECT_LT(grad_newton, 1e-6 * grad_prior) << grad_newton;
  EXPECT_LT(grad_newton, 1e-3 * grad_single);
  EXPECT_LT(cost(newton.x), cost(single.x));
  EXPECT_LT(cost(newton.x), cost(midpoint.x));
  EXPECT_LT(cost(single.x), cost(prior.x));
  // The final covariance is the Laplace approximation: positive definite and symmetric.
  EXPECT_LT((newton.P - newton.P.transpose()).cwiseAbs().maxCoeff(), 1e-12);
  EXPECT_GT(Eigen::SelfAdjointEigenSolver<StateMatrix>(newton.P).eigenvalues().minCoeff(), 0.0);
}

// A vanishing interval is a float measurement: QMAP equals the Gaussian update at the midpoint,
// single pass and iterated.
TEST(QuantizedUpdate, NarrowIntervalEqualsGaussianAtMidpoint) {
  const Belief prior = random_prior(5);
  QuantizedUpdateConfig config;
  const double sigma = std::sqrt(config.sigma2_m2);
  std::vector<QuantizedResidual> narrow = random_scan(prior, 25, 1.0, sigma, 9, nullptr);
  std::vector<QuantizedResidual> point = narrow;
  std::mt19937 rng(1);
  std::uniform_real_distribution<double> u(-0.2, 0.2);
  for (size_t i = 0; i < narrow.size(); ++i) {
    const double mid = u(rng);
    narrow[i].z_lo_m = mid - 0.5e-6;
    narrow[i].z_hi_m = mid + 0.5e-6;
    point[i].z_lo_m = point[i].z_hi_m = mid;
  }
  for (int steps : {0, 5}) {
    QuantizedUpdateConfig qmap = config, gauss = config;
    qmap.newton_steps = gauss.newton_steps = steps;
    gauss.method = QuantizedUpdateMethod::kGaussian;
    Belief a = prior, b = prior;
    ASSERT_TRUE(quantized_update(a, narrow, qmap).applied);
    ASSERT_TRUE(quantized_update(b, point, gauss).applied);
    EXPECT_LT(boxminus(a.x, b.x).cwiseAbs().maxCoeff(), 1e-6) << steps;
    EXPECT_LT((a.P - b.P).cwiseAbs().maxCoeff(), 1e-6 * b.P.cwiseAbs().maxCoeff()) << steps;
    EXPECT_GT(boxminus(a.x, prior.x).cwiseAbs().maxCoeff(), 1e-3);  // it did move
    // Float residuals through QMAP (z_lo == z_hi) are exactly the Gaussian update.
    Belief c = prior;
    ASSERT_TRUE(quantized_update(c, point, qmap).applied);
    EXPECT_LT(boxminus(c.x, b.x).cwiseAbs().maxCoeff(), 1e-12);
  }
}

// The midpoint baseline is a stacked Kalman update with y = midpoint, R = sigma^2 + step^2 / 12
// and H' = -H at the prior (the update minimizes |y + H dx|).
TEST(QuantizedUpdate, MidpointEqualsHandBuiltKalmanUpdate) {
  const Belief prior = random_prior(13);
  QuantizedUpdateConfig config;
  config.method = QuantizedUpdateMethod::kMidpoint;
  const double step = 0.1;
  const std::vector<QuantizedResidual> scan =
      random_scan(prior, 12, step, std::sqrt(config.sigma2_m2), 17, nullptr);
  Belief post = prior;
  ASSERT_TRUE(quantized_update(post, scan, config).applied);

  const int n = static_cast<int>(scan.size());
  Eigen::MatrixXd Hs = Eigen::MatrixXd::Zero(n, kStateDim);
  Eigen::VectorXd y(n);
  for (int i = 0; i < n; ++i) {
    const QuantizedResidual& m = scan[static_cast<size_t>(i)];
    const Eigen::Matrix3d R = prior.x.R_world_body;
    Hs.block<1, 3>(i, kPos) = m.normal_world.transpose();
    Hs.block<1, 3>(i, kRot) = (common::hat(m.p_body) * R.transpose() * m.normal_world).transpose();
    y[i] = 0.5 * (m.z_lo_m + m.z_hi_m);
  }
  const Eigen::MatrixXd Hp = -Hs;
  const Eigen::MatrixXd Rn =
      (config.sigma2_m2 + step * step / 12.0) * Eigen::MatrixXd::Identity(n, n);
  const Eigen::MatrixXd K =
      prior.P * Hp.transpose() * (Hp * prior.P * Hp.transpose() + Rn).inverse();
  const StateVector dx = K * y;
  const StateMatrix P_exp = (StateMatrix::Identity() - K * Hp) * prior.P;
  EXPECT_LT((boxminus(post.x, prior.x) - dx).cwiseAbs().maxCoeff(), 1e-9);
  EXPECT_LT((post.P - reanchored(P_exp, dx)).cwiseAbs().maxCoeff(), 1e-9);
}

// Coarse cells (0.25 m, sigma 3 cm): over many scans the Newton-refined QMAP estimate (the exact
// MAP) is closer to the truth than the midpoint baseline.
TEST(QuantizedUpdate, QmapBeatsMidpointOnCoarseCells) {
  QuantizedUpdateConfig qmap, mid, single;
  qmap.newton_steps = 10;
  mid.method = QuantizedUpdateMethod::kMidpoint;
  const double sigma = std::sqrt(qmap.sigma2_m2);
  double err_qmap = 0, err_mid = 0, err_single = 0;
  for (unsigned trial = 0; trial < 30; ++trial) {
    const Belief prior = random_prior(100 + trial);
    NavState x_true;
    const std::vector<QuantizedResidual> scan =
        random_scan(prior, 30, 0.25, sigma, 200 + trial, &x_true);
    Belief a = prior, b = prior, c = prior;
    quantized_update(a, scan, qmap);
    quantized_update(b, scan, mid);
    quantized_update(c, scan, single);
    err_single += boxminus(c.x, x_true).head<6>().squaredNorm();
    err_qmap += boxminus(a.x, x_true).head<6>().squaredNorm();
    err_mid += boxminus(b.x, x_true).head<6>().squaredNorm();
  }
  // Measured: Newton QMAP ~0.52x the midpoint error; the single pass is on par with the midpoint
  // (each equivalent measurement is matched against the prior alone, wide compared to the cell).
  EXPECT_LT(err_qmap, 0.75 * err_mid);
  EXPECT_LT(err_qmap, 0.75 * err_single);
}

TEST(QuantizedUpdate, UninformativeMeasurementsAreSkipped) {
  const Belief prior = random_prior(3);
  QuantizedResidual m;
  m.p_body = {1.0, 2.0, 0.5};
  m.z_lo_m = -kInf;
  m.z_hi_m = kInf;
  Belief post = prior;
  const UpdateResult result = quantized_update(post, {m}, {});
  EXPECT_FALSE(result.applied);
  EXPECT_EQ(post.P, prior.P);
  QuantizedUpdateConfig mid;
  mid.method = QuantizedUpdateMethod::kMidpoint;
  EXPECT_THROW(quantized_update(post, {m}, mid), std::invalid_argument);
  m.z_lo_m = 1.0;
  m.z_hi_m = 0.0;
  EXPECT_THROW(quantized_update(post, {m}, {}), std::invalid_argument);
}

// The residual gate. With the gate equal to the quantizer's range (the paper), residuals beyond
// r_thr are dropped, and which are dropped depends on the pose error: the ones left say the
// residuals are smaller than they are, and the MAP estimate of a position error is pulled towards
// the prior. With a gate beyond r_thr (the end cells saturate up to it) nothing near the
// distribution is dropped and the same cells give the truth. Oracle: the true position error.
TEST(QuantizedUpdate, ASaturatingGateRemovesTheClosedGatesPullTowardsThePrior) {
  const double sigma = 0.02;                            // residual noise [m], matched by the update
  const Eigen::Vector3d dp_true(0.015, -0.012, 0.018);  // true position minus the prior's [m]
  protocol::QuantizerParams closed;                     // l_z 2, kNormal
  closed.r_thr_m = 0.04;                                // cells of 2 cm, the gate at 4 cm
  protocol::QuantizerParams saturating = closed;
  saturating.r_gate_m = 0.2;
  QuantizedUpdateConfig config;
  config.sigma2_m2 = sigma * sigma;
  config.newton_steps = 10;  // the exact MAP
  auto estimate = [&](const protocol::QuantizerParams& params, unsigned seed) {
    const protocol::Quantizer q(params);
    Belief prior;
    prior.P = StateMatrix::Identity() * 1e-2;  // wide: the measurements decide
    std::mt19937 rng(seed);
    std::normal_distribution<double> g(0.0, 1.0);
    std::vector<QuantizedResidual> scan;
    for (int i = 0; i < 20000; ++i) {
      QuantizedResidual m;
      m.p_body.setZero();  // position only: r is linear in the state
      m.normal_world = Eigen::Vector3d(g(rng), g(rng), g(rng)).normalized();
      // At the prior, the residual of a point on a plane through the true position.
      const double r = -m.normal_world.dot(dp_true) + sigma * g(rng);
      if (!q.accepts_residual(r)) continue;
      const protocol::Interval cell = q.residual_interval(q.residual_code(r));
      m.z_lo_m = cell.lo_m;
      m.z_hi_m = cell.hi_m;
      scan.push_back(m);
    }
    Belief post = prior;
    EXPECT_TRUE(quantized_update(post, scan, config).applied);
    return Eigen::Vector3d(post.x.p_world_m - prior.x.p_world_m);
  };
  double err_closed = 0.0, err_saturating = 0.0, shrink_closed = 0.0;
  for (unsigned seed = 1; seed <= 5; ++seed) {
    const Eigen::Vector3d c = estimate(closed, seed), s = estimate(saturating, seed);
    err_closed += (c - dp_true).norm() / 5;
    err_saturating += (s - dp_true).norm() / 5;
    shrink_closed += c.dot(dp_true) / dp_true.squaredNorm() / 5;
  }
  // Measured: closed 8.0 mm off, 0.70 of the error recovered; saturating 0.34 mm off.
  EXPECT_LT(err_saturating, 1.0e-3);
  EXPECT_GT(err_closed, 3.0 * err_saturating);
  EXPECT_LT(shrink_closed, 0.9);
}

// kQmapSequential: one measurement is eq_QMAP's single pass (the closed form above), so with one
// residual both methods agree; with float residuals (z_lo == z_hi) one-at-a-time conditioning is
// the batch Kalman update exactly.
TEST(QuantizedUpdate, SequentialQmapAgreesWithTheBatchPassOnOneAndWithKalmanOnFloats) {
  const Belief prior = random_prior(21);
  QuantizedUpdateConfig batch, sequential;
  sequential.method = QuantizedUpdateMethod::kQmapSequential;
  const std::vector<QuantizedResidual> scan =
      random_scan(prior, 6, 0.05, std::sqrt(batch.sigma2_m2), 5, nullptr);
  for (const QuantizedResidual& m : scan) {
    Belief a = prior, b = prior;
    ASSERT_TRUE(quantized_update(a, {m}, batch).applied);
    ASSERT_TRUE(quantized_update(b, {m}, sequential).applied);
    EXPECT_LT(boxminus(a.x, b.x).cwiseAbs().maxCoeff(), 1e-12);
    EXPECT_LT((a.P - b.P).cwiseAbs().maxCoeff(), 1e-12 * prior.P.cwiseAbs().maxCoeff());
  }
  std::vector<QuantizedResidual> point = random_scan(prior, 25, 0.05, 0.03, 6, nullptr);
  for (QuantizedResidual& m : point) m.z_hi_m = m.z_lo_m;
  QuantizedUpdateConfig gauss;
  gauss.method = QuantizedUpdateMethod::kGaussian;
  Belief a = prior, b = prior;
  ASSERT_TRUE(quantized_update(a, point, gauss).applied);
  const UpdateResult result = quantized_update(b, point, sequential);
  ASSERT_TRUE(result.applied);
  EXPECT_EQ(result.measurements, 25);
  EXPECT_LT(boxminus(a.x, b.x).cwiseAbs().maxCoeff(), 1e-9);
  EXPECT_LT((a.P - b.P).cwiseAbs().maxCoeff(), 1e-9 * prior.P.cwiseAbs().maxCoeff());
  EXPECT_GT(boxminus(a.x, prior.x).cwiseAbs().maxCoeff(), 1e-3);  // it did move
  sequential.newton_steps = 1;                                    // single pass only
  EXPECT_THROW(quantized_update(b, point, sequential), std::invalid_argument);
}

// Many 2-bit residuals along one normal (p_body = 0: they see only s = u . dp, so the exact
// posterior mean of s is a 1-D integral of the prior times the cells' probabilities, by
// quadrature). The batch pass moment-matches every cell against the prior's predictive and
// over-corrects; conditioning one at a time (assumed density filtering) stays near the exact
// posterior mean. Oracle: the quadrature.
TEST(QuantizedUpdate, SequentialQmapIsNearTheExactPosteriorMean) {
  const double sigma = std::sqrt(0.001), t = 0.02, gate = 0.3;  // the Mid-70 profile's cells
  const Eigen::Vector3d u = Eigen::Vector3d(0.2, 0.6, -0.7).normalized();
  QuantizedUpdateConfig batch, sequential;
  sequential.method = QuantizedUpdateMethod::kQmapSequential;
  double err_batch = 0, err_sequential = 0, spread = 0;
  for (unsigned trial = 0; trial < 20; ++trial) {
    Belief prior = random_prior(300 + trial);
    prior.P *= 0.03 * 0.03 / u.dot(prior.P.block<3, 3>(kPos, kPos) * u);  // 3 cm along u
    const double v0 = u.dot(prior.P.block<3, 3>(kPos, kPos) * u);
    std::mt19937 rng(400 + trial);
    std::normal_distribution<double> g(0.0, 1.0);
    const double s_true = std::sqrt(v0) * g(rng);
    std::vector<QuantizedResidual> scan;
    for (int i = 0; i < 30; ++i) {
      const double r = std::clamp(-s_true + sigma * g(rng), -gate + 1e-9, gate - 1e-9);
      QuantizedResidual m;
      m.p_body.setZero();
      m.normal_world = u;
      m.z_lo_m = r < -t ? -gate : (r < 0 ? -t : (r < t ? 0.0 : t));
      m.z_hi_m = r < -t ? -t : (r < 0 ? 0.0 : (r < t ? t : gate));
      scan.push_back(m);
    }
    // r(x_hat) = -s + v lies in [lo, hi] with probability Phi((hi + s) / sigma) - Phi(...).
    const double sd0 = std::sqrt(v0);
    std::vector<double> grid, log_w;
    for (int k = -20000; k <= 20000; ++k) {
      const double s = sd0 * 8.0 * k / 20000.0;
      double lw = -0.5 * s * s / v0;
      for (const QuantizedResidual& m : scan) {
        lw += std::log(0.5 * (std::erfc(-(m.z_hi_m + s) / (sigma * std::sqrt(2.0))) -
                              std::erfc(-(m.z_lo_m + s) / (sigma * std::sqrt(2.0)))));
      }
      grid.push_back(s);
      log_w.push_back(lw);
    }
    const double log_w_max = *std::max_element(log_w.begin(), log_w.end());
    double w_sum = 0, ws_sum = 0;
    for (size_t k = 0; k < grid.size(); ++k) {
      w_sum += std::exp(log_w[k] - log_w_max);
      ws_sum += grid[k] * std::exp(log_w[k] - log_w_max);
    }
    const double s_exact = ws_sum / w_sum;
    Belief a = prior, b = prior;
    ASSERT_TRUE(quantized_update(a, scan, batch).applied);
    ASSERT_TRUE(quantized_update(b, scan, sequential).applied);
    err_batch += std::abs(u.dot(a.x.p_world_m - prior.x.p_world_m) - s_exact);
    err_sequential += std::abs(u.dot(b.x.p_world_m - prior.x.p_world_m) - s_exact);
    spread += std::abs(s_exact);
  }
  std::printf("mean |s - s_exact|: batch %.3g m, sequential %.3g m, mean |s_exact| %.3g m\n",
              err_batch / 20, err_sequential / 20, spread / 20);
  EXPECT_LT(err_sequential, 0.5 * err_batch);
  EXPECT_LT(err_sequential, 0.1 * spread);
}

}  // namespace
}  // namespace qlio::host
