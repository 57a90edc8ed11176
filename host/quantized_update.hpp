#pragma once

#include <Eigen/Core>
#include <array>
#include <string_view>
#include <utility>
#include <vector>

#include "host/iterated_update.hpp"
#include "host/state.hpp"

namespace qlio::host {

/// How the host fuses interval (quantized) point-to-plane residuals.
enum class QuantizedUpdateMethod {
  kQmap,            ///< the paper's quantized MAP (Sec. III-C, eq_QMAP), optionally Newton-refined
  kQmapSequential,  ///< eq_QMAP's moment match one measurement at a time (single pass)
  kMidpoint,        ///< naive baseline: midpoint dequantization, R = sigma^2 + width^2 / 12
  kGaussian,  ///< float residuals (z_lo == z_hi): the Gaussian update, R = sigma^2 (an interval
              ///< is taken at its midpoint, without the width inflation)
};

/// One measurement of scan k as the host receives it. The co-processor evaluated the residual
/// r = u . (R p_body + p) + d at the host's prior x_hat at t_k and says only r in [z_lo, z_hi]
/// (z_lo == z_hi for a float measurement; infinite edges are allowed for kQmap). The plane is
/// fixed, so at another state x: r(x) = r(x_hat) + eta(x), eta(x) = u . (R(x) p_body + p(x) -
/// R(x_hat) p_body - p(x_hat)), with Jacobian H(x) = [u^T, (hat(p_body) R(x)^T u)^T] over
/// (position, attitude) as coprocessor::measurement_row.
/// The methods a profile (`qlio: estimator`) and the command line (`--estimator`) can name;
/// kGaussian is what the host uses for float residuals, not a choice.
inline constexpr std::array<std::pair<std::string_view, QuantizedUpdateMethod>, 3>
    kQuantizedUpdateMethodNames{{
        {"qmap", QuantizedUpdateMethod::kQmap},
        {"qmap-seq", QuantizedUpdateMethod::kQmapSequential},
        {"midpoint", QuantizedUpdateMethod::kMidpoint},
    }};

/// The method's name in kQuantizedUpdateMethodNames ("gaussian" for kGaussian).
std::string_view to_string(QuantizedUpdateMethod method);

struct QuantizedResidual {
  Eigen::Vector3d p_body = Eigen::Vector3d::Zero();         ///< point in the body frame [m]
  Eigen::Vector3d normal_world = Eigen::Vector3d::UnitZ();  ///< unit plane normal u (world)
  double z_lo_m = 0.0;                                      ///< interval containing r(x_hat) [m]
  double z_hi_m = 0.0;
};

struct QuantizedUpdateConfig {
  QuantizedUpdateMethod method = QuantizedUpdateMethod::kQmap;
  double sigma2_m2 = 0.001;  ///< residual noise variance sigma^2 [m^2]
  /// 0: the paper's single pass (one linearization at x_hat). N > 0: up to N further
  /// linearizations at the current estimate with the same associations (for kQmap: Newton steps
  /// of the exact MAP cost eq_QMAP; for kMidpoint/kGaussian: the iterated Gauss-Newton update).
  int newton_steps = 0;
  double convergence_eps = 1e-3;  ///< stop when every |dx_i| is below this
};

/// Mean and variance of N(mean, variance) truncated to [lo, hi].
struct TruncatedMoments {
  double mean = 0.0;
  double variance = 0.0;
};

/// Moments of N(mean, variance) restricted to [lo, hi] (edges may be +-infinity). Numerically
/// stable far in the tails (Mills-ratio form, no Phi(b) - Phi(a) cancellation) and for narrow
/// intervals (Gauss-Legendre quadrature). lo == hi gives {lo, 0}. Throws std::invalid_argument if
/// lo > hi, a bound is NaN or variance <= 0.
TruncatedMoments truncated_normal_moments(double mean, double variance, double lo, double hi);

/// l(eta) = -ln(Phi((hi + eta) / sigma) - Phi((lo + eta) / sigma)): one interval term of the MAP
/// cost (MAP_problem / eq_QMAP: L = |x [-] x_hat|^2_P + 2 sum l), its derivative and its second
/// derivative (> 0 for a bounded interval: the term is log-concave; at most 1 / sigma^2). For a
/// degenerate interval lo == hi, nll is the negative log density -ln N(lo + eta; 0, sigma^2)
/// (the limit up to the constant -ln(width)), gradient (lo + eta) / sigma^2, curvature 1/sigma^2.
struct IntervalDerivatives {
  double nll = 0.0;
  double gradient = 0.0;
  double curvature = 0.0;
};
IntervalDerivatives interval_nll(double eta, double sigma, double lo, double hi);

/// eta(x) of one residual relative to the linearization point x_hat (see QuantizedResidual).
double predicted_residual_change(const QuantizedResidual& residual, const NavState& x,
                                 const NavState& x_hat);

/// H(x) = [u^T, (hat(p_body) R(x)^T u)^T], the Jacobian of r(x [+] dx) at dx = 0.
PoseJacobian quantized_residual_jacobian(const QuantizedResidual& residual, const NavState& x);

/// The exact MAP cost of eq_QMAP at x for the prior `prior` (whose mean is the linearization
/// point x_hat): |x [-] x_hat|^2_{P^-1} + 2 sum_i l_i(eta_i(x)). For evaluation and tests.
double quantized_map_cost(const Belief& prior, const std::vector<QuantizedResidual>& residuals,
                          double sigma2_m2, const NavState& x);

/// Fuses one scan's interval residuals into the belief (whose mean must be the x_hat the
/// co-processor linearized at). kQmap, single pass: each measurement becomes the equivalent
/// Gaussian measurement of its moment-matched predictive distribution, y ~ N(0, S),
/// S = H P H^T + sigma^2, E/V = truncated moments on [z_lo, z_hi]:
/// y' = S E / (S - V), R' = S^2 / (S - V) - H P H^T (eq_QMAP's z', R'), then one Kalman-form
/// step; measurements with S - V ~ 0 carry no information and are skipped. With newton_steps > 0
/// the further linearizations are Newton steps of eq_QMAP: (g, h) of interval_nll at eta_i(x_j)
/// give residual g / h and variance 1 / h. The prior term and the manifold handling are those of
/// iterated_update. Returns applied = false (belief untouched) when nothing could be fused.
UpdateResult quantized_update(Belief& belief, const std::vector<QuantizedResidual>& residuals,
                              const QuantizedUpdateConfig& config);

}  // namespace qlio::host
