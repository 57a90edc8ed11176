#pragma once

#include <Eigen/Core>
#include <vector>

namespace qlio::dataset {

/// One plane wave of the terrain: amp * sin(k . xy + phase).
struct TerrainWave {
  Eigen::Vector2d k_radpm = Eigen::Vector2d::Zero();  ///< wave vector [rad/m]
  double amp_m = 0.0;
  double phase_rad = 0.0;
};

/// Gently sloped ground: a sum of long plane waves, with analytic gradient and Hessian so that
/// vehicle heights and their time derivatives are exact.
class GroundField {
 public:
  GroundField() = default;
  explicit GroundField(std::vector<TerrainWave> waves) : waves_(std::move(waves)) {}

  double height_m(const Eigen::Vector2d& xy) const;
  /// Height and its gradient in one pass.
  double height_and_gradient(const Eigen::Vector2d& xy, Eigen::Vector2d& gradient) const;
  Eigen::Matrix2d hessian(const Eigen::Vector2d& xy) const;
  /// An upper bound of |grad h| anywhere.
  double max_slope() const;
  /// An upper bound of the Hessian's norm anywhere [1/m].
  double max_curvature() const;
  /// An upper bound of |h| anywhere [m].
  double max_abs_height_m() const;

 private:
  std::vector<TerrainWave> waves_;
};

}  // namespace qlio::dataset
