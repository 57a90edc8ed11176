#include "dataset/trajectory_io.hpp"

#include <fmt/format.h>
#include <fmt/ranges.h>

#include <algorithm>
#include <array>
#include <cctype>
#include <charconv>
#include <cmath>
#include <cstdint>
#include <fstream>
#include <optional>
#include <string>
#include <vector>

#include "common/error.hpp"

namespace qlio::dataset {
namespace {

constexpr double kUnitQuaternionTolerance = 1e-3;  // accepted | |q| - 1 |, then normalized
constexpr double kMaxAbsStampSec = 9.0e9;          // keeps t [ns] inside int64
using common::kNsPerSec;
constexpr std::size_t kTumColumns = 8;
constexpr std::size_t kMcdColumns = 9;
constexpr std::string_view kTumColumnNames = "t x y z qx qy qz qw";
constexpr std::string_view kMcdHeader = "num,t,x,y,z,qx,qy,qz,qw";
constexpr std::array<std::string_view, kMcdColumns> kMcdHeaderFields = {"num", "t",  "x",  "y", "z",
                                                                        "qx",  "qy", "qz", "qw"};
constexpr std::array<std::string_view, 7> kPoseFieldNames = {"x", "y", "z", "qx", "qy", "qz", "qw"};

std::string quoted(const std::filesystem::path& path) { return "'" + path.string() + "'"; }

std::string_view trim(std::string_view s) {
  const auto first = s.find_first_not_of(" \t\r");
  if (first == std::string_view::npos) return {};
  return s.substr(first, s.find_last_not_of(" \t\r") - first + 1);
}

/// Splits on commas when the line has any (fields trimmed; empty ones kept), else on whitespace.
std::vector<std::string_view> split_fields(std::string_view line) {
  std::vector<std::string_view> fields;
  if (line.find(',') != std::string_view::npos) {
    for (std::size_t start = 0;;) {
      const auto comma = line.find(',', start);
      fields.push_back(trim(line.substr(start, comma - start)));
      if (comma == std::string_view::npos) break;
      start = comma + 1;
    }
    return fields;
  }
  for (std::size_t start = line.find_first_not_of(" \t"); start != std::string_view::npos;) {
    const auto end = line.find_first_of(" \t", start);
    fields.push_back(line.substr(start, end - start));
    start = line.find_first_not_of(" \t", end);
  }
  return fields;
}

/// The data lines of a text file (blank lines and '#' comments skipped), split into fields.
class DataLineReader {
 public:
  explicit DataLineReader(const std::filesystem::path& path) : path_(path), in_(path) {
    std::error_code ec;
    if (std::filesystem::is_directory(path, ec)) {
      throw common::InputError(quoted(path) + " is a directory, not a trajectory file");
    }
    if (!in_) throw common::InputError("cannot open trajectory file " + quoted(path));
  }

  /// Advances to the next data line; false at the end of the file.
  bool next() {
    while (read_line()) {
      ++line_number_;
      const std::string_view content = trim(std::string_view(line_).substr(0, line_.find('#')));
      if (content.empty()) continue;
      fields_ = split_fields(content);
      return true;
    }
    return false;
  }

  const std::vector<std::string_view>& fields() const { return fields_; }

  /// Throws an InputError "file:line: what".
  [[noreturn]] void fail(const std::string& what) const {
    throw common::InputError(fmt::format("{}:{}: {}", path_.string(), line_number_, what));
  }

 private:
  /// A trajectory line is some 100 bytes; a file with none this short is not a trajectory.
  static constexpr std::size_t kMaxLineBytes = 64 * 1024;

  /// std::getline with a bound, so that a file without newlines (binary, /dev/zero) is refused
  /// instead of read into memory whole.
  bool read_line() {
    line_.clear();
    for (char c = 0; in_.get(c);) {
      if (c == '\n') return true;
      if (line_.size() == kMaxLineBytes) {
        ++line_number_;
        fail(fmt::format("line longer than {} bytes: not a trajectory file", kMaxLineBytes));
      }
      line_.push_back(c);
    }
    if (in_.bad()) fail("read error");
    return !line_.empty();
  }

  std::filesystem::path path_;
  std::ifstream in_;
  std::string line_;
  std::size_t line_number_ = 0;
  std::vector<std::string_view> fields_;  // views into line_
};

std::optional<double> parse_double(std::string_view s) {
  if (!s.empty() && s.front() == '+') s.remove_prefix(1);
  double value = 0.0;
  const auto [end, ec] = std::from_chars(s.data(), s.data() + s.size(), value);
  if (ec != std::errc() || end != s.data() + s.size()) return std::nullopt;
  return value;
}

bool all_digits(std::string_view s) {
  return std::all_of(s.begin(), s.end(), [](char c) { return std::isdigit(c) != 0; });
}

/// Parses a plain decimal `[-]digits[.digits]` [s] exactly to [ns] (rounded after 9 decimals).
std::optional<int64_t> parse_decimal_ns(std::string_view s) {
  const bool negative = !s.empty() && s.front() == '-';
  if (!s.empty() && (s.front() == '-' || s.front() == '+')) s.remove_prefix(1);
  const auto dot = s.find('.');
  const std::string_view int_digits = s.substr(0, dot);
  const std::string_view frac_digits = dot == std::string_view::npos ? "" : s.substr(dot + 1);
  if ((int_digits.empty() && frac_digits.empty()) || !all_digits(int_digits) ||
      !all_digits(frac_digits) || int_digits.size() > 10) {
    return std::nullopt;  // not plain (e.g. an exponent): left to the floating-point path
  }
  int64_t ns = 0;
  for (const char c : int_digits) ns = ns * 10 + (c - '0');
  if (ns > static_cast<int64_t>(kMaxAbsStampSec)) return std::nullopt;
  for (std::size_t k = 0; k < 9; ++k) {
    ns = ns * 10 + (k < frac_digits.size() ? frac_digits[k] - '0' : 0);
  }
  if (frac_digits.size() > 9 && frac_digits[9] >= '5') ++ns;
  return negative ? -ns : ns;
}

common::Stamp parse_stamp(const DataLineReader& reader, std::string_view field) {
  if (const auto ns = parse_decimal_ns(field)) return common::Stamp::from_ns(*ns);
  const auto sec = parse_double(field);
  if (!sec) reader.fail(fmt::format("timestamp t is not a number: '{}'", field));
  if (!std::isfinite(*sec) || std::abs(*sec) > kMaxAbsStampSec) {
    reader.fail(fmt::format("timestamp t is not finite or out of range: '{}'", field));
  }
  return common::Stamp::from_sec(*sec);
}

double parse_finite(const DataLineReader& reader, std::string_view field, std::string_view name) {
  const auto value = parse_double(field);
  if (!value) reader.fail(fmt::format("{} is not a number: '{}'", name, field));
  if (!std::isfinite(*value)) reader.fail(fmt::format("{} is not finite: '{}'", name, field));
  return *value;
}

Eigen::Matrix3d parse_rotation(const DataLineReader& reader, const Eigen::Quaterniond& q) {
  const double norm = q.norm();
  if (std::abs(norm - 1.0) > kUnitQuaternionTolerance) {
    reader.fail(fmt::format(
        "quaternion (qx qy qz qw) = ({} {} {} {}) has norm {:.6f}, not 1 (tolerance {})", q.x(),
        q.y(), q.z(), q.w(), norm, kUnitQuaternionTolerance));
  }
  return q.normalized().toRotationMatrix();
}

std::size_t column_count(TrajectoryFormat format) {
  return format == TrajectoryFormat::kTum ? kTumColumns : kMcdColumns;
}

std::string_view column_names(TrajectoryFormat format) {
  return format == TrajectoryFormat::kTum ? kTumColumnNames : kMcdHeader;
}

common::StampedPose parse_pose(const DataLineReader& reader, TrajectoryFormat format) {
  const auto& fields = reader.fields();
  if (fields.size() != column_count(format)) {
    reader.fail(fmt::format("expected {} columns ({}), got {}", column_count(format),
                            column_names(format), fields.size()));
  }
  const std::size_t t_column = format == TrajectoryFormat::kTum ? 0 : 1;
  if (format == TrajectoryFormat::kMcdCsv) parse_finite(reader, fields[0], "num");
  std::array<double, 7> v{};  // x y z qx qy qz qw
  for (std::size_t k = 0; k < v.size(); ++k) {
    v[k] = parse_finite(reader, fields[t_column + 1 + k], kPoseFieldNames[k]);
  }
  common::StampedPose pose;
  pose.stamp = parse_stamp(reader, fields[t_column]);
  const Eigen::Matrix3d R_world_body = parse_rotation(reader, {v[6], v[3], v[4], v[5]});
  pose.T_world_body = common::make_pose(R_world_body, Eigen::Vector3d(v[0], v[1], v[2]));
  return pose;
}

bool is_header(const std::vector<std::string_view>& fields) {
  return !fields.empty() && !parse_double(fields.front());
}

void check_mcd_header(const DataLineReader& reader) {
  const auto& fields = reader.fields();
  const bool matches =
      std::equal(fields.begin(), fields.end(), kMcdHeaderFields.begin(), kMcdHeaderFields.end(),
                 [](std::string_view a, std::string_view b) {
                   return std::equal(a.begin(), a.end(), b.begin(), b.end(),
                                     [](char x, char y) { return std::tolower(x) == y; });
                 });
  if (!matches) {
    reader.fail(
        fmt::format("unexpected header '{}', expected '{}'", fmt::join(fields, ","), kMcdHeader));
  }
}

TrajectoryFormat detect_format(const DataLineReader& reader) {
  const std::size_t columns = reader.fields().size();
  if (columns == kTumColumns) return TrajectoryFormat::kTum;
  if (columns == kMcdColumns) return TrajectoryFormat::kMcdCsv;
  reader.fail(
      fmt::format("cannot tell the trajectory format: expected {} columns (TUM: {}) or {} (MCD "
                  "csv: {}), got {}",
                  kTumColumns, kTumColumnNames, kMcdColumns, kMcdHeader, columns));
}

void append_pose(const DataLineReader& reader, const common::StampedPose& pose,
                 common::Trajectory& trajectory) {
  if (!trajectory.empty() && pose.stamp == trajectory.back().stamp) {
    reader.fail(fmt::format("duplicate timestamp {} s (same as the previous pose's)",
                            format_stamp(pose.stamp)));
  }
  if (!trajectory.empty() && pose.stamp < trajectory.back().stamp) {
    reader.fail(fmt::format(
        "timestamp {} s is not after the previous pose's {} s (stamps must strictly increase)",
        format_stamp(pose.stamp), format_stamp(trajectory.back().stamp)));
  }
  trajectory.push_back(pose);
}

/// Reads a trajectory in `format`, or in the format the first data line shows if none is given.
common::Trajectory read_poses(const std::filesystem::path& path,
                              std::optional<TrajectoryFormat> format) {
  DataLineReader reader(path);
  common::Trajectory trajectory;
  for (bool first_line = true; reader.next(); first_line = false) {
    if (first_line && !format) format = detect_format(reader);
    if (first_line && *format == TrajectoryFormat::kMcdCsv && is_header(reader.fields())) {
      check_mcd_header(reader);
      continue;
    }
    append_pose(reader, parse_pose(reader, *format), trajectory);
  }
  if (trajectory.empty()) {
    throw common::InputError("trajectory file " + quoted(path) + " contains no poses");
  }
  return trajectory;
}

/// Orientation as a unit quaternion with qw >= 0 (q and -q are the same rotation).
Eigen::Quaterniond canonical_quaternion(const Eigen::Matrix3d& R) {
  Eigen::Quaterniond q(R);
  q.normalize();
  if (q.w() < 0.0) q.coeffs() *= -1.0;
  return q;
}

/// The pose values after t, separated by `sep`, with round-trip precision.
std::string format_pose_values(const Eigen::Isometry3d& T, std::string_view sep) {
  const Eigen::Vector3d& p = T.translation();
  const Eigen::Quaterniond q = canonical_quaternion(T.linear());
  const std::array<double, 7> values = {p.x(), p.y(), p.z(), q.x(), q.y(), q.z(), q.w()};
  return fmt::format("{}", fmt::join(values, sep));
}

template <typename FormatRow>
void write_lines(const std::filesystem::path& path, std::string_view header,
                 const common::Trajectory& trajectory, FormatRow format_row) {
  std::ofstream out(path);
  if (!out) throw common::InputError("cannot open " + quoted(path) + " for writing");
  out << header << '\n';
  for (std::size_t i = 0; i < trajectory.size(); ++i) out << format_row(i, trajectory[i]) << '\n';
  out.flush();
  if (!out) throw common::InputError("error writing trajectory file " + quoted(path));
}

}  // namespace

std::string_view to_string(TrajectoryFormat format) {
  return format == TrajectoryFormat::kTum ? "tum" : "mcd-csv";
}

common::Trajectory read_tum(const std::filesystem::path& path) {
  return read_poses(path, TrajectoryFormat::kTum);
}

common::Trajectory read_mcd_csv(const std::filesystem::path& path) {
  return read_poses(path, TrajectoryFormat::kMcdCsv);
}

common::Trajectory read_trajectory(const std::filesystem::path& path) {
  return read_poses(path, std::nullopt);
}

void write_tum(const std::filesystem::path& path, const common::Trajectory& trajectory) {
  write_lines(path, fmt::format("# {}", kTumColumnNames), trajectory,
              [](std::size_t, const common::StampedPose& pose) {
                return format_stamp(pose.stamp) + " " + format_pose_values(pose.T_world_body, " ");
              });
}

void write_mcd_csv(const std::filesystem::path& path, const common::Trajectory& trajectory) {
  write_lines(path, kMcdHeader, trajectory, [](std::size_t index, const common::StampedPose& pose) {
    return fmt::format("{},{},{}", index, format_stamp(pose.stamp),
                       format_pose_values(pose.T_world_body, ","));
  });
}

std::string format_stamp(common::Stamp stamp) {
  const uint64_t abs_ns = stamp.ns < 0 ? 0 - static_cast<uint64_t>(stamp.ns)  // wraps exactly
                                       : static_cast<uint64_t>(stamp.ns);
  return fmt::format("{}{}.{:09}", stamp.ns < 0 ? "-" : "", abs_ns / kNsPerSec, abs_ns % kNsPerSec);
}

}  // namespace qlio::dataset
