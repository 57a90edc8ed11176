#include "dataset/metrics.hpp"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <cmath>
#include <complex>
#include <limits>
#include <numbers>
#include <random>
#include <vector>

#include "common/error.hpp"
#include "common/geometry.hpp"

namespace qlio::dataset {
namespace {

using ::testing::HasSubstr;

constexpr double kDegPerRad = 180.0 / std::numbers::pi;
constexpr int64_t kStartNs = 1'700'000'000'000'000'000;
constexpr int64_t kPeriodNs = 100'000'000;  // 10 Hz

/// A smooth 3D curve (not collinear, not planar) with turning orientation, at 10 Hz.
common::Trajectory curve(std::size_t count) {
  common::Trajectory trajectory;
  for (std::size_t k = 0; k < count; ++k) {
    const double t = 0.1 * static_cast<double>(k);
    const Eigen::Vector3d p(10.0 * std::cos(0.1 * t), 8.0 * std::sin(0.13 * t),
                            2.0 * std::sin(0.07 * t));
    const Eigen::Vector3d omega(0.1 * std::sin(0.2 * t), 0.2 * std::cos(0.1 * t), 0.3 * t);
    trajectory.push_back({common::Stamp::from_ns(kStartNs + static_cast<int64_t>(k) * kPeriodNs),
                          common::make_pose(common::so3_exp(omega), p)});
  }
  return trajectory;
}

/// A straight line along x with identity orientation, `step_m` per 10 Hz frame.
common::Trajectory line(std::size_t count, double step_m) {
  common::Trajectory trajectory;
  for (std::size_t k = 0; k < count; ++k) {
    trajectory.push_back(
        {common::Stamp::from_ns(kStartNs + static_cast<int64_t>(k) * kPeriodNs),
         common::make_pose(Eigen::Matrix3d::Identity(),
                           Eigen::Vector3d(step_m * static_cast<double>(k), 0, 0))});
  }
  return trajectory;
}

/// Every pose moved into another world frame: T_est_world_body = T_est_gt * T_gt_world_body,
/// with positions scaled by `scale` (a sim3 map), stamps shifted by shift_ns.
common::Trajectory transformed(const common::Trajectory& gt, const Eigen::Isometry3d& T_est_gt,
                               double scale, int64_t shift_ns) {
  common::Trajectory est = gt;
  for (common::StampedPose& pose : est) {
    pose.stamp = pose.stamp.plus_ns(shift_ns);
    const Eigen::Vector3d p =
        scale * (T_est_gt.linear() * pose.T_world_body.translation()) + T_est_gt.translation();
    pose.T_world_body = common::make_pose(T_est_gt.linear() * pose.T_world_body.linear(), p);
  }
  return est;
}

Eigen::Isometry3d some_rigid_transform() {
  return common::make_pose(common::so3_exp(Eigen::Vector3d(0.3, -0.5, 1.1)),
                           Eigen::Vector3d(5.0, -3.0, 2.0));
}

MetricsConfig frames_config(Alignment alignment, double delta_frames) {
  MetricsConfig config;
  config.alignment = alignment;
  config.rpe_unit = DeltaUnit::kFrames;
  config.rpe_delta = delta_frames;
  return config;
}

TEST(MetricStats, MatchNumpyConventions) {
  const ErrorStats s = compute_stats({4.0, 1.0, 3.0, 2.0});
  EXPECT_EQ(s.count, 4u);
  EXPECT_DOUBLE_EQ(s.rmse, std::sqrt(7.5));
  EXPECT_DOUBLE_EQ(s.mean, 2.5);
  EXPECT_DOUBLE_EQ(s.median, 2.5);
  EXPECT_DOUBLE_EQ(s.stddev, std::sqrt(1.25));
  EXPECT_DOUBLE_EQ(s.min, 1.0);
  EXPECT_DOUBLE_EQ(s.max, 4.0);
  EXPECT_DOUBLE_EQ(compute_stats({3.0, 1.0, 2.0}).median, 2.0);
  const ErrorStats none = compute_stats({});
  EXPECT_EQ(none.count, 0u);
  EXPECT_TRUE(std::isnan(none.rmse));
  EXPECT_TRUE(std::isnan(none.max));
}

TEST(MetricAssociation, MatchesNearestWithinMaxDiffAndOffset) {
  const common::Trajectory gt = line(50, 1.0);
  const common::Trajectory est = transformed(gt, Eigen::Isometry3d::Identity(), 1.0, 3'000'000);
  const std::vector<MatchedPair> pairs = associate(gt, est, 0.01, 0.0);
  ASSERT_EQ(pairs.size(), 50u);
  for (std::size_t k = 0; k < pairs.size(); ++k) {
    EXPECT_EQ(pairs[k].gt_index, k);
    EXPECT_EQ(pairs[k].est_index, k);
  }
  EXPECT_TRUE(associate(gt, est, 0.002, 0.0).empty());       // 3 ms apart
  EXPECT_EQ(associate(gt, est, 0.002, -0.003).size(), 50u);  // offset added to est stamps
  const common::Trajectory late = transformed(gt, Eigen::Isometry3d::Identity(), 1.0, 500'000'000);
  EXPECT_EQ(associate(gt, late, 0.01, 0.0).size(), 45u);  // overlap only
  EXPECT_EQ(associate(gt, late, 0.01, -0.5).size(), 50u);
}

/// Brute force from the definition: every est takes its nearest gt (earliest on a tie) within
/// max diff; a gt claimed more than once goes to the nearest claimant (earliest on a tie).
std::vector<MatchedPair> brute_force_associate(const common::Trajectory& gt,
                                               const common::Trajectory& est, int64_t max_ns) {
  std::vector<int64_t> best_diff(gt.size(), std::numeric_limits<int64_t>::max());
  std::vector<std::size_t> best_est(gt.size(), 0);
  for (std::size_t e = 0; e < est.size(); ++e) {
    std::size_t nearest = 0;
    for (std::size_t g = 1; g < gt.size(); ++g) {
      if (std::abs(gt[g].stamp.ns - est[e].stamp.ns) <
          std::abs(gt[nearest].stamp.ns - est[e].stamp.ns)) {
        nearest = g;
      }
    }
    const int64_t diff = std::abs(gt[nearest].stamp.ns - est[e].stamp.ns);
    if (diff <= max_ns && diff < best_diff[nearest]) {
      best_diff[nearest] = diff;
      best_est[nearest] = e;
    }
  }
  std::vector<MatchedPair> pairs;
  for (std::size_t g = 0; g < gt.size(); ++g) {
    if (best_diff[g] != std::numeric_limits<int64_t>::max()) pairs.push_back({g, best_est[g]});
  }
  return pairs;
}

TEST(MetricAssociation, EachGtMatchedOnceToNearestEstLikeBruteForce) {
  std::mt19937 rng(3);
  std::uniform_int_distribution<int64_t> gap_ns(1'000'000, 30'000'000);
  for (int trial = 0; trial < 20; ++trial) {
    common::Trajectory gt, est;
    int64_t t_gt = kStartNs, t_est = kStartNs;
    for (int k = 0; k < 200; ++k) {
      gt.push_back({common::Stamp::from_ns(t_gt += 4 * gap_ns(rng)), {}});
      est.push_back({common::Stamp::from_ns(t_est += gap_ns(rng)), {}});  // est denser
    }
    const std::vector<MatchedPair> pairs = associate(gt, est, 0.01, 0.0);
    const std::vector<MatchedPair> expected = brute_force_associate(gt, est, 10'000'000);
    ASSERT_EQ(pairs.size(), expected.size());
    for (std::size_t k = 0; k < pairs.size(); ++k) {
      EXPECT_EQ(pairs[k].gt_index, expected[k].gt_index);
      EXPECT_EQ(pairs[k].est_index, expected[k].est_index);
      if (k > 0) {
        EXPECT_LT(pairs[k - 1].est_index, pairs[k].est_index);
      }
    }
  }
}

TEST(MetricAte, IdentityGivesZeroErrors) {
  const common::Trajectory gt = curve(300);
  for (const Alignment alignment : {Alignment::kSe3, Alignment::kSim3, Alignment::kNone}) {
    MetricsConfig config;
    config.alignment = alignment;
    const TrajectoryMetrics m = evaluate_trajectory(gt, gt, config);
    EXPECT_EQ(m.poses_matched, 300u);
    EXPECT_NEAR(m.ate_trans_m.rmse, 0.0, 1e-9);
    EXPECT_NEAR(m.ate_trans_m.max, 0.0, 1e-9);
    EXPECT_NEAR(m.ate_rot_deg.rmse, 0.0, 1e-6);
    EXPECT_GT(m.rpe_trans_m.count, 0u);
    EXPECT_NEAR(m.rpe_trans_m.rmse, 0.0, 1e-9);
    EXPECT_NEAR(m.rpe_rot_deg.rmse, 0.0, 1e-6);
    EXPECT_NEAR(m.S_gt_est.scale, 1.0, 1e-12);
  }
}

TEST(MetricAte, Se3AlignmentRemovesARigidTransformAndTimeOffset) {
  const common::Trajectory gt = curve(400);
  const Eigen::Isometry3d T_est_gt = some_rigid_transform();
  const common::Trajectory est = transformed(gt, T_est_gt, 1.0, 250'000'000);  // est clock +0.25 s
  MetricsConfig config;
  config.offset_s = -0.25;
  const TrajectoryMetrics m = evaluate_trajectory(gt, est, config);
  EXPECT_EQ(m.poses_matched, 400u);
  EXPECT_EQ(m.poses_aligned, 400u);
  EXPECT_LT(m.ate_trans_m.rmse, 1e-9);
  EXPECT_LT(m.ate_rot_deg.max, 1e-6);
  EXPECT_NEAR((m.S_gt_est.R_gt_est - T_est_gt.inverse().linear()).norm(), 0.0, 1e-9);
  EXPECT_NEAR((m.S_gt_est.t_gt_est_m - T_est_gt.inverse().translation()).norm(), 0.0, 1e-9);
  EXPECT_DOUBLE_EQ(m.S_gt_est.scale, 1.0);

  config.alignment = Alignment::kNone;
  const TrajectoryMetrics unaligned = evaluate_trajectory(gt, est, config);
  EXPECT_GT(unaligned.ate_trans_m.rmse, 1.0);
  EXPECT_GT(unaligned.ate_rot_deg.rmse, 10.0);
  // RPE compares relative motion, which a rigid change of world frame leaves alone.
  EXPECT_NEAR(unaligned.rpe_trans_m.rmse, 0.0, 1e-9);
  EXPECT_NEAR(unaligned.rpe_rot_deg.rmse, 0.0, 1e-6);

  config.offset_s = 0.0;  // 0.25 s off at 10 Hz: every est is 50 ms from a gt pose
  EXPECT_THROW(evaluate_trajectory(gt, est, config), common::InputError);
}

TEST(MetricAte, Sim3AlignmentRemovesScaleAndReportsIt) {
  const common::Trajectory gt = curve(400);
  const double scale_est_gt = 2.5;
  const common::Trajectory est = transformed(gt, some_rigid_transform(), scale_est_gt, 0);
  MetricsConfig config;
  config.alignment = Alignment::kSim3;
  const TrajectoryMetrics m = evaluate_trajectory(gt, est, config);
  EXPECT_NEAR(m.S_gt_est.scale, 1.0 / scale_est_gt, 1e-12);
  EXPECT_LT(m.ate_trans_m.rmse, 1e-9);
  EXPECT_LT(m.ate_rot_deg.max, 1e-6);
  EXPECT_NEAR(m.rpe_trans_m.rmse, 0.0, 1e-9);  // RPE on the scale-corrected estimate, as evo

  config.alignment = Alignment::kSe3;
  const TrajectoryMetrics se3 = evaluate_trajectory(gt, est, config);
  EXPECT_DOUBLE_EQ(se3.S_gt_est.scale, 1.0);
  EXPECT_GT(se3.ate_trans_m.rmse, 1.0);
  EXPECT_GT(se3.rpe_trans_m.rmse, 1.0);
}

TEST(MetricAte, GaussianPositionNoiseGivesSqrt3Sigma) {
  const std::size_t count = 20000;
  const double sigma_m = 0.05;
  const common::Trajectory gt = curve(count);
  common::Trajectory est = gt;
  std::mt19937 rng(11);
  std::normal_distribution<double> noise(0.0, sigma_m);
  for (common::StampedPose& pose : est) {
    pose.T_world_body.translation() += Eigen::Vector3d(noise(rng), noise(rng), noise(rng));
  }
  // |noise| follows a Maxwell distribution: E|n|^2 = 3 sigma^2, E|n| = 2 sigma sqrt(2 / pi).
  // With 20000 poses the sample RMSE is within ~0.3% (1 sigma) of sqrt(3) sigma; allow 2%.
  for (const Alignment alignment : {Alignment::kNone, Alignment::kSe3}) {
    MetricsConfig config;
    config.alignment = alignment;
    const TrajectoryMetrics m = evaluate_trajectory(gt, est, config);
    EXPECT_NEAR(m.ate_trans_m.rmse / (std::sqrt(3.0) * sigma_m), 1.0, 0.02);
    EXPECT_NEAR(m.ate_trans_m.mean / (2.0 * sigma_m * std::sqrt(2.0 / std::numbers::pi)), 1.0,
                0.02);
    EXPECT_NEAR(m.ate_rot_deg.rmse, 0.0, alignment == Alignment::kNone ? 1e-9 : 0.01);
  }
}

TEST(MetricAte, ConstantRotationPerturbationGivesItsAngle) {
  const double theta_rad = 2.5 / kDegPerRad;
  const Eigen::Matrix3d R_perturb =
      Eigen::AngleAxisd(theta_rad, Eigen::Vector3d(1, 2, -2).normalized()).toRotationMatrix();
  const common::Trajectory gt = curve(200);
  common::Trajectory est = gt;
  for (common::StampedPose& pose : est) pose.T_world_body.linear() *= R_perturb;
  MetricsConfig config;
  config.alignment = Alignment::kNone;
  const TrajectoryMetrics m = evaluate_trajectory(gt, est, config);
  EXPECT_NEAR(m.ate_rot_deg.rmse, 2.5, 1e-9);
  EXPECT_NEAR(m.ate_rot_deg.min, 2.5, 1e-9);
  EXPECT_NEAR(m.ate_rot_deg.max, 2.5, 1e-9);
  EXPECT_NEAR(m.ate_trans_m.rmse, 0.0, 1e-12);
}

TEST(MetricAte, NToAlignUsesOnlyTheFirstPoses) {
  const common::Trajectory gt = curve(300);
  common::Trajectory est = gt;
  for (std::size_t k = 100; k < est.size(); ++k) {
    est[k].T_world_body.translation() += Eigen::Vector3d(0.0, 0.0, 0.05 * (k - 99.0));  // drift
  }
  MetricsConfig config;
  config.n_to_align = 100;
  const TrajectoryMetrics m = evaluate_trajectory(gt, est, config);
  EXPECT_EQ(m.poses_aligned, 100u);
  EXPECT_NEAR((m.S_gt_est.R_gt_est - Eigen::Matrix3d::Identity()).norm(), 0.0, 1e-9);
  EXPECT_NEAR(m.S_gt_est.t_gt_est_m.norm(), 0.0, 1e-9);
  EXPECT_NEAR(m.ate_trans_m.min, 0.0, 1e-9);
  EXPECT_NEAR(m.ate_trans_m.max, 0.05 * 200.0, 1e-9);

  config.n_to_align = 0;
  const TrajectoryMetrics all = evaluate_trajectory(gt, est, config);
  EXPECT_EQ(all.poses_aligned, 300u);
  EXPECT_LT(all.ate_trans_m.max, m.ate_trans_m.max);
  EXPECT_GT(all.ate_trans_m.min, 1e-3);
}

/// The estimate turns by alpha about z after each 1 m step (in the body frame); the ground
/// truth goes straight.
common::Trajectory turning_line(std::size_t count, double alpha_rad) {
  common::Trajectory est = line(count, 1.0);
  const Eigen::Isometry3d step =
      common::make_pose(Eigen::AngleAxisd(alpha_rad, Eigen::Vector3d::UnitZ()).toRotationMatrix(),
                        Eigen::Vector3d::UnitX());
  for (std::size_t k = 1; k < count; ++k) {
    est[k].T_world_body = est[k - 1].T_world_body * step;
  }
  return est;
}

// Points zig-zagging +-d off the x axis are d (RMS) off their best-fit line; a helix of radius r
// is r off its axis.
TEST(MetricAlignment, SpreadOffTheLineIsHandComputable) {
  common::Trajectory zigzag = line(101, 0.5);
  for (std::size_t k = 0; k < zigzag.size(); ++k) {
    zigzag[k].T_world_body.translation().y() = (k % 2 == 0 ? 0.03 : -0.03);
  }
  // 51 points at +d, 50 at -d: mean y = d / 101, RMS about it d sqrt(1 - 1 / 101^2).
  EXPECT_NEAR(spread_off_line_m(zigzag), 0.03 * std::sqrt(1.0 - 1.0 / (101.0 * 101.0)), 1e-12);
  EXPECT_NEAR(spread_off_line_m(line(50, 1.0)), 0.0, 1e-9);
  common::Trajectory helix = line(4000, 0.01);
  for (std::size_t k = 0; k < helix.size(); ++k) {
    const double a = 0.05 * static_cast<double>(k);
    helix[k].T_world_body.translation().y() = 2.0 * std::cos(a);
    helix[k].T_world_body.translation().z() = 2.0 * std::sin(a);
  }
  EXPECT_NEAR(spread_off_line_m(helix), 2.0, 2e-3);
  EXPECT_NEAR(spread_off_line_m(helix, 2), 0.0, 1e-9) << "two points are on a line";
}

// Noise on a straight run: the alignment's roll about the line is fixed by noise alone, and the
// warning says so; on a curve it is silent.
TEST(MetricAlignment, WarnsWhenTheRotationAboutAStraightPathIsUndetermined) {
  std::mt19937 rng(5);
  std::normal_distribution<double> noise(0.0, 0.01);
  const auto noisy = [&](common::Trajectory t) {
    for (auto& pose : t)
      pose.T_world_body.translation() += Eigen::Vector3d(noise(rng), noise(rng), noise(rng));
    return t;
  };
  MetricsConfig config;
  config.alignment = Alignment::kSe3;
  const common::Trajectory straight = line(30, 0.1);
  const TrajectoryMetrics m = evaluate_trajectory(straight, noisy(straight), config);
  EXPECT_NEAR(m.alignment_spread_m, 0.0, 1e-9);
  EXPECT_NE(alignment_warning(m).find("rotation about that line is not determined"),
            std::string::npos);
  const common::Trajectory bend = curve(600);
  const TrajectoryMetrics c = evaluate_trajectory(bend, noisy(bend), config);
  EXPECT_GT(c.alignment_spread_m, 1.0);
  EXPECT_EQ(alignment_warning(c), "");
  config.alignment = Alignment::kNone;
  EXPECT_EQ(alignment_warning(evaluate_trajectory(straight, noisy(straight), config)), "");
}

TEST(MetricRpe, ConstantHeadingDriftPerFrameIsHandComputable) {
  const double alpha_rad = 0.01;
  const common::Trajectory gt = line(101, 1.0);
  const common::Trajectory est = turning_line(101, alpha_rad);
  // delta 1: the relative motions are [Rz(a), e1] vs [I, e1], so E = [Rz(a), 0].
  const TrajectoryMetrics one = evaluate_trajectory(gt, est, frames_config(Alignment::kNone, 1));
  EXPECT_EQ(one.rpe_trans_m.count, 100u);
  EXPECT_NEAR(one.rpe_trans_m.max, 0.0, 1e-12);
  EXPECT_NEAR(one.rpe_rot_deg.rmse, alpha_rad * kDegPerRad, 1e-9);
  // delta 2: E = [Rz(2a), Rz(a) e1 - e1], |Rz(a) e1 - e1| = 2 sin(a / 2).
  const TrajectoryMetrics two = evaluate_trajectory(gt, est, frames_config(Alignment::kNone, 2));
  EXPECT_EQ(two.rpe_trans_m.count, 50u);
  EXPECT_NEAR(two.rpe_trans_m.rmse, 2.0 * std::sin(alpha_rad / 2.0), 1e-12);
  EXPECT_NEAR(two.rpe_rot_deg.rmse, 2.0 * alpha_rad * kDegPerRad, 1e-9);
}

TEST(MetricRpe, MetersAlongGtWithHeadingDrift) {
  const double alpha_rad = 0.02;
  const common::Trajectory gt = line(101, 1.0);  // 100 m
  const common::Trajectory est = turning_line(101, alpha_rad);
  MetricsConfig config;  // default: 10 m consecutive pairs
  config.alignment = Alignment::kNone;
  const TrajectoryMetrics m = evaluate_trajectory(gt, est, config);
  EXPECT_EQ(m.rpe_trans_m.count, 10u);
  // Over 10 steps the estimate moves sum_k e^{i k a} (complex plane) instead of 10.
  std::complex<double> moved = 0.0;
  for (int k = 0; k < 10; ++k) moved += std::polar(1.0, k * alpha_rad);
  EXPECT_NEAR(m.rpe_trans_m.rmse, std::abs(moved - 10.0), 1e-9);
  EXPECT_NEAR(m.rpe_trans_m.stddev, 0.0, 1e-9);
  EXPECT_NEAR(m.rpe_rot_deg.rmse, 10.0 * alpha_rad * kDegPerRad, 1e-9);
  EXPECT_NEAR(m.path_length_m, 100.0, 1e-9);
}

TEST(MetricRpe, ScaleDriftPerMeter) {
  const common::Trajectory gt = line(101, 1.0);
  const common::Trajectory est = line(101, 1.01);  // 1% too long
  MetricsConfig config;
  config.alignment = Alignment::kNone;
  const TrajectoryMetrics m = evaluate_trajectory(gt, est, config);
  EXPECT_EQ(m.rpe_trans_m.count, 10u);
  EXPECT_NEAR(m.rpe_trans_m.rmse, 0.1, 1e-9);  // 1% of 10 m
  EXPECT_NEAR(m.rpe_rot_deg.rmse, 0.0, 1e-9);
  config.alignment = Alignment::kSim3;  // the scale is a sim3: removed
  EXPECT_NEAR(evaluate_trajectory(gt, est, config).rpe_trans_m.rmse, 0.0, 1e-9);
}

TEST(MetricRpe, PairsByFramesMetersSecondsAndAllPairs) {
  const common::Trajectory gt = line(101, 0.5);  // 50 m in 10 s
  EXPECT_EQ(rpe_pairs(gt, 10, DeltaUnit::kFrames, false).size(), 10u);
  EXPECT_EQ(rpe_pairs(gt, 10, DeltaUnit::kFrames, true).size(), 91u);
  const std::vector<PosePair> meters = rpe_pairs(gt, 5.0, DeltaUnit::kMeters, false);
  ASSERT_EQ(meters.size(), 10u);
  EXPECT_EQ(meters[0].i, 0u);
  EXPECT_EQ(meters[0].j, 10u);
  EXPECT_EQ(meters[1].i, 10u);
  EXPECT_EQ(rpe_pairs(gt, 5.0, DeltaUnit::kMeters, true, 0.05).size(), 91u);
  // Within the default 10% the last pairs may be short: from pose 91 the end is 4.5 m away.
  EXPECT_EQ(rpe_pairs(gt, 5.0, DeltaUnit::kMeters, true).size(), 92u);
  const std::vector<PosePair> seconds = rpe_pairs(gt, 2.0, DeltaUnit::kSeconds, false);
  ASSERT_EQ(seconds.size(), 5u);
  EXPECT_EQ(seconds[0].j, 20u);
  const std::vector<PosePair> all_seconds = rpe_pairs(gt, 2.0, DeltaUnit::kSeconds, true, 0.01);
  EXPECT_EQ(all_seconds.size(), 81u);
  EXPECT_EQ(all_seconds.back().i, 80u);
  EXPECT_EQ(all_seconds.back().j, 100u);
  EXPECT_TRUE(rpe_pairs(gt, 60.0, DeltaUnit::kMeters, false).empty());
  // The tolerance admits the nearest pose when none is exactly delta away.
  EXPECT_EQ(rpe_pairs(gt, 5.2, DeltaUnit::kMeters, true).size(), 91u);
  EXPECT_TRUE(rpe_pairs(gt, 5.25, DeltaUnit::kMeters, true, 0.0).empty());
}

TEST(MetricRpe, NoPairsGivesNanNotAnError) {
  const common::Trajectory gt = line(11, 0.1);  // 1 m only
  MetricsConfig config;
  config.alignment = Alignment::kNone;
  const TrajectoryMetrics m = evaluate_trajectory(gt, gt, config);
  EXPECT_EQ(m.rpe_trans_m.count, 0u);
  EXPECT_TRUE(std::isnan(m.rpe_trans_m.rmse));
  EXPECT_NEAR(m.path_length_m, 1.0, 1e-12);
}

TEST(MetricEvaluate, RejectsTooFewMatchesAndBadConfig) {
  const common::Trajectory gt = curve(100);
  const common::Trajectory est(gt.begin(), gt.begin() + 2);
  try {
    evaluate_trajectory(gt, est, MetricsConfig{});
    ADD_FAILURE() << "no InputError";
  } catch (const common::InputError& e) {
    EXPECT_THAT(e.what(), HasSubstr("only 2 of 2 estimated poses matched"));
    EXPECT_THAT(e.what(), HasSubstr("se3 alignment needs at least 3"));
  }
  MetricsConfig none;
  none.alignment = Alignment::kNone;
  EXPECT_EQ(evaluate_trajectory(gt, est, none).poses_matched, 2u);

  MetricsConfig fractional_frames = frames_config(Alignment::kSe3, 2.5);
  EXPECT_THROW(evaluate_trajectory(gt, gt, fractional_frames), common::InputError);
  MetricsConfig few_to_align;
  few_to_align.n_to_align = 2;
  EXPECT_THROW(evaluate_trajectory(gt, gt, few_to_align), common::InputError);
  MetricsConfig negative_diff;
  negative_diff.max_diff_s = -1.0;
  EXPECT_THROW(evaluate_trajectory(gt, gt, negative_diff), common::InputError);
  EXPECT_THROW(associate(gt, gt, 0.01, 1e300), common::InputError);
  EXPECT_THROW(associate(gt, gt, std::nan(""), 0.0), common::InputError);
}

}  // namespace
}  // namespace qlio::dataset
