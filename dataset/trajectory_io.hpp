#pragma once

#include <filesystem>
#include <string>
#include <string_view>

#include "common/geometry.hpp"

namespace qlio::dataset {

/// Text formats of a stamped trajectory (the pose of the body in the world, T_world_body).
enum class TrajectoryFormat {
  kTum,     ///< `t x y z qx qy qz qw`, space separated, '#' comments (TUM RGB-D, evo "tum")
  kMcdCsv,  ///< MCD ground truth `pose_inW.csv`: `num,t,x,y,z,qx,qy,qz,qw` with a header line
};

std::string_view to_string(TrajectoryFormat format);

// All readers: t in seconds (read exactly to the nanosecond when written as a plain decimal),
// positions in meters, quaternions in x y z w order (normalized if within 1e-3 of unit length).
// Blank lines and '#' comments are skipped; fields may be separated by commas or whitespace.
// Stamps must be strictly increasing. Any problem throws common::InputError naming file:line.

/// Reads a TUM trajectory file.
common::Trajectory read_tum(const std::filesystem::path& path);

/// Reads an MCD ground-truth csv (`num` is ignored); the header line is optional.
common::Trajectory read_mcd_csv(const std::filesystem::path& path);

/// Reads either format, told apart by the first data line: 8 columns is TUM, 9 columns (or the
/// MCD header) is MCD csv; anything else is an error.
common::Trajectory read_trajectory(const std::filesystem::path& path);

/// A stamp as seconds with 9 decimals, exact to the nanosecond ("1644822000.100000000").
std::string format_stamp(common::Stamp stamp);

/// Writes a TUM file: t with 9 decimals, the rest with round-trip precision, qw >= 0.
void write_tum(const std::filesystem::path& path, const common::Trajectory& trajectory);

/// Writes an MCD csv with its header line; num is the pose's index.
void write_mcd_csv(const std::filesystem::path& path, const common::Trajectory& trajectory);

}  // namespace qlio::dataset
