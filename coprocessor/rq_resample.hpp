#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <vector>

namespace qlio::coprocessor {

/// The rQ-vector based resampling of the paper's Sec. III-B: measurements that share an rQ bucket
/// are downsampled on a voxel grid whose size grows with the bucket's mean range.
struct RqResampleConfig {
  bool enabled = true;
  double ds0_m = 0.4;  ///< ds_0, the preprocessing downsampling leaf [m]
  double alpha = 1.2;  ///< distance penalty coefficient [m/m]
  /// Lower bound of the voxel as a multiple of ds_0 (the authors' code: max(ds_k, 2 ds_0)).
  double min_voxel_factor = 2.0;
  uint64_t seed = 1;  ///< the per-voxel random pick is a hash of (seed, scan, measurement)
};

/// The measurements one bucket keeps, by index into the caller's arrays.
struct RqBucket {
  uint32_t key = 0;
  std::vector<uint32_t> members;
};

/// The voxel size of one bucket: ds_k = ds_0 + alpha * mean |p| (paper eq. for ds_k), at least
/// min_voxel_factor * ds_0.
double rq_voxel_size(const RqResampleConfig& config, double mean_range_m);

/// Groups measurement i (bucket key keys[i], LiDAR-frame point p_lidar[i]) by key and, when
/// enabled, keeps one measurement per ds_k voxel of each bucket: the one whose hash of
/// (seed, scan_id, i) is smallest, so the pick is random but reproducible (the same input and seed
/// give the same picks on every machine). Buckets come sorted by key, members by index. Disabled:
/// every measurement kept, grouped.
std::vector<RqBucket> rq_resample(const std::vector<uint32_t>& keys,
                                  const std::vector<Eigen::Vector3d>& p_lidar,
                                  const RqResampleConfig& config, uint32_t scan_id);

}  // namespace qlio::coprocessor
