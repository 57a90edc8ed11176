#pragma once

#include <Eigen/Core>
#include <functional>

#include "host/state.hpp"

namespace qlio::host {

using Matrix6d = Eigen::Matrix<double, 6, 6>;
using Vector6d = Eigen::Matrix<double, 6, 1>;
using PoseJacobian = Eigen::Matrix<double, 1, 6>;  ///< d r / d [dp, dtheta]

/// Scalar pose measurements r_i(x [+] dx) ~= r_i + H_i dx (H only over position and attitude),
/// accumulated in information form: sum H^T H / var, sum H^T r / var. The update's cost is
/// independent of the number of measurements.
struct PoseInformation {
  Matrix6d HtH = Matrix6d::Zero();
  Vector6d Htr = Vector6d::Zero();
  int count = 0;

  void add(const PoseJacobian& H, double residual, double variance);
  void merge(const PoseInformation& other);
};

/// Linearizes the measurements at x. `search` asks the model to redo its data association
/// (FAST-LIO2 re-runs the k-NN search after converged iterations).
using MeasurementModel = std::function<PoseInformation(const NavState& x, bool search)>;

struct IteratedUpdateConfig {
  /// The paper's max_iteration, with FAST-LIO2's meaning: up to max_iterations + 1
  /// linearizations (its loop runs from -1).
  int max_iterations = 3;
  double convergence_eps = 1e-3;  ///< converged when every |dx_i| is below this
};

struct UpdateResult {
  int iterations = 0;
  int searches = 0;
  bool converged = false;
  int measurements = 0;  ///< in the last linearization that had any
  /// False when the first linearization had no measurement (belief unchanged). A later empty one
  /// ends the update at the state the earlier iterations reached.
  bool applied = false;
};

/// The iterated error-state Kalman update (FAST-LIO2 Sec. IV-C) in information form. Iteration j
/// solves (H^T R^-1 H + J^T P^-1 J) dx = -(H^T R^-1 r + J^T P^-1 (x_j [-] x_prop)) with J the
/// manifold Jacobian of x_j [+] dx [-] x_prop, and steps x_{j+1} = x_j [+] dx. At exit the
/// posterior covariance (H^T R^-1 H + J^T P^-1 J)^-1 is moved to the tangent space at the final
/// state (the manifold correction).
UpdateResult iterated_update(Belief& belief, const MeasurementModel& model,
                             const IteratedUpdateConfig& config);

/// Moves a covariance of dx around x to the tangent space at x [+] step (attitude block
/// J_r(step) P J_r(step)^T): the manifold correction at the end of an update.
StateMatrix reanchor_covariance(const StateMatrix& P, const StateVector& step);

}  // namespace qlio::host
