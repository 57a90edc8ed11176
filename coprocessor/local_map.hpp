#pragma once

#include <Eigen/Core>
#include <array>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <span>
#include <vector>

namespace qlio::coprocessor {

/// Which grid cells around the query's cell a k-NN search visits.
enum class MapNeighborhood { kNearby7, kNearby19, kNearby27 };

/// The incremental local map (iVox-style: a hash of voxels keyed by round(p / resolution), i.e.
/// floor(p / resolution + 0.5) per axis, so cell c covers [(c - 0.5) res, (c + 0.5) res); each a
/// short point list; least-recently-used voxels are evicted beyond `capacity_voxels`, so memory
/// stays bounded as the vehicle moves).
struct LocalMapConfig {
  double resolution_m = 0.5;                ///< hash grid cell size [m] (> 0)
  double insert_leaf_m = 0.4;               ///< map downsampling box f [m] (voxel-centre rule)
  std::size_t capacity_voxels = 1'000'000;  ///< LRU bound on the number of cells (>= 1)
  MapNeighborhood neighborhood = MapNeighborhood::kNearby7;
};

/// At most kMaxNeighbors nearest points, closest first.
struct Neighbors {
  static constexpr int kMaxNeighbors = 5;
  std::array<Eigen::Vector3f, kMaxNeighbors> points;
  std::array<float, kMaxNeighbors> dist2_m2{};
  int count = 0;
};

/// Not thread-safe for writers; concurrent const calls (knn) are safe.
class LocalMap {
 public:
  explicit LocalMap(const LocalMapConfig& config = {});
  ~LocalMap();
  LocalMap(const LocalMap& other);  ///< deep copy
  LocalMap& operator=(const LocalMap& other);
  LocalMap(LocalMap&& other) noexcept;
  LocalMap& operator=(LocalMap&& other) noexcept;

  /// The k (<= Neighbors::kMaxNeighbors) nearest map points to q among the visited cells (the
  /// query's cell and its 6 face, 12 edge and 8 corner neighbours per `neighborhood`), closest
  /// first. Fewer than k when the visited cells hold fewer points. Does not touch the LRU.
  Neighbors knn(const Eigen::Vector3f& q_world, int k) const;

  /// knn(q_world[i], k) into out[i] for every query (out.size() >= q_world.size()), with exactly
  /// the same results. Faster for a run of spatially coherent queries (e.g. in Z-order): the
  /// cells of the next queries are looked up and prefetched while the current one is searched,
  /// so that their cache misses overlap.
  void knn_batch(std::span<const Eigen::Vector3f> q_world, int k, std::span<Neighbors> out) const;

  /// Adds points unconditionally (the first scan). Non-finite points are ignored.
  void add_points(const std::vector<Eigen::Vector3f>& p_world);

  /// Map insertion with the voxel-centre rule (FAST-LIO2 map incremental): for each point with
  /// centre c = (floor(p / f) + 0.5) f, insert if no neighbour lies within f/2 of c on every axis;
  /// otherwise skip it when a neighbour (inside that box) is already as close or closer to c than
  /// the point. `neighbors[i]` are point i's nearest map points (e.g. from the last association);
  /// an entry with count == 0 (default-constructed), or a missing entry when `neighbors` is
  /// shorter than `p_world`, means "search them now" (kMaxNeighbors nearest). All decisions are
  /// taken against the map as it was before the call, then the accepted points are added. The
  /// cell of every point offered is touched (LRU), inserted or not. Returns the number inserted.
  std::size_t insert(const std::vector<Eigen::Vector3f>& p_world,
                     const std::vector<Neighbors>& neighbors);

  std::size_t point_count() const;
  std::size_t voxel_count() const;
  /// Approximate heap bytes held by the map.
  std::size_t memory_bytes() const;
  const LocalMapConfig& config() const { return config_; }

 private:
  struct Impl;
  LocalMapConfig config_;
  // Implementation detail owned by the .cpp (open-addressing hash grid + LRU list).
  std::unique_ptr<Impl> impl_;
};

}  // namespace qlio::coprocessor
