#include "coprocessor/undistort.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <random>

#include "common/geometry.hpp"
#include "coprocessor/preprocess.hpp"
#include "dataset/profile.hpp"
#include "dataset/sim_scene.hpp"
#include "dataset/sim_sensors.hpp"
#include "dataset/sim_trajectory.hpp"

namespace qlio::coprocessor {
namespace {

Eigen::Isometry3d yaw_pose(double yaw_rad, const Eigen::Vector3d& t) {
  return common::make_pose(common::so3_exp(Eigen::Vector3d(0.0, 0.0, yaw_rad)), t);
}

double angle_of(const Eigen::Isometry3d& T) { return common::so3_log(T.linear()).z(); }

TEST(InterpolateMotion, SlerpAndLinearInsideAndConstantVelocityOutside) {
  const IntraScanMotion motion = {{-0.1, yaw_pose(0.2, {1.0, 0.0, 0.0})},
                                  {0.0, Eigen::Isometry3d::Identity()}};
  const Eigen::Isometry3d mid = interpolate_motion(motion, -0.05);
  EXPECT_NEAR(angle_of(mid), 0.1, 1e-12);
  EXPECT_LT((mid.translation() - Eigen::Vector3d(0.5, 0.0, 0.0)).norm(), 1e-12);
  const Eigen::Isometry3d before = interpolate_motion(motion, -0.15);
  EXPECT_NEAR(angle_of(before), 0.3, 1e-12);
  EXPECT_LT((before.translation() - Eigen::Vector3d(1.5, 0.0, 0.0)).norm(), 1e-12);
  const Eigen::Isometry3d after = interpolate_motion(motion, 0.05);
  EXPECT_NEAR(angle_of(after), -0.1, 1e-12);
  EXPECT_TRUE(interpolate_motion(motion, 0.0).isApprox(Eigen::Isometry3d::Identity(), 1e-12));
  EXPECT_TRUE(interpolate_motion(motion, -0.1).isApprox(motion[0].T_end_body, 1e-12));
}

TEST(InterpolateMotion, PicksTheBracketingSegmentAndHitsSamplesExactly) {
  // Rotation about a changing axis, so a wrong segment would show.
  IntraScanMotion motion;
  for (int i = 0; i <= 4; ++i) {
    const double t = -0.1 + 0.025 * i;
    const Eigen::Vector3d w(0.3 * i, -0.2 * i * i, 0.1);
    motion.push_back({t, common::make_pose(common::so3_exp(0.1 * (4 - i) * w.normalized()),
                                           Eigen::Vector3d(i * i * 0.1, -i * 0.2, 0.05 * i))});
  }
  for (const RelativePoseSample& s : motion) {
    EXPECT_TRUE(interpolate_motion(motion, s.t_rel_end_s).isApprox(s.T_end_body, 1e-12));
  }
  // Between samples 1 and 2: the SLERP of those two.
  const Eigen::Matrix3d R1 = motion[1].T_end_body.linear(), R2 = motion[2].T_end_body.linear();
  const double t = -0.07, a = (t - motion[1].t_rel_end_s) / 0.025;
  const Eigen::Isometry3d T = interpolate_motion(motion, t);
  EXPECT_TRUE(
      T.linear().isApprox(R1 * common::so3_exp(a * common::so3_log(R1.transpose() * R2)), 1e-12));
  EXPECT_TRUE(T.translation().isApprox(
      (1 - a) * motion[1].T_end_body.translation() + a * motion[2].T_end_body.translation(),
      1e-12));
}

TEST(InterpolateMotion, SingleSampleIsHeldAndEmptyIsIdentity) {
  const IntraScanMotion one = {{-0.05, yaw_pose(0.4, {1.0, 2.0, 3.0})}};
  EXPECT_TRUE(interpolate_motion(one, -0.2).isApprox(one[0].T_end_body, 1e-12));
  EXPECT_TRUE(interpolate_motion(one, 0.0).isApprox(one[0].T_end_body, 1e-12));
  EXPECT_TRUE(interpolate_motion({}, -0.1).isApprox(Eigen::Isometry3d::Identity(), 1e-12));
}

TEST(Undistort, EqualsPerPointInterpolationThroughTheExtrinsic) {
  IntraScanMotion motion;
  for (int i = 0; i <= 40; ++i) {
    const double t = -0.1 + 0.0025 * i;
    motion.push_back({t, common::make_pose(common::so3_exp(Eigen::Vector3d(0.1, 0.05, -2.0) * t),
                                           Eigen::Vector3d(4.0, 0.5, 0.1 * std::sin(30 * t)) * t)});
  }
  const Eigen::Isometry3d T_body_lidar = common::make_pose(
      common::so3_exp(Eigen::Vector3d(3.1, 0.01, -0.02)), Eigen::Vector3d(-0.06, -0.013, -0.02));
  std::mt19937 rng(1);
  std::uniform_real_distribution<float> coord(-40.f, 40.f), time(-0.105f, 0.002f);
  TimedCloud cloud(5000);
  for (TimedPoint& p : cloud) {
    p.p_lidar = {coord(rng), coord(rng), coord(rng)};
    p.t_rel_end_s = time(rng);
  }
  // Column-like groups of equal time, as the Ouster gives.
  for (size_t i = 1; i < cloud.size(); i += 3) cloud[i].t_rel_end_s = cloud[i - 1].t_rel_end_s;
  TimedCloud sorted = cloud;
  std::stable_sort(sorted.begin(), sorted.end(),
                   [](const auto& a, const auto& b) { return a.t_rel_end_s < b.t_rel_end_s; });
  for (const TimedCloud* input : {&sorted, &cloud}) {  // unsorted input is handled too
    TimedCloud out = *input;
    undistort(out, motion, T_body_lidar);
    for (size_t i = 0; i < out.size(); ++i) {
      const TimedPoint& p = (*input)[i];
      const Eigen::Vector3d expected = T_body_lidar.inverse() *
                                       interpolate_motion(motion, p.t_rel_end_s) * T_body_lidar *
                                       p.p_lidar.cast<double>();
      ASSERT_LT((out[i].p_lidar.cast<double>() - expected).norm(), 2e-5) << i;
      EXPECT_EQ(out[i].t_rel_end_s, p.t_rel_end_s);
    }
  }
}

TEST(RotationIncrement, EqualsSo3ExpWithinAMicrometreAt100m) {
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> unit(-1.0, 1.0);
  double worst_m = 0.0;
  for (int i = 0; i < 20000; ++i) {
    const Eigen::Vector3d axis = Eigen::Vector3d(unit(rng), unit(rng), unit(rng)).normalized();
    // Mostly the small angles of one motion segment, on both sides of the series switch, plus
    // large ones (extrapolated segments).
    const double angle_rad =
        i % 4 == 3 ? 3.0 * std::abs(unit(rng)) : 0.4 * std::pow(std::abs(unit(rng)), 3.0);
    const Eigen::Vector3d w = angle_rad * axis;
    const Eigen::Vector3d v =
        100.0 * Eigen::Vector3d(unit(rng), unit(rng), unit(rng)).normalized();  // 100 m
    const Eigen::Vector3d exact = common::so3_exp(w) * v;
    worst_m = std::max(worst_m, (RotationIncrement(w).apply(v) - exact).norm());
  }
  EXPECT_LT(worst_m, 1e-9);  // double rounding: the series truncation is < 3e-15 rad
  EXPECT_EQ(RotationIncrement(Eigen::Vector3d::Zero()).apply(Eigen::Vector3d(1, 2, 3)),
            Eigen::Vector3d(1, 2, 3));
}

TEST(Undistort, PointsAt100mEqualTheDoubleReferenceToFloatRounding) {
  IntraScanMotion motion;
  for (int i = 0; i <= 40; ++i) {
    const double t = -0.1 + 0.0025 * i;
    motion.push_back({t, common::make_pose(common::so3_exp(Eigen::Vector3d(0.3, -0.2, 3.9) * t),
                                           Eigen::Vector3d(8.0, 0.5, 0.2) * t)});
  }
  const Eigen::Isometry3d T_body_lidar = common::make_pose(
      common::so3_exp(Eigen::Vector3d(3.1, 0.01, -0.02)), Eigen::Vector3d(-0.06, -0.013, -0.02));
  std::mt19937 rng(2);
  std::uniform_real_distribution<float> unit(-1.f, 1.f);
  const auto worst_error_m = [&](const TimedCloud& cloud) {
    TimedCloud out = cloud;
    undistort(out, motion, T_body_lidar);
    double worst_m = 0.0;
    for (size_t i = 0; i < out.size(); ++i) {
      const Eigen::Vector3d expected = T_body_lidar.inverse() *
                                       interpolate_motion(motion, cloud[i].t_rel_end_s) *
                                       T_body_lidar * cloud[i].p_lidar.cast<double>();
      worst_m = std::max(worst_m, (out[i].p_lidar.cast<double>() - expected).norm());
    }
    return worst_m;
  };
  // Livox-like: every point time distinct (10 us apart).
  TimedCloud lone(10000);
  for (size_t i = 0; i < lone.size(); ++i) {
    lone[i].p_lidar = 100.f * Eigen::Vector3f(unit(rng), unit(rng), unit(rng)).normalized();
    lone[i].t_rel_end_s = -0.1f + 1e-5f * static_cast<float>(i);
  }
  // Rounding the result to float costs up to half an ulp per axis (3.8e-6 m at 64..128 m).
  EXPECT_LT(worst_error_m(lone), 7e-6);
  // Ouster-like: columns of 16 points sharing a time, transformed by one composed float
  // transform (its rounding adds about as much again).
  TimedCloud columns = lone;
  for (size_t i = 0; i < columns.size(); ++i) columns[i].t_rel_end_s = lone[i - i % 16].t_rel_end_s;
  EXPECT_LT(worst_error_m(columns), 2e-5);
}

/// The point-to-surface distance of world points against the static scene: each point's ray is
/// re-cast from the sensor position at scan end, and the distance is measured along the normal
/// of the surface it hits (points whose ray finds nothing are left out).
std::vector<double> surface_errors_m(const TimedCloud& cloud,
                                     const Eigen::Isometry3d& T_world_lidar,
                                     const dataset::Scene& scene, size_t stride) {
  dataset::SceneRaycaster caster(scene);
  std::vector<double> errors;
  const Eigen::Vector3d origin = T_world_lidar.translation();
  for (size_t i = 0; i < cloud.size(); i += stride) {
    const Eigen::Vector3d p_world = T_world_lidar * cloud[i].p_lidar.cast<double>();
    const Eigen::Vector3d dir = (p_world - origin).normalized();
    dataset::RayHit hit;
    if (!caster.cast(origin, dir, 300.0, hit)) continue;
    errors.push_back(std::abs(hit.normal.dot(p_world - (origin + hit.range_m * dir))));
  }
  return errors;
}

double quantile(std::vector<double> v, double q) {
  const auto k = static_cast<std::ptrdiff_t>(q * static_cast<double>(v.size() - 1));
  std::nth_element(v.begin(), v.begin() + k, v.end());
  return v[static_cast<size_t>(k)];
}

TEST(Undistort, SimulatedFastYawScanMatchesTheStaticSceneAfterUndistortion) {
  // night13 makes rapid 180-degree yaw flips (from t = 8 s); take the scan of fastest rotation.
  const dataset::SequenceSpec spec = dataset::make_sequence_spec("night13");
  const double duration_s = 12.0, period_s = 0.1;
  const dataset::SimTrajectory trajectory(spec, duration_s);
  const dataset::Scene scene = dataset::generate_scene(trajectory, spec.seed, {});
  const Eigen::Isometry3d T_body_lidar = dataset::load_dataset_profile("mcd-ouster").T_body_lidar;
  int64_t fastest = 0;
  double fastest_radps = 0.0;
  for (int64_t k = 50; k < 110; ++k) {
    const double w =
        trajectory.state((static_cast<double>(k) + 0.5) * period_s).omega_body_radps.norm();
    if (w > fastest_radps) {
      fastest_radps = w;
      fastest = k;
    }
  }
  ASSERT_GT(fastest_radps, 2.0) << "a flip turns pi in 1.5 s";

  dataset::OusterConfig ouster;
  ouster.columns = 512;
  ouster.range_noise_m = 0.0;
  dataset::OusterSimulator lidar(scene, trajectory, T_body_lidar, 1, ouster);
  const common::Stamp t0 = common::Stamp::from_sec(1644822000.0);
  const common::LidarScan scan = lidar.scan(fastest, t0);
  const TimedCloud raw = preprocess(scan, {});
  ASSERT_GT(raw.size(), 20000u);

  // Ground-truth intra-scan motion at 2.5 ms steps, relative to the body at scan end.
  const double t_end_s = scan.end.sec_since(t0);
  const auto pose_at = [&](double t_s) {
    const dataset::KinematicState st = trajectory.state(t_s);
    return common::make_pose(st.R_world_body, st.p_world_m);
  };
  const Eigen::Isometry3d T_world_body_end = pose_at(t_end_s);
  IntraScanMotion motion;
  for (int i = 0; i <= 40; ++i) {
    const double t_rel_s = -period_s + 0.0025 * i;
    motion.push_back({t_rel_s, T_world_body_end.inverse() * pose_at(t_end_s + t_rel_s)});
  }
  TimedCloud undistorted = raw;
  undistort(undistorted, motion, T_body_lidar);

  const Eigen::Isometry3d T_world_lidar_end = T_world_body_end * T_body_lidar;
  const std::vector<double> before = surface_errors_m(raw, T_world_lidar_end, scene, 4);
  const std::vector<double> after = surface_errors_m(undistorted, T_world_lidar_end, scene, 4);
  ASSERT_GT(after.size(), raw.size() / 5);
  const double before_median = quantile(before, 0.5), after_median = quantile(after, 0.5);
  const double before_p90 = quantile(before, 0.9), after_p90 = quantile(after, 0.9);
  RecordProperty("yaw_rate_radps", std::to_string(fastest_radps));
  RecordProperty("median_before_m", std::to_string(before_median));
  RecordProperty("median_after_m", std::to_string(after_median));
  std::printf("yaw rate %.2f rad/s: median %.4f -> %.6f m, p90 %.4f -> %.6f m\n", fastest_radps,
              before_median, after_median, before_p90, after_p90);
  // Yaw moves ground points along the ground, so the median error is small even before; the
  // upper tail (walls, trees, poles) shows the distortion.
  EXPECT_GT(before_p90, 0.2) << "the raw scan is visibly distorted";
  EXPECT_LT(after_median, 1e-4);
  EXPECT_LT(after_p90, 1e-3);
  EXPECT_LT(after_median * 100.0, before_median);
  EXPECT_LT(after_p90 * 100.0, before_p90);
}

}  // namespace
}  // namespace qlio::coprocessor
