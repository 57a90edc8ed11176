#include "dataset/sim_source.hpp"

#include <cmath>
#include <utility>

#include "common/error.hpp"

namespace qlio::dataset {

SimConfig sim_config_for(const DatasetProfile& profile, std::string sequence) {
  SimConfig c;
  c.sequence = std::move(sequence);
  c.lidar = profile.lidar;
  c.T_body_lidar = profile.T_body_lidar;
  c.ouster.columns = static_cast<int>(profile.ouster_columns);
  return c;
}
namespace {

std::unique_ptr<LidarSimulator> make_lidar(const SimConfig& c, const Scene& scene,
                                           const SimTrajectory& traj, uint64_t seed) {
  if (c.lidar == common::LidarKind::kOuster) {
    OusterConfig oc = c.ouster;
    if (!c.noise) oc.range_noise_m = 0.0;
    return std::make_unique<OusterSimulator>(scene, traj, c.T_body_lidar, seed, oc);
  }
  LivoxConfig lc = c.livox;
  if (!c.noise) lc.range_noise_m = 0.0;
  return std::make_unique<LivoxSimulator>(scene, traj, c.T_body_lidar, seed, lc);
}

void validate(const SimConfig& c) {
  if (!(c.duration_s > 0.0) || c.duration_s > 24.0 * 3600.0) {
    throw common::InputError("sim: duration must be in (0, 86400] s, got " +
                             std::to_string(c.duration_s));
  }
  const int cols = c.ouster.columns;
  if (cols != 512 && cols != 1024 && cols != 2048) {
    throw common::InputError("sim: Ouster columns must be 512, 1024 or 2048, got " +
                             std::to_string(cols) +
                             " (the profile's dataset.ouster_columns, unless --columns)");
  }
  if (c.ouster.rate_hz != 10.0 && c.ouster.rate_hz != 20.0) {
    throw common::InputError("sim: Ouster rate must be 10 or 20 Hz");
  }
}

}  // namespace

SimSource::SimSource(const SimConfig& config) : config_(config) {
  validate(config_);
  const SequenceSpec spec = make_sequence_spec(config_.sequence, config_.seed);
  t0_ = common::Stamp::from_sec(config_.start_time_s);
  seed_ = spec.seed;
  trajectory_ = std::make_unique<SimTrajectory>(spec, config_.duration_s);
  scene_ = std::make_unique<Scene>(generate_scene(*trajectory_, spec.seed, config_.scene));
  const uint64_t noise_seed = config_.noise_seed == 0 ? spec.seed : config_.noise_seed;
  lidar_ = make_lidar(config_, *scene_, *trajectory_, derive_seed(noise_seed, 3));
  lidar_->set_night(spec.night);
  ImuConfig imu = config_.imu;
  imu.noise = imu.noise && config_.noise;
  imu_ = std::make_unique<ImuSimulator>(*trajectory_, imu, derive_seed(noise_seed, 4));
  scan_count_ = static_cast<int64_t>(std::floor(config_.duration_s / lidar_->period_s() + 1e-9));
  imu_count_ = static_cast<int64_t>(std::floor(config_.duration_s / imu_->period_s() + 1e-9)) + 1;
}

std::optional<common::SensorEvent> SimSource::next() {
  const bool scans_left = next_scan_ < scan_count_, imu_left = next_imu_ < imu_count_;
  if (!scans_left && !imu_left) return std::nullopt;
  const auto scan_end = t0_.plus_ns(static_cast<int64_t>(
      std::llround(static_cast<double>(next_scan_ + 1) * lidar_->period_s() * 1e9)));
  const auto imu_at = t0_.plus_ns(
      static_cast<int64_t>(std::llround(static_cast<double>(next_imu_) * imu_->period_s() * 1e9)));
  // A sweep is delivered once complete; an IMU sample stamped at the same instant goes first.
  if (scans_left && (!imu_left || scan_end < imu_at)) return lidar_->scan(next_scan_++, t0_);
  return imu_->sample(next_imu_++, t0_);
}

std::string SimSource::describe() const {
  std::string sensor = config_.lidar == common::LidarKind::kOuster
                           ? "os1-128x" + std::to_string(config_.ouster.columns)
                           : std::string("mid-70");
  return "sim " + config_.sequence + " " + sensor;
}

common::StampedPose SimSource::ground_truth(common::Stamp stamp) const {
  const KinematicState st = trajectory_->state(stamp.sec_since(t0_));
  return {stamp, common::make_pose(st.R_world_body, st.p_world_m)};
}

common::Trajectory SimSource::ground_truth_at_scans() const {
  common::Trajectory gt;
  const auto period_ns = static_cast<int64_t>(std::llround(lidar_->period_s() * 1e9));
  for (int64_t k = 0; k < scan_count_; ++k)
    gt.push_back(ground_truth(t0_.plus_ns((k + 1) * period_ns)));
  return gt;
}

}  // namespace qlio::dataset
