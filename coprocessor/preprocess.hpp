#pragma once

#include "common/sensor_data.hpp"
#include "coprocessor/front_end_types.hpp"

namespace qlio::coprocessor {

/// Which returns of a raw scan enter the front end.
struct PreprocessConfig {
  double blind_m = 0.5;        ///< drop returns closer than this to the sensor [m]
  double max_range_m = 150.0;  ///< drop returns farther than this (det_range) [m]
  int point_filter_num = 1;    ///< keep every N-th valid return (FAST-LIO2's point_filter_num)
};

/// Drops no-return (all-zero), non-finite, blind (|p| < blind_m) and far (|p| > max_range_m)
/// points, keeps every N-th of the rest in storage order (the 1st, N+1-th, ...), and converts the
/// survivors to TimedPoints with t_rel_end_s = (scan.start + offset_ns - scan.end) [s], sorted by
/// time (stable: points of equal time keep their storage order; an already sorted scan is not
/// reordered). Sorting is a radix sort on the integer offsets.
TimedCloud preprocess(const common::LidarScan& scan, const PreprocessConfig& config);

}  // namespace qlio::coprocessor
