#include "host/estimator.hpp"

namespace qlio::host {

Estimator::Estimator(const EstimatorConfig& config)
    : config_(config), initializer_(config.init), history_(config.history_window_s) {}

ImuInput Estimator::scaled(const common::ImuSample& sample) const {
  return ImuInput{sample.acc_mps2 * acc_scale_, sample.gyro_radps};
}

void Estimator::record_pose() { history_.add({stamp_, belief_.x.T_world_body()}); }

bool Estimator::add_imu(const common::ImuSample& sample) {
  if (!initialized_) {
    if (auto init = initializer_.add(sample)) {
      initialized_ = true;
      belief_ = init->belief;
      acc_scale_ = init->acc_scale;
      stamp_ = sample.stamp;
      input_ = scaled(sample);
      record_pose();
    }
    return true;
  }
  if (sample.stamp <= stamp_) return false;
  step_to(sample.stamp, scaled(sample));
  return true;
}

void Estimator::step_to(common::Stamp t, const ImuInput& u_end) {
  const double dt_s = t.sec_since(stamp_);
  propagate(belief_, lerp(input_, u_end, 0.5), dt_s, config_.noise);
  input_ = u_end;
  stamp_ = t;
  record_pose();
}

void Estimator::propagate_to(common::Stamp t, const common::ImuSample& next) {
  if (!initialized_ || t <= stamp_) return;
  if (next.stamp <= t) {
    propagate_to(t);
    return;
  }
  const double s = t.sec_since(stamp_) / next.stamp.sec_since(stamp_);
  step_to(t, lerp(input_, scaled(next), s));
}

void Estimator::propagate_to(common::Stamp t) {
  if (!initialized_ || t <= stamp_) return;
  step_to(t, input_);
}

UpdateResult Estimator::update(const MeasurementModel& model) {
  const UpdateResult result = iterated_update(belief_, model, config_.update);
  if (result.applied) record_pose();
  return result;
}

UpdateResult Estimator::apply_update(const std::function<UpdateResult(Belief&)>& update) {
  const UpdateResult result = update(belief_);
  if (result.applied) record_pose();
  return result;
}

}  // namespace qlio::host
