#pragma once
// Helpers for the CAN bus tests: a CanBusServer on its own thread (as a separate server process
// would run), socket paths, frame collectors and test frames.

#include <unistd.h>

#include <atomic>
#include <boost/asio/executor_work_guard.hpp>
#include <boost/asio/io_context.hpp>
#include <boost/asio/post.hpp>
#include <chrono>
#include <cstdint>
#include <filesystem>
#include <memory>
#include <string>
#include <system_error>
#include <thread>
#include <utility>
#include <vector>

#include "common/steady_clock.hpp"
#include "link/can_bus_server.hpp"
#include "link/can_channel.hpp"
#include "link/can_frame.hpp"
#include "sim_link/can_bus_model.hpp"

namespace qlio::link::test {

/// A fresh socket path in the temp directory (short enough for sun_path).
inline std::string unique_socket_path() {
  static std::atomic<int> counter{0};
  const std::filesystem::path path =
      std::filesystem::temp_directory_path() /
      ("qlio-canbus-" + std::to_string(::getpid()) + "-" + std::to_string(counter++) + ".sock");
  return path.string();
}

/// The steady clock, the time base of the CAN bus records.
using common::steady_now_s;

/// A CanBusServer running on its own io_context thread. Its records (capture hook) and stats
/// are read after stop().
class BusServerThread {
 public:
  explicit BusServerThread(sim_link::CanBusConfig bus, std::string path = unique_socket_path())
      : work_(boost::asio::make_work_guard(io_)) {
    CanBusServerConfig config;
    config.socket_path = std::move(path);
    config.bus = bus;
    server_ = std::make_unique<CanBusServer>(io_, config);
    server_->set_capture_hook([this](const CanBusServerRecord& r) { records_.push_back(r); });
    thread_ = std::thread([this] { io_.run(); });
  }
  ~BusServerThread() { stop(); }
  BusServerThread(const BusServerThread&) = delete;
  BusServerThread& operator=(const BusServerThread&) = delete;

  const std::string& path() const { return server_->socket_path(); }

  /// Closes the server on its thread and joins it. Idempotent.
  void stop() {
    if (!thread_.joinable()) return;
    boost::asio::post(io_, [this] {
      stats_ = server_->stats();
      server_->close();
      work_.reset();
    });
    thread_.join();
  }

  /// After stop(): every frame that crossed the bus, in bus order.
  const std::vector<CanBusServerRecord>& records() const { return records_; }
  /// After stop(): the server's counters at the moment it closed.
  const CanBusServerStats& stats() const { return stats_; }

 private:
  boost::asio::io_context io_;
  boost::asio::executor_work_guard<boost::asio::io_context::executor_type> work_;
  std::unique_ptr<CanBusServer> server_;
  std::vector<CanBusServerRecord> records_;
  CanBusServerStats stats_;
  std::thread thread_;
};

struct ReceivedFrame {
  CanFrame frame;
  double t_s = 0.0;       ///< the channel's time for it (on-wire end for the bus client)
  double t_recv_s = 0.0;  ///< steady clock when the read handler ran
};

/// Reads from a channel until an error, keeping every frame. Construct after the channel (it is
/// destroyed first; a read handler posted by the channel's close is then never run).
class FrameCollector {
 public:
  explicit FrameCollector(CanChannel& channel) : channel_(channel) { read_next(); }

  std::vector<ReceivedFrame> frames;
  std::error_code error;

 private:
  void read_next() {
    channel_.async_read([this](std::error_code ec, const CanFrame& frame, double t_s) {
      if (ec) {
        error = ec;
        return;
      }
      frames.push_back({frame, t_s, steady_now_s()});
      read_next();
    });
  }

  CanChannel& channel_;
};

/// A classic data frame with len pattern bytes.
inline CanFrame test_frame(uint32_t id, uint8_t len = 8, uint8_t seed = 0, bool extended = false) {
  CanFrame frame;
  frame.id = id;
  frame.extended = extended;
  frame.len = len;
  for (uint8_t i = 0; i < len; ++i) frame.data[i] = static_cast<uint8_t>(seed * 31 + i * 7 + 1);
  return frame;
}

inline CanFrame test_fd_frame(uint32_t id, uint8_t len, uint8_t seed, bool brs = true) {
  CanFrame frame = test_frame(id, 0, seed);
  frame.fd = true;
  frame.brs = brs;
  frame.len = len;
  for (uint8_t i = 0; i < len; ++i) frame.data[i] = static_cast<uint8_t>(seed * 31 + i * 7 + 1);
  return frame;
}

/// Writes the frames in order; counts completions and keeps the errors.
struct WriteTally {
  std::size_t done = 0;
  std::vector<std::error_code> errors;
};

inline void write_all(CanChannel& channel, const std::vector<CanFrame>& frames, WriteTally& tally) {
  for (const CanFrame& frame : frames) {
    channel.async_write(frame, [&tally](std::error_code ec) {
      tally.done += 1;
      if (ec) tally.errors.push_back(ec);
    });
  }
}

}  // namespace qlio::link::test
