#pragma once
// sim_link::CanBusModel on the steady clock: the real-time core the userspace CAN bus server
// (link/can_bus_server.hpp) and the SocketCAN bridge (link/can_bridge.hpp) share. A frame is
// submitted at its arrival, a steady_timer fires at the model's next event, and every frame whose
// transmission ended is handed to the delivery handler, so bit rate and arbitration hold in real
// time. Where a frame is read late (a loaded machine), the bus idles meanwhile, as if the node had
// been late.

#include <boost/asio/io_context.hpp>
#include <cstddef>
#include <cstdint>
#include <functional>
#include <memory>
#include <string>

#include "link/can_frame.hpp"
#include "sim_link/can_bus_model.hpp"

namespace qlio::link {

/// One frame at the end of its transmission.
struct RealTimeCanDelivery {
  std::size_t node = 0;  ///< the sender
  CanFrame frame;
  double t_start_s = 0.0;  ///< seconds since the bus started
  double t_end_s = 0.0;    ///< end of the intermission: when the other nodes receive it
  uint64_t t_end_ns = 0;   ///< t_end on the steady clock (CLOCK_MONOTONIC ns)
  /// Lost at the receivers (the model's loss impairment): it crossed the bus, but the driver
  /// does not deliver it.
  bool lost = false;
  /// When the frame was submitted to the bus (its arrival), seconds since the bus started.
  double t_ready_s = 0.0;
};

/// Not thread safe: use it from its io_context's thread.
class RealTimeCanBus {
 public:
  using DeliveryHandler = std::function<void(const RealTimeCanDelivery&)>;

  /// Throws std::invalid_argument for an invalid bus config. The handler runs on the io_context
  /// for every completed transmission, in bus order, until close(): at its end, or with the
  /// config's delay/jitter impairment at the model's t_deliver_s (its times stay the wire's).
  RealTimeCanBus(boost::asio::io_context& io, const sim_link::CanBusConfig& config,
                 DeliveryHandler on_delivery);
  ~RealTimeCanBus();  ///< close()
  RealTimeCanBus(const RealTimeCanBus&) = delete;
  RealTimeCanBus& operator=(const RealTimeCanBus&) = delete;

  /// Queues `node`'s frame, ready now. Throws std::invalid_argument for a frame the bus refuses
  /// (sim_link::validate_frame: e.g. CAN FD on a classic bus); check it first where that is an
  /// input error.
  void submit(std::size_t node, const CanFrame& frame);
  /// The node left the bus: its queued frames are dropped (counted in stats().frames_dropped).
  void remove_node(std::size_t node);
  /// Stops the timer; no delivery runs afterwards. Idempotent.
  void close();

  const sim_link::CanBusConfig& config() const;
  sim_link::CanBusStats stats() const;
  /// Seconds since the bus started (the model's time axis).
  double now_s() const;
  /// A time on that axis as CLOCK_MONOTONIC nanoseconds.
  uint64_t to_ns(double t_s) const;
  /// The bus as a link spec: "can:500k" or "canfd:1M/5M".
  std::string describe() const;

  class Impl;  ///< shared with the timer's handler

 private:
  std::shared_ptr<Impl> impl_;
};

}  // namespace qlio::link
