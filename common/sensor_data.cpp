#include "common/sensor_data.hpp"

namespace qlio::common {

std::string_view to_string(LidarKind kind) {
  switch (kind) {
    case LidarKind::kOuster:
      return "ouster";
    case LidarKind::kLivox:
      return "livox";
  }
  return "unknown";
}

Stamp available_at(const SensorEvent& event) {
  if (const auto* imu = std::get_if<ImuSample>(&event)) return imu->stamp;
  return std::get<LidarScan>(event).end;
}

}  // namespace qlio::common
