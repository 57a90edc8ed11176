#pragma once
// The link emulator's CAN bridge: two CAN channels (SocketCAN on vcan0 and vcan1, or any
// CanChannel) joined into one emulated bus. A frame read on either side is submitted to one shared
// sim_link::CanBusModel at its arrival (RealTimeCanBus: arbitration by id, the frame-time model,
// in real time) and written to the other side when its transmission ends. Both directions share
// the bus, as on a real one.

#include <array>
#include <boost/asio/io_context.hpp>
#include <cstddef>
#include <cstdint>
#include <functional>
#include <memory>
#include <string>

#include "link/can_channel.hpp"
#include "link/real_time_can_bus.hpp"
#include "sim_link/can_bus_model.hpp"

namespace qlio::link {

struct CanBridgeStats {
  /// Per side (0, 1): frames read there and written to the other side.
  std::array<uint64_t, 2> frames_forwarded{};
  /// Frames read there the bus refuses: CAN FD frames on a classic bridge (not forwarded).
  std::array<uint64_t, 2> frames_rejected{};
  /// Writes to this side that failed (the frame is lost).
  std::array<uint64_t, 2> write_errors{};
  sim_link::CanBusStats bus;
};

/// Not thread safe: use it from its io_context's thread. The bridge reads each side's frames from
/// other nodes only (a CanChannel never reads its own writes: SocketCAN's CAN_RAW_RECV_OWN_MSGS
/// is off), so what it writes to a side is not read back and forwarded again. For CAN FD frames
/// on a classic bus the sides must be FD capable (else the kernel does not hand them up at all):
/// they are then counted and dropped.
class CanBridge {
 public:
  /// Called for every frame when its transmission ends, before it is written to the other side
  /// (node: the side it was read on). Exceptions propagate out of io.run().
  using CaptureHook = std::function<void(const RealTimeCanDelivery&)>;

  /// Starts reading both sides. The channels are closed by close(). Throws
  /// std::invalid_argument for an invalid bus config or a missing channel.
  CanBridge(boost::asio::io_context& io, std::array<std::shared_ptr<CanChannel>, 2> sides,
            const sim_link::CanBusConfig& bus);
  ~CanBridge();  ///< close()
  CanBridge(const CanBridge&) = delete;
  CanBridge& operator=(const CanBridge&) = delete;

  void set_capture_hook(CaptureHook hook);
  /// Stops the bus and closes both channels; frames still on the emulated bus are not written.
  /// Idempotent.
  void close();

  CanBridgeStats stats() const;
  double now_s() const;  ///< seconds since the bridge started
  /// e.g. "bridge socketcan:vcan0 <-> socketcan:vcan1 canfd:1M/5M"
  std::string describe() const;

  class Impl;  ///< shared with the handlers it starts

 private:
  std::shared_ptr<Impl> impl_;
};

}  // namespace qlio::link
