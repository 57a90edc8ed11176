#include "dataset/sim_trajectory.hpp"

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <numbers>

#include "common/error.hpp"
#include "dataset/sim_random.hpp"

namespace qlio::dataset {
namespace {

constexpr double kKnotDt_s = 0.005;    // u(t) knots for Hermite interpolation
constexpr int kRk4StepsPerKnot = 5;    // RK4 sub-steps between knots
constexpr double kSpanMargin_s = 1.0;  // integrate past the end so sweeps can finish

struct NamedSequence {
  const char* name;
  uint64_t seed;
  bool night;
  int flips;
};

// Each name gets its own seed (its own route, terrain and scene); night13 adds rapid yaw flips.
constexpr NamedSequence kSequences[] = {
    {"day01", 101, false, 0},  {"day02", 102, false, 0},  {"day10", 110, false, 0},
    {"night04", 204, true, 0}, {"night08", 208, true, 0}, {"night13", 213, true, 6},
};

RouteShape random_route(SimRandom& rng) {
  RouteShape r;
  r.radius_m = rng.uniform(55.0, 95.0);
  r.aspect_x = rng.uniform(0.8, 1.3);
  r.aspect_y = 1.0 / r.aspect_x;
  r.harmonic = {2, 3, 4 + static_cast<int>(rng.uniform() * 2.0)};
  r.eps = {rng.uniform(0.05, 0.15), rng.uniform(0.02, 0.08), rng.uniform(0.01, 0.03)};
  for (auto& p : r.phase_rad) p = rng.uniform(0.0, kTwoPi);
  r.u0_rad = rng.uniform(0.0, kTwoPi);
  r.direction = rng.uniform() < 0.5 ? -1 : 1;
  return r;
}

SpeedProfile random_speed(SimRandom& rng) {
  SpeedProfile s;
  s.mean_mps = rng.uniform(3.5, 4.5);
  s.amp_mps = {rng.uniform(0.8, 1.2), rng.uniform(0.3, 0.5)};
  s.freq_hz = {rng.uniform(0.03, 0.07), rng.uniform(0.1, 0.2)};
  s.phase_rad = {rng.uniform(0.0, kTwoPi), rng.uniform(0.0, kTwoPi)};
  return s;
}

std::vector<TerrainWave> random_terrain(SimRandom& rng) {
  std::vector<TerrainWave> waves;
  for (int i = 0; i < 3; ++i) {
    const double wavelength_m = rng.uniform(70.0, 220.0);
    const double dir = rng.uniform(0.0, kTwoPi);
    TerrainWave w;
    w.k_radpm = kTwoPi / wavelength_m * Eigen::Vector2d(std::cos(dir), std::sin(dir));
    w.amp_m = rng.uniform(0.2, 0.7);
    w.phase_rad = rng.uniform(0.0, kTwoPi);
    waves.push_back(w);
  }
  return waves;
}

// Heading of the route tangent, and the route parameter rate of change of that heading.
struct Heading {
  double psi, psi_u;
};
Heading tangent_heading(const Eigen::Vector2d& c_u, const Eigen::Vector2d& c_uu, int direction) {
  const double d = static_cast<double>(direction);
  return {std::atan2(d * c_u.y(), d * c_u.x()),
          (c_u.x() * c_uu.y() - c_u.y() * c_uu.x()) / c_u.squaredNorm()};
}

// A vibration term ramp(t) * amp * sin(w t + phase) with its first two derivatives.
Smooth ramped_sine(const Smooth& ramp, double amp, double freq_hz, double phase, double t_s) {
  const double w = kTwoPi * freq_hz;
  const double s = std::sin(w * t_s + phase), c = std::cos(w * t_s + phase);
  return {ramp.s * amp * s, ramp.ds * amp * s + ramp.s * amp * w * c,
          ramp.dds * amp * s + 2.0 * ramp.ds * amp * w * c - ramp.s * amp * w * w * s};
}

Eigen::Matrix3d euler_zyx(double yaw, double pitch, double roll) {
  return (Eigen::AngleAxisd(yaw, Eigen::Vector3d::UnitZ()) *
          Eigen::AngleAxisd(pitch, Eigen::Vector3d::UnitY()) *
          Eigen::AngleAxisd(roll, Eigen::Vector3d::UnitX()))
      .toRotationMatrix();
}

// Body angular rate of R = Rz(yaw) Ry(pitch) Rx(roll) from the Euler angle rates.
Eigen::Vector3d euler_zyx_body_rate(double pitch, double roll, const Eigen::Vector3d& rates) {
  const double droll = rates.x(), dpitch = rates.y(), dyaw = rates.z();
  const double sr = std::sin(roll), cr = std::cos(roll), sp = std::sin(pitch), cp = std::cos(pitch);
  return {droll - dyaw * sp, dpitch * cr + dyaw * sr * cp, -dpitch * sr + dyaw * cr * cp};
}

// The VN100 is mounted x forward, y right, z down in the vehicle's x-forward, z-up frame.
const Eigen::Matrix3d kR_vehicle_body = Eigen::Vector3d(1.0, -1.0, -1.0).asDiagonal();

}  // namespace

Smooth smoothstep5(double x) {
  if (x <= 0.0) return {0.0, 0.0, 0.0};
  if (x >= 1.0) return {1.0, 0.0, 0.0};
  const double x2 = x * x, x3 = x2 * x;
  return {x3 * (10.0 - 15.0 * x + 6.0 * x2), 30.0 * x2 * (1.0 - x) * (1.0 - x),
          60.0 * x * (1.0 - x) * (1.0 - 2.0 * x)};
}

const std::vector<std::string>& sequence_names() {
  static const std::vector<std::string> names = [] {
    std::vector<std::string> n;
    for (const auto& s : kSequences) n.emplace_back(s.name);
    return n;
  }();
  return names;
}

SequenceSpec make_sequence_spec(const std::string& name, uint64_t seed) {
  const auto* it = std::find_if(std::begin(kSequences), std::end(kSequences),
                                [&](const NamedSequence& s) { return name == s.name; });
  if (it == std::end(kSequences)) {
    std::string valid;
    for (const auto& n : sequence_names()) valid += (valid.empty() ? "" : ", ") + n;
    throw common::InputError("unknown sequence '" + name + "' (valid: " + valid + ")");
  }
  SequenceSpec spec;
  spec.name = name;
  spec.seed = seed == 0 ? it->seed : seed;
  spec.night = it->night;
  SimRandom rng(derive_seed(spec.seed, 1));
  spec.route = random_route(rng);
  spec.speed = random_speed(rng);
  spec.terrain = random_terrain(rng);
  for (int i = 0; i < it->flips; ++i)
    spec.flips.push_back({8.0 + 9.0 * i + rng.uniform(0, 3), 1.5});
  return spec;
}

SimTrajectory::SimTrajectory(const SequenceSpec& spec, double duration_s)
    : spec_(spec), ground_(spec.terrain), duration_s_(duration_s), knot_dt_s_(kKnotDt_s) {
  const auto knots = static_cast<size_t>(std::ceil((duration_s + kSpanMargin_s) / knot_dt_s_)) + 1;
  u_knots_.resize(knots);
  du_knots_.resize(knots);
  double u = spec_.route.u0_rad;
  const double h = knot_dt_s_ / kRk4StepsPerKnot;
  for (size_t i = 0; i < knots; ++i) {
    const double t = static_cast<double>(i) * knot_dt_s_;
    u_knots_[i] = u;
    du_knots_[i] = u_rate(t, u);
    for (int s = 0; s < kRk4StepsPerKnot; ++s) {  // classic RK4 on du/dt = v(t) / |C'(u)|
      const double ts = t + s * h;
      const double k1 = u_rate(ts, u);
      const double k2 = u_rate(ts + 0.5 * h, u + 0.5 * h * k1);
      const double k3 = u_rate(ts + 0.5 * h, u + 0.5 * h * k2);
      const double k4 = u_rate(ts + h, u + h * k3);
      u += h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4);
    }
  }
}

SimTrajectory::RouteEval SimTrajectory::eval_route(double u) const {
  const auto& r = spec_.route;
  double rho = 1.0, rho_u = 0.0, rho_uu = 0.0;
  for (size_t k = 0; k < r.harmonic.size(); ++k) {
    const double n = r.harmonic[k], arg = n * u + r.phase_rad[k];
    rho += r.eps[k] * std::cos(arg);
    rho_u -= r.eps[k] * n * std::sin(arg);
    rho_uu -= r.eps[k] * n * n * std::cos(arg);
  }
  rho *= r.radius_m;
  rho_u *= r.radius_m;
  rho_uu *= r.radius_m;
  const double c = std::cos(u), s = std::sin(u);
  RouteEval e;
  e.c = {r.aspect_x * rho * c, r.aspect_y * rho * s};
  e.c_u = {r.aspect_x * (rho_u * c - rho * s), r.aspect_y * (rho_u * s + rho * c)};
  e.c_uu = {r.aspect_x * (rho_uu * c - 2.0 * rho_u * s - rho * c),
            r.aspect_y * (rho_uu * s + 2.0 * rho_u * c - rho * s)};
  return e;
}

Eigen::Vector2d SimTrajectory::route_xy(double u_rad) const { return eval_route(u_rad).c; }

std::pair<double, double> SimTrajectory::route_span() const {
  const auto [lo, hi] = std::minmax_element(u_knots_.begin(), u_knots_.end());
  return {*lo, *hi};
}

SimTrajectory::Speed SimTrajectory::speed_at(double t_s) const {
  const auto& sp = spec_.speed;
  const Smooth ramp = smoothstep5((t_s - sp.static_s) / sp.ramp_s);
  double base = sp.mean_mps, base_t = 0.0;
  for (size_t k = 0; k < sp.amp_mps.size(); ++k) {
    const double w = kTwoPi * sp.freq_hz[k];
    base += sp.amp_mps[k] * std::sin(w * t_s + sp.phase_rad[k]);
    base_t += sp.amp_mps[k] * w * std::cos(w * t_s + sp.phase_rad[k]);
  }
  return {ramp.s * base, ramp.ds / sp.ramp_s * base + ramp.s * base_t};
}

double SimTrajectory::u_rate(double t_s, double u) const {
  return spec_.route.direction * speed_at(t_s).v / eval_route(u).c_u.norm();
}

double SimTrajectory::u_at(double t_s) const {
  const double x = std::clamp(t_s, 0.0, knot_dt_s_ * static_cast<double>(u_knots_.size() - 1));
  const auto i = std::min(static_cast<size_t>(x / knot_dt_s_), u_knots_.size() - 2);
  const double h = knot_dt_s_, tau = (x - static_cast<double>(i) * h) / h;
  const double tau2 = tau * tau, tau3 = tau2 * tau;  // cubic Hermite basis
  return (2 * tau3 - 3 * tau2 + 1) * u_knots_[i] + (tau3 - 2 * tau2 + tau) * h * du_knots_[i] +
         (-2 * tau3 + 3 * tau2) * u_knots_[i + 1] + (tau3 - tau2) * h * du_knots_[i + 1];
}

KinematicState SimTrajectory::state(double t_s) const {
  // Route position and its time derivatives by the chain rule through u(t).
  const double u = u_at(t_s);
  const RouteEval route = eval_route(u);
  const Speed speed = speed_at(t_s);
  const double dir = spec_.route.direction, s_norm = route.c_u.norm();
  const double du = dir * speed.v / s_norm;
  const double ds_du = route.c_u.dot(route.c_uu) / s_norm;
  const double ddu = dir * speed.v_t / s_norm - dir * speed.v * ds_du * du / (s_norm * s_norm);
  const Eigen::Vector2d xy = route.c, dxy = route.c_u * du;
  const Eigen::Vector2d ddxy = route.c_uu * du * du + route.c_u * ddu;

  // Height on the terrain plus bounce.
  Eigen::Vector2d grad;
  const double h = ground_.height_and_gradient(xy, grad);
  const Eigen::Matrix2d H = ground_.hessian(xy);
  const auto& sp = spec_.speed;
  const auto& vib = spec_.vibration;
  const Smooth ramp0 = smoothstep5((t_s - sp.static_s) / sp.ramp_s);
  const Smooth ramp{ramp0.s, ramp0.ds / sp.ramp_s, ramp0.dds / (sp.ramp_s * sp.ramp_s)};
  const Smooth bounce = ramped_sine(ramp, vib.bounce_amp_m, vib.bounce_freq_hz, 0.3, t_s);
  const double z = h + spec_.body_height_m + bounce.s;
  const double dz = grad.dot(dxy) + bounce.ds;
  const double ddz = dxy.dot(H * dxy) + grad.dot(ddxy) + bounce.dds;

  // Yaw: route tangent plus the flips; roll and pitch follow the terrain under the body.
  const Heading heading = tangent_heading(route.c_u, route.c_uu, spec_.route.direction);
  double yaw = heading.psi, dyaw = heading.psi_u * du;
  for (const auto& flip : spec_.flips) {
    const Smooth f = smoothstep5((t_s - flip.start_s) / flip.duration_s);
    yaw += kPi * f.s;
    dyaw += kPi * f.ds / flip.duration_s;
  }
  const Eigen::Vector2d fwd(std::cos(yaw), std::sin(yaw)), left(-std::sin(yaw), std::cos(yaw));
  const Eigen::Vector2d dgrad = H * dxy;
  const double slope_f = grad.dot(fwd), slope_l = grad.dot(left);
  const double dslope_f = dgrad.dot(fwd) + grad.dot(left) * dyaw;
  const double dslope_l = dgrad.dot(left) - grad.dot(fwd) * dyaw;
  const Smooth wob_r = ramped_sine(ramp, vib.roll_amp_rad, vib.roll_freq_hz, 1.1, t_s);
  const Smooth wob_p = ramped_sine(ramp, vib.pitch_amp_rad, vib.pitch_freq_hz, 2.0, t_s);
  const double pitch = -std::atan(slope_f) + wob_p.s;
  const double roll = std::atan(slope_l) + wob_r.s;
  const double dpitch = -dslope_f / (1.0 + slope_f * slope_f) + wob_p.ds;
  const double droll = dslope_l / (1.0 + slope_l * slope_l) + wob_r.ds;

  KinematicState st;
  st.p_world_m = {xy.x(), xy.y(), z};
  st.v_world_mps = {dxy.x(), dxy.y(), dz};
  st.a_world_mps2 = {ddxy.x(), ddxy.y(), ddz};
  st.R_world_body = euler_zyx(yaw, pitch, roll) * kR_vehicle_body;
  const Eigen::Vector3d omega_vehicle =
      euler_zyx_body_rate(pitch, roll, Eigen::Vector3d(droll, dpitch, dyaw));
  st.omega_body_radps = kR_vehicle_body.transpose() * omega_vehicle;
  return st;
}

}  // namespace qlio::dataset
