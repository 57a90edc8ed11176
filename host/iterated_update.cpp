#include "host/iterated_update.hpp"

#include <Eigen/Cholesky>
#include <optional>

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

}  // namespace

StateMatrix reanchor_covariance(const StateMatrix& P, const StateVector& step) {
  StateMatrix Jc = StateMatrix::Identity();
  Jc.block<3, 3>(kRot, kRot) = common::so3_right_jacobian(step.segment<3>(kRot));
  StateMatrix out = Jc * P * Jc.transpose();
  return 0.5 * (out + out.transpose());
}

UpdateResult iterated_update(Belief& belief, const MeasurementModel& model,
                             const IteratedUpdateConfig& config) {
  UpdateResult result;
  const NavState x_prop = belief.x;
  const StateMatrix P_inv = belief.P.ldlt().solve(StateMatrix::Identity());
  NavState x = x_prop;
  std::optional<StateMatrix> last_posterior;  ///< of the last step taken, at its start
  StateVector last_step = StateVector::Zero();
  // FAST-LIO2 counts its iterations from -1: max_iteration allows max_iteration + 1
  // linearizations, with the re-search forced on the last one if nothing converged before.
  const int last = config.max_iterations;
  bool converged = true;  // the first iteration always searches
  int converged_count = 0;
  auto finish = [&] {
    belief.P = reanchor_covariance(*last_posterior, last_step);
    belief.x = x;
    result.converged = converged_count > 0;
    result.applied = true;
    return result;
  };
  for (int i = 0; i <= last; ++i) {
    const PoseInformation info = model(x, converged);
    result.searches += converged ? 1 : 0;
    result.iterations = i + 1;
    if (info.count == 0) {
      // Nothing to fuse here (e.g. a re-search that gated every point away): keep what the
      // earlier iterations reached, or leave the belief untouched if there were none.
      return last_posterior ? finish() : result;
    }
    result.measurements = info.count;

    const StateVector dx_prior = boxminus(x, x_prop);
    const StateMatrix J = manifold_jacobian(dx_prior);
    StateMatrix A = J.transpose() * P_inv * J;
    A.topLeftCorner<6, 6>() += info.HtH;
    StateVector b = -(J.transpose() * (P_inv * dx_prior));
    b.head<6>() -= info.Htr;
    const Eigen::LDLT<StateMatrix> ldlt(A);
    last_step = ldlt.solve(b);
    last_posterior = ldlt.solve(StateMatrix::Identity());
    x = boxplus(x, last_step);

    converged = (last_step.array().abs() < config.convergence_eps).all();
    if (converged) ++converged_count;
    if (converged_count == 0 && i == last - 1) converged = true;
    if (converged_count > 1 || i == last) return finish();
  }
  return result;
}

}  // namespace qlio::host
