#include "coprocessor/plane_association.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <random>

#include "common/geometry.hpp"
#include "coprocessor/association_refine.hpp"

namespace qlio::coprocessor {
namespace {

/// Two unit vectors spanning the plane orthogonal to u.
std::pair<Eigen::Vector3d, Eigen::Vector3d> plane_basis(const Eigen::Vector3d& u) {
  const Eigen::Vector3d a =
      (std::abs(u.x()) < 0.9 ? Eigen::Vector3d::UnitX() : Eigen::Vector3d::UnitY())
          .cross(u)
          .normalized();
  return {a, u.cross(a)};
}

/// `n` points of the plane u . p + d = 0 around its point nearest to `near`, spread `spread_m`.
Neighbors points_on_plane(const Eigen::Vector3d& u, double d, const Eigen::Vector3d& near,
                          double spread_m, double noise_m, std::mt19937& rng, int n = 5) {
  const auto [a, b] = plane_basis(u);
  const Eigen::Vector3d foot = near - (u.dot(near) + d) * u;
  std::uniform_real_distribution<double> in_plane(-spread_m, spread_m);
  std::normal_distribution<double> noise(0.0, noise_m);
  Neighbors nb;
  nb.count = n;
  for (int i = 0; i < n; ++i) {
    const Eigen::Vector3d p =
        foot + in_plane(rng) * a + in_plane(rng) * b + (noise_m > 0.0 ? noise(rng) : 0.0) * u;
    nb.points[static_cast<size_t>(i)] = p.cast<float>();
  }
  return nb;
}

Eigen::Vector3d random_unit(std::mt19937& rng) {
  std::normal_distribution<double> g(0.0, 1.0);
  return Eigen::Vector3d(g(rng), g(rng), g(rng)).normalized();
}

TEST(FitPlane, RecoversKnownPlanesWithPositiveOffset) {
  std::mt19937 rng(1);
  std::uniform_real_distribution<double> offset(0.5, 30.0), coord(-50.0, 50.0);
  for (int trial = 0; trial < 200; ++trial) {
    const Eigen::Vector3d u = random_unit(rng);
    const double d = offset(rng);
    const Eigen::Vector3d near(coord(rng), coord(rng), coord(rng));
    const Neighbors nb = points_on_plane(u, d, near, 0.3, 0.0, rng);
    const std::optional<Plane> plane = fit_plane(nb);
    ASSERT_TRUE(plane) << trial;
    EXPECT_NEAR(plane->normal.norm(), 1.0, 1e-12);
    // d > 0 fixes the orientation: the true (u, d) with d > 0. The points are floats (~4e-6 m
    // at 50 m), so the normal is good to ~1e-4 and d to that times the patch's distance.
    const Eigen::Vector3d foot = near - (u.dot(near) + d) * u;
    EXPECT_LT((plane->normal - u).norm(), 2e-4) << trial;
    EXPECT_NEAR(plane->offset_m, d, 2e-5 + 2e-4 * foot.norm()) << trial;
    EXPECT_NEAR(plane->normal.dot(foot) + plane->offset_m, 0.0, 2e-5) << "through the patch";
  }
}

TEST(FitPlane, ToleratesCentimetreNoise) {
  std::mt19937 rng(2);
  std::normal_distribution<double> noise(0.0, 0.01);
  for (int trial = 0; trial < 100; ++trial) {
    // A 1 m square and its centre, 1 cm noise along the normal, about 10 m away.
    const Eigen::Vector3d u = random_unit(rng);
    const auto [a, b] = plane_basis(u);
    const double d = 8.0;
    const Eigen::Vector3d centre = -d * u + 6.0 * a;
    Neighbors nb;
    nb.count = 5;
    const double pattern[5][2] = {{-0.5, -0.5}, {0.5, -0.5}, {0.5, 0.5}, {-0.5, 0.5}, {0.0, 0.0}};
    for (int i = 0; i < 5; ++i) {
      nb.points[static_cast<size_t>(i)] =
          (centre + pattern[i][0] * a + pattern[i][1] * b + noise(rng) * u).cast<float>();
    }
    const std::optional<Plane> plane = fit_plane(nb, 0.1);
    ASSERT_TRUE(plane) << "1 cm noise is far below the 0.1 m threshold";
    EXPECT_LT((plane->normal - u).norm(), 0.06) << trial;
    EXPECT_NEAR(plane->normal.dot(centre) + plane->offset_m, 0.0, 0.03) << trial;
    for (int i = 0; i < nb.count; ++i) {
      const Eigen::Vector3d q = nb.points[static_cast<size_t>(i)].cast<double>();
      EXPECT_LE(std::abs(plane->normal.dot(q) + plane->offset_m), 0.05);
    }
  }
}

TEST(FitPlane, RejectsPointOffThePlane) {
  std::mt19937 rng(3);
  for (int trial = 0; trial < 50; ++trial) {
    // A 1 m square with its centre, on a random plane 5 m from the origin.
    const Eigen::Vector3d u = random_unit(rng);
    const auto [a, b] = plane_basis(u);
    const Eigen::Vector3d centre = -5.0 * u + 2.0 * a;
    Neighbors nb;
    nb.count = 5;
    const double corners[4][2] = {{-0.5, -0.5}, {0.5, -0.5}, {0.5, 0.5}, {-0.5, 0.5}};
    for (int i = 0; i < 4; ++i) {
      nb.points[static_cast<size_t>(i)] =
          (centre + corners[i][0] * a + corners[i][1] * b).cast<float>();
    }
    nb.points[4] = centre.cast<float>();
    ASSERT_TRUE(fit_plane(nb, 0.1));
    // The centre 0.2 m off: the least-squares plane moves towards it by about a fifth, leaving it
    // ~0.16 m off, beyond the 0.1 m threshold.
    nb.points[4] += (0.2 * (trial % 2 == 0 ? u : -u)).cast<float>();
    EXPECT_FALSE(fit_plane(nb, 0.1)) << trial;
    EXPECT_TRUE(fit_plane(nb, 0.2)) << "a loose threshold accepts it";
  }
}

TEST(FitPlane, DegenerateInputsGiveNullopt) {
  Neighbors nb;
  nb.count = 2;
  nb.points[0] = {1.f, 2.f, 3.f};
  nb.points[1] = {2.f, 2.f, 3.f};
  EXPECT_FALSE(fit_plane(nb)) << "two points";
  // Collinear points.
  nb.count = 5;
  for (int i = 0; i < 5; ++i) nb.points[static_cast<size_t>(i)] = {1.f + 0.1f * i, 2.f, 3.f};
  EXPECT_FALSE(fit_plane(nb)) << "collinear";
  // A plane through the origin (x = 0) cannot be written as n . p = -1.
  for (int i = 0; i < 5; ++i) {
    nb.points[static_cast<size_t>(i)] = {0.f, 0.1f * static_cast<float>(i), 0.2f * (i % 2)};
  }
  EXPECT_FALSE(fit_plane(nb)) << "through the origin";
  // All five identical.
  for (int i = 0; i < 5; ++i) nb.points[static_cast<size_t>(i)] = {3.f, 3.f, 3.f};
  EXPECT_FALSE(fit_plane(nb)) << "one point";
}

TEST(FitPlane, ResidualIsTheSignedDistanceAlongTheNormal) {
  std::mt19937 rng(4);
  for (int trial = 0; trial < 50; ++trial) {
    const Eigen::Vector3d u = random_unit(rng);
    const double d = 3.0;
    const Neighbors nb = points_on_plane(u, d, Eigen::Vector3d::Zero(), 0.5, 0.0, rng);
    const std::optional<Plane> plane = fit_plane(nb);
    ASSERT_TRUE(plane);
    const Eigen::Vector3d on_plane = nb.points[0].cast<double>();
    for (double s : {-0.3, -0.05, 0.0, 0.07, 0.5}) {
      const Eigen::Vector3d p = on_plane + s * plane->normal;
      EXPECT_NEAR(plane->normal.dot(p) + plane->offset_m, s, 1e-5);
    }
    // The origin is on the positive side, at distance d.
    EXPECT_NEAR(plane->offset_m, d, 1e-5);
  }
}

TEST(AcceptResidual, BoundaryIsRangeEqualTo81ResidualSquared) {
  for (double r : {0.01, 0.05, 0.1, 0.3, -0.2}) {
    const double boundary_m = 81.0 * r * r;
    EXPECT_FALSE(accept_residual(r, boundary_m)) << r;
    EXPECT_TRUE(accept_residual(r, boundary_m * (1.0 + 1e-9))) << r;
    EXPECT_FALSE(accept_residual(r, boundary_m * (1.0 - 1e-9))) << r;
    // FAST-LIO2's form agrees away from the boundary.
    for (double range_m : {0.5 * boundary_m, 2.0 * boundary_m, 100.0}) {
      EXPECT_EQ(accept_residual(r, range_m), 1.0 - 0.9 * std::abs(r) / std::sqrt(range_m) > 0.9);
    }
  }
  EXPECT_TRUE(accept_residual(0.0, 1.0));
  EXPECT_FALSE(accept_residual(0.0, 0.0));
  EXPECT_FALSE(accept_residual(NAN, 10.0));
}

TEST(MeasurementRow, MatchesCentralFiniteDifferences) {
  std::mt19937 rng(5);
  std::uniform_real_distribution<double> coord(-20.0, 20.0), angle(-3.0, 3.0);
  for (int trial = 0; trial < 50; ++trial) {
    PlaneMatch match;
    match.p_lidar = {coord(rng), coord(rng), coord(rng)};
    match.normal_world = random_unit(rng);
    match.offset_m = coord(rng);
    const Eigen::Isometry3d T_world_body =
        common::make_pose(common::so3_exp(Eigen::Vector3d(angle(rng), angle(rng), angle(rng))),
                          Eigen::Vector3d(coord(rng), coord(rng), coord(rng)));
    const Eigen::Isometry3d T_body_lidar =
        common::make_pose(common::so3_exp(0.3 * random_unit(rng)), 0.2 * random_unit(rng));
    const MeasurementRow row = measurement_row(match, T_world_body, T_body_lidar);

    const auto residual = [&](const Eigen::Matrix<double, 6, 1>& delta) {
      Eigen::Isometry3d T = T_world_body;
      T.translation() += delta.head<3>();
      T.linear() = T_world_body.linear() * common::so3_exp(delta.tail<3>());
      const Eigen::Vector3d p_world = T * (T_body_lidar * match.p_lidar);
      return match.normal_world.dot(p_world) + match.offset_m;
    };
    EXPECT_NEAR(row.residual_m, residual(Eigen::Matrix<double, 6, 1>::Zero()), 1e-9);
    const double h = 1e-6;
    for (int j = 0; j < 6; ++j) {
      Eigen::Matrix<double, 6, 1> delta = Eigen::Matrix<double, 6, 1>::Zero();
      delta[j] = h;
      const double numeric = (residual(delta) - residual(-delta)) / (2.0 * h);
      EXPECT_NEAR(row.H[j], numeric, 1e-6 * std::max(1.0, std::abs(numeric))) << trial << " " << j;
    }
  }
}

// A closed room 12 x 8 x 4 m whose walls do not pass through the world origin, as a dense map.
constexpr double kRoomX0 = -4.0, kRoomX1 = 8.0, kRoomY0 = -3.0, kRoomY1 = 5.0, kRoomZ0 = -1.5,
                 kRoomZ1 = 2.5;

/// Points on a jittered grid of `spacing_m` on the six walls, `margin_m` away from their edges.
std::vector<Eigen::Vector3f> aligned_room_points(double spacing_m, double jitter_m, double margin_m,
                                                 uint32_t seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> j(-jitter_m, jitter_m);
  std::vector<Eigen::Vector3f> points;
  const double x0 = kRoomX0 + margin_m, x1 = kRoomX1 - margin_m, y0 = kRoomY0 + margin_m,
               y1 = kRoomY1 - margin_m, z0 = kRoomZ0 + margin_m, z1 = kRoomZ1 - margin_m;
  // For each wall: the fixed axis, its value, and the two free axes' ranges.
  struct Wall {
    int axis;
    double value, a0, a1, b0, b1;
  };
  const Wall walls[6] = {{0, kRoomX0, y0, y1, z0, z1}, {0, kRoomX1, y0, y1, z0, z1},
                         {1, kRoomY0, x0, x1, z0, z1}, {1, kRoomY1, x0, x1, z0, z1},
                         {2, kRoomZ0, x0, x1, y0, y1}, {2, kRoomZ1, x0, x1, y0, y1}};
  for (const Wall& w : walls) {
    const int na = static_cast<int>(std::floor((w.a1 - w.a0) / spacing_m + 1e-9));
    const int nb = static_cast<int>(std::floor((w.b1 - w.b0) / spacing_m + 1e-9));
    for (int ia = 0; ia <= na; ++ia) {
      for (int ib = 0; ib <= nb; ++ib) {
        const double a = std::clamp(w.a0 + ia * spacing_m + j(rng), w.a0, w.a1);
        const double b = std::clamp(w.b0 + ib * spacing_m + j(rng), w.b0, w.b1);
        Eigen::Vector3d p;
        p[w.axis] = w.value;
        p[(w.axis + 1) % 3] = w.axis == 1 ? b : a;
        p[(w.axis + 2) % 3] = w.axis == 1 ? a : b;
        points.push_back(p.cast<float>());
      }
    }
  }
  return points;
}

class PlaneAssociatorRoom : public ::testing::Test {
 protected:
  PlaneAssociatorRoom() {
    map_.add_points(aligned_room_points(0.1, 0.0, 0.0, 1));
    T_world_lidar_ = common::make_pose(common::so3_exp(Eigen::Vector3d(0.1, -0.05, 0.7)),
                                       Eigen::Vector3d(1.0, 0.5, 0.3));
    // The scan: other points of the same walls (a jittered grid) away from the room's edges, so
    // that all neighbours of a point lie on its own wall; seen from T_world_lidar_.
    for (const Eigen::Vector3f& p_world : aligned_room_points(0.3, 0.1, 0.4, 2)) {
      p_lidar_.push_back((T_world_lidar_.inverse() * p_world.cast<double>()).cast<float>());
    }
  }
  LocalMap map_;
  Eigen::Isometry3d T_world_lidar_;
  std::vector<Eigen::Vector3f> p_lidar_;
};

TEST_F(PlaneAssociatorRoom, AtTheTruePoseResidualsVanishAndMostPointsMatch) {
  PlaneAssociator assoc;
  assoc.reset(p_lidar_);
  const std::vector<PlaneMatch> matches = assoc.associate(map_, T_world_lidar_, true);
  EXPECT_GT(matches.size(), p_lidar_.size() * 8 / 10) << p_lidar_.size();
  uint32_t last = 0;
  for (const PlaneMatch& m : matches) {
    EXPECT_LT(std::abs(m.residual_m), 1e-4);
    EXPECT_NEAR(m.normal_world.norm(), 1.0, 1e-9);
    // Room walls are axis aligned: the normal is one of the axes.
    EXPECT_GT(m.normal_world.cwiseAbs().maxCoeff(), 1.0 - 1e-6);
    EXPECT_EQ(m.p_lidar, p_lidar_[m.index].cast<double>());
    EXPECT_TRUE(m.index == matches.front().index || m.index > last) << "ordered by index";
    last = m.index;
  }
  ASSERT_EQ(assoc.neighbors().size(), p_lidar_.size());
  EXPECT_EQ(assoc.neighbors()[matches.front().index].count, 5);
}

TEST_F(PlaneAssociatorRoom, ResidualsAtAShiftedPoseAreTheShiftAlongTheNormal) {
  PlaneAssociator assoc;
  assoc.reset(p_lidar_);
  ASSERT_FALSE(assoc.associate(map_, T_world_lidar_, true).empty());
  // Without a new search the planes stay; the residual of a point shifted by dp is u . dp.
  const Eigen::Vector3d dp(0.03, -0.02, 0.01);
  Eigen::Isometry3d shifted = T_world_lidar_;
  shifted.translation() += dp;
  const std::vector<PlaneMatch> matches = assoc.associate(map_, shifted, false);
  EXPECT_GT(matches.size(), p_lidar_.size() * 7 / 10);
  for (const PlaneMatch& m : matches) EXPECT_NEAR(m.residual_m, m.normal_world.dot(dp), 1e-4);
  // A shift of 0.5 m leaves a residual that the range gate rejects for most points.
  shifted.translation() = T_world_lidar_.translation() + Eigen::Vector3d(0.5, 0.5, 0.5);
  EXPECT_LT(assoc.associate(map_, shifted, false).size(), matches.size() / 2);
}

TEST_F(PlaneAssociatorRoom, RefinementMovesAnOffsetPriorBackToTheTruePose) {
  // The room constrains all six degrees of freedom; a prior 4 cm and 0.6 deg off is pulled back
  // to the pose the scan was taken from (the oracle), a weak prior barely holding it.
  const Eigen::Isometry3d T_world_prior =
      common::make_pose(T_world_lidar_.linear() * common::so3_exp(Eigen::Vector3d(0.0, 0.01, 0.0)),
                        T_world_lidar_.translation() + Eigen::Vector3d(0.03, -0.02, 0.015));
  const Eigen::Isometry3d identity = Eigen::Isometry3d::Identity();
  PlaneAssociator assoc;
  assoc.reset(p_lidar_);
  AssociationRefineConfig config;
  config.iterations = 0;
  const Eigen::Isometry3d unchanged =
      refine_association_pose(assoc, map_, T_world_prior, identity, config);
  EXPECT_TRUE(unchanged.isApprox(T_world_prior, 1e-12)) << "0 iterations: the prior itself";

  config.iterations = 5;
  config.prior_sigma_m = 1.0;
  config.prior_sigma_rad = 1.0;
  const Eigen::Isometry3d refined =
      refine_association_pose(assoc, map_, T_world_prior, identity, config);
  const Eigen::Isometry3d error = T_world_lidar_.inverse() * refined;
  EXPECT_LT(error.translation().norm(), 1e-3);
  EXPECT_LT(common::so3_log(error.linear()).norm(), 1e-4);

  // A tight prior keeps the pose near the prior instead.
  config.prior_sigma_m = 1e-5;
  config.prior_sigma_rad = 1e-6;
  const Eigen::Isometry3d held =
      refine_association_pose(assoc, map_, T_world_prior, identity, config);
  EXPECT_LT((held.translation() - T_world_prior.translation()).norm(), 1e-3);
}

TEST(AssociationRefine, TheHostsPriorCarriesTheObservedCorrectionIntoCorrelatedDirections) {
  // Only the floor: z, roll and pitch are observed, x, y and yaw are not. The prior is 3 cm too
  // high, its x error correlated with z (rho 0.8). The oracle is Gaussian conditioning: the
  // floor measures z almost exactly, so the posterior x moves by P_xz / P_zz dz = 2 x (-3 cm).
  // With the config's diagonal prior x, y and yaw stay where the prior put them.
  std::vector<Eigen::Vector3f> floor_map, floor_scan;
  for (const auto& p : aligned_room_points(0.1, 0.0, 0.0, 1)) {
    if (p.z() == static_cast<float>(kRoomZ0)) floor_map.push_back(p);
  }
  LocalMap map;
  map.add_points(floor_map);
  const Eigen::Isometry3d T_world_lidar = common::make_pose(
      common::so3_exp(Eigen::Vector3d(0.0, 0.0, 0.3)), Eigen::Vector3d(1.0, 0.5, kRoomZ0 + 1.5));
  for (const auto& p : aligned_room_points(0.3, 0.1, 0.4, 2)) {
    if (p.z() == static_cast<float>(kRoomZ0)) {
      floor_scan.push_back((T_world_lidar.inverse() * p.cast<double>()).cast<float>());
    }
  }
  ASSERT_GT(floor_scan.size(), 100u);
  Eigen::Isometry3d T_world_prior = T_world_lidar;
  T_world_prior.translation().z() += 0.03;
  const Eigen::Isometry3d identity = Eigen::Isometry3d::Identity();
  constexpr double kSigmaX = 0.05, kSigmaZ = 0.02, kRho = 0.8;
  Eigen::Matrix<float, 6, 6> L = Eigen::Matrix<float, 6, 6>::Zero();
  L(0, 0) = static_cast<float>(kSigmaX);
  L(1, 1) = 0.05f;
  L(2, 0) = static_cast<float>(kRho * kSigmaZ);
  L(2, 2) = static_cast<float>(kSigmaZ * std::sqrt(1.0 - kRho * kRho));
  for (int i = 3; i < 6; ++i) L(i, i) = 0.01f;
  AssociationRefineConfig config;
  config.iterations = 5;
  PlaneAssociator assoc;
  assoc.reset(floor_scan);

  const Eigen::Isometry3d refined =
      refine_association_pose(assoc, map, T_world_prior, identity, config, L);
  const Eigen::Vector3d dp = refined.translation() - T_world_prior.translation();
  EXPECT_NEAR(dp.z(), -0.03, 5e-4);
  EXPECT_NEAR(dp.x(), kRho * kSigmaX / kSigmaZ * dp.z(), 5e-4);  // -6 cm
  EXPECT_NEAR(dp.y(), 0.0, 5e-4);
  EXPECT_LT(common::so3_log(T_world_lidar.linear().transpose() * refined.linear()).norm(), 1e-4);

  const Eigen::Isometry3d diagonal =
      refine_association_pose(assoc, map, T_world_prior, identity, config);
  const Eigen::Vector3d dp_diagonal = diagonal.translation() - T_world_prior.translation();
  EXPECT_NEAR(dp_diagonal.z(), -0.03, 5e-4);
  EXPECT_NEAR(dp_diagonal.x(), 0.0, 5e-4);
  // A factor the decoder accepts (finite, positive diagonal) whose inverse overflows a double
  // falls back to the diagonal prior instead of stepping to NaN.
  Eigen::Matrix<float, 6, 6> extreme = Eigen::Matrix<float, 6, 6>::Zero();
  for (int i = 0; i < 6; ++i) extreme(i, i) = 1e-38f;
  for (int i = 1; i < 6; ++i) extreme(i, i - 1) = 3e38f;
  const Eigen::Isometry3d fallback =
      refine_association_pose(assoc, map, T_world_prior, identity, config, extreme);
  EXPECT_TRUE(fallback.matrix().allFinite());
  EXPECT_TRUE(fallback.isApprox(diagonal, 1e-12));
  config.use_host_prior = false;  // the switch: the factor is ignored
  EXPECT_TRUE(refine_association_pose(assoc, map, T_world_prior, identity, config, L)
                  .isApprox(diagonal, 1e-12));
}

TEST_F(PlaneAssociatorRoom, FailedNeighbourTestStaysRejectedUntilTheNextSearch) {
  AssociationConfig config;
  config.max_neighbor_dist2_m2 = 0.5;
  PlaneAssociator assoc(config);
  assoc.reset(p_lidar_);
  // Far off pose: points land away from the walls and fail the neighbour test.
  Eigen::Isometry3d off = T_world_lidar_;
  off.translation() += Eigen::Vector3d(0.0, 0.0, 30.0);
  EXPECT_TRUE(assoc.associate(map_, off, true).empty());
  EXPECT_TRUE(assoc.associate(map_, T_world_lidar_, false).empty()) << "no search: still rejected";
  EXPECT_GT(assoc.associate(map_, T_world_lidar_, true).size(), p_lidar_.size() * 8 / 10);
  // No search before the first one: nothing is associated.
  PlaneAssociator fresh(config);
  fresh.reset(p_lidar_);
  EXPECT_TRUE(fresh.associate(map_, T_world_lidar_, false).empty());
}

TEST_F(PlaneAssociatorRoom, TwoThreadsGiveIdenticalMatches) {
  AssociationConfig one_thread, two_threads;
  two_threads.threads = 2;
  PlaneAssociator a(one_thread), b(two_threads);
  a.reset(p_lidar_);
  b.reset(p_lidar_);
  Eigen::Isometry3d pose = T_world_lidar_;
  pose.translation() += Eigen::Vector3d(0.05, 0.02, -0.03);
  for (bool search : {true, false, true}) {
    const std::vector<PlaneMatch> ma = a.associate(map_, pose, search);
    const std::vector<PlaneMatch> mb = b.associate(map_, pose, search);
    ASSERT_EQ(ma.size(), mb.size());
    ASSERT_FALSE(ma.empty());
    for (size_t i = 0; i < ma.size(); ++i) {
      EXPECT_EQ(ma[i].index, mb[i].index);
      EXPECT_EQ(ma[i].residual_m, mb[i].residual_m);
      EXPECT_EQ(ma[i].normal_world, mb[i].normal_world);
      EXPECT_EQ(ma[i].offset_m, mb[i].offset_m);
    }
    pose.translation() += Eigen::Vector3d(-0.02, 0.0, 0.01);
  }
}

}  // namespace
}  // namespace qlio::coprocessor
