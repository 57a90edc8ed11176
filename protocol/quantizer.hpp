#pragma once

#include <Eigen/Core>
#include <cstdint>

#include "protocol/messages.hpp"

namespace qlio::protocol {

/// A closed interval [lo_m, hi_m] (the set of values one code stands for).
struct Interval {
  double lo_m = 0.0;
  double hi_m = 0.0;
  bool operator==(const Interval&) const = default;
};

/// Uniform fixed-point quantizer over [lo, hi) with `bits` bits and midpoint reconstruction
/// (paper Sec. IV-A): step = (hi - lo) / 2^bits,
///   code(v)     = clamp(floor((v - lo) / step), 0, 2^bits - 1),
///   value(c)    = lo + (c + 1/2) step,
///   interval(c) = [lo + c step, lo + (c + 1) step].
/// With lo = -r_max, hi = r_max this is the paper's f_p: step = 2^(1 - l_p) r_max and
/// value = floor((p + r_max) / (2^(1-l_p) r_max)) 2^(1-l_p) r_max - r_max + 2^(-l_p) r_max;
/// likewise f_n over (-r_thr, r_thr) and f_z over [0, r_thr) (step 2^(-l_z) r_thr).
/// Values outside the range (and NaN, which maps to code 0) are clamped to the end codes.
class UniformQuantizer {
 public:
  /// Requires lo < hi (both finite) and 1 <= bits <= 31 (throws std::invalid_argument).
  UniformQuantizer(double lo, double hi, int bits);

  uint32_t code(double v) const;
  double value(uint32_t code) const;
  Interval interval(uint32_t code) const;

  double lo() const { return lo_; }
  double hi() const { return hi_; }
  double step() const { return step_; }
  int bits() const { return bits_; }
  uint32_t max_code() const { return max_code_; }

 private:
  double lo_;
  double hi_;
  int bits_;
  uint32_t max_code_;
  double step_;
};

/// Throws std::invalid_argument naming the offending field when `params` is out of range:
/// l_p in [1, 16], l_n in [1, 8] (the 3 l_n-bit key fits 24 bits), l_z in [1, 8], r_max_m and
/// r_thr_m finite and > 0, r_gate_m 0 or finite and >= r_thr_m, mode and encoding known enum
/// values, dither only in kNormal mode.
void validate(const QuantizerParams& params);

/// Flips the plane normal u and the signed residual z together into the canonical hemisphere:
/// u_z > 0, or u_z == 0 and u_y > 0, or u_z == u_y == 0 and u_x > 0. (The plane u.p + d = 0 is
/// the plane -u.p - d = 0, and the signed residual u.p + d flips with it.) u == 0 is left as is.
void canonical_normal(Eigen::Vector3d& u, double& z);

/// The quantizers both ends derive from the handshake's QuantizerParams (paper Sec. IV-A).
class Quantizer {
 public:
  /// Validates `params` (see validate()).
  explicit Quantizer(const QuantizerParams& params);

  const QuantizerParams& params() const { return params_; }

  /// Point coordinate, f_p: l_p bits over [-r_max, r_max).
  uint32_t point_code(double p_m) const { return point_.code(p_m); }
  double point_value(uint32_t code) const { return point_.value(code); }
  const UniformQuantizer& point_quantizer() const { return point_; }
  /// f_p's code of each coordinate of p.
  void point_codes(const Eigen::Vector3d& p_m, uint32_t (&codes)[3]) const;
  /// The point the far end reconstructs from three coordinate codes.
  Eigen::Vector3d point_vector(const uint32_t (&codes)[3]) const;
  /// f_p applied to each coordinate of p: point_vector of its point_codes.
  Eigen::Vector3d reconstructed_point(const Eigen::Vector3d& p_m) const;

  /// Residual, f_z: kNormal: the signed residual over [-r_thr, r_thr); kResidualVector: z = |n|
  /// over [0, r_thr) (the paper's f_z exactly). l_z bits in both modes.
  uint32_t residual_code(double z_m) const { return residual_.code(z_m); }
  double residual_value(uint32_t code) const { return residual_.value(code); }
  /// The interval the residual lies in given its code: the cell, except that with a gate beyond
  /// r_thr (QuantizerParams.r_gate_m) the end cells reach the gate (the saturated residuals).
  Interval residual_interval(uint32_t code) const;
  /// The dither of member `index` (0-based, in stream order over all groups) of scan `scan_id`'s
  /// MEASUREMENTS: 0 unless params.dither; else d = step (u - 1/2), u = (h >> 11) 2^-53 for
  /// h = splitmix64(scan_id << 32 | index), uniform in [-step / 2, step / 2). The sender codes
  /// z + d; dithered_residual_interval takes d off the cell.
  double residual_dither_m(uint32_t scan_id, uint32_t index) const;
  /// residual_code(z + residual_dither_m(scan_id, index)).
  uint32_t dithered_residual_code(double z_m, uint32_t scan_id, uint32_t index) const {
    return residual_code(z_m + residual_dither_m(scan_id, index));
  }
  /// residual_interval(code) shifted by -residual_dither_m(scan_id, index), the end cells' outer
  /// edges kept at the gate: the interval that holds the residual dithered_residual_code coded.
  Interval dithered_residual_interval(uint32_t code, uint32_t scan_id, uint32_t index) const;
  /// The gate in effect: r_gate_m, or r_thr_m when r_gate_m is 0.
  double residual_gate_m() const {
    return params_.r_gate_m > 0.0 ? params_.r_gate_m : params_.r_thr_m;
  }
  /// z with its magnitude clamped to the top cell's midpoint: what the kResidualVector key
  /// quantizes as n = z u, so that a saturated residual keeps its direction.
  double residual_in_range(double z_m) const;
  const UniformQuantizer& residual_quantizer() const { return residual_; }

  /// The gate before quantization: |z| < residual_gate_m() (false for NaN).
  bool accepts_residual(double z_m) const;

  /// rQ bucket key of a 3-vector (paper eq. hash(n^q)): per axis l_n-bit code c_j, kNormal: of the
  /// (canonical) unit normal over [-1, 1); kResidualVector: of n = z u over [-r_thr, r_thr)
  /// (the paper's f_n). key = (c_x << 2 l_n) | (c_y << l_n) | c_z.
  uint32_t bucket_key(const Eigen::Vector3d& v) const;
  /// Midpoint reconstruction of the key's three axis codes.
  Eigen::Vector3d bucket_vector(uint32_t key) const;
  /// bucket_vector(key) normalized: the plane normal the host uses (never zero: every axis
  /// midpoint is non-zero).
  Eigen::Vector3d bucket_normal(uint32_t key) const;
  /// Number of keys, 2^(3 l_n); valid keys are [0, key_count()).
  uint32_t key_count() const { return uint32_t{1} << (3 * params_.l_n); }

 private:
  QuantizerParams params_;
  UniformQuantizer point_;
  UniformQuantizer residual_;
  UniformQuantizer axis_;
};

}  // namespace qlio::protocol
