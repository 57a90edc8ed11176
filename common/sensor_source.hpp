#pragma once

#include <optional>
#include <string>

#include "common/sensor_data.hpp"

namespace qlio::common {

/// A stream of sensor data in time order (by `available_at`). Sources stream: they never hold
/// the whole sequence in memory. A source that meets bad input throws `InputError` naming it.
class SensorSource {
 public:
  virtual ~SensorSource() = default;

  /// The next event, or nullopt at the end of the data.
  virtual std::optional<SensorEvent> next() = 0;

  /// A one-line description for logs ("sim day02 ouster-1024", "bag /data/x.bag").
  virtual std::string describe() const = 0;
};

}  // namespace qlio::common
