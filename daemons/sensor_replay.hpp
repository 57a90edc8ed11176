#pragma once
// Replays one kind of event of a SensorSource in real time on an io_context: each event is handed
// over when the steady clock reaches start + (available_at(event) - first stamp) / speed, where
// the first stamp is that of the source's first event of any kind (so two replays of the same
// data, one of the scans and one of the IMU samples, share one time origin).

#include <boost/asio/io_context.hpp>
#include <boost/asio/steady_timer.hpp>
#include <chrono>
#include <cstddef>
#include <deque>
#include <functional>
#include <optional>

#include "common/sensor_data.hpp"
#include "common/sensor_source.hpp"

namespace qlio::daemons {

using SteadyClock = std::chrono::steady_clock;

enum class ReplayKind { kLidar, kImu };

struct ReplayConfig {
  double speed = 1.0;                  ///< data seconds per wall second
  std::size_t batch_events = 16;       ///< events read from the source per posted read
  std::size_t read_ahead_events = 64;  ///< keep at least this many of our kind buffered
  double duration_s = 0.0;             ///< stop after this much data time (0: all of it)
};

/// Reads the source in small batches posted to the io_context (so no single handler blocks on the
/// dataset for long) and fires a steady_timer per event. Not thread safe: the io_context's thread.
class SensorReplay {
 public:
  using EventHandler = std::function<void(const common::SensorEvent&, SteadyClock::time_point)>;
  using DoneHandler = std::function<void()>;

  SensorReplay(boost::asio::io_context& io, common::SensorSource& source, ReplayKind kind,
               ReplayConfig config = {});

  /// Starts the replay clock at `start`: on_event(event, due time) for every event of our kind in
  /// order, then on_done once the source is exhausted.
  void start(SteadyClock::time_point start, EventHandler on_event, DoneHandler on_done);
  void stop();

  bool done() const { return done_; }
  bool started() const { return started_; }
  SteadyClock::time_point start_time() const { return start_; }
  /// The replay clock: data seconds since the common time origin at `now`, (now - start) x
  /// speed; two replays of the same data that started together read the same (0 before start).
  double replay_time_s(SteadyClock::time_point now) const;
  std::size_t events_replayed() const { return replayed_; }
  /// Largest lateness of a hand-over behind its due time [s].
  double max_late_s() const { return max_late_s_; }

 private:
  void read_batch();
  void schedule_next();
  void on_timer();
  SteadyClock::time_point due(const common::SensorEvent& event) const;
  bool wanted(const common::SensorEvent& event) const;

  boost::asio::io_context& io_;
  common::SensorSource& source_;
  ReplayKind kind_;
  ReplayConfig config_;
  boost::asio::steady_timer timer_;
  std::deque<common::SensorEvent> buffer_;
  std::optional<int64_t> first_ns_;
  SteadyClock::time_point start_{};
  EventHandler on_event_;
  DoneHandler on_done_;
  bool started_ = false, exhausted_ = false, waiting_ = false, reading_ = false, stopped_ = false,
       done_ = false;
  std::size_t replayed_ = 0;
  double max_late_s_ = 0.0;
};

}  // namespace qlio::daemons
