#include "link/can_bridge.hpp"

#include <fmt/format.h>

#include <stdexcept>
#include <utility>

#include "link/can_bus_wire.hpp"

namespace qlio::link {

class CanBridge::Impl : public std::enable_shared_from_this<Impl> {
 public:
  Impl(boost::asio::io_context& io, std::array<std::shared_ptr<CanChannel>, 2> sides,
       const sim_link::CanBusConfig& bus)
      : sides_(std::move(sides)),
        bus_(io, bus, [this](const RealTimeCanDelivery& d) { deliver(d); }) {}

  void start() {
    read(0);
    read(1);
  }

  void close() {
    if (closed_) return;
    closed_ = true;
    bus_.close();
    for (const auto& side : sides_) side->close();
  }

  std::array<std::shared_ptr<CanChannel>, 2> sides_;
  RealTimeCanBus bus_;
  CaptureHook hook_;
  CanBridgeStats stats_;
  bool closed_ = false;

 private:
  void read(std::size_t side) {
    sides_[side]->async_read(
        [self = shared_from_this(), side](std::error_code ec, const CanFrame& frame, double) {
          if (self->closed_ || ec) return;  // a side that ends (closed) stops forwarding
          self->on_frame(side, frame);
          self->read(side);
        });
  }

  void on_frame(std::size_t side, const CanFrame& frame) {
    try {
      sim_link::validate_frame(bus_.config(), to_bus_frame(frame));
    } catch (const std::invalid_argument&) {
      stats_.frames_rejected[side] += 1;  // CAN FD on a classic bus
      return;
    }
    bus_.submit(side, frame);
  }

  void deliver(const RealTimeCanDelivery& d) {
    if (hook_) hook_(d);
    if (d.lost) return;
    // A frame of a side goes to the other; background traffic (other nodes) to both.
    if (d.node < 2) stats_.frames_forwarded[d.node] += 1;
    for (std::size_t side = 0; side < 2; ++side) {
      if (side == d.node) continue;
      sides_[side]->async_write(d.frame, [self = shared_from_this(), side](std::error_code ec) {
        if (ec && !self->closed_) self->stats_.write_errors[side] += 1;
      });
    }
  }
};

CanBridge::CanBridge(boost::asio::io_context& io, std::array<std::shared_ptr<CanChannel>, 2> sides,
                     const sim_link::CanBusConfig& bus) {
  if (!sides[0] || !sides[1]) throw std::invalid_argument("CAN bridge: a side has no channel");
  impl_ = std::make_shared<Impl>(io, std::move(sides), bus);
  impl_->start();
}

CanBridge::~CanBridge() { close(); }

void CanBridge::set_capture_hook(CaptureHook hook) { impl_->hook_ = std::move(hook); }

void CanBridge::close() { impl_->close(); }

CanBridgeStats CanBridge::stats() const {
  CanBridgeStats stats = impl_->stats_;
  stats.bus = impl_->bus_.stats();
  return stats;
}

double CanBridge::now_s() const { return impl_->bus_.now_s(); }

std::string CanBridge::describe() const {
  return fmt::format("bridge {} <-> {} {}", impl_->sides_[0]->describe(),
                     impl_->sides_[1]->describe(), impl_->bus_.describe());
}

}  // namespace qlio::link
