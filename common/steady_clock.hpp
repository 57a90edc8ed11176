#pragma once

#include <chrono>

namespace qlio::common {

/// Seconds on the monotonic (steady) clock: the real-time drivers' and tests' time base. The
/// sans-IO cores never read it; they are given times.
inline double steady_now_s() {
  return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count();
}

}  // namespace qlio::common
