#include "host/host_filter.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <random>

#include "host/quantized_update.hpp"
#include "tests/host/imu_test_util.hpp"

namespace qlio::host {
namespace {

using test::imu_sample;
using test::kStaticSamples;
using test::kT0_ns;

/// A fixed position measurement of scan k (target depends only on k).
HostFilter::Update position_update(int k) {
  return [k](Belief& belief) {
    const Eigen::Vector3d target(0.05 * k, -0.02 * k, 0.01);
    const MeasurementModel model = [target](const NavState& x, bool) {
      PoseInformation info;
      for (int i = 0; i < 3; ++i) {
        PoseJacobian H = PoseJacobian::Zero();
        H(0, i) = 1.0;
        info.add(H, x.p_world_m[i] - target[i], 1e-2);
      }
      return info;
    };
    return iterated_update(belief, model, {});
  };
}

/// A fixed quantized scan of scan k (planes and intervals depend only on k), QMAP with Newton.
HostFilter::Update qmap_update(int k) {
  std::mt19937 rng(static_cast<unsigned>(k) + 1);
  std::uniform_real_distribution<double> u(-5.0, 5.0);
  std::vector<QuantizedResidual> scan;
  for (int i = 0; i < 20; ++i) {
    QuantizedResidual m;
    m.p_body = {u(rng), u(rng), u(rng)};
    m.normal_world = Eigen::Vector3d(u(rng), u(rng), u(rng)).normalized();
    m.z_lo_m = 0.02 * std::floor(u(rng));
    m.z_hi_m = m.z_lo_m + 0.02;
    scan.push_back(m);
  }
  return [scan](Belief& belief) {
    QuantizedUpdateConfig config;
    config.newton_steps = 3;
    return quantized_update(belief, scan, config);
  };
}

double max_abs_diff(const Belief& a, const Belief& b) {
  return std::max(boxminus(a.x, b.x).cwiseAbs().maxCoeff(), (a.P - b.P).cwiseAbs().maxCoeff());
}

struct Scan {
  common::Stamp t_k;
  HostFilter::Update update;
};

/// Runs the scans in order with an Estimator (stop at t_k, update, go on) and delayed with a
/// HostFilter (each scan's update arrives `delay_ns` after t_k), comparing as it goes.
void expect_delayed_equals_in_order(const std::vector<Scan>& scans, int samples, int64_t delay_ns) {
  EstimatorConfig config;
  Estimator in_order(config);
  HostFilter delayed(config);
  std::vector<Belief> priors, posteriors;
  size_t next_in_order = 0, next_delayed = 0;
  for (int i = 0; i < samples; ++i) {
    const common::ImuSample s = imu_sample(i);
    while (next_in_order < scans.size() && scans[next_in_order].t_k < s.stamp) {
      in_order.propagate_to(scans[next_in_order].t_k, s);
      priors.push_back(in_order.belief());
      EXPECT_TRUE(in_order.apply_update(scans[next_in_order].update).applied);
      posteriors.push_back(in_order.belief());
      ++next_in_order;
    }
    in_order.add_imu(s);
    ASSERT_TRUE(delayed.add_imu(s));
    while (next_delayed < scans.size() &&
           scans[next_delayed].t_k.plus_ns(delay_ns) <= delayed.live_stamp()) {
      const Scan& scan = scans[next_delayed];
      ASSERT_LT(next_delayed, priors.size());
      const std::optional<Belief> prior = delayed.prior_at(scan.t_k);
      ASSERT_TRUE(prior);
      EXPECT_LT(max_abs_diff(*prior, priors[next_delayed]), 1e-9) << next_delayed;
      EXPECT_TRUE(delayed.update_at(scan.t_k, scan.update).applied);
      EXPECT_EQ(delayed.anchor_stamp(), scan.t_k);
      EXPECT_LT(max_abs_diff(delayed.anchor(), posteriors[next_delayed]), 1e-9) << next_delayed;
      // The update moved the estimate (the comparison is not trivially between priors).
      EXPECT_GT(boxminus(posteriors[next_delayed].x, priors[next_delayed].x).norm(), 1e-4);
      ++next_delayed;
    }
  }
  ASSERT_EQ(next_delayed, scans.size());
  ASSERT_EQ(delayed.live_stamp(), in_order.stamp());
  EXPECT_LT(max_abs_diff(delayed.live(), in_order.belief()), 1e-9);
  for (size_t k = 0; k < scans.size(); ++k) {
    const Eigen::Isometry3d got = delayed.posterior_pose(scans[k].t_k);
    EXPECT_LT((got.matrix() - posteriors[k].x.T_world_body().matrix()).cwiseAbs().maxCoeff(), 1e-9);
    const auto want = in_order.history().pose_at(scans[k].t_k);
    ASSERT_TRUE(want);
    EXPECT_LT((got.matrix() - want->matrix()).cwiseAbs().maxCoeff(), 1e-9);
  }
  // The pose databases agree between the updates too.
  for (int i = kStaticSamples; i < samples; i += 7) {
    const common::Stamp t = imu_sample(i).stamp.plus_ns(1'000'000);
    const auto a = delayed.history().pose_at(t), b = in_order.history().pose_at(t);
    ASSERT_EQ(a.has_value(), b.has_value());
    if (a) {
      EXPECT_LT((a->matrix() - b->matrix()).cwiseAbs().maxCoeff(), 1e-9);
    }
  }
}

common::Stamp stamp_at(double t_s) {
  return common::Stamp::from_ns(kT0_ns + std::llround(t_s * 1e9));
}

TEST(HostFilter, DelayedPositionUpdatesEqualInOrderRun) {
  // Scans between samples and one exactly on a sample's stamp (0.5 s = sample 200).
  std::vector<Scan> scans;
  int k = 1;
  for (double t : {0.3013, 0.4007, 0.5, 0.6021, 0.7049})
    scans.push_back({stamp_at(t), position_update(k++)});
  expect_delayed_equals_in_order(scans, 360, 50'000'000);
}

TEST(HostFilter, DelayedQmapUpdatesEqualInOrderRun) {
  std::vector<Scan> scans;
  int k = 1;
  for (double t : {0.2511, 0.3512, 0.4513, 0.5514})
    scans.push_back({stamp_at(t), qmap_update(k++)});
  // 150 ms late: each update arrives after the next scan's stamp.
  expect_delayed_equals_in_order(scans, 320, 150'000'000);
}

TEST(HostFilter, RefusesUpdatesBeforeTheLastOneAndBeyondTheImu) {
  HostFilter filter;
  EXPECT_FALSE(filter.initialized());
  EXPECT_FALSE(filter.prior_at(stamp_at(0.0)));
  EXPECT_THROW(filter.update_at(stamp_at(0.0), position_update(1)), std::invalid_argument);
  for (int i = 0; i < 200; ++i) filter.add_imu(imu_sample(i));  // up to 0.4975 s
  ASSERT_TRUE(filter.initialized());
  EXPECT_FALSE(filter.add_imu(imu_sample(150)));  // not after the live stamp

  EXPECT_TRUE(filter.prior_at(stamp_at(0.4975)));   // on the latest sample: no later one needed
  EXPECT_FALSE(filter.prior_at(stamp_at(0.4976)));  // the IMU has not passed it
  EXPECT_THROW(filter.update_at(stamp_at(0.4976), position_update(1)), std::invalid_argument);

  ASSERT_TRUE(filter.update_at(stamp_at(0.4), position_update(1)).applied);
  EXPECT_EQ(filter.last_update_stamp(), stamp_at(0.4));
  const Belief live = filter.live();
  EXPECT_FALSE(filter.can_update_at(stamp_at(0.39)));
  EXPECT_FALSE(filter.prior_at(stamp_at(0.39)));
  EXPECT_THROW(filter.update_at(stamp_at(0.39), position_update(2)), std::invalid_argument);
  EXPECT_EQ(max_abs_diff(filter.live(), live), 0.0);  // a refused update changes nothing
  // The prior at the last update's stamp is its posterior.
  const std::optional<Belief> at_update = filter.prior_at(stamp_at(0.4));
  ASSERT_TRUE(at_update);
  EXPECT_EQ(max_abs_diff(*at_update, filter.anchor()), 0.0);
  EXPECT_THROW(filter.posterior_pose(stamp_at(0.6)), std::out_of_range);
}

// An update without measurements still rebases at t_k like an in-order Estimator that stopped
// there, and the IMU buffer is bounded by max_delay_s without changing the live estimate.
TEST(HostFilter, EmptyUpdateRebasesAndOldImuIsFolded) {
  const HostFilter::Update nothing = [](Belief&) { return UpdateResult{}; };
  Estimator in_order;
  HostFilter filter(EstimatorConfig{}, 0.1);
  const common::Stamp t_k = stamp_at(0.3013);
  for (int i = 0; i < 400; ++i) {
    const common::ImuSample s = imu_sample(i);
    if (s.stamp > t_k && in_order.stamp() < t_k) in_order.propagate_to(t_k, s);
    in_order.add_imu(s);
    filter.add_imu(s);
    if (i == 150) {
      EXPECT_FALSE(filter.update_at(t_k, nothing).applied);
    }
    EXPECT_LE(filter.buffered_imu(), 41u);
  }
  EXPECT_EQ(max_abs_diff(filter.live(), in_order.belief()), 0.0);
  EXPECT_GT(filter.anchor_stamp(), t_k);  // folded forward
  EXPECT_FALSE(filter.can_update_at(filter.live_stamp().plus_ns(-150'000'000)));
  EXPECT_TRUE(filter.can_update_at(filter.live_stamp().plus_ns(-90'000'000)));
}

}  // namespace
}  // namespace qlio::host
