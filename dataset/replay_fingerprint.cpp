#include "dataset/replay_fingerprint.hpp"

#include <bit>
#include <cmath>
#include <utility>

namespace qlio::dataset {
namespace {

/// FNV-1a 64 (Fowler, Noll, Vo), fed 64-bit words byte by byte, least significant first.
class Fnv1a64 {
 public:
  void add(uint64_t word) {
    for (int byte = 0; byte < 8; ++byte) {
      hash_ = (hash_ ^ ((word >> (8 * byte)) & 0xFFu)) * kPrime;
    }
  }
  uint64_t value() const { return hash_; }

 private:
  static constexpr uint64_t kOffsetBasis = 0xCBF29CE484222325ull;
  static constexpr uint64_t kPrime = 0x100000001B3ull;
  uint64_t hash_ = kOffsetBasis;
};

/// The value in millionths, rounded; a value that many millionths do not fit in an int64 (or a
/// NaN) counts by its bit pattern, so that every input hashes to something well defined.
uint64_t micro_units(double value) {
  constexpr double kLimit = 9e12;  // x 1e6 stays below 2^63
  if (!(std::abs(value) < kLimit)) return std::bit_cast<uint64_t>(value);
  return std::bit_cast<uint64_t>(std::llround(value * 1e6));
}

void add_sample(Fnv1a64& hash, const common::ImuSample& imu) {
  hash.add(std::bit_cast<uint64_t>(imu.stamp.ns));
  for (int axis = 0; axis < 3; ++axis) hash.add(micro_units(imu.acc_mps2[axis]));
  for (int axis = 0; axis < 3; ++axis) hash.add(micro_units(imu.gyro_radps[axis]));
}

}  // namespace

FingerprintedSource::FingerprintedSource(std::unique_ptr<common::SensorSource> inner,
                                         const ReplayFingerprintConfig& config)
    : inner_(std::move(inner)) {
  Fnv1a64 hash;
  std::size_t samples = 0;
  std::optional<common::Stamp> first;
  while (samples < config.imu_samples) {
    auto event = inner_->next();
    if (!event) {
      exhausted_ = true;
      break;
    }
    const common::Stamp t = common::available_at(*event);
    if (!first) first = t;
    read_ahead_.push_back(std::move(*event));
    if (t.sec_since(*first) > config.read_limit_s) break;
    if (const auto* imu = std::get_if<common::ImuSample>(&read_ahead_.back())) {
      add_sample(hash, *imu);
      ++samples;
    }
  }
  fingerprint_ = samples == 0 ? 0 : hash.value();
  if (fingerprint_ == 0 && samples > 0) fingerprint_ = 1;  // 0 is "nothing to compare"
}

std::optional<common::SensorEvent> FingerprintedSource::next() {
  if (!read_ahead_.empty()) {
    common::SensorEvent event = std::move(read_ahead_.front());
    read_ahead_.pop_front();
    return event;
  }
  if (exhausted_) return std::nullopt;
  return inner_->next();
}

}  // namespace qlio::dataset
