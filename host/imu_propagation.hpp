#pragma once

#include <Eigen/Core>

#include "common/sensor_data.hpp"
#include "host/state.hpp"

namespace qlio::host {

/// Process noise with FAST-LIO semantics: variances of the continuous inputs per IMU sample; the
/// discrete step scales them by dt^2 through the noise Jacobian G.
struct ImuNoiseConfig {
  double acc_cov = 6e-2;    ///< accelerometer noise [(m/s^2)^2]
  double gyr_cov = 5e-3;    ///< gyroscope noise [(rad/s)^2]
  double b_acc_cov = 8e-5;  ///< accelerometer bias random walk [(m/s^3)^2 s^2]
  double b_gyr_cov = 3e-6;  ///< gyroscope bias random walk [(rad/s^2)^2 s^2]
};

/// The IMU input of one step: specific force (already rescaled to m/s^2) and angular rate.
struct ImuInput {
  Eigen::Vector3d acc_mps2 = Eigen::Vector3d::Zero();
  Eigen::Vector3d gyro_radps = Eigen::Vector3d::Zero();
};

/// Linear interpolation of two inputs: a + s (b - a).
ImuInput lerp(const ImuInput& a, const ImuInput& b, double s);

/// The error-state transition of one step: dx' = F dx + G w, w = (n_g, n_a, n_bg, n_ba).
struct StepJacobians {
  StateMatrix F = StateMatrix::Identity();
  Eigen::Matrix<double, kStateDim, 12> G = Eigen::Matrix<double, kStateDim, 12>::Zero();
};

/// One discrete step of the kinematic model (paper Eq. 1; FAST-LIO2 Eq. 3) with input u held over
/// dt: R' = R Exp((w - bg) dt), v' = v + a_w dt, p' = p + v dt + a_w dt^2 / 2 with
/// a_w = R (a - ba) + g. Biases and gravity are constant.
NavState integrate_step(const NavState& x, const ImuInput& u, double dt_s);

/// The Jacobians of integrate_step at (x, u), for the right-perturbation error state.
StepJacobians step_jacobians(const NavState& x, const ImuInput& u, double dt_s);

/// Propagates a belief over one step: x <- f(x, u, dt), P <- F P F^T + G Q G^T.
void propagate(Belief& belief, const ImuInput& u, double dt_s, const ImuNoiseConfig& noise);

}  // namespace qlio::host
