#include "coprocessor/preprocess.hpp"

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>

namespace qlio::coprocessor {
namespace {

constexpr int kRadixBits = 11;
constexpr uint32_t kRadixBuckets = 1u << kRadixBits;

/// A point's sort key (its offset in the sweep) and where it is in the unsorted cloud.
struct KeyIndex {
  uint32_t key;
  uint32_t index;
};

/// Stable LSD radix sort of (key, index) pairs by key, 11 bits per pass, skipping the passes whose
/// digit is the same for every key.
void radix_sort(std::vector<KeyIndex>& items) {
  uint32_t max_key = 0;
  for (const KeyIndex& item : items) max_key = std::max(max_key, item.key);
  std::vector<KeyIndex> scratch(items.size());
  for (int shift = 0; shift < 32 && (max_key >> shift) != 0; shift += kRadixBits) {
    std::array<uint32_t, kRadixBuckets> count{};
    for (const KeyIndex& item : items) ++count[(item.key >> shift) & (kRadixBuckets - 1)];
    if (*std::max_element(count.begin(), count.end()) == items.size()) continue;
    uint32_t sum = 0;
    for (uint32_t& c : count) {
      const uint32_t n = c;
      c = sum;
      sum += n;
    }
    for (const KeyIndex& item : items)
      scratch[count[(item.key >> shift) & (kRadixBuckets - 1)]++] = item;
    items.swap(scratch);
  }
}

}  // namespace

TimedCloud preprocess(const common::LidarScan& scan, const PreprocessConfig& config) {
  const double blind2_m2 = config.blind_m * config.blind_m;
  const double max2_m2 = config.max_range_m * config.max_range_m;
  const auto step = static_cast<uint32_t>(std::max(config.point_filter_num, 1));
  // Point time relative to the scan end: (start + offset - end), exact in integer nanoseconds.
  const int64_t start_rel_end_ns = scan.start.ns - scan.end.ns;

  std::vector<KeyIndex> keys;
  keys.reserve(scan.points.size() / step + 1);
  uint32_t valid = 0;
  bool sorted = true;
  for (size_t i = 0; i < scan.points.size(); ++i) {
    const common::LidarPoint& point = scan.points[i];
    const Eigen::Vector3d p = point.p_lidar.cast<double>();
    const double range2_m2 = p.squaredNorm();  // NaN and inf fail both comparisons below
    if (!(range2_m2 > 0.0) || !(range2_m2 >= blind2_m2) || !(range2_m2 <= max2_m2)) continue;
    if (valid++ % step != 0) continue;
    sorted = sorted && (keys.empty() || keys.back().key <= point.offset_ns);
    keys.push_back({point.offset_ns, static_cast<uint32_t>(i)});
  }
  if (!sorted) radix_sort(keys);

  TimedCloud cloud(keys.size());
  for (size_t j = 0; j < keys.size(); ++j) {
    cloud[j].p_lidar = scan.points[keys[j].index].p_lidar;
    cloud[j].t_rel_end_s = static_cast<float>(
        static_cast<double>(start_rel_end_ns + static_cast<int64_t>(keys[j].key)) * 1e-9);
  }
  return cloud;
}

}  // namespace qlio::coprocessor
