#include "daemons/sensor_replay.hpp"

#include <algorithm>
#include <boost/asio/post.hpp>

namespace qlio::daemons {

SensorReplay::SensorReplay(boost::asio::io_context& io, common::SensorSource& source,
                           ReplayKind kind, ReplayConfig config)
    : io_(io), source_(source), kind_(kind), config_(config), timer_(io) {}

void SensorReplay::start(SteadyClock::time_point start, EventHandler on_event,
                         DoneHandler on_done) {
  start_ = start;
  started_ = true;
  on_event_ = std::move(on_event);
  on_done_ = std::move(on_done);
  read_batch();
  schedule_next();
}

double SensorReplay::replay_time_s(SteadyClock::time_point now) const {
  if (!started_) return 0.0;
  return std::chrono::duration<double>(now - start_).count() * config_.speed;
}

void SensorReplay::stop() {
  stopped_ = true;
  timer_.cancel();
}

bool SensorReplay::wanted(const common::SensorEvent& event) const {
  return (kind_ == ReplayKind::kLidar) == std::holds_alternative<common::LidarScan>(event);
}

SteadyClock::time_point SensorReplay::due(const common::SensorEvent& event) const {
  const double data_s = 1e-9 * static_cast<double>(common::available_at(event).ns - *first_ns_);
  return start_ + std::chrono::duration_cast<SteadyClock::duration>(
                      std::chrono::duration<double>(data_s / config_.speed));
}

void SensorReplay::read_batch() {
  for (std::size_t i = 0; i < config_.batch_events && !exhausted_; ++i) {
    std::optional<common::SensorEvent> event = source_.next();
    if (!event) {
      exhausted_ = true;
      break;
    }
    const int64_t t_ns = common::available_at(*event).ns;
    if (!first_ns_) first_ns_ = t_ns;
    if (config_.duration_s > 0.0 &&
        1e-9 * static_cast<double>(t_ns - *first_ns_) > config_.duration_s) {
      exhausted_ = true;
      break;
    }
    if (wanted(*event)) buffer_.push_back(std::move(*event));
  }
}

void SensorReplay::schedule_next() {
  if (stopped_ || waiting_) return;
  if (buffer_.empty()) {
    if (exhausted_) {
      done_ = true;
      if (on_done_) on_done_();
      return;
    }
    read_batch();  // nothing of our kind in the last batch: keep reading, one batch per handler
    boost::asio::post(io_, [this] { schedule_next(); });
    return;
  }
  waiting_ = true;
  timer_.expires_at(due(buffer_.front()));
  timer_.async_wait([this](const boost::system::error_code& ec) {
    waiting_ = false;
    if (!ec && !stopped_) on_timer();
  });
  if (buffer_.size() < config_.read_ahead_events && !exhausted_ && !reading_) {
    reading_ = true;
    boost::asio::post(io_, [this] {
      reading_ = false;
      if (!stopped_) read_batch();
    });
  }
}

void SensorReplay::on_timer() {
  common::SensorEvent event = std::move(buffer_.front());
  buffer_.pop_front();
  const SteadyClock::time_point t_due = due(event);
  const double late_s = std::chrono::duration<double>(SteadyClock::now() - t_due).count();
  max_late_s_ = std::max(max_late_s_, late_s);
  ++replayed_;
  on_event_(event, t_due);
  schedule_next();
}

}  // namespace qlio::daemons
