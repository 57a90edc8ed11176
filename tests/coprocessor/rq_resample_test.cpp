#include "coprocessor/rq_resample.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <random>
#include <set>
#include <tuple>

namespace qlio::coprocessor {
namespace {

struct Input {
  std::vector<uint32_t> keys;
  std::vector<Eigen::Vector3d> points;
};

Input random_input(int n, int key_count, uint32_t seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> coord(-30.0, 30.0);
  std::uniform_int_distribution<uint32_t> key(0, key_count - 1);
  Input input;
  for (int i = 0; i < n; ++i) {
    input.keys.push_back(key(rng) * 7);  // sparse keys
    input.points.emplace_back(coord(rng), coord(rng), coord(rng) / 10.0);
  }
  return input;
}

std::tuple<int64_t, int64_t, int64_t> voxel_of(const Eigen::Vector3d& p, double voxel_m) {
  return {static_cast<int64_t>(std::floor(p.x() / voxel_m + 0.5)),
          static_cast<int64_t>(std::floor(p.y() / voxel_m + 0.5)),
          static_cast<int64_t>(std::floor(p.z() / voxel_m + 0.5))};
}

TEST(RqResample, VoxelSizeIsTheAffineRangeLawWithAFloor) {
  RqResampleConfig config;  // ds0 0.4, alpha 1.2, floor 2 ds0
  EXPECT_DOUBLE_EQ(rq_voxel_size(config, 10.0), 0.4 + 12.0);
  EXPECT_DOUBLE_EQ(rq_voxel_size(config, 0.1), 0.8);
}

TEST(RqResample, KeepsExactlyOneMeasurementPerOccupiedVoxelOfEachBucket) {
  const Input input = random_input(5000, 12, 3);
  RqResampleConfig config;
  config.alpha = 0.05;  // voxels of a few metres, so buckets keep several members
  const auto buckets = rq_resample(input.keys, input.points, config, 42);
  std::set<uint32_t> keys_seen;
  for (const auto& bucket : buckets) {
    EXPECT_TRUE(keys_seen.insert(bucket.key).second);
    // Brute-force oracle: the bucket's mean range, its voxel, and its occupied voxels.
    double range_sum = 0.0;
    int n = 0;
    for (uint32_t i = 0; i < input.keys.size(); ++i) {
      if (input.keys[i] == bucket.key) range_sum += input.points[i].norm(), ++n;
    }
    const double voxel_m = 0.4 + 0.05 * range_sum / n;
    std::set<std::tuple<int64_t, int64_t, int64_t>> occupied, kept;
    for (uint32_t i = 0; i < input.keys.size(); ++i) {
      if (input.keys[i] == bucket.key) occupied.insert(voxel_of(input.points[i], voxel_m));
    }
    for (const uint32_t i : bucket.members) {
      EXPECT_EQ(input.keys[i], bucket.key);
      EXPECT_TRUE(kept.insert(voxel_of(input.points[i], voxel_m)).second) << "two in one voxel";
    }
    EXPECT_EQ(kept, occupied);
  }
  EXPECT_EQ(keys_seen.size(), 12u);
  EXPECT_TRUE(std::is_sorted(buckets.begin(), buckets.end(),
                             [](const auto& a, const auto& b) { return a.key < b.key; }));
}

TEST(RqResample, IsReproducibleAndDependsOnTheSeed) {
  const Input input = random_input(3000, 5, 4);
  RqResampleConfig config;
  config.alpha = 0.05;
  const auto a = rq_resample(input.keys, input.points, config, 7);
  const auto b = rq_resample(input.keys, input.points, config, 7);
  config.seed = 2;
  const auto c = rq_resample(input.keys, input.points, config, 7);
  const auto d = rq_resample(input.keys, input.points, RqResampleConfig{.alpha = 0.05}, 8);
  ASSERT_EQ(a.size(), b.size());
  bool differs_seed = false, differs_scan = false;
  for (std::size_t k = 0; k < a.size(); ++k) {
    EXPECT_EQ(a[k].members, b[k].members);
    EXPECT_EQ(a[k].members.size(), c[k].members.size());  // same voxels, other picks
    differs_seed |= a[k].members != c[k].members;
    differs_scan |= a[k].members != d[k].members;
  }
  EXPECT_TRUE(differs_seed);
  EXPECT_TRUE(differs_scan);
}

TEST(RqResample, DisabledGroupsEveryMeasurement) {
  const Input input = random_input(400, 6, 5);
  RqResampleConfig config;
  config.enabled = false;
  std::size_t total = 0;
  for (const auto& bucket : rq_resample(input.keys, input.points, config, 1)) {
    total += bucket.members.size();
    EXPECT_TRUE(std::is_sorted(bucket.members.begin(), bucket.members.end()));
  }
  EXPECT_EQ(total, 400u);
  EXPECT_THROW(rq_resample({1, 2}, {Eigen::Vector3d::Zero()}, config, 1), std::invalid_argument);
}

}  // namespace
}  // namespace qlio::coprocessor
