#pragma once
// Internal to qlio_coprocessor: integer grid cells and their hash, shared by the voxel filter and
// the local map.

#include <cstdint>

namespace qlio::coprocessor::detail {

/// Integer coordinates of a grid cell.
struct CellKey {
  int32_t x = 0, y = 0, z = 0;
  bool operator==(const CellKey&) const = default;
};

/// Cells farther than this from the origin are clamped onto it (2^30 cells: 200 000 km at 0.2 m).
constexpr double kMaxCellIndex = 1073741824.0;

/// floor(v) as an integer, for |v| < kMaxCellIndex (larger values are clamped; NaN gives 0).
inline int32_t floor_to_cell(double v) {
  if (!(v > -kMaxCellIndex)) v = v != v ? 0.0 : -kMaxCellIndex;
  if (v > kMaxCellIndex) v = kMaxCellIndex;
  const auto i = static_cast<int32_t>(v);  // truncates toward zero
  return i - static_cast<int32_t>(v < static_cast<double>(i));
}

/// A 64-bit hash of a cell: the spatial hash of Teschner et al. (the XOR of the coordinates times
/// three large primes), multiplied by the golden-ratio constant so that the high bits, which
/// index the tables, depend on every coordinate bit.
inline uint64_t hash_cell(const CellKey& k) {
  const uint64_t h = (static_cast<uint64_t>(static_cast<uint32_t>(k.x)) * 73856093ull) ^
                     (static_cast<uint64_t>(static_cast<uint32_t>(k.y)) * 19349669ull) ^
                     (static_cast<uint64_t>(static_cast<uint32_t>(k.z)) * 83492791ull);
  return h * 0x9E3779B97F4A7C15ull;
}

/// The smallest power of two >= n (n >= 1), as a bit count.
inline int ceil_log2(uint64_t n) {
  int bits = 0;
  while ((uint64_t{1} << bits) < n) ++bits;
  return bits;
}

}  // namespace qlio::coprocessor::detail
