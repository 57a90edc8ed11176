#include "host/iterated_update.hpp"

#include <Eigen/Cholesky>

#include "common/geometry.hpp"

namespace qlio::host {

void PoseInformation::add(const PoseJacobian& H, double residual, double variance) {
  const double w = 1.0 / variance;
  HtH.noalias() += w * H.transpose() * H;
  Htr.noalias() += (w * residual) * H.transpose();
  ++count;
}

void PoseInformation::merge(const PoseInformation& other) {
  HtH += other.HtH;
  Htr += other.Htr;
  count += other.count;
}

namespace {

/// The Jacobian of (x [+] dx) [-] x_prop at dx = 0, where x [-] x_prop = dx_prior: identity except
/// the attitude block J_r^-1(dtheta_prior).
StateMatrix manifold_jacobian(const StateVector& dx_prior) {
  StateMatrix J = StateMatrix::Identity();
  J.block<3, 3>(kRot, kRot) = common::so3_right_jacobian(dx_prior.segment<3>(kRot)).inverse();
  return J;
}

/// Moves a covariance of dx around x to the tangent space at x [+] step: attitude J_r(step).
StateMatrix reanchor(const StateMatrix& P, const StateVector& step) {
  StateMatrix Jc = StateMatrix::Identity();
  Jc.block<3, 3>(kRot, kRot) = common::so3_right_jacobian(step.segment<3>(kRot));
  StateMatrix out = Jc * P * Jc.transpose();
  return 0.5 * (out + out.transpose());
}

}  // namespace

UpdateResult iterated_update(Belief& belief, const MeasurementModel& model,
                             const IteratedUpdateConfig& config) {
  UpdateResult result;
  const NavState x_prop = belief.x;
  const StateMatrix P_inv = belief.P.ldlt().solve(StateMatrix::Identity());
  NavState x = x_prop;
  bool converged = true;  // the first iteration always searches
  int converged_count = 0;
  for (int i = 0; i < config.max_iterations; ++i) {
    const PoseInformation info = model(x, converged);
    result.searches += converged ? 1 : 0;
    result.iterations = i + 1;
    result.measurements = info.count;
    if (info.count == 0) return result;

    const StateVector dx_prior = boxminus(x, x_prop);
    const StateMatrix J = manifold_jacobian(dx_prior);
    const StateMatrix prior_info = J.transpose() * P_inv * J;
    StateMatrix A = prior_info;
    A.topLeftCorner<6, 6>() += info.HtH;
    StateVector b = -(J.transpose() * (P_inv * dx_prior));
    b.head<6>() -= info.Htr;
    const Eigen::LDLT<StateMatrix> ldlt(A);
    const StateVector step = ldlt.solve(b);
    x = boxplus(x, step);

    converged = (step.array().abs() < config.convergence_eps).all();
    if (converged) ++converged_count;
    if (converged_count == 0 && i == config.max_iterations - 2) converged = true;
    if (converged_count > 1 || i == config.max_iterations - 1) {
      belief.P = reanchor(ldlt.solve(StateMatrix::Identity()), step);
      belief.x = x;
      result.converged = converged_count > 0;
      result.applied = true;
      return result;
    }
  }
  return result;
}

}  // namespace qlio::host
