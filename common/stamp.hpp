#pragma once

#include <cmath>
#include <compare>
#include <cstdint>

namespace qlio::common {

/// Nanoseconds in a second: Stamp's unit.
inline constexpr int64_t kNsPerSec = 1'000'000'000;

/// A point in time on the sensors' clock, in integer nanoseconds (ROS time since the epoch).
struct Stamp {
  int64_t ns = 0;

  static constexpr Stamp from_ns(int64_t ns) { return Stamp{ns}; }
  static Stamp from_sec(double sec) { return Stamp{static_cast<int64_t>(std::llround(sec * 1e9))}; }
  constexpr double sec() const { return static_cast<double>(ns) * 1e-9; }

  /// Seconds from `other` to this stamp (positive when this is later).
  constexpr double sec_since(Stamp other) const {
    return static_cast<double>(ns - other.ns) * 1e-9;
  }
  constexpr Stamp plus_ns(int64_t dt_ns) const { return Stamp{ns + dt_ns}; }

  constexpr auto operator<=>(const Stamp&) const = default;
};

}  // namespace qlio::common
