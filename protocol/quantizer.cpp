#include "protocol/quantizer.hpp"

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <string>

namespace qlio::protocol {

UniformQuantizer::UniformQuantizer(double lo, double hi, int bits)
    : lo_(lo), hi_(hi), bits_(bits), max_code_(0), step_(0.0) {
  if (!std::isfinite(lo) || !std::isfinite(hi) || !(lo < hi)) {
    throw std::invalid_argument("UniformQuantizer: range [" + std::to_string(lo) + ", " +
                                std::to_string(hi) + ") is not a finite non-empty interval");
  }
  if (bits < 1 || bits > 31) {
    throw std::invalid_argument("UniformQuantizer: bits " + std::to_string(bits) +
                                " outside [1, 31]");
  }
  max_code_ = (uint32_t{1} << bits) - 1;
  // Division by a power of two is exact: for lo = -r, hi = r this is 2^(1-bits) r bit for bit.
  step_ = (hi - lo) / std::ldexp(1.0, bits);
}

uint32_t UniformQuantizer::code(double v) const {
  const double t = std::floor((v - lo_) / step_);
  if (!(t >= 0.0)) return 0;  // below the range, or NaN
  if (t >= static_cast<double>(max_code_)) return max_code_;
  return static_cast<uint32_t>(t);
}

double UniformQuantizer::value(uint32_t code) const {
  return lo_ + (static_cast<double>(code) + 0.5) * step_;
}

Interval UniformQuantizer::interval(uint32_t code) const {
  return {lo_ + static_cast<double>(code) * step_, lo_ + (static_cast<double>(code) + 1.0) * step_};
}

namespace {

void check_bits(const char* field, int value, int lo, int hi) {
  if (value < lo || value > hi) {
    throw std::invalid_argument(std::string("QuantizerParams.") + field + " = " +
                                std::to_string(value) + " outside [" + std::to_string(lo) + ", " +
                                std::to_string(hi) + "]");
  }
}

void check_positive(const char* field, double value) {
  if (!std::isfinite(value) || !(value > 0.0)) {
    throw std::invalid_argument(std::string("QuantizerParams.") + field + " = " +
                                std::to_string(value) + " must be finite and > 0");
  }
}

}  // namespace

void validate(const QuantizerParams& params) {
  check_bits("l_p", params.l_p, 1, 16);
  check_bits("l_n", params.l_n, 1, 8);
  check_bits("l_z", params.l_z, 1, 8);
  check_positive("r_max_m", params.r_max_m);
  check_positive("r_thr_m", params.r_thr_m);
  if (params.r_gate_m != 0.0 &&
      !(std::isfinite(params.r_gate_m) && params.r_gate_m >= params.r_thr_m)) {
    throw std::invalid_argument("QuantizerParams.r_gate_m = " + std::to_string(params.r_gate_m) +
                                " must be 0 (the gate is r_thr) or finite and >= r_thr_m = " +
                                std::to_string(params.r_thr_m));
  }
  if (params.mode != RqMode::kNormal && params.mode != RqMode::kResidualVector) {
    throw std::invalid_argument(
        "QuantizerParams.mode = " + std::to_string(static_cast<int>(params.mode)) +
        " is not an RqMode");
  }
  if (params.encoding != MeasurementEncoding::kQuantized &&
      params.encoding != MeasurementEncoding::kFloat32) {
    throw std::invalid_argument(
        "QuantizerParams.encoding = " + std::to_string(static_cast<int>(params.encoding)) +
        " is not a MeasurementEncoding");
  }
  if (params.dither && params.mode != RqMode::kNormal) {
    throw std::invalid_argument("QuantizerParams.dither needs mode kNormal (the signed residual)");
  }
}

void canonical_normal(Eigen::Vector3d& u, double& z) {
  const bool flip = u.z() < 0.0 || (u.z() == 0.0 && (u.y() < 0.0 || (u.y() == 0.0 && u.x() < 0.0)));
  if (flip) {
    u = -u;
    z = -z;
  }
}

namespace {

const QuantizerParams& validated(const QuantizerParams& params) {
  validate(params);
  return params;
}

}  // namespace

Quantizer::Quantizer(const QuantizerParams& params)
    : params_(validated(params)),
      point_(-params.r_max_m, params.r_max_m, params.l_p),
      residual_(params.mode == RqMode::kNormal ? -params.r_thr_m : 0.0, params.r_thr_m, params.l_z),
      axis_(params.mode == RqMode::kNormal ? -1.0 : -params.r_thr_m,
            params.mode == RqMode::kNormal ? 1.0 : params.r_thr_m, params.l_n) {}

bool Quantizer::accepts_residual(double z_m) const { return std::abs(z_m) < residual_gate_m(); }

Interval Quantizer::residual_interval(uint32_t code) const {
  Interval cell = residual_.interval(code);
  const double gate_m = residual_gate_m();
  if (code == 0 && params_.mode == RqMode::kNormal) cell.lo_m = std::min(cell.lo_m, -gate_m);
  if (code >= residual_.max_code()) cell.hi_m = std::max(cell.hi_m, gate_m);
  return cell;
}

double Quantizer::residual_dither_m(uint32_t scan_id, uint32_t index) const {
  if (!params_.dither) return 0.0;
  // splitmix64 (Steele, Lea, Flood 2014): one step from the state scan_id << 32 | index.
  uint64_t h = ((uint64_t{scan_id} << 32) | index) + 0x9e3779b97f4a7c15ull;
  h = (h ^ (h >> 30)) * 0xbf58476d1ce4e5b9ull;
  h = (h ^ (h >> 27)) * 0x94d049bb133111ebull;
  h ^= h >> 31;
  return residual_.step() * (static_cast<double>(h >> 11) * 0x1.0p-53 - 0.5);
}

Interval Quantizer::dithered_residual_interval(uint32_t code, uint32_t scan_id,
                                               uint32_t index) const {
  const double d = residual_dither_m(scan_id, index);
  Interval cell = residual_interval(code);
  cell.lo_m -= d;
  cell.hi_m -= d;
  // The gate bounds z itself, so the end cells' outer edges stay at it (z + d may have been
  // clamped into an end cell from beyond the quantizer's range).
  if (d != 0.0 && code == 0) cell.lo_m = -residual_gate_m();
  if (d != 0.0 && code >= residual_.max_code()) cell.hi_m = residual_gate_m();
  return cell;
}

double Quantizer::residual_in_range(double z_m) const {
  return std::copysign(std::min(std::abs(z_m), residual_.value(residual_.max_code())), z_m);
}

uint32_t Quantizer::bucket_key(const Eigen::Vector3d& v) const {
  const int l_n = params_.l_n;
  return (axis_.code(v.x()) << (2 * l_n)) | (axis_.code(v.y()) << l_n) | axis_.code(v.z());
}

Eigen::Vector3d Quantizer::point_vector(const uint32_t (&codes)[3]) const {
  return {point_.value(codes[0]), point_.value(codes[1]), point_.value(codes[2])};
}

void Quantizer::point_codes(const Eigen::Vector3d& p_m, uint32_t (&codes)[3]) const {
  for (int axis = 0; axis < 3; ++axis) codes[axis] = point_.code(p_m[axis]);
}

Eigen::Vector3d Quantizer::reconstructed_point(const Eigen::Vector3d& p_m) const {
  uint32_t codes[3];
  point_codes(p_m, codes);
  return point_vector(codes);
}

Eigen::Vector3d Quantizer::bucket_vector(uint32_t key) const {
  const int l_n = params_.l_n;
  const uint32_t mask = (uint32_t{1} << l_n) - 1;
  return {axis_.value((key >> (2 * l_n)) & mask), axis_.value((key >> l_n) & mask),
          axis_.value(key & mask)};
}

Eigen::Vector3d Quantizer::bucket_normal(uint32_t key) const {
  return bucket_vector(key).normalized();
}

}  // namespace qlio::protocol
