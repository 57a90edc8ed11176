#include "coprocessor/local_map.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <random>
#include <string>

namespace qlio::coprocessor {
namespace {

std::vector<Eigen::Vector3f> random_points(size_t n, float half_extent_m, uint32_t seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> coord(-half_extent_m, half_extent_m);
  std::vector<Eigen::Vector3f> points(n);
  for (auto& p : points) p = {coord(rng), coord(rng), coord(rng)};
  return points;
}

/// The grid cell of p: round(p / res) per axis (res = 0.5 in these tests, so p / res is exact).
Eigen::Vector3i cell_of(const Eigen::Vector3f& p, double res) {
  const Eigen::Vector3d v = p.cast<double>() / res;
  return {static_cast<int>(std::floor(v.x() + 0.5)), static_cast<int>(std::floor(v.y() + 0.5)),
          static_cast<int>(std::floor(v.z() + 0.5))};
}

bool visited(const Eigen::Vector3i& offset, MapNeighborhood neighborhood) {
  if (offset.cwiseAbs().maxCoeff() > 1) return false;
  const int m = offset.cwiseAbs().sum();
  switch (neighborhood) {
    case MapNeighborhood::kNearby7:
      return m <= 1;
    case MapNeighborhood::kNearby19:
      return m <= 2;
    case MapNeighborhood::kNearby27:
      return true;
  }
  return false;
}

/// The 5 smallest squared distances from q to the points (optionally only those in visited
/// cells), ascending; fewer if there are fewer points.
std::vector<float> smallest_dist2(const std::vector<Eigen::Vector3f>& points,
                                  const Eigen::Vector3f& q, double res,
                                  const MapNeighborhood* neighborhood) {
  std::vector<float> d2;
  const Eigen::Vector3i qc = cell_of(q, res);
  for (const auto& p : points) {
    if (neighborhood && !visited(cell_of(p, res) - qc, *neighborhood)) continue;
    d2.push_back((p - q).squaredNorm());
  }
  const size_t n = std::min<size_t>(5, d2.size());
  std::partial_sort(d2.begin(), d2.begin() + static_cast<std::ptrdiff_t>(n), d2.end());
  d2.resize(n);
  return d2;
}

class LocalMapKnn : public ::testing::TestWithParam<MapNeighborhood> {};

TEST_P(LocalMapKnn, EqualsBruteForceOverTheVisitedCells) {
  LocalMapConfig config;
  config.resolution_m = 0.5;
  config.neighborhood = GetParam();
  LocalMap map(config);
  const std::vector<Eigen::Vector3f> points = random_points(20000, 3.f, 1);
  map.add_points(points);
  EXPECT_EQ(map.point_count(), points.size());
  const std::vector<Eigen::Vector3f> queries = random_points(300, 3.5f, 2);
  int equal_to_global = 0;
  for (const auto& q : queries) {
    const std::vector<float> local = smallest_dist2(points, q, 0.5, &config.neighborhood);
    for (int k : {1, 3, 5}) {
      const Neighbors nb = map.knn(q, k);
      ASSERT_EQ(nb.count, std::min<int>(k, static_cast<int>(local.size())));
      for (int i = 0; i < nb.count; ++i) {
        const auto s = static_cast<size_t>(i);
        ASSERT_EQ(nb.dist2_m2[s], local[s]) << "k " << k << " rank " << i;
        EXPECT_EQ(nb.dist2_m2[s], (nb.points[s] - q).squaredNorm());
      }
    }
    const std::vector<float> global = smallest_dist2(points, q, 0.5, nullptr);
    const Neighbors nb = map.knn(q, 5);
    equal_to_global += std::equal(global.begin(), global.end(), nb.dist2_m2.begin());
  }
  // Dense map (~12 points per cell): the larger the neighbourhood, the more often the true 5
  // nearest lie in the visited cells (measured 172, 278 and 296 of 300 for 7, 19 and 27 cells).
  const int at_least = GetParam() == MapNeighborhood::kNearby7    ? 150
                       : GetParam() == MapNeighborhood::kNearby19 ? 260
                                                                  : 285;
  EXPECT_GE(equal_to_global, at_least);
}

void expect_same_neighbors(const Neighbors& a, const Neighbors& b, const std::string& what) {
  ASSERT_EQ(a.count, b.count) << what;
  for (size_t i = 0; i < static_cast<size_t>(a.count); ++i) {
    EXPECT_EQ(a.dist2_m2[i], b.dist2_m2[i]) << what << " rank " << i;
    EXPECT_EQ(a.points[i], b.points[i]) << what << " rank " << i;
  }
}

TEST_P(LocalMapKnn, BatchEqualsPerQueryKnnIncludingTies) {
  LocalMapConfig config;
  config.resolution_m = 0.5;
  config.neighborhood = GetParam();
  LocalMap map(config);
  // Random points plus a 0.1 m lattice, whose points are often exactly as far from a query
  // (ties must resolve the same way), and queries on and between lattice points.
  std::vector<Eigen::Vector3f> points = random_points(5000, 2.f, 3);
  for (int x = -10; x <= 10; ++x) {
    for (int y = -10; y <= 10; ++y) {
      points.emplace_back(0.1f * static_cast<float>(x), 0.1f * static_cast<float>(y), 0.75f);
    }
  }
  map.add_points(points);
  std::vector<Eigen::Vector3f> queries = random_points(600, 2.5f, 4);
  for (int i = -8; i <= 8; ++i) {
    queries.emplace_back(0.05f * static_cast<float>(i), 0.1f * static_cast<float>(i % 3), 0.75f);
  }
  queries.emplace_back(NAN, 0.f, 0.f);
  queries.emplace_back(50.f, 50.f, 50.f);  // no visited cell
  for (int k : {0, 1, 3, 5, 9}) {
    std::vector<Neighbors> batch(queries.size());
    map.knn_batch(queries, k, batch);
    for (size_t i = 0; i < queries.size(); ++i) {
      expect_same_neighbors(batch[i], map.knn(queries[i], k),
                            "k " + std::to_string(k) + " query " + std::to_string(i));
    }
  }
  std::vector<Neighbors> none;
  map.knn_batch({}, 5, none);  // an empty batch is fine
}

INSTANTIATE_TEST_SUITE_P(Neighborhoods, LocalMapKnn,
                         ::testing::Values(MapNeighborhood::kNearby7, MapNeighborhood::kNearby19,
                                           MapNeighborhood::kNearby27),
                         [](const ::testing::TestParamInfo<MapNeighborhood>& info) {
                           return std::string(info.param == MapNeighborhood::kNearby7 ? "Cells7"
                                              : info.param == MapNeighborhood::kNearby19
                                                  ? "Cells19"
                                                  : "Cells27");
                         });

TEST(LocalMap, KnnEqualsGlobalBruteForceWhenTrueNeighboursAreInVisitedCells) {
  // Queries near map points of a dense map. Whenever the true 5 nearest (over the whole map) lie
  // in the visited cells, the search must return exactly them.
  LocalMap map;
  const std::vector<Eigen::Vector3f> points = random_points(40000, 2.f, 3);
  map.add_points(points);
  std::mt19937 rng(4);
  std::uniform_real_distribution<float> jitter(-0.05f, 0.05f);
  int checked = 0, total = 0;
  for (size_t i = 0; i < points.size(); i += 100, ++total) {
    const Eigen::Vector3f q = points[i] + Eigen::Vector3f(jitter(rng), jitter(rng), jitter(rng));
    // The true 5 nearest by brute force (insertion into a sorted top 5).
    std::array<std::pair<float, Eigen::Vector3f>, 5> all;
    all.fill({std::numeric_limits<float>::infinity(), Eigen::Vector3f::Zero()});
    for (const auto& p : points) {
      const float d2 = (p - q).squaredNorm();
      if (d2 >= all[4].first) continue;
      size_t j = 4;
      for (; j > 0 && all[j - 1].first > d2; --j) all[j] = all[j - 1];
      all[j] = {d2, p};
    }
    const bool inside = std::all_of(all.begin(), all.end(), [&](const auto& e) {
      return visited(cell_of(e.second, 0.5) - cell_of(q, 0.5), MapNeighborhood::kNearby7);
    });
    if (!inside) continue;
    const Neighbors nb = map.knn(q, 5);
    ASSERT_EQ(nb.count, 5);
    for (size_t j = 0; j < 5; ++j) EXPECT_EQ(nb.dist2_m2[j], all[j].first) << i << " " << j;
    ++checked;
  }
  EXPECT_GT(checked, total * 9 / 10);
}

TEST(LocalMap, KnnOnEmptyOrSparseMap) {
  LocalMap map;
  EXPECT_EQ(map.knn(Eigen::Vector3f(1.f, 2.f, 3.f), 5).count, 0);
  map.add_points({Eigen::Vector3f(1.f, 2.f, 3.f), Eigen::Vector3f(1.1f, 2.f, 3.f)});
  const Neighbors nb = map.knn(Eigen::Vector3f(1.f, 2.f, 3.05f), 5);
  ASSERT_EQ(nb.count, 2);
  EXPECT_EQ(nb.points[0], Eigen::Vector3f(1.f, 2.f, 3.f));
  EXPECT_LE(nb.dist2_m2[0], nb.dist2_m2[1]);
  EXPECT_EQ(map.knn(Eigen::Vector3f(1.f, 2.f, 3.05f), 0).count, 0);
  EXPECT_EQ(map.knn(Eigen::Vector3f(1.f, 2.f, 3.05f), 99).count, 2);  // clamped to kMaxNeighbors
  EXPECT_EQ(map.knn(Eigen::Vector3f(10.f, 2.f, 3.f), 5).count, 0) << "far: no visited cell";
  EXPECT_EQ(map.knn(Eigen::Vector3f(NAN, 2.f, 3.f), 5).count, 0);
}

TEST(LocalMap, LruEvictionBoundsVoxelCountAndKeepsRecentCells) {
  LocalMapConfig config;
  config.resolution_m = 1.0;
  config.capacity_voxels = 10;
  LocalMap map(config);
  // One point per cell along x: cells 0..29.
  for (int i = 0; i < 30; ++i) {
    map.add_points({Eigen::Vector3f(static_cast<float>(i), 0.f, 0.f),
                    Eigen::Vector3f(static_cast<float>(i) + 0.1f, 0.f, 0.f)});
    EXPECT_LE(map.voxel_count(), 10u);
  }
  EXPECT_EQ(map.voxel_count(), 10u);
  EXPECT_EQ(map.point_count(), 20u);
  const auto found = [&](int cell) {
    const Neighbors nb = map.knn(Eigen::Vector3f(static_cast<float>(cell), 0.f, 0.f), 1);
    return nb.count == 1 && nb.dist2_m2[0] == 0.f;
  };
  for (int i = 0; i < 20; ++i) EXPECT_FALSE(found(i)) << i;
  for (int i = 20; i < 30; ++i) EXPECT_TRUE(found(i)) << i;
  // Touching cell 20 (inserting into it) makes cell 21 the oldest, evicted next.
  map.add_points({Eigen::Vector3f(20.2f, 0.f, 0.f)});
  map.add_points({Eigen::Vector3f(40.f, 0.f, 0.f)});
  EXPECT_TRUE(found(20));
  EXPECT_FALSE(found(21));
  EXPECT_TRUE(found(22));
  EXPECT_TRUE(found(40));
  EXPECT_EQ(map.voxel_count(), 10u);
  // A cell offered to insert() is touched even when the point is rejected.
  const Eigen::Vector3f again(22.f, 0.f, 0.f);
  EXPECT_EQ(map.insert({again}, {}), 0u);  // exact duplicate: rejected
  map.add_points({Eigen::Vector3f(41.f, 0.f, 0.f)});
  EXPECT_TRUE(found(22));
  EXPECT_FALSE(found(23));
}

TEST(LocalMap, EvictionAtScaleKeepsHashConsistent) {
  // Many evictions through a large table: every cell that should survive is still findable.
  LocalMapConfig config;
  config.resolution_m = 0.5;
  config.capacity_voxels = 2000;
  LocalMap map(config);
  std::mt19937 rng(5);
  std::uniform_real_distribution<float> coord(-40.f, 40.f);
  std::vector<Eigen::Vector3f> inserted;
  for (int batch = 0; batch < 50; ++batch) {
    std::vector<Eigen::Vector3f> points(300);
    for (auto& p : points) p = {coord(rng), coord(rng), coord(rng)};
    map.add_points(points);
    inserted.insert(inserted.end(), points.begin(), points.end());
    ASSERT_LE(map.voxel_count(), 2000u);
  }
  // The last 1500 points (distinct cells almost surely) were added after everything older.
  int found = 0;
  for (size_t i = inserted.size() - 1500; i < inserted.size(); ++i) {
    const Neighbors nb = map.knn(inserted[i], 1);
    found += nb.count == 1 && nb.dist2_m2[0] == 0.f;
  }
  EXPECT_EQ(found, 1500);
  EXPECT_GT(map.memory_bytes(), map.point_count() * sizeof(Eigen::Vector3f));
}

// The voxel-centre rule, f = 0.4, with 0.5 m search cells: box [0.4, 0.8)^3 has centre
// c = (0.6, 0.6, 0.6), and the points used lie in one search cell (or a face neighbour), so the
// 7-cell search sees them.
class LocalMapInsert : public ::testing::Test {
 protected:
  LocalMapInsert() {
    config_.insert_leaf_m = 0.4;
    config_.resolution_m = 0.5;
  }
  /// Adds q, then offers p; true if p was inserted (asserting the search sees q).
  bool offer_after(const Eigen::Vector3f& q, const Eigen::Vector3f& p) {
    LocalMap map(config_);
    map.add_points({q});
    EXPECT_EQ(map.knn(p, 5).count, 1) << "q must be visible from p";
    const size_t inserted = map.insert({p}, {});
    EXPECT_EQ(map.point_count(), 1 + inserted);
    return inserted == 1;
  }
  const Eigen::Vector3f c_{0.6f, 0.6f, 0.6f};
  LocalMapConfig config_;
};

TEST_F(LocalMapInsert, EmptyMapInserts) {
  LocalMap map(config_);
  EXPECT_EQ(map.insert({c_ + Eigen::Vector3f(0.1f, 0.1f, 0.1f)}, {}), 1u);
  EXPECT_EQ(map.point_count(), 1u);
}

TEST_F(LocalMapInsert, NeighbourCloserToCentreBlocks) {
  EXPECT_FALSE(
      offer_after(c_ + Eigen::Vector3f(0.01f, 0.f, 0.f), c_ + Eigen::Vector3f(0.1f, 0.1f, 0.1f)));
  EXPECT_FALSE(
      offer_after(c_ + Eigen::Vector3f(0.1f, 0.1f, 0.1f), c_ + Eigen::Vector3f(0.1f, 0.1f, 0.1f)))
      << "an exact duplicate is blocked";
}

TEST_F(LocalMapInsert, NeighbourFartherFromCentreDoesNotBlock) {
  // |q - c| = 0.21, |p - c| = 0.05.
  EXPECT_TRUE(offer_after(c_ + Eigen::Vector3f(0.12f, 0.12f, -0.12f),
                          c_ + Eigen::Vector3f(0.05f, 0.f, 0.f)));
}

TEST_F(LocalMapInsert, NeighbourOutsideTheBoxDoesNotBlock) {
  // q is 0.21 from c on x (beyond f/2 = 0.2), nearer to c than p (|p - c| = 0.24).
  EXPECT_TRUE(
      offer_after(c_ + Eigen::Vector3f(0.21f, 0.f, 0.f), c_ + Eigen::Vector3f(0.19f, 0.1f, 0.1f)));
  // The same q inside the box (0.19 on x) blocks.
  EXPECT_FALSE(
      offer_after(c_ + Eigen::Vector3f(0.19f, 0.f, 0.f), c_ + Eigen::Vector3f(0.19f, 0.1f, 0.1f)));
}

TEST_F(LocalMapInsert, NegativeCoordinatesUseFloorBoxes) {
  // Box [-0.8, -0.4)^3, centre (-0.6, -0.6, -0.6); truncation would give [-0.4, 0) on every
  // axis instead (centre -0.2), with q outside it.
  EXPECT_FALSE(
      offer_after(Eigen::Vector3f(-0.61f, -0.6f, -0.6f), Eigen::Vector3f(-0.7f, -0.7f, -0.7f)));
}

TEST_F(LocalMapInsert, UsesGivenNeighboursAndSearchesForEmptyEntries) {
  LocalMap map(config_);
  // The given neighbours claim a blocking point that is not in the map: the rule trusts them.
  Neighbors blocking;
  blocking.count = 1;
  blocking.points[0] = c_;
  const Eigen::Vector3f p = c_ + Eigen::Vector3f(0.1f, 0.1f, 0.1f);
  EXPECT_EQ(map.insert({p}, {blocking}), 0u);
  // An empty entry (count 0) means "search now": the map is empty, so it inserts.
  EXPECT_EQ(map.insert({p}, {Neighbors{}}), 1u);
  // Now a second identical offer is blocked by the search, a decision taken per call.
  EXPECT_EQ(map.insert({p}, {}), 0u);
  // Within one call, decisions are taken against the map before the call: both go in.
  LocalMap fresh(config_);
  EXPECT_EQ(fresh.insert({p, p + Eigen::Vector3f(0.01f, 0.f, 0.f)}, {}), 2u);
}

TEST(LocalMap, CopyIsDeepAndMoveTransfers) {
  LocalMap map;
  map.add_points({Eigen::Vector3f(1.f, 1.f, 1.f)});
  LocalMap copy = map;
  copy.add_points({Eigen::Vector3f(5.f, 5.f, 5.f)});
  EXPECT_EQ(map.point_count(), 1u);
  EXPECT_EQ(copy.point_count(), 2u);
  LocalMap moved = std::move(copy);
  EXPECT_EQ(moved.point_count(), 2u);
  EXPECT_EQ(moved.knn(Eigen::Vector3f(5.f, 5.f, 5.f), 1).count, 1);
}

}  // namespace
}  // namespace qlio::coprocessor
