#include "coprocessor/rq_resample.hpp"

#include <algorithm>
#include <cmath>
#include <map>
#include <stdexcept>
#include <unordered_map>

namespace qlio::coprocessor {
namespace {

/// splitmix64 finalizer: a well-mixed 64-bit hash.
uint64_t mix(uint64_t x) {
  x += 0x9e3779b97f4a7c15ULL;
  x = (x ^ (x >> 30)) * 0xbf58476d1ce4e5b9ULL;
  x = (x ^ (x >> 27)) * 0x94d049bb133111ebULL;
  return x ^ (x >> 31);
}

/// The voxel of p on a grid centred on the sensor (the LiDAR origin is a cell centre).
uint64_t voxel_code(const Eigen::Vector3d& p, double voxel_m) {
  const auto cell = [&](double v) {
    return static_cast<uint64_t>(static_cast<int64_t>(std::floor(v / voxel_m + 0.5)) + (1 << 20)) &
           0x1fffff;
  };
  return (cell(p.x()) << 42) | (cell(p.y()) << 21) | cell(p.z());
}

/// Keeps, per voxel, the member with the smallest priority.
std::vector<uint32_t> thin_bucket(const std::vector<uint32_t>& members,
                                  const std::vector<Eigen::Vector3d>& p_lidar, double voxel_m,
                                  uint64_t salt) {
  std::unordered_map<uint64_t, std::pair<uint64_t, uint32_t>> best;  // voxel -> (priority, index)
  best.reserve(members.size());
  for (const uint32_t i : members) {
    const uint64_t priority = mix(salt ^ mix(i));
    const auto [it, inserted] = best.try_emplace(voxel_code(p_lidar[i], voxel_m), priority, i);
    if (!inserted && priority < it->second.first) it->second = {priority, i};
  }
  std::vector<uint32_t> kept;
  kept.reserve(best.size());
  for (const auto& [voxel, pick] : best) kept.push_back(pick.second);
  std::sort(kept.begin(), kept.end());
  return kept;
}

}  // namespace

double rq_voxel_size(const RqResampleConfig& config, double mean_range_m) {
  return std::max(config.ds0_m + config.alpha * mean_range_m,
                  config.min_voxel_factor * config.ds0_m);
}

std::vector<RqBucket> rq_resample(const std::vector<uint32_t>& keys,
                                  const std::vector<Eigen::Vector3d>& p_lidar,
                                  const RqResampleConfig& config, uint32_t scan_id) {
  if (keys.size() != p_lidar.size()) {
    throw std::invalid_argument("rq_resample: keys and points differ in length");
  }
  std::map<uint32_t, std::vector<uint32_t>> by_key;
  for (uint32_t i = 0; i < keys.size(); ++i) by_key[keys[i]].push_back(i);
  std::vector<RqBucket> buckets;
  buckets.reserve(by_key.size());
  const uint64_t scan_salt = mix(config.seed ^ mix(scan_id));
  for (auto& [key, members] : by_key) {
    RqBucket bucket{key, std::move(members)};
    if (config.enabled) {
      double range_sum_m = 0.0;
      for (const uint32_t i : bucket.members) range_sum_m += p_lidar[i].norm();
      const double voxel_m = rq_voxel_size(config, range_sum_m / bucket.members.size());
      bucket.members = thin_bucket(bucket.members, p_lidar, voxel_m, scan_salt ^ mix(key));
    }
    buckets.push_back(std::move(bucket));
  }
  return buckets;
}

}  // namespace qlio::coprocessor
