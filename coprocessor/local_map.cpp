#include "coprocessor/local_map.hpp"

#include <algorithm>
#include <cmath>

#include "coprocessor/grid_key.hpp"

namespace qlio::coprocessor {
namespace {

using detail::CellKey;

constexpr uint32_t kNone = UINT32_MAX;
constexpr int kInitialTableBits = 10;
/// The box-distance pruning of a cell is widened by this fraction of a cell, so that float rounding
/// can never prune a point that the plain distance test would have kept.
constexpr float kPruneMarginCells = 1e-3f;
/// Slack of the voxel-centre box test, so that a point on its own box's face still counts as in
/// the box after rounding (an exact duplicate must be blocked by itself).
constexpr double kBoxTolerance_m = 1e-6;

/// One hash table slot: a cell key, the index of its cell (kNone when the slot is free), and a
/// view of the cell's points, so that a search reads the slot and then the points directly.
struct Slot {
  CellKey key;
  uint32_t cell = kNone;
  uint32_t count = 0;
  const Eigen::Vector3f* points = nullptr;
};

/// One grid cell: its points and its place in the least-recently-used list.
struct Cell {
  CellKey key;
  uint32_t newer = kNone, older = kNone;
  std::vector<Eigen::Vector3f> points;
};

/// Neighbour cell offsets: the cell itself, then its 6 faces, 12 edges and 8 corners, so that a
/// search fills its k best from the nearest cells first and prunes the rest.
constexpr std::array<CellKey, 27> kNeighborOffsets = [] {
  std::array<CellKey, 27> offsets{};
  int n = 0;
  for (int manhattan = 0; manhattan <= 3; ++manhattan) {
    for (int x = -1; x <= 1; ++x) {
      for (int y = -1; y <= 1; ++y) {
        for (int z = -1; z <= 1; ++z) {
          const int m = (x != 0) + (y != 0) + (z != 0);
          if (m == manhattan) offsets[static_cast<size_t>(n++)] = CellKey{x, y, z};
        }
      }
    }
  }
  return offsets;
}();

size_t neighborhood_size(MapNeighborhood neighborhood) {
  switch (neighborhood) {
    case MapNeighborhood::kNearby7:
      return 7;
    case MapNeighborhood::kNearby19:
      return 19;
    case MapNeighborhood::kNearby27:
      return 27;
  }
  return 7;
}

/// Adds one candidate to a sorted k-best list (k = capacity of the search).
inline void offer(Neighbors& out, int k, const Eigen::Vector3f& p, float d2) {
  int j;
  if (out.count < k) {
    j = out.count++;
  } else if (d2 < out.dist2_m2[static_cast<size_t>(k - 1)]) {
    j = k - 1;
  } else {
    return;
  }
  for (; j > 0 && out.dist2_m2[static_cast<size_t>(j - 1)] > d2; --j) {
    out.dist2_m2[static_cast<size_t>(j)] = out.dist2_m2[static_cast<size_t>(j - 1)];
    out.points[static_cast<size_t>(j)] = out.points[static_cast<size_t>(j - 1)];
  }
  out.dist2_m2[static_cast<size_t>(j)] = d2;
  out.points[static_cast<size_t>(j)] = p;
}

/// The voxel-centre rule: false when a neighbour inside p's box of side f (centre
/// c = (floor(p / f) + 0.5) f) is at least as close to c as p is.
bool should_insert(const Eigen::Vector3f& p, const Neighbors& neighbors, double leaf_m) {
  if (!(leaf_m > 0.0)) return true;
  const Eigen::Vector3d p_d = p.cast<double>();
  const double inv_leaf = 1.0 / leaf_m, half_m = 0.5 * leaf_m;
  const Eigen::Vector3d c((detail::floor_to_cell(p_d.x() * inv_leaf) + 0.5) * leaf_m,
                          (detail::floor_to_cell(p_d.y() * inv_leaf) + 0.5) * leaf_m,
                          (detail::floor_to_cell(p_d.z() * inv_leaf) + 0.5) * leaf_m);
  const double p_to_c2 = (p_d - c).squaredNorm();
  for (int i = 0; i < neighbors.count; ++i) {
    const Eigen::Vector3d q_to_c = neighbors.points[static_cast<size_t>(i)].cast<double>() - c;
    if (q_to_c.cwiseAbs().maxCoeff() > half_m + kBoxTolerance_m) continue;  // not in the box
    if (q_to_c.squaredNorm() <= p_to_c2) return false;
  }
  return true;
}

}  // namespace

struct LocalMap::Impl {
  explicit Impl(const LocalMapConfig& config)
      : resolution_m(config.resolution_m),
        inv_resolution(1.0 / config.resolution_m),
        capacity(std::max<size_t>(config.capacity_voxels, 1)),
        visited_cells(neighborhood_size(config.neighborhood)) {
    reset_table(kInitialTableBits);
  }

  /// Member-wise copy, for clone() only: the copied slots still view the original's points.
  Impl(const Impl& other) = default;

  /// A deep copy whose slots view its own cells' points.
  static std::unique_ptr<Impl> clone(const Impl& other) {
    auto copy = std::make_unique<Impl>(other);
    for (Slot& slot : copy->slots) {
      if (slot.cell != kNone) slot.points = copy->cells[slot.cell].points.data();
    }
    return copy;
  }

  CellKey key_of(const Eigen::Vector3f& p) const {
    return {detail::floor_to_cell(static_cast<double>(p.x()) * inv_resolution + 0.5),
            detail::floor_to_cell(static_cast<double>(p.y()) * inv_resolution + 0.5),
            detail::floor_to_cell(static_cast<double>(p.z()) * inv_resolution + 0.5)};
  }

  size_t home(const CellKey& key) const {
    return static_cast<size_t>(detail::hash_cell(key) >> (64 - table_bits));
  }

  /// The slot holding `key`, or nullptr.
  const Slot* find(const CellKey& key) const {
    for (size_t s = home(key);; s = (s + 1) & mask) {
      const Slot& slot = slots[s];
      if (slot.cell == kNone) return nullptr;
      if (slot.key == key) return &slot;
    }
  }

  void reset_table(int bits) {
    table_bits = bits;
    slots.assign(size_t{1} << bits, Slot{});
    mask = slots.size() - 1;
  }

  void grow_table() {
    std::vector<Slot> old;
    old.swap(slots);
    reset_table(table_bits + 1);
    for (const Slot& slot : old) {
      if (slot.cell == kNone) continue;
      size_t s = home(slot.key);
      while (slots[s].cell != kNone) s = (s + 1) & mask;
      slots[s] = slot;
    }
  }

  /// Removes a key with backward-shift deletion (linear probing keeps no tombstones).
  void erase_key(const CellKey& key) {
    size_t hole = home(key);
    while (!(slots[hole].key == key) || slots[hole].cell == kNone) hole = (hole + 1) & mask;
    for (size_t s = (hole + 1) & mask; slots[s].cell != kNone; s = (s + 1) & mask) {
      const size_t h = home(slots[s].key);
      // The entry at s may move into the hole unless its home lies cyclically in (hole, s].
      const bool stays = hole <= s ? (hole < h && h <= s) : (hole < h || h <= s);
      if (stays) continue;
      slots[hole] = slots[s];
      hole = s;
    }
    slots[hole] = Slot{};
  }

  void unlink(uint32_t c) {
    Cell& cell = cells[c];
    if (cell.newer != kNone)
      cells[cell.newer].older = cell.older;
    else
      newest = cell.older;
    if (cell.older != kNone)
      cells[cell.older].newer = cell.newer;
    else
      oldest = cell.newer;
    cell.newer = cell.older = kNone;
  }

  void link_newest(uint32_t c) {
    cells[c].older = newest;
    cells[c].newer = kNone;
    if (newest != kNone) cells[newest].newer = c;
    newest = c;
    if (oldest == kNone) oldest = c;
  }

  void touch(uint32_t c) {
    if (newest == c) return;
    unlink(c);
    link_newest(c);
  }

  void evict_oldest() {
    const uint32_t c = oldest;
    unlink(c);
    erase_key(cells[c].key);
    point_count -= cells[c].points.size();
    point_capacity -= cells[c].points.capacity();
    std::vector<Eigen::Vector3f>().swap(cells[c].points);
    free_cells.push_back(c);
    --voxel_count;
  }

  /// The slot of `key`, its cell created if new (evicting the least recently used one beyond
  /// capacity), and marked most recently used. Valid until the next insertion or eviction.
  Slot& find_or_create(const CellKey& key) {
    if (const Slot* found = find(key)) {
      touch(found->cell);
      return slots[static_cast<size_t>(found - slots.data())];
    }
    uint32_t c;
    if (voxel_count >= capacity) evict_oldest();
    if (2 * (voxel_count + 1) > slots.size()) grow_table();
    if (free_cells.empty()) {
      c = static_cast<uint32_t>(cells.size());
      cells.emplace_back();
    } else {
      c = free_cells.back();
      free_cells.pop_back();
    }
    cells[c].key = key;
    size_t s = home(key);
    while (slots[s].cell != kNone) s = (s + 1) & mask;
    slots[s] = Slot{key, c, 0, nullptr};
    link_newest(c);
    ++voxel_count;
    return slots[s];
  }

  void add(const Eigen::Vector3f& p) {
    Slot& slot = find_or_create(key_of(p));
    std::vector<Eigen::Vector3f>& points = cells[slot.cell].points;
    const size_t before = points.capacity();
    points.push_back(p);
    point_capacity += points.capacity() - before;
    ++point_count;
    slot.points = points.data();
    slot.count = static_cast<uint32_t>(points.size());
  }

  Neighbors knn(const Eigen::Vector3f& q, int k) const {
    Neighbors out;
    k = std::clamp(k, 0, Neighbors::kMaxNeighbors);
    if (k == 0 || !q.allFinite()) return out;
    const CellKey center = key_of(q);
    const auto res_m = static_cast<float>(resolution_m);
    const float half_m = res_m * (0.5f + kPruneMarginCells);
    // q relative to its cell's centre, each coordinate in about [-res/2, res/2].
    const Eigen::Vector3f local = q - Eigen::Vector3f(static_cast<float>(center.x) * res_m,
                                                      static_cast<float>(center.y) * res_m,
                                                      static_cast<float>(center.z) * res_m);
    const auto gap = [&](int o, float l) {
      return o == 0 ? 0.f : std::max(half_m - static_cast<float>(o) * l, 0.f);
    };
    for (size_t n = 0; n < visited_cells; ++n) {
      const CellKey& o = kNeighborOffsets[n];
      if (out.count == k) {
        // Skip the cell when even its nearest face is beyond the current k-th neighbour.
        const float gx = gap(o.x, local.x()), gy = gap(o.y, local.y()), gz = gap(o.z, local.z());
        if (gx * gx + gy * gy + gz * gz >= out.dist2_m2[static_cast<size_t>(k - 1)]) continue;
      }
      const Slot* slot = find(CellKey{center.x + o.x, center.y + o.y, center.z + o.z});
      if (slot == nullptr) continue;
      for (uint32_t i = 0; i < slot->count; ++i) {
        const Eigen::Vector3f& p = slot->points[i];
        offer(out, k, p, (p - q).squaredNorm());
      }
    }
    return out;
  }

  double resolution_m;
  double inv_resolution;
  size_t capacity;
  size_t visited_cells;
  int table_bits = 0;
  size_t mask = 0;
  std::vector<Slot> slots;
  std::vector<Cell> cells;
  std::vector<uint32_t> free_cells;
  uint32_t newest = kNone, oldest = kNone;
  size_t voxel_count = 0, point_count = 0, point_capacity = 0;
};

LocalMap::LocalMap(const LocalMapConfig& config)
    : config_(config), impl_(std::make_unique<Impl>(config)) {}

LocalMap::~LocalMap() = default;
LocalMap::LocalMap(const LocalMap& other)
    : config_(other.config_), impl_(Impl::clone(*other.impl_)) {}
LocalMap& LocalMap::operator=(const LocalMap& other) {
  if (this != &other) {
    config_ = other.config_;
    impl_ = Impl::clone(*other.impl_);
  }
  return *this;
}
LocalMap::LocalMap(LocalMap&& other) noexcept = default;
LocalMap& LocalMap::operator=(LocalMap&& other) noexcept = default;

Neighbors LocalMap::knn(const Eigen::Vector3f& q_world, int k) const {
  return impl_->knn(q_world, k);
}

void LocalMap::add_points(const std::vector<Eigen::Vector3f>& p_world) {
  for (const Eigen::Vector3f& p : p_world) {
    if (p.allFinite()) impl_->add(p);
  }
}

std::size_t LocalMap::insert(const std::vector<Eigen::Vector3f>& p_world,
                             const std::vector<Neighbors>& neighbors) {
  // Decide every point against the map as it is, then add the accepted ones.
  std::vector<uint8_t> accepted(p_world.size(), 0);
  for (size_t i = 0; i < p_world.size(); ++i) {
    const Eigen::Vector3f& p = p_world[i];
    if (!p.allFinite()) continue;
    const bool given = i < neighbors.size() && neighbors[i].count > 0;
    const Neighbors searched = given ? Neighbors{} : impl_->knn(p, Neighbors::kMaxNeighbors);
    accepted[i] = should_insert(p, given ? neighbors[i] : searched, config_.insert_leaf_m);
  }
  size_t inserted = 0;
  for (size_t i = 0; i < p_world.size(); ++i) {
    const Eigen::Vector3f& p = p_world[i];
    if (accepted[i]) {
      impl_->add(p);
      ++inserted;
    } else if (p.allFinite()) {
      // Still in view: keep its cell from being evicted.
      if (const Slot* slot = impl_->find(impl_->key_of(p))) impl_->touch(slot->cell);
    }
  }
  return inserted;
}

std::size_t LocalMap::point_count() const { return impl_->point_count; }

std::size_t LocalMap::voxel_count() const { return impl_->voxel_count; }

std::size_t LocalMap::memory_bytes() const {
  return sizeof(Impl) + impl_->slots.capacity() * sizeof(Slot) +
         impl_->cells.capacity() * sizeof(Cell) + impl_->free_cells.capacity() * sizeof(uint32_t) +
         impl_->point_capacity * sizeof(Eigen::Vector3f);
}

}  // namespace qlio::coprocessor
