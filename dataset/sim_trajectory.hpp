#pragma once

#include <Eigen/Core>
#include <array>
#include <string>
#include <vector>

#include "dataset/sim_ground.hpp"

namespace qlio::dataset {

/// Star-shaped closed route in the plane: r(u) = radius (1 + sum_k eps_k cos(k u + phase_k)),
/// xy(u) = (aspect_x r cos u, aspect_y r sin u). It never crosses itself and never has a cusp.
struct RouteShape {
  double radius_m = 80.0;
  double aspect_x = 1.0;
  double aspect_y = 1.0;
  std::array<int, 3> harmonic = {2, 3, 5};
  std::array<double, 3> eps = {0.1, 0.05, 0.02};
  std::array<double, 3> phase_rad = {0.0, 0.0, 0.0};
  double u0_rad = 0.0;  ///< where on the loop the run starts
  int direction = 1;    ///< +1 counter-clockwise, -1 clockwise
};

/// Forward speed: zero while static, a smooth ramp, then mean + two sinusoids [m/s].
struct SpeedProfile {
  double static_s = 1.0;  ///< standstill at the start (for IMU initialization)
  double ramp_s = 3.0;    ///< smooth acceleration from rest
  double mean_mps = 4.0;
  std::array<double, 2> amp_mps = {1.2, 0.6};
  std::array<double, 2> freq_hz = {0.05, 0.13};
  std::array<double, 2> phase_rad = {0.0, 0.0};
};

/// A rapid in-place 180-degree yaw rotation of the body (night13).
struct YawFlip {
  double start_s = 0.0;
  double duration_s = 1.5;
};

/// Small body vibration of an ATV: roll/pitch wobble and vertical bounce, scaled by the speed ramp
/// so that the vehicle is perfectly still while static.
struct Vibration {
  double roll_amp_rad = 0.005, roll_freq_hz = 2.3;
  double pitch_amp_rad = 0.004, pitch_freq_hz = 3.1;
  double bounce_amp_m = 0.003, bounce_freq_hz = 4.2;
};

/// Everything that defines one simulated sequence's motion and world.
struct SequenceSpec {
  std::string name;
  uint64_t seed = 1;
  bool night = false;
  RouteShape route;
  SpeedProfile speed;
  std::vector<YawFlip> flips;
  Vibration vibration;
  std::vector<TerrainWave> terrain;
  double body_height_m = 1.4;  ///< IMU height above ground
};

/// The six named sequences modelled on the paper's MCD NTU runs.
const std::vector<std::string>& sequence_names();

/// The spec of a named sequence; `seed` 0 means the sequence's own default seed.
/// Throws common::InputError for an unknown name (listing the valid ones).
SequenceSpec make_sequence_spec(const std::string& name, uint64_t seed = 0);

/// Ground truth kinematics of the IMU (body) frame at one instant.
struct KinematicState {
  Eigen::Matrix3d R_world_body = Eigen::Matrix3d::Identity();
  Eigen::Vector3d p_world_m = Eigen::Vector3d::Zero();
  Eigen::Vector3d v_world_mps = Eigen::Vector3d::Zero();
  Eigen::Vector3d a_world_mps2 = Eigen::Vector3d::Zero();
  Eigen::Vector3d omega_body_radps = Eigen::Vector3d::Zero();
};

/// A smooth, analytic ATV trajectory: position, attitude and their derivatives in closed form
/// (the route parameter u(t) is integrated once at construction so that speed follows the
/// profile exactly). The body frame is the VN100's: x forward, y right, z down.
class SimTrajectory {
 public:
  SimTrajectory(const SequenceSpec& spec, double duration_s);

  /// State at time t [s] since the sequence start (clamped to the integrated span).
  KinematicState state(double t_s) const;
  double duration_s() const { return duration_s_; }
  const GroundField& ground() const { return ground_; }

  /// Planar route point at route parameter u (no height); for placing the scene around it.
  Eigen::Vector2d route_xy(double u_rad) const;
  /// Route parameters spanned by the run [u_min, u_max].
  std::pair<double, double> route_span() const;

 private:
  struct RouteEval {
    Eigen::Vector2d c, c_u, c_uu;
  };
  struct Speed {
    double v, v_t;
  };
  RouteEval eval_route(double u) const;
  Speed speed_at(double t_s) const;
  double u_rate(double t_s, double u) const;
  double u_at(double t_s) const;

  SequenceSpec spec_;
  GroundField ground_;
  double duration_s_;
  double knot_dt_s_;
  std::vector<double> u_knots_;
  std::vector<double> du_knots_;
};

/// Quintic smoothstep s(x) on [0,1] with its first two derivatives (C2-continuous transitions).
struct Smooth {
  double s, ds, dds;
};
Smooth smoothstep5(double x);

}  // namespace qlio::dataset
