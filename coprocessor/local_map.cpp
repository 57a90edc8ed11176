#include "coprocessor/local_map.hpp"

#include <algorithm>
#include <bit>
#include <cassert>
#include <cmath>
#include <limits>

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
/// knn_batch prefetches the slots of the query this far ahead and the points of the one
/// kPointsAhead ahead; the ring of looked-up queries is a power of two > kSlotAhead.
constexpr size_t kSlotAhead = 8;
constexpr size_t kPointsAhead = 4;
constexpr size_t kLookupRing = 16;
static_assert(kLookupRing > kSlotAhead && (kLookupRing & (kLookupRing - 1)) == 0);
static_assert(kPointsAhead < kSlotAhead);
constexpr size_t kCacheLineBytes = 64;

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

/// The kMaxNeighbors nearest candidates offered so far, closest first, as sort keys: a squared
/// distance's bits (non-negative floats order like their bit patterns) above a 32-bit candidate
/// id that grows in offer order, so that ties keep the earlier offered first. Empty entries are
/// UINT64_MAX. The first k entries are the k nearest for any k <= kMaxNeighbors.
struct TopK {
  std::array<uint64_t, Neighbors::kMaxNeighbors> keys;

  TopK() { keys.fill(UINT64_MAX); }

  static uint64_t key(float d2, uint32_t id) {
    return static_cast<uint64_t>(std::bit_cast<uint32_t>(d2)) << 32 | id;
  }
  static float dist2(uint64_t key) {
    return std::bit_cast<float>(static_cast<uint32_t>(key >> 32));
  }
  static uint32_t id(uint64_t key) { return static_cast<uint32_t>(key); }

  /// Inserts a candidate without branches (a search offers tens of points in random order, so a
  /// branchy insertion mispredicts most of the time). Entry j takes entry j - 1 if that is larger
  /// than the candidate, else the candidate if entry j is larger, else keeps its own; every entry
  /// is compared with the old list, so the points of a cell do not wait on each other long. The
  /// selects are masks, as compilers turn plain ternaries here back into branches.
  void offer(uint64_t candidate) {
    std::array<uint64_t, Neighbors::kMaxNeighbors> larger;  // all ones where keys[j] > candidate
#pragma GCC unroll 8
    for (size_t j = 0; j < keys.size(); ++j) {
      larger[j] = uint64_t{0} - static_cast<uint64_t>(candidate < keys[j]);
    }
#pragma GCC unroll 8
    for (size_t j = keys.size() - 1; j > 0; --j) {
      const uint64_t own = (candidate & larger[j]) | (keys[j] & ~larger[j]);
      keys[j] = (keys[j - 1] & larger[j - 1]) | (own & ~larger[j - 1]);
    }
    keys[0] = (candidate & larger[0]) | (keys[0] & ~larger[0]);
  }
  /// The k-th smallest squared distance (+inf's bits, or NaN's, while fewer were offered).
  float kth_dist2(size_t k) const { return dist2(keys[k - 1]); }
};

/// A candidate id: the visited cell's number (< 32) above the point's index in its cell.
constexpr int kCellIdShift = 27;
static_assert(kNeighborOffsets.size() <= (size_t{1} << (32 - kCellIdShift)));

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

  /// The cells of one query, looked up ahead of its search (knn_batch).
  struct Lookup {
    Eigen::Vector3f q = Eigen::Vector3f::Zero();
    CellKey center;
    bool valid = false;
    std::array<const Slot*, kNeighborOffsets.size()> slots{};
  };

  /// The k nearest points to q among the visited cells around `center` (= key_of(q)); the slot of
  /// visited cell n is slot_of(n) (nullptr for an empty cell), asked only for unpruned cells.
  template <typename SlotOf>
  Neighbors search(const Eigen::Vector3f& q, const CellKey& center, int k, SlotOf&& slot_of) const {
    const auto res_m = static_cast<float>(resolution_m);
    const float half_m = res_m * (0.5f + kPruneMarginCells);
    // q relative to its cell's centre, each coordinate in about [-res/2, res/2].
    const Eigen::Vector3f local = q - Eigen::Vector3f(static_cast<float>(center.x) * res_m,
                                                      static_cast<float>(center.y) * res_m,
                                                      static_cast<float>(center.z) * res_m);
    const auto gap = [&](int o, float l) {
      return o == 0 ? 0.f : std::max(half_m - static_cast<float>(o) * l, 0.f);
    };
    TopK best;
    size_t offered = 0;
    std::array<const Slot*, kNeighborOffsets.size()> seen;
    for (size_t n = 0; n < visited_cells; ++n) {
      const CellKey& o = kNeighborOffsets[n];
      if (offered >= static_cast<size_t>(k)) {
        // Skip the cell when even its nearest face is beyond the current k-th neighbour.
        const float gx = gap(o.x, local.x()), gy = gap(o.y, local.y()), gz = gap(o.z, local.z());
        if (gx * gx + gy * gy + gz * gz >= best.kth_dist2(static_cast<size_t>(k))) continue;
      }
      const Slot* slot = slot_of(n);
      seen[n] = slot;
      if (slot == nullptr) continue;
      // Cells never hold 2^27 points (that would be 1.6 GB), so the ids stay unique.
      const auto cell_id = static_cast<uint32_t>(n) << kCellIdShift;
      for (uint32_t i = 0; i < slot->count; ++i) {
        best.offer(TopK::key((slot->points[i] - q).squaredNorm(), cell_id | i));
      }
      offered += slot->count;
    }
    Neighbors out;
    const auto found = std::min(offered, static_cast<size_t>(k));
    for (size_t j = 0; j < found; ++j) {
      const uint32_t id = TopK::id(best.keys[j]);
      out.points[j] = seen[id >> kCellIdShift]->points[id & ((1u << kCellIdShift) - 1)];
      out.dist2_m2[j] = TopK::dist2(best.keys[j]);
    }
    out.count = static_cast<int>(found);
    return out;
  }

  Neighbors knn(const Eigen::Vector3f& q, int k) const {
    k = std::clamp(k, 0, Neighbors::kMaxNeighbors);
    if (k == 0 || !q.allFinite()) return Neighbors{};
    const CellKey center = key_of(q);
    return search(q, center, k, [&](size_t n) {
      const CellKey& o = kNeighborOffsets[n];
      return find(CellKey{center.x + o.x, center.y + o.y, center.z + o.z});
    });
  }

  /// Stage 1 of knn_batch: the query's cells, and a prefetch of their home slots.
  void prefetch_slots(const Eigen::Vector3f& q, Lookup& lookup) const {
    lookup.valid = q.allFinite();
    if (!lookup.valid) return;
    lookup.q = q;
    lookup.center = key_of(q);
    for (size_t n = 0; n < visited_cells; ++n) {
      const CellKey& o = kNeighborOffsets[n];
      const CellKey key{lookup.center.x + o.x, lookup.center.y + o.y, lookup.center.z + o.z};
      __builtin_prefetch(&slots[home(key)]);
    }
  }

  /// Stage 2 of knn_batch: the query's slots (now likely cached), and a prefetch of their points.
  void prefetch_points(Lookup& lookup) const {
    if (!lookup.valid) return;
    for (size_t n = 0; n < visited_cells; ++n) {
      const CellKey& o = kNeighborOffsets[n];
      const Slot* slot =
          find(CellKey{lookup.center.x + o.x, lookup.center.y + o.y, lookup.center.z + o.z});
      lookup.slots[n] = slot;
      if (slot == nullptr || slot->count == 0) continue;
      const char* begin = reinterpret_cast<const char*>(slot->points);
      const char* last = reinterpret_cast<const char*>(slot->points + slot->count) - 1;
      for (const char* line = begin; line <= last; line += kCacheLineBytes) {
        __builtin_prefetch(line);
      }
      __builtin_prefetch(last);
    }
  }

  void knn_batch(std::span<const Eigen::Vector3f> q, int k, std::span<Neighbors> out) const {
    k = std::clamp(k, 0, Neighbors::kMaxNeighbors);
    const size_t n = q.size();
    if (k == 0) {
      std::fill_n(out.begin(), n, Neighbors{});
      return;
    }
    // Query i + kSlotAhead has its slots prefetched and i + kPointsAhead its points, while i is
    // searched (the ring holds the kSlotAhead + 1 queries in flight).
    std::array<Lookup, kLookupRing> ring;
    const auto at = [&](size_t i) -> Lookup& { return ring[i & (kLookupRing - 1)]; };
    for (size_t i = 0; i < std::min(n, kSlotAhead); ++i) prefetch_slots(q[i], at(i));
    for (size_t i = 0; i < std::min(n, kPointsAhead); ++i) prefetch_points(at(i));
    for (size_t i = 0; i < n; ++i) {
      if (i + kSlotAhead < n) prefetch_slots(q[i + kSlotAhead], at(i + kSlotAhead));
      if (i + kPointsAhead < n) prefetch_points(at(i + kPointsAhead));
      const Lookup& lookup = at(i);
      out[i] = lookup.valid
                   ? search(lookup.q, lookup.center, k, [&](size_t c) { return lookup.slots[c]; })
                   : Neighbors{};
    }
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

void LocalMap::knn_batch(std::span<const Eigen::Vector3f> q_world, int k,
                         std::span<Neighbors> out) const {
  assert(out.size() >= q_world.size());
  impl_->knn_batch(q_world, k, out);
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
