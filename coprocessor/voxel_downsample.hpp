#pragma once

#include "coprocessor/front_end_types.hpp"

namespace qlio::coprocessor {

/// Voxel-grid downsampling with cubic leaves of side `leaf_m`, voxels keyed by floor(p / leaf)
/// (evaluated in double as floor(p * (1 / leaf))): each occupied voxel yields the centroid of its
/// points (as PCL's VoxelGrid does). The output is in the order of each voxel's first point, so it
/// is deterministic for a given input. t_rel_end_s of an output point is its voxel's mean.
/// Non-finite points are dropped; leaf_m <= 0 returns the cloud unchanged.
TimedCloud voxel_downsample(const TimedCloud& cloud, double leaf_m);

}  // namespace qlio::coprocessor
