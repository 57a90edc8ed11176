#include "dataset/sim_scene.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <numbers>

#include "dataset/sim_sensors.hpp"
#include "dataset/sim_source.hpp"

namespace qlio::dataset {
namespace {

constexpr double kPi = std::numbers::pi;

Primitive make(PrimitiveKind kind, const Eigen::Vector3d& c, const Eigen::Vector3d& half,
               double yaw = 0.0) {
  Primitive p;
  p.kind = kind;
  p.center_m = c;
  p.half_m = half;
  p.yaw_rad = yaw;
  return p;
}

// A flat world (z = 0) with one of each solid, for analytic distances.
Scene test_scene(std::vector<Primitive> prims, std::vector<TerrainWave> terrain = {}) {
  SceneConfig config;
  config.margin_m = 50.0;
  return Scene(GroundField(std::move(terrain)), std::move(prims), config);
}

TEST(Raycast, FlatGroundRangeIsHeightOverSineOfDip) {
  Scene scene = test_scene({make(PrimitiveKind::kBox, {80, 80, 1}, {1, 1, 1})});
  SceneRaycaster caster(scene);
  const Eigen::Vector3d o(0, 0, 1.8);
  for (double dip_deg : {2.0, 5.0, 15.0, 45.0, 89.0}) {
    const double dip = dip_deg * kPi / 180.0;
    for (double az : {0.1, 1.7, 3.0, -2.2}) {
      const Eigen::Vector3d d(std::cos(dip) * std::cos(az), std::cos(dip) * std::sin(az),
                              -std::sin(dip));
      RayHit hit;
      ASSERT_TRUE(caster.cast(o, d, 120.0, hit));
      EXPECT_NEAR(hit.range_m, 1.8 / std::sin(dip), 1e-7) << dip_deg;
      EXPECT_NEAR(hit.normal.z(), 1.0, 1e-12);
    }
  }
  RayHit hit;
  EXPECT_FALSE(caster.cast(o, Eigen::Vector3d(0.6, 0, 0.8), 120.0, hit)) << "sky";
  EXPECT_FALSE(caster.cast(o, Eigen::Vector3d(std::cos(0.01), 0, -std::sin(0.01)), 120.0, hit))
      << "ground beyond max range (180 m)";
}

TEST(Raycast, BoxCylinderEllipsoidDistancesAreAnalytic) {
  const double yaw = 0.6;
  Scene scene = test_scene({
      make(PrimitiveKind::kBox, {20, 0, 5}, {2, 3, 5}, yaw),
      make(PrimitiveKind::kCylinder, {0, 15, 3}, {0.5, 0.5, 3}),
      make(PrimitiveKind::kEllipsoid, {-12, -12, 6}, {2, 2, 3}),
  });
  SceneRaycaster caster(scene);
  const Eigen::Vector3d o(0, 0, 2.0);
  RayHit hit;
  // Box: along the box's own -x face normal the face is 2 m before the centre.
  const Eigen::Vector3d box_c(20, 0, 2.0);
  const Eigen::Vector3d face_n(std::cos(yaw), std::sin(yaw), 0.0);
  const Eigen::Vector3d o_box = box_c - 12.0 * face_n;
  ASSERT_TRUE(caster.cast(o_box, face_n, 120.0, hit));
  EXPECT_NEAR(hit.range_m, 10.0, 1e-9);
  EXPECT_NEAR(hit.normal.dot(-face_n), 1.0, 1e-12);
  // Cylinder: a horizontal ray through its axis stops one radius short of the axis.
  ASSERT_TRUE(caster.cast(o, Eigen::Vector3d::UnitY(), 120.0, hit));
  EXPECT_NEAR(hit.range_m, 15.0 - 0.5, 1e-9);
  // Ellipsoid: a ray to its centre meets the surface where |(p - c) / radii| = 1.
  const Eigen::Vector3d c(-12, -12, 6), radii(2, 2, 3);
  const Eigen::Vector3d d = (c - o).normalized();
  ASSERT_TRUE(caster.cast(o, d, 120.0, hit));
  const double dist = (c - o).norm();
  EXPECT_NEAR(hit.range_m, dist * (1.0 - 1.0 / (d.cwiseQuotient(radii) * dist).norm()), 1e-9);
  // Cylinder top cap seen from above.
  ASSERT_TRUE(caster.cast(Eigen::Vector3d(0, 15.1, 10), -Eigen::Vector3d::UnitZ(), 120.0, hit));
  EXPECT_NEAR(hit.range_m, 10.0 - 6.0, 1e-9);
}

TEST(Raycast, SlopedGroundHitIsOnTheSurfaceAndIsTheFirstCrossing) {
  TerrainWave w;
  w.k_radpm = {2 * kPi / 90.0, 2 * kPi / 140.0};
  w.amp_m = 0.8;
  w.phase_rad = 0.4;
  Scene scene = test_scene({make(PrimitiveKind::kBox, {100, 100, 1}, {1, 1, 1})}, {w});
  SceneRaycaster caster(scene);
  const GroundField& g = scene.ground();
  const Eigen::Vector3d o(3, -4, g.height_m({3, -4}) + 1.7);
  int hits = 0;
  for (int i = 0; i < 400; ++i) {
    const double az = 2 * kPi * i / 400.0, dip = (0.5 + 10.0 * (i % 20) / 20.0) * kPi / 180.0;
    const Eigen::Vector3d d(std::cos(dip) * std::cos(az), std::cos(dip) * std::sin(az),
                            -std::sin(dip));
    RayHit hit;
    if (!caster.cast(o, d, 120.0, hit)) continue;
    ++hits;
    const Eigen::Vector3d p = o + hit.range_m * d;
    ASSERT_NEAR(p.z(), g.height_m(p.head<2>()), 1e-6);
    for (double s = 0.0; s < hit.range_m - 1e-3; s += 0.25) {  // above ground before the hit
      const Eigen::Vector3d q = o + s * d;
      ASSERT_GT(q.z(), g.height_m(q.head<2>()));
    }
  }
  EXPECT_GT(hits, 300);
}

TEST(SceneGeneration, CampusHasEveryKindOfObjectAndKeepsTheRoadClear) {
  const SequenceSpec spec = make_sequence_spec("day01");
  const SimTrajectory traj(spec, 60.0);
  const Scene a = generate_scene(traj, spec.seed, SceneConfig{});
  const Scene b = generate_scene(traj, spec.seed, SceneConfig{});
  const Scene c = generate_scene(traj, spec.seed + 1, SceneConfig{});
  for (auto kind :
       {SceneObject::kBuilding, SceneObject::kWall, SceneObject::kPole, SceneObject::kTrunk,
        SceneObject::kCrown, SceneObject::kCar, SceneObject::kCurb}) {
    EXPECT_GT(a.count(kind), 5u) << static_cast<int>(kind);
  }
  ASSERT_EQ(a.primitives().size(), b.primitives().size()) << "deterministic by seed";
  for (size_t i = 0; i < a.primitives().size(); ++i) {
    ASSERT_EQ(a.primitives()[i].center_m, b.primitives()[i].center_m);
  }
  EXPECT_NE(a.primitives().size(), c.primitives().size()) << "another seed, another scene";
  // Nothing stands where the vehicle drives: a vertical ray at body height along the route.
  SceneRaycaster caster(a);
  for (double t = 0.0; t < 60.0; t += 0.5) {
    const KinematicState s = traj.state(t);
    RayHit hit;
    for (const Eigen::Vector3d& d : {Eigen::Vector3d(0, 0, 1), Eigen::Vector3d(0, 0, -1)}) {
      if (caster.cast(s.p_world_m, d, 50.0, hit) && d.z() > 0) ADD_FAILURE() << "roof at t=" << t;
      if (d.z() < 0) {
        ASSERT_TRUE(caster.cast(s.p_world_m, d, 50.0, hit));
        EXPECT_NEAR(hit.range_m, spec.body_height_m, 0.01) << "ground below the body";
      }
    }
  }
}

// Signed distance to an axis-aligned box's surface (zero on it).
double box_sdf(const Primitive& b, const Eigen::Vector3d& q) {
  const Eigen::Vector3d e = (q - b.center_m).cwiseAbs() - b.half_m;
  return e.cwiseMax(0.0).norm() + std::min(e.maxCoeff(), 0.0);
}

// Per-point times follow the scan model, and transforming each point with the LiDAR pose at its
// own time puts it exactly on a surface of the scene (flat ground and four walls) while the
// sweep-end pose does not: the sweep carries the motion distortion a real one has.
TEST(LidarModel, OusterPointTimesAndMotionDistortion) {
  SequenceSpec spec = make_sequence_spec("day02");
  spec.terrain.clear();  // flat ground at z = 0
  const SimTrajectory traj(spec, 10.0);
  const Eigen::Vector3d c = traj.state(6.05).p_world_m;
  std::vector<Primitive> walls;
  for (int k = 0; k < 4; ++k) {
    const Eigen::Vector3d off = 12.0 * Eigen::Vector3d(k == 0   ? 1
                                                       : k == 1 ? -1
                                                                : 0,
                                                       k == 2   ? 1
                                                       : k == 3 ? -1
                                                                : 0,
                                                       0);
    const Eigen::Vector3d half = k < 2 ? Eigen::Vector3d(0.5, 14, 4) : Eigen::Vector3d(14, 0.5, 4);
    walls.push_back(make(PrimitiveKind::kBox, {c.x() + off.x(), c.y() + off.y(), 3.0}, half));
  }
  const Scene scene = test_scene(walls);
  OusterConfig oc;
  oc.range_noise_m = 0.0;
  oc.columns = 512;
  Eigen::Isometry3d T_body_lidar = Eigen::Isometry3d::Identity();
  T_body_lidar.linear() = Eigen::Vector3d(1, -1, -1).asDiagonal();  // z up, as mounted in MCD
  OusterSimulator lidar(scene, traj, T_body_lidar, 5, oc);
  const common::Stamp t0 = common::Stamp::from_sec(100.0);
  const common::LidarScan scan = lidar.scan(60, t0);  // at 6 s, moving at speed
  ASSERT_EQ(scan.points.size(), 512u * 128u);
  EXPECT_EQ(scan.height, 128u);
  EXPECT_EQ(scan.end.ns - scan.start.ns, 100'000'000);
  EXPECT_EQ(scan.start, t0.plus_ns(6'000'000'000));
  auto pose_at = [&](double t_s) {
    const KinematicState s = traj.state(t_s);
    return common::make_pose(s.R_world_body, s.p_world_m) * T_body_lidar;
  };
  auto surface_distance = [&](const Eigen::Vector3d& q) {
    double d = std::abs(q.z());
    for (const auto& w : walls) d = std::min(d, std::abs(box_sdf(w, q)));
    return d;
  };
  const Eigen::Isometry3d T_end = pose_at(scan.end.sec_since(t0));
  double own_err = 0.0, end_err_sum = 0.0;
  int valid = 0;
  for (size_t i = 0; i < scan.points.size(); ++i) {
    const auto& p = scan.points[i];
    const size_t col = i % 512, ring = i / 512;
    ASSERT_EQ(p.ring, ring);
    ASSERT_EQ(p.offset_ns, static_cast<uint32_t>(std::llround(col * 1e8 / 512)));
    if (p.range_mm == 0) continue;
    ++valid;
    const Eigen::Vector3d q = p.p_lidar.cast<double>();
    EXPECT_NEAR(q.norm() * 1000.0, p.range_mm, 0.5 + 1e-3 * q.norm());
    own_err = std::max(own_err, surface_distance(pose_at(scan.point_stamp(p).sec_since(t0)) * q));
    end_err_sum += surface_distance(T_end * q);
  }
  EXPECT_GT(valid, 40000);
  EXPECT_LT(own_err, 1e-4);  // float coordinates
  EXPECT_GT(end_err_sum / valid, 0.05) << "sweep-end pose leaves the points off the surfaces";
}

TEST(LidarModel, LivoxRosetteFillsItsConeWithTenMicrosecondPoints) {
  const SequenceSpec spec = make_sequence_spec("day02");
  const SimTrajectory traj(spec, 5.0);
  const Scene scene(GroundField{}, {}, SceneConfig{});
  LivoxSimulator lidar(scene, traj, Eigen::Isometry3d::Identity(), 5);
  const common::LidarScan scan = lidar.scan(3, common::Stamp::from_sec(1.0));
  ASSERT_EQ(scan.points.size(), 9984u);
  int bins[8][8] = {};
  double max_angle = 0.0;
  for (int i = 0; i < 9984; ++i) {
    EXPECT_EQ(scan.points[static_cast<size_t>(i)].offset_ns, static_cast<uint32_t>(i * 10'000));
    const Eigen::Vector3d d = lidar.direction(0.3 + i * 1e-5);
    max_angle = std::max(max_angle, std::acos(d.x()));
    const int bx = std::clamp(static_cast<int>((d.y() / d.x() / 0.71 + 1) * 4), 0, 7);
    const int by = std::clamp(static_cast<int>((d.z() / d.x() / 0.71 + 1) * 4), 0, 7);
    ++bins[bx][by];
  }
  EXPECT_LE(max_angle, 35.2 * kPi / 180 + 1e-9);
  EXPECT_GT(max_angle, 35.0 * kPi / 180);
  // The central bins of the circular field of view are all covered within one frame.
  for (int x = 2; x < 6; ++x)
    for (int y = 2; y < 6; ++y) EXPECT_GT(bins[x][y], 20) << x << "," << y;
}

TEST(SimSource, StreamsInTimeOrderAndIsDeterministic) {
  SimConfig config;
  config.lidar = common::LidarKind::kLivox;
  config.duration_s = 1.0;
  SimSource a(config), b(config);
  common::Stamp last;
  int scans = 0, imus = 0;
  while (auto ev = a.next()) {
    const common::Stamp t = common::available_at(*ev);
    ASSERT_GE(t, last);
    last = t;
    auto evb = b.next();
    ASSERT_TRUE(evb.has_value());
    if (auto* s = std::get_if<common::LidarScan>(&*ev)) {
      ++scans;
      ASSERT_EQ(s->points, std::get<common::LidarScan>(*evb).points);
    } else {
      ++imus;
      ASSERT_EQ(std::get<common::ImuSample>(*ev).acc_mps2,
                std::get<common::ImuSample>(*evb).acc_mps2);
    }
  }
  EXPECT_EQ(scans, 10);
  EXPECT_EQ(imus, 401);
  EXPECT_EQ(a.ground_truth_at_scans().size(), 10u);
}

TEST(SimSource, ANoiseSeedDrawsOtherNoiseOnTheSameWorldAndRoute) {
  SimConfig config;
  config.lidar = common::LidarKind::kLivox;
  config.duration_s = 0.5;
  SimSource own(config);
  SimConfig same = config;
  same.noise_seed = own.seed();  // the sequence's own seed, named explicitly
  SimConfig other = config;
  other.noise_seed = 7;
  SimSource a(config), b(same), c(other);
  double sum_d2 = 0.0;
  int returns = 0, imus = 0, imus_differing = 0;
  while (auto ea = a.next()) {
    auto eb = b.next(), ec = c.next();
    ASSERT_TRUE(eb && ec);
    if (auto* sa = std::get_if<common::LidarScan>(&*ea)) {
      const auto& sb = std::get<common::LidarScan>(*eb);
      const auto& sc = std::get<common::LidarScan>(*ec);
      ASSERT_EQ(sa->points, sb.points);
      ASSERT_EQ(sa->points.size(), sc.points.size());
      for (size_t i = 0; i < sa->points.size(); ++i) {
        const auto& pa = sa->points[i];
        const auto& pc = sc.points[i];
        ASSERT_EQ(pa.offset_ns, pc.offset_ns);
        if (pa.range_mm == 0 || pc.range_mm == 0) continue;
        // Same beam (the scan pattern is not noise): only the range along it differs.
        ASSERT_LT(pa.p_lidar.normalized().cross(pc.p_lidar.normalized()).norm(), 1e-5);
        const double d = (pa.p_lidar.norm() - pc.p_lidar.norm());
        sum_d2 += d * d;
        ++returns;
      }
    } else {
      const auto& ia = std::get<common::ImuSample>(*ea);
      ASSERT_EQ(ia.acc_mps2, std::get<common::ImuSample>(*eb).acc_mps2);
      ++imus;
      if (ia.acc_mps2 != std::get<common::ImuSample>(*ec).acc_mps2) ++imus_differing;
    }
  }
  ASSERT_GT(returns, 10000);
  // Two independent N(0, sigma^2) range errors differ by sigma sqrt(2) RMS.
  const double rms_m = std::sqrt(sum_d2 / returns);
  EXPECT_NEAR(rms_m, std::sqrt(2.0) * config.livox.range_noise_m, 0.05 * rms_m);
  EXPECT_EQ(imus_differing, imus);
  // The route is the sequence's.
  const auto truth_a = a.ground_truth_at_scans(), truth_c = c.ground_truth_at_scans();
  ASSERT_EQ(truth_a.size(), truth_c.size());
  for (size_t i = 0; i < truth_a.size(); ++i) {
    EXPECT_TRUE(truth_a[i].T_world_body.isApprox(truth_c[i].T_world_body, 1e-12));
  }
}

}  // namespace
}  // namespace qlio::dataset
