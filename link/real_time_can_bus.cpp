#include "link/real_time_can_bus.hpp"

#include <fmt/format.h>

#include <algorithm>
#include <boost/asio/steady_timer.hpp>
#include <chrono>
#include <deque>
#include <optional>
#include <utility>

#include "link/can_bus_wire.hpp"
#include "sim_link/link_config.hpp"

namespace qlio::link {
namespace {
using Clock = std::chrono::steady_clock;
}  // namespace

class RealTimeCanBus::Impl : public std::enable_shared_from_this<Impl> {
 public:
  Impl(boost::asio::io_context& io, const sim_link::CanBusConfig& config, DeliveryHandler handler)
      : model_(config),
        timer_(io),
        delivery_timer_(io),
        epoch_(Clock::now()),
        handler_(std::move(handler)) {}

  double now_s() const { return std::chrono::duration<double>(Clock::now() - epoch_).count(); }
  uint64_t to_ns(double t_s) const {
    const auto t =
        epoch_ + std::chrono::round<std::chrono::nanoseconds>(std::chrono::duration<double>(t_s));
    return static_cast<uint64_t>(
        std::chrono::duration_cast<std::chrono::nanoseconds>(t.time_since_epoch()).count());
  }

  void submit(std::size_t node, const CanFrame& frame) {
    if (closed_) return;
    // Submitted at its arrival; the model only lets it compete for starts from then on, also
    // when the timer for an earlier start is late.
    const double t_s = model_now_s();
    model_.submit(node, to_bus_frame(frame), t_s);
    pump(t_s);
  }

  void start() { schedule(); }

  void close() {
    closed_ = true;  // the handler stays: close() may run inside it
    timer_.cancel();
    delivery_timer_.cancel();
  }

  sim_link::CanBusModel model_;
  boost::asio::steady_timer timer_;
  /// Frames the impairments' delay holds back after their end (t_deliver_s), in bus order.
  std::deque<std::pair<double, RealTimeCanDelivery>> delayed_;
  boost::asio::steady_timer delivery_timer_;
  Clock::time_point epoch_;
  DeliveryHandler handler_;
  bool closed_ = false;

 private:
  /// The model's time for an event now (never behind the model).
  double model_now_s() const { return std::max(now_s(), model_.now_s()); }

  /// Runs the model up to t_s, delivers what ended, re-arms the timer for the next event.
  void pump(double t_s) {
    const bool was_delaying = !delayed_.empty();
    for (const sim_link::CanTransmission& tx : model_.advance_to(t_s)) {
      if (closed_) return;
      RealTimeCanDelivery d{tx.node,     from_bus_frame(tx.frame), tx.t_start_s,
                            tx.t_end_s,  to_ns(tx.t_end_s),        tx.lost,
                            tx.t_ready_s};
      if (delayed_.empty() && tx.t_deliver_s <= tx.t_end_s) {
        handler_(d);
      } else {  // a delay impairment: handed over at t_deliver_s (in order)
        delayed_.emplace_back(tx.t_deliver_s, d);
      }
    }
    if (!was_delaying && !delayed_.empty()) schedule_delivery();
    schedule();
  }

  void schedule_delivery() {
    if (closed_ || delayed_.empty()) return;
    delivery_timer_.expires_at(epoch_ + std::chrono::ceil<Clock::duration>(
                                            std::chrono::duration<double>(delayed_.front().first)));
    delivery_timer_.async_wait([self = shared_from_this()](boost::system::error_code ec) {
      if (ec || self->closed_) return;
      const double now_s = self->now_s();
      while (!self->delayed_.empty() && self->delayed_.front().first <= now_s) {
        const RealTimeCanDelivery d = self->delayed_.front().second;
        self->delayed_.pop_front();
        self->handler_(d);
        if (self->closed_) return;
      }
      self->schedule_delivery();
    });
  }

  void schedule() {
    if (closed_) return;
    const std::optional<double> next_s = model_.next_event_s();
    if (!next_s) return;
    timer_.expires_at(epoch_ +
                      std::chrono::ceil<Clock::duration>(std::chrono::duration<double>(*next_s)));
    timer_.async_wait([self = shared_from_this()](boost::system::error_code ec) {
      if (ec || self->closed_) return;
      self->pump(self->model_now_s());
    });
  }
};

RealTimeCanBus::RealTimeCanBus(boost::asio::io_context& io, const sim_link::CanBusConfig& config,
                               DeliveryHandler on_delivery)
    : impl_(std::make_shared<Impl>(io, config, std::move(on_delivery))) {
  impl_->start();  // background traffic runs from the start, without any node
}

RealTimeCanBus::~RealTimeCanBus() { close(); }

void RealTimeCanBus::submit(std::size_t node, const CanFrame& frame) { impl_->submit(node, frame); }

void RealTimeCanBus::remove_node(std::size_t node) { impl_->model_.remove_node(node); }

void RealTimeCanBus::close() { impl_->close(); }

const sim_link::CanBusConfig& RealTimeCanBus::config() const { return impl_->model_.config(); }

sim_link::CanBusStats RealTimeCanBus::stats() const { return impl_->model_.stats(); }

double RealTimeCanBus::now_s() const { return impl_->now_s(); }

uint64_t RealTimeCanBus::to_ns(double t_s) const { return impl_->to_ns(t_s); }

std::string RealTimeCanBus::describe() const {
  const sim_link::CanBusConfig& bus = config();
  if (!bus.fd) return "can:" + sim_link::format_rate(bus.bitrate_bps);
  return fmt::format("canfd:{}/{}", sim_link::format_rate(bus.bitrate_bps),
                     sim_link::format_rate(bus.data_bitrate_bps));
}

}  // namespace qlio::link
