#include "coprocessor/voxel_downsample.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <map>
#include <random>
#include <tuple>

namespace qlio::coprocessor {
namespace {

using Key = std::tuple<int64_t, int64_t, int64_t>;

struct Sum {
  Eigen::Vector3d p = Eigen::Vector3d::Zero();
  double t = 0.0;
  int n = 0;
};

/// The reference: std::map from floor(p / leaf) to the running sum.
std::map<Key, Sum> brute_force(const TimedCloud& cloud, double leaf_m) {
  std::map<Key, Sum> voxels;
  const double inv = 1.0 / leaf_m;
  for (const TimedPoint& q : cloud) {
    const Eigen::Vector3d p = q.p_lidar.cast<double>();
    const Key key{static_cast<int64_t>(std::floor(p.x() * inv)),
                  static_cast<int64_t>(std::floor(p.y() * inv)),
                  static_cast<int64_t>(std::floor(p.z() * inv))};
    Sum& s = voxels[key];
    s.p += p;
    s.t += q.t_rel_end_s;
    ++s.n;
  }
  return voxels;
}

Key key_of(const Eigen::Vector3f& p, double leaf_m) {
  const Eigen::Vector3d v = p.cast<double>() * (1.0 / leaf_m);  // as the filter computes it
  return {static_cast<int64_t>(std::floor(v.x())), static_cast<int64_t>(std::floor(v.y())),
          static_cast<int64_t>(std::floor(v.z()))};
}

TimedCloud random_cloud(size_t n, double half_extent_m, uint32_t seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> coord(static_cast<float>(-half_extent_m),
                                              static_cast<float>(half_extent_m));
  std::uniform_real_distribution<float> time(-0.1f, 0.f);
  TimedCloud cloud(n);
  for (TimedPoint& p : cloud) {
    p.p_lidar = {coord(rng), coord(rng), coord(rng)};
    p.t_rel_end_s = time(rng);
  }
  return cloud;
}

void expect_matches_brute_force(const TimedCloud& cloud, double leaf_m) {
  const std::map<Key, Sum> expected = brute_force(cloud, leaf_m);
  const TimedCloud out = voxel_downsample(cloud, leaf_m);
  ASSERT_EQ(out.size(), expected.size());
  std::map<Key, int> seen;
  for (const TimedPoint& q : out) {
    // A centroid lies in its own voxel (the voxel is convex), so its key names it.
    const Key key = key_of(q.p_lidar, leaf_m);
    auto it = expected.find(key);
    ASSERT_NE(it, expected.end());
    ASSERT_EQ(++seen[key], 1) << "voxel output twice";
    const Sum& s = it->second;
    const Eigen::Vector3d centroid = s.p / s.n;
    EXPECT_LT((q.p_lidar.cast<double>() - centroid).norm(), 1e-5);
    EXPECT_NEAR(q.t_rel_end_s, s.t / s.n, 1e-7);
  }
}

TEST(VoxelDownsample, CentroidsMatchBruteForceOnRandomClouds) {
  expect_matches_brute_force(random_cloud(5000, 3.0, 1), 0.4);     // ~8 points per voxel
  expect_matches_brute_force(random_cloud(20000, 50.0, 2), 0.2);   // mostly single points
  expect_matches_brute_force(random_cloud(30000, 10.0, 3), 1.0);   // dense, negative coords
  expect_matches_brute_force(random_cloud(3000, 1000.0, 4), 0.4);  // far from the origin
}

TEST(VoxelDownsample, ClusteredCloudMatchesBruteForce) {
  // Points in runs that share voxels (as consecutive LiDAR returns do), around voxel borders.
  std::mt19937 rng(7);
  std::normal_distribution<float> jitter(0.f, 0.05f);
  TimedCloud cloud;
  for (int cluster = 0; cluster < 500; ++cluster) {
    const Eigen::Vector3f c(0.4f * static_cast<float>(cluster % 17 - 8),
                            0.4f * static_cast<float>(cluster / 17 % 9 - 4), 0.1f * cluster);
    for (int i = 0; i < 20; ++i) {
      cloud.push_back({c + Eigen::Vector3f(jitter(rng), jitter(rng), jitter(rng)), -0.001f * i});
    }
  }
  expect_matches_brute_force(cloud, 0.4);
}

TEST(VoxelDownsample, OutputIsDeterministicAndInFirstSeenOrder) {
  const TimedCloud cloud = random_cloud(10000, 4.0, 11);
  const TimedCloud a = voxel_downsample(cloud, 0.5), b = voxel_downsample(cloud, 0.5);
  ASSERT_EQ(a.size(), b.size());
  for (size_t i = 0; i < a.size(); ++i) {
    EXPECT_EQ(a[i].p_lidar, b[i].p_lidar);
    EXPECT_EQ(a[i].t_rel_end_s, b[i].t_rel_end_s);
  }
  // Voxels come out in the order of their first point.
  std::map<Key, size_t> first_seen;
  for (size_t i = 0; i < cloud.size(); ++i) first_seen.emplace(key_of(cloud[i].p_lidar, 0.5), i);
  for (size_t i = 1; i < a.size(); ++i) {
    EXPECT_LT(first_seen.at(key_of(a[i - 1].p_lidar, 0.5)),
              first_seen.at(key_of(a[i].p_lidar, 0.5)));
  }
}

TEST(VoxelDownsample, EdgeCases) {
  EXPECT_TRUE(voxel_downsample({}, 0.4).empty());
  const TimedCloud one = {{Eigen::Vector3f(1.f, 2.f, 3.f), -0.05f}};
  const TimedCloud out = voxel_downsample(one, 0.4);
  ASSERT_EQ(out.size(), 1u);
  EXPECT_EQ(out[0].p_lidar, one[0].p_lidar);
  EXPECT_EQ(out[0].t_rel_end_s, -0.05f);
  // Two points on either side of a voxel border stay apart; two in one voxel merge.
  const TimedCloud two = {{Eigen::Vector3f(0.39f, 0.f, 0.f), 0.f},
                          {Eigen::Vector3f(0.41f, 0.f, 0.f), 0.f},
                          {Eigen::Vector3f(0.45f, 0.1f, 0.f), 0.f}};
  EXPECT_EQ(voxel_downsample(two, 0.4).size(), 2u);
  // No leaf: unchanged.
  EXPECT_EQ(voxel_downsample(two, 0.0).size(), 3u);
}

}  // namespace
}  // namespace qlio::coprocessor
