#include "host/quantized_update.hpp"

#include <Eigen/Cholesky>
#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <numbers>
#include <stdexcept>
#include <string>

#include "common/geometry.hpp"

namespace qlio::host {

namespace {

constexpr double kHalfLog2Pi = 0.91893853320467274178;  // ln(sqrt(2 pi))
constexpr int kQuadratureNodes = 20;
/// Below this fraction of S, S - V is treated as zero: the interval says nothing new.
constexpr double kMinInformationFraction = 1e-12;

/// Gauss-Legendre nodes and weights on [-1, 1] (Newton iteration on P_n).
struct GaussLegendre {
  std::array<double, kQuadratureNodes> t{}, w{};
  GaussLegendre() {
    const int n = kQuadratureNodes;
    for (int i = 0; i < n; ++i) {
      double x = std::cos(std::numbers::pi * (i + 0.75) / (n + 0.5));
      double dp = 0.0;
      for (int it = 0; it < 100; ++it) {
        double p0 = 1.0, p1 = x;
        for (int k = 2; k <= n; ++k) {
          const double p2 = ((2.0 * k - 1.0) * x * p1 - (k - 1.0) * p0) / k;
          p0 = p1;
          p1 = p2;
        }
        dp = n * (x * p1 - p0) / (x * x - 1.0);
        const double dx = p1 / dp;
        x -= dx;
        if (std::abs(dx) < 1e-16) break;
      }
      t[static_cast<size_t>(i)] = x;
      w[static_cast<size_t>(i)] = 2.0 / ((1.0 - x * x) * dp * dp);
    }
  }
};

const GaussLegendre& gauss_legendre() {
  static const GaussLegendre rule;
  return rule;
}

/// The Mills ratio Q(x) / phi(x) for x >= 0 (finite and well scaled even where Q underflows).
double mills_ratio(double x) {
  if (x < 30.0) {
    return 0.5 * std::erfc(x / std::numbers::sqrt2) * std::exp(0.5 * x * x + kHalfLog2Pi);
  }
  // Continued fraction 1 / (x + 1 / (x + 2 / (x + 3 / (x + ...)))), evaluated backwards.
  double f = x;
  for (int k = 60; k >= 1; --k) f = x + k / f;
  return 1.0 / f;
}

/// ln Z, mean and variance of N(0, 1) truncated to [a, b] (a < b).
struct StandardTruncation {
  double log_z = 0.0;
  double mean = 0.0;
  double variance = 1.0;
};

StandardTruncation narrow_truncation(double a, double b) {
  // Gauss-Legendre around the centre c: phi(x) = phi(c) exp(-(x - c)(x + c) / 2), smooth over a
  // narrow interval; moments about c so that small variances keep their relative accuracy.
  const GaussLegendre& rule = gauss_legendre();
  const double c = 0.5 * (a + b), hw = 0.5 * (b - a);
  double i0 = 0.0, i1 = 0.0, i2 = 0.0;
  for (int j = 0; j < kQuadratureNodes; ++j) {
    const double d = hw * rule.t[static_cast<size_t>(j)];
    const double f = rule.w[static_cast<size_t>(j)] * std::exp(-0.5 * d * (2.0 * c + d));
    i0 += f;
    i1 += f * d;
    i2 += f * d * d;
  }
  StandardTruncation out;
  out.log_z = -0.5 * c * c - kHalfLog2Pi + std::log(hw * i0);
  const double m = i1 / i0;
  out.mean = c + m;
  out.variance = i2 / i0 - m * m;
  return out;
}

/// [a, b] with a > 0 (b may be +inf): everything relative to phi(a) via Mills ratios.
StandardTruncation upper_tail_truncation(double a, double b) {
  const bool open = std::isinf(b);
  const double decay = open ? 0.0 : -0.5 * (b - a) * (b + a);  // ln(phi(b) / phi(a))
  const double rb = open ? 0.0 : std::exp(decay);
  const double z_rel = mills_ratio(a) - (open ? 0.0 : rb * mills_ratio(b));  // Z / phi(a)
  StandardTruncation out;
  out.log_z = -0.5 * a * a - kHalfLog2Pi + std::log(z_rel);
  out.mean = (open ? 1.0 : -std::expm1(decay)) / z_rel;
  out.variance = 1.0 + (a - (open ? 0.0 : b * rb)) / z_rel - out.mean * out.mean;
  return out;
}

/// [a, b] with a <= 0 <= b: Z as a sum of two non-negative erf terms, no cancellation.
StandardTruncation central_truncation(double a, double b) {
  auto pdf = [](double x) { return std::isinf(x) ? 0.0 : std::exp(-0.5 * x * x - kHalfLog2Pi); };
  auto x_pdf = [&](double x) { return std::isinf(x) ? 0.0 : x * pdf(x); };
  const double z = 0.5 * (std::erf(b / std::numbers::sqrt2) - std::erf(a / std::numbers::sqrt2));
  StandardTruncation out;
  out.log_z = std::log(z);
  out.mean = (pdf(a) - pdf(b)) / z;
  out.variance = 1.0 + (x_pdf(a) - x_pdf(b)) / z - out.mean * out.mean;
  return out;
}

StandardTruncation standard_truncation(double a, double b) {
  const double width = b - a;
  if (std::isfinite(width) && width <= 1.0 && width * std::max(std::abs(a), std::abs(b)) <= 4.0) {
    return narrow_truncation(a, b);
  }
  if (a > 0.0) return upper_tail_truncation(a, b);
  if (b < 0.0) {
    StandardTruncation mirrored = upper_tail_truncation(-b, -a);
    mirrored.mean = -mirrored.mean;
    return mirrored;
  }
  return central_truncation(a, b);
}

void check_interval(double lo, double hi) {
  if (std::isnan(lo) || std::isnan(hi) || lo > hi) {
    throw std::invalid_argument("quantized interval [" + std::to_string(lo) + ", " +
                                std::to_string(hi) + "] is empty or NaN");
  }
}

}  // namespace

TruncatedMoments truncated_normal_moments(double mean, double variance, double lo, double hi) {
  check_interval(lo, hi);
  if (!(variance > 0.0) || !std::isfinite(variance)) {
    throw std::invalid_argument("truncated_normal_moments: variance must be positive and finite");
  }
  if (lo == hi) return {lo, 0.0};
  const double sd = std::sqrt(variance);
  const StandardTruncation st = standard_truncation((lo - mean) / sd, (hi - mean) / sd);
  return {mean + sd * st.mean, variance * std::clamp(st.variance, 0.0, 1.0)};
}

IntervalDerivatives interval_nll(double eta, double sigma, double lo, double hi) {
  check_interval(lo, hi);
  if (!(sigma > 0.0) || !std::isfinite(sigma)) {
    throw std::invalid_argument("interval_nll: sigma must be positive and finite");
  }
  const double inv_var = 1.0 / (sigma * sigma);
  if (lo == hi) {
    const double u = lo + eta;
    return {0.5 * u * u * inv_var + std::log(sigma) + kHalfLog2Pi, u * inv_var, inv_var};
  }
  // w ~ N(0, sigma^2) must lie in [lo + eta, hi + eta]; l = -ln Z, l' = E[w] / sigma^2,
  // l'' = (sigma^2 - Var[w]) / sigma^4.
  const StandardTruncation st = standard_truncation((lo + eta) / sigma, (hi + eta) / sigma);
  return {-st.log_z, st.mean / sigma, (1.0 - std::clamp(st.variance, 0.0, 1.0)) * inv_var};
}

double predicted_residual_change(const QuantizedResidual& residual, const NavState& x,
                                 const NavState& x_hat) {
  const Eigen::Vector3d moved = x.R_world_body * residual.p_body + x.p_world_m -
                                x_hat.R_world_body * residual.p_body - x_hat.p_world_m;
  return residual.normal_world.dot(moved);
}

PoseJacobian quantized_residual_jacobian(const QuantizedResidual& residual, const NavState& x) {
  PoseJacobian H;
  H.head<3>() = residual.normal_world.transpose();
  H.tail<3>() = (common::hat(residual.p_body) * x.R_world_body.transpose() * residual.normal_world)
                    .transpose();
  return H;
}

std::string_view to_string(QuantizedUpdateMethod method) {
  for (const auto& [name, m] : kQuantizedUpdateMethodNames) {
    if (m == method) return name;
  }
  return "gaussian";
}

double quantized_map_cost(const Belief& prior, const std::vector<QuantizedResidual>& residuals,
                          double sigma2_m2, const NavState& x) {
  const StateVector e = boxminus(x, prior.x);
  double cost = e.dot(prior.P.ldlt().solve(e));
  const double sigma = std::sqrt(sigma2_m2);
  for (const QuantizedResidual& m : residuals) {
    cost +=
        2.0 * interval_nll(predicted_residual_change(m, x, prior.x), sigma, m.z_lo_m, m.z_hi_m).nll;
  }
  return cost;
}

namespace {

/// kQmapSequential: eq_QMAP's moment match applied one measurement at a time (assumed density
/// filtering), each against the predictive of the belief the earlier ones left. In the tangent
/// space at x_hat the measurement is y = r(x_hat) = -H dx + v, v ~ N(0, sigma^2), known to lie
/// in [z_lo, z_hi]; with y ~ N(mu, S), mu = -H dx, S = H P H^T + sigma^2 and E/V its truncated
/// moments, the Gaussian closest to the posterior has dx' = dx - P H^T (E - mu) / S and
/// P' = P - P H^T H P (S - V) / S^2. The first measurement's step equals the batch form's.
UpdateResult sequential_qmap_update(Belief& belief, const std::vector<QuantizedResidual>& residuals,
                                    double sigma2) {
  UpdateResult result;
  StateVector dx = StateVector::Zero();
  StateMatrix P = belief.P;
  for (const QuantizedResidual& m : residuals) {
    const PoseJacobian H = quantized_residual_jacobian(m, belief.x);
    const StateVector PHt = P.leftCols<6>() * H.transpose();
    const double S = H.dot(PHt.head<6>()) + sigma2;
    const double mu = -H.dot(dx.head<6>());
    const TruncatedMoments tm = truncated_normal_moments(mu, S, m.z_lo_m, m.z_hi_m);
    const double gap = S - tm.variance;
    if (gap <= kMinInformationFraction * S) continue;
    dx -= PHt * ((tm.mean - mu) / S);
    P -= PHt * PHt.transpose() * (gap / (S * S));
    ++result.measurements;
  }
  if (result.measurements == 0) return result;
  belief.x = boxplus(belief.x, dx);
  belief.P = reanchor_covariance(0.5 * (P + P.transpose()), dx);
  result.iterations = 1;
  result.searches = 1;
  result.converged = true;
  result.applied = true;
  return result;
}

}  // namespace

UpdateResult quantized_update(Belief& belief, const std::vector<QuantizedResidual>& residuals,
                              const QuantizedUpdateConfig& config) {
  if (!(config.sigma2_m2 > 0.0) || config.newton_steps < 0) {
    throw std::invalid_argument("quantized_update: need sigma2_m2 > 0 and newton_steps >= 0");
  }
  if (config.method == QuantizedUpdateMethod::kQmapSequential && config.newton_steps > 0) {
    throw std::invalid_argument("quantized_update: the sequential QMAP update is single pass");
  }
  for (const QuantizedResidual& m : residuals) {
    check_interval(m.z_lo_m, m.z_hi_m);
    if (config.method != QuantizedUpdateMethod::kQmap &&
        config.method != QuantizedUpdateMethod::kQmapSequential &&
        !(std::isfinite(m.z_lo_m) && std::isfinite(m.z_hi_m))) {
      throw std::invalid_argument("quantized_update: midpoint/Gaussian need finite intervals");
    }
  }
  if (config.method == QuantizedUpdateMethod::kQmapSequential) {
    return sequential_qmap_update(belief, residuals, config.sigma2_m2);
  }
  const NavState x_hat = belief.x;
  const Matrix6d P_pose = belief.P.topLeftCorner<6, 6>();
  const double sigma2 = config.sigma2_m2;
  const double sigma = std::sqrt(sigma2);
  int linearizations = 0;

  const MeasurementModel model = [&](const NavState& x, bool /*search: associations fixed*/) {
    const bool first = linearizations++ == 0;
    PoseInformation info;
    for (const QuantizedResidual& m : residuals) {
      const PoseJacobian H = quantized_residual_jacobian(m, x);
      const double eta = predicted_residual_change(m, x, x_hat);
      switch (config.method) {
        case QuantizedUpdateMethod::kQmap:
        case QuantizedUpdateMethod::kQmapSequential:  // (handled before, never here)
          if (first) {
            // eq_QMAP's equivalent measurement by moment matching at x_hat (= x here): the
            // predictive y = r(x_hat) ~ N(0, S) truncated to the interval has moments E, V; the
            // Gaussian measurement (y', R') whose Kalman update reproduces the truncated-Gaussian
            // posterior is y' = S E / (S - V), R' = S^2 / (S - V) - H P H^T.
            const double hph = (H * P_pose * H.transpose())(0, 0);
            const double S = hph + sigma2;
            const TruncatedMoments tm = truncated_normal_moments(0.0, S, m.z_lo_m, m.z_hi_m);
            const double gap = S - tm.variance;
            if (gap <= kMinInformationFraction * S) continue;
            info.add(H, S * tm.mean / gap, S * S / gap - hph);
          } else {
            // Newton step of eq_QMAP: the quadratic h (g / h + H dx)^2 / 2 matches the interval
            // term's value slope and curvature at eta_i(x_j).
            const IntervalDerivatives d = interval_nll(eta, sigma, m.z_lo_m, m.z_hi_m);
            if (d.curvature <= kMinInformationFraction / sigma2) continue;
            info.add(H, d.gradient / d.curvature, 1.0 / d.curvature);
          }
          break;
        case QuantizedUpdateMethod::kMidpoint: {
          const double width = m.z_hi_m - m.z_lo_m;
          info.add(H, 0.5 * (m.z_lo_m + m.z_hi_m) + eta, sigma2 + width * width / 12.0);
          break;
        }
        case QuantizedUpdateMethod::kGaussian:
          info.add(H, 0.5 * (m.z_lo_m + m.z_hi_m) + eta, sigma2);
          break;
      }
    }
    return info;
  };
  IteratedUpdateConfig iterated;
  iterated.max_iterations = config.newton_steps;
  iterated.convergence_eps = config.convergence_eps;
  return iterated_update(belief, model, iterated);
}

}  // namespace qlio::host
