#include <gtest/gtest.h>

#include <random>

#include "common/geometry.hpp"
#include "coprocessor/local_map.hpp"
#include "coprocessor/plane_association.hpp"
#include "host/iterated_update.hpp"
#include "pipeline/central_odometry.hpp"

namespace qlio::pipeline {
namespace {

/// An axis-aligned box surface [lo, hi]; sample() draws a uniform point on one of its faces.
struct Box {
  Eigen::Vector3d lo, hi;

  Eigen::Vector3d sample(std::mt19937& rng) const {
    std::uniform_real_distribution<double> u(0.0, 1.0);
    const Eigen::Vector3d ext = hi - lo;
    const double areas[3] = {ext.y() * ext.z(), ext.x() * ext.z(), ext.x() * ext.y()};
    const double total = areas[0] + areas[1] + areas[2];
    const double pick = u(rng) * total;
    const int axis = pick < areas[0] ? 0 : (pick < areas[0] + areas[1] ? 1 : 2);
    Eigen::Vector3d p = lo + Eigen::Vector3d(u(rng), u(rng), u(rng)).cwiseProduct(ext);
    p[axis] = u(rng) < 0.5 ? lo[axis] : hi[axis];
    return p;
  }
  double area() const {
    const Eigen::Vector3d e = hi - lo;
    return 2 * (e.x() * e.y() + e.y() * e.z() + e.x() * e.z());
  }
};

/// A room with three pillars, so every pose direction is constrained.
std::vector<Box> box_room() {
  return {{{-12, -9, -2}, {12, 9, 5}},
          {{3, 2, -2}, {4, 3, 5}},
          {{-5, -6, -2}, {-3.5, -5, 5}},
          {{-2, 4, -2}, {-1, 6, 1}}};
}

std::vector<Eigen::Vector3d> sample_surfaces(const std::vector<Box>& boxes, int n, uint32_t seed) {
  std::mt19937 rng(seed);
  double total = 0;
  for (const auto& b : boxes) total += b.area();
  std::vector<Eigen::Vector3d> points;
  for (const auto& b : boxes) {
    const int count = static_cast<int>(n * b.area() / total);
    for (int i = 0; i < count; ++i) points.push_back(b.sample(rng));
  }
  return points;
}

struct Case {
  Eigen::Vector3d dp_m;
  Eigen::Vector3d dtheta_rad;
};

class BoxRoomUpdate : public ::testing::TestWithParam<Case> {};

// The map holds the room; the scan is a different sampling of the same surfaces seen from the
// true pose. Starting from the true pose with an injected error, one iterated update (the
// paper's 3 iterations) must land on the true pose.
TEST_P(BoxRoomUpdate, RecoversInjectedPoseError) {
  const auto boxes = box_room();
  coprocessor::LocalMapConfig map_config;
  coprocessor::LocalMap map(map_config);
  std::vector<Eigen::Vector3f> map_points;
  for (const auto& p : sample_surfaces(boxes, 200'000, 1)) map_points.push_back(p.cast<float>());
  map.add_points(map_points);

  const Eigen::Isometry3d T_body_lidar =
      common::make_pose(common::so3_exp({M_PI, 0, 0}), {0.05, 0.0, -0.1});
  const Eigen::Isometry3d T_world_body_true =
      common::make_pose(common::so3_exp({0.05, -0.03, 0.6}), {0.5, -0.4, 0.3});
  const Eigen::Isometry3d T_lidar_world = (T_world_body_true * T_body_lidar).inverse();
  std::vector<Eigen::Vector3f> p_lidar;
  for (const auto& p : sample_surfaces(boxes, 4000, 2)) {
    const Eigen::Vector3d q = T_lidar_world * p;
    if (q.norm() > 1.0) p_lidar.push_back(q.cast<float>());
  }

  const Case c = GetParam();
  host::Belief belief;
  belief.x.R_world_body = T_world_body_true.linear() * common::so3_exp(c.dtheta_rad);
  belief.x.p_world_m = T_world_body_true.translation() + c.dp_m;
  belief.P = host::StateMatrix::Identity() * 1e-4;
  belief.P.block<3, 3>(host::kPos, host::kPos) = Eigen::Matrix3d::Identity() * 0.25;
  belief.P.block<3, 3>(host::kRot, host::kRot) = Eigen::Matrix3d::Identity() * 0.01;

  coprocessor::PlaneAssociator associator;
  associator.reset(p_lidar);
  std::size_t matches = 0;
  const host::UpdateResult result = host::iterated_update(
      belief,
      [&](const host::NavState& x, bool search) {
        return linearize_point_to_plane(associator, map, x, search, T_body_lidar, 0.001, &matches);
      },
      host::IteratedUpdateConfig{});
  ASSERT_TRUE(result.applied);
  const Eigen::Isometry3d T_est = belief.x.T_world_body();
  const double pos_err_m = (T_est.translation() - T_world_body_true.translation()).norm();
  const double rot_err_deg =
      common::rotation_angle(T_world_body_true.linear().transpose() * T_est.linear()) * 180 / M_PI;
  EXPECT_LT(pos_err_m, 0.01) << "injected " << c.dp_m.norm() << " m";
  EXPECT_LT(rot_err_deg, 0.05) << "injected " << c.dtheta_rad.norm() * 180 / M_PI << " deg";
  EXPECT_GT(matches, p_lidar.size() / 2);
  // The posterior is far more certain than the prior.
  EXPECT_LT((belief.P.block<3, 3>(host::kPos, host::kPos).trace()), 1e-3);
}

INSTANTIATE_TEST_SUITE_P(Errors, BoxRoomUpdate,
                         ::testing::Values(Case{{0.15, 0.0, 0.0}, {0.0, 0.0, 0.0}},
                                           Case{{0.0, 0.0, 0.0}, {0.0, 0.0, 0.035}},
                                           Case{{0.1, -0.08, 0.05}, {0.02, -0.015, 0.03}}));

}  // namespace
}  // namespace qlio::pipeline
