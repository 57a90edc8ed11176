#include "coprocessor/voxel_downsample.hpp"

#include <algorithm>
#include <cmath>
#include <cstdint>

#include "coprocessor/grid_key.hpp"

namespace qlio::coprocessor {
namespace {

using detail::CellKey;

constexpr uint32_t kEmptySlot = UINT32_MAX;

/// The running sum of one voxel's points.
struct VoxelSum {
  CellKey key;
  uint32_t count = 0;
  double x_m = 0.0, y_m = 0.0, z_m = 0.0, t_s = 0.0;
};

/// Voxels in order of their first point, found through an open-addressing (linear probing) table
/// of voxel indices that doubles when half full.
class VoxelTable {
 public:
  explicit VoxelTable(size_t expected_voxels) {
    resize(detail::ceil_log2(std::max<size_t>(2 * expected_voxels, 64)));
  }

  /// The voxel of `key`, created (empty) if new.
  VoxelSum& find_or_add(const CellKey& key) {
    size_t slot = home(key);
    while (slots_[slot] != kEmptySlot) {
      VoxelSum& voxel = voxels_[slots_[slot]];
      if (voxel.key == key) return voxel;
      slot = (slot + 1) & mask_;
    }
    if (2 * (voxels_.size() + 1) > slots_.size()) {
      resize(bits_ + 1);
      return find_or_add(key);
    }
    slots_[slot] = static_cast<uint32_t>(voxels_.size());
    voxels_.push_back({key, 0, 0.0, 0.0, 0.0, 0.0});
    return voxels_.back();
  }

  const std::vector<VoxelSum>& voxels() const { return voxels_; }

 private:
  size_t home(const CellKey& key) const {
    return static_cast<size_t>(detail::hash_cell(key) >> (64 - bits_));
  }

  void resize(int bits) {
    bits_ = bits;
    slots_.assign(size_t{1} << bits, kEmptySlot);
    mask_ = slots_.size() - 1;
    for (uint32_t v = 0; v < voxels_.size(); ++v) {
      size_t slot = home(voxels_[v].key);
      while (slots_[slot] != kEmptySlot) slot = (slot + 1) & mask_;
      slots_[slot] = v;
    }
  }

  int bits_ = 0;
  size_t mask_ = 0;
  std::vector<uint32_t> slots_;
  std::vector<VoxelSum> voxels_;
};

}  // namespace

TimedCloud voxel_downsample(const TimedCloud& cloud, double leaf_m) {
  if (!(leaf_m > 0.0)) return cloud;  // no leaf size: nothing to merge
  const double inv_leaf = 1.0 / leaf_m;
  // A LiDAR scan is far from uniform: a quarter of the points is a generous first guess.
  VoxelTable table(cloud.size() / 4);
  VoxelSum* last = nullptr;  // consecutive points of a scan often share their voxel
  for (const TimedPoint& point : cloud) {
    const Eigen::Vector3d p = point.p_lidar.cast<double>();
    if (!p.allFinite()) continue;
    const CellKey key{detail::floor_to_cell(p.x() * inv_leaf),
                      detail::floor_to_cell(p.y() * inv_leaf),
                      detail::floor_to_cell(p.z() * inv_leaf)};
    if (last == nullptr || !(last->key == key)) last = &table.find_or_add(key);
    ++last->count;
    last->x_m += p.x();
    last->y_m += p.y();
    last->z_m += p.z();
    last->t_s += point.t_rel_end_s;
  }
  TimedCloud out;
  out.reserve(table.voxels().size());
  for (const VoxelSum& voxel : table.voxels()) {
    const double inv_n = 1.0 / voxel.count;
    TimedPoint q;
    q.p_lidar = Eigen::Vector3f(static_cast<float>(voxel.x_m * inv_n),
                                static_cast<float>(voxel.y_m * inv_n),
                                static_cast<float>(voxel.z_m * inv_n));
    q.t_rel_end_s = static_cast<float>(voxel.t_s * inv_n);
    out.push_back(q);
  }
  return out;
}

}  // namespace qlio::coprocessor
