#include "link/isotp_transport.hpp"

#include <fmt/format.h>

#include <algorithm>
#include <boost/asio/post.hpp>
#include <boost/asio/steady_timer.hpp>
#include <chrono>
#include <cmath>
#include <deque>
#include <optional>
#include <stdexcept>
#include <utility>

#include "link/errors.hpp"

namespace qlio::link {

class IsoTpTransport::Impl : public std::enable_shared_from_this<Impl> {
 public:
  Impl(boost::asio::io_context& io, std::shared_ptr<CanChannel> channel, IsoTpConfig config)
      : io_(io),
        channel_(std::move(channel)),
        engine_(std::move(config)),
        timer_(io),
        epoch_(std::chrono::steady_clock::now()) {}

  void start();
  void async_send(Bytes message, SendHandler handler);
  void async_receive(ReceiveHandler handler);
  void close(std::error_code reason);
  TransportStats stats() const { return stats_; }
  IsoTpStats engine_stats() const { return engine_.stats(); }
  std::string describe() const;

 private:
  struct QueuedSend {
    Bytes message;
    SendHandler handler;
  };
  struct ActiveSend {
    SendHandler handler;
    std::size_t bytes = 0;
  };
  /// A frame written, its transmit confirmation not yet received.
  struct Unconfirmed {
    CanFrame frame;
    sim_link::IsoTpFrameType type = sim_link::IsoTpFrameType::kSingle;
    uint64_t number = 0;  ///< of its kind (flow control / data), counted from 1
  };
  static std::size_t kind(sim_link::IsoTpFrameType type) {
    return type == sim_link::IsoTpFrameType::kFlowControl ? 1 : 0;
  }
  /// Frames kept for confirmations that may never come (a server that drops them).
  static constexpr std::size_t kMaxUnconfirmed = 4096;

  double now_s() const {
    return std::chrono::duration<double>(std::chrono::steady_clock::now() - epoch_).count();
  }
  void read_next();
  void on_read(std::error_code error, const CanFrame& frame);
  void pump();
  void write(const IsoTpTxFrame& tx);
  void on_written(std::error_code error, const IsoTpTxFrame& tx);
  void on_tx_confirmed(const CanFrame& frame);
  void collect();
  void start_next_send();
  void complete_send(std::error_code result);
  void deliver(Bytes message);
  void arm_timer();
  void post_send_result(SendHandler handler, std::error_code result);

  boost::asio::io_context& io_;
  std::shared_ptr<CanChannel> channel_;  ///< owning, or not (the reference constructor)
  IsoTpEngine engine_;
  boost::asio::steady_timer timer_;
  std::chrono::steady_clock::time_point epoch_;
  std::optional<double> timer_deadline_s_;  ///< what the timer waits for, if it waits
  bool closed_ = false;
  bool write_in_flight_ = false;
  std::error_code last_frame_error_;  ///< the write of a send's last frame failed
  bool confirms_tx_ = false;          ///< the channel reports when a frame is on the wire
  std::deque<Unconfirmed> unconfirmed_;
  uint64_t frames_written_[2] = {0, 0};  ///< per kind (data, flow control)
  std::deque<QueuedSend> queued_sends_;
  std::optional<ActiveSend> active_send_;
  ReceiveHandler receive_handler_;
  std::deque<Bytes> received_;
  TransportStats stats_;
};

// ---- sending ----------------------------------------------------------------------------------

void IsoTpTransport::Impl::async_send(Bytes message, SendHandler handler) {
  if (closed_) {
    post_send_result(std::move(handler), LinkErrc::kClosed);
    return;
  }
  queued_sends_.push_back({std::move(message), std::move(handler)});
  start_next_send();
  pump();
}

void IsoTpTransport::Impl::start_next_send() {
  while (!active_send_ && !queued_sends_.empty()) {
    QueuedSend next = std::move(queued_sends_.front());
    queued_sends_.pop_front();
    const std::size_t bytes = next.message.size();
    const std::error_code refused = engine_.start_send(std::move(next.message), now_s());
    if (refused) {
      ++stats_.messages_failed;
      post_send_result(std::move(next.handler), refused);
    } else {
      active_send_ = ActiveSend{std::move(next.handler), bytes};
    }
  }
}

void IsoTpTransport::Impl::complete_send(std::error_code result) {
  if (!active_send_) return;
  if (!result && last_frame_error_) result = last_frame_error_;
  last_frame_error_ = {};
  if (result) {
    ++stats_.messages_failed;
  } else {
    ++stats_.messages_sent;
    stats_.payload_bytes_sent += active_send_->bytes;
  }
  post_send_result(std::move(active_send_->handler), result);
  active_send_.reset();
}

void IsoTpTransport::Impl::post_send_result(SendHandler handler, std::error_code result) {
  boost::asio::post(io_, [handler = std::move(handler), result] { handler(result); });
}

// ---- receiving --------------------------------------------------------------------------------

void IsoTpTransport::Impl::async_receive(ReceiveHandler handler) {
  std::error_code refused;
  if (closed_) {
    refused = LinkErrc::kClosed;
  } else if (receive_handler_) {
    refused = std::make_error_code(std::errc::operation_in_progress);
  } else if (received_.empty()) {
    receive_handler_ = std::move(handler);
    return;
  }
  Bytes message;
  if (!refused) {
    message = std::move(received_.front());
    received_.pop_front();
  }
  boost::asio::post(io_, [handler = std::move(handler), refused, m = std::move(message)]() mutable {
    handler(refused, std::move(m));
  });
}

void IsoTpTransport::Impl::deliver(Bytes message) {
  ++stats_.messages_received;
  stats_.payload_bytes_received += message.size();
  if (!receive_handler_) {
    received_.push_back(std::move(message));
    return;
  }
  boost::asio::post(io_, [handler = std::move(receive_handler_), m = std::move(message)]() mutable {
    handler({}, std::move(m));
  });
  receive_handler_ = nullptr;
}

void IsoTpTransport::Impl::read_next() {
  channel_->async_read([self = shared_from_this()](std::error_code error, const CanFrame& frame,
                                                   double) { self->on_read(error, frame); });
}

void IsoTpTransport::Impl::on_read(std::error_code error, const CanFrame& frame) {
  if (closed_) return;
  if (error) {
    close(error);
    return;
  }
  const IsoTpFrameResult result = engine_.on_frame(frame, now_s());
  if (result.status != IsoTpFrameStatus::kNotForUs) {
    ++stats_.frames_received;
    stats_.wire_bytes_received += frame.len;
    if (result.status == IsoTpFrameStatus::kDropped) ++stats_.frames_dropped;
  }
  pump();
  if (!closed_) read_next();
}

// ---- the pump: engine outputs, writes, timer --------------------------------------------------

void IsoTpTransport::Impl::pump() {
  if (closed_) return;
  const double now = now_s();
  engine_.poll(now);
  collect();
  if (!write_in_flight_) {
    if (std::optional<IsoTpTxFrame> tx = engine_.pop_frame(now)) write(*tx);
  }
  collect();
  arm_timer();
}

void IsoTpTransport::Impl::collect() {
  while (std::optional<Bytes> message = engine_.take_message()) deliver(std::move(*message));
  while (engine_.take_receive_error()) ++stats_.messages_failed;
  // A send's result waits for the write of its last frame (the engine reports it on the pop).
  if (write_in_flight_) return;
  while (std::optional<std::error_code> result = engine_.take_send_result()) complete_send(*result);
  start_next_send();
}

void IsoTpTransport::Impl::start() {
  // With transmit confirmations the timers that run from a frame's transmission (N_Bs after the
  // FF or a block's last CF, N_Cr after an FC, STmin) start when it really left: on a busy bus
  // a frame can wait in the bus queue far longer than N_Bs after its write completed.
  std::weak_ptr<Impl> weak = weak_from_this();
  confirms_tx_ = channel_->set_tx_confirm_handler([weak](const CanFrame& frame, double) {
    if (const std::shared_ptr<Impl> self = weak.lock()) self->on_tx_confirmed(frame);
  });
  if (confirms_tx_) engine_.expect_tx_confirmations();
  read_next();
}

void IsoTpTransport::Impl::on_tx_confirmed(const CanFrame& frame) {
  if (closed_) return;
  const auto it = std::find_if(unconfirmed_.begin(), unconfirmed_.end(),
                               [&](const Unconfirmed& u) { return u.frame == frame; });
  if (it == unconfirmed_.end()) return;  // not ours, or already given up on
  const Unconfirmed confirmed = *it;
  unconfirmed_.erase(unconfirmed_.begin(), it + 1);  // earlier ones lost their confirmation
  // Only the latest frame of its kind re-bases the engine's timers (on_frame_sent's contract).
  if (confirmed.number != frames_written_[kind(confirmed.type)]) return;
  engine_.on_frame_confirmed(confirmed.type, now_s());
  pump();
}

void IsoTpTransport::Impl::write(const IsoTpTxFrame& tx) {
  if (confirms_tx_) {
    if (unconfirmed_.size() == kMaxUnconfirmed) unconfirmed_.pop_front();
    unconfirmed_.push_back({tx.frame, tx.type, ++frames_written_[kind(tx.type)]});
  }
  write_in_flight_ = true;
  channel_->async_write(tx.frame, [self = shared_from_this(), tx](std::error_code error) {
    self->on_written(error, tx);
  });
}

void IsoTpTransport::Impl::on_written(std::error_code error, const IsoTpTxFrame& tx) {
  write_in_flight_ = false;
  if (closed_) return;
  if (!error) {
    ++stats_.frames_sent;
    stats_.wire_bytes_sent += tx.frame.len;
    engine_.on_frame_sent(tx.type, now_s());  // STmin and N_Bs count from here
  } else if (tx.type != sim_link::IsoTpFrameType::kFlowControl) {
    // A lost FC just lets the peer's N_Bs expire; a lost data frame ends our send.
    if (engine_.sending()) {
      engine_.abort_send(error);
    } else {
      last_frame_error_ = error;
    }
  }
  pump();
}

void IsoTpTransport::Impl::arm_timer() {
  // While a write is in flight its completion pumps; only the timeouts need the timer then.
  const double deadline_s = write_in_flight_ ? engine_.next_timeout_s() : engine_.next_deadline_s();
  if (std::isinf(deadline_s)) {
    if (timer_deadline_s_) timer_.cancel();
    timer_deadline_s_.reset();
    return;
  }
  if (timer_deadline_s_ == deadline_s) return;
  timer_deadline_s_ = deadline_s;
  // Rounded up (plus a microsecond) so the engine sees the deadline as reached when it fires.
  const auto offset = std::chrono::ceil<std::chrono::steady_clock::duration>(
      std::chrono::duration<double>(deadline_s) + std::chrono::microseconds(1));
  timer_.expires_at(epoch_ + offset);
  timer_.async_wait([self = shared_from_this(), deadline_s](boost::system::error_code error) {
    if (error == boost::asio::error::operation_aborted) return;
    if (self->timer_deadline_s_ == deadline_s) self->timer_deadline_s_.reset();
    self->pump();
  });
}

// ---- close ------------------------------------------------------------------------------------

void IsoTpTransport::Impl::close(std::error_code reason) {
  if (closed_) return;
  closed_ = true;
  if (active_send_) post_send_result(std::move(active_send_->handler), reason);
  active_send_.reset();
  for (QueuedSend& queued : queued_sends_) post_send_result(std::move(queued.handler), reason);
  queued_sends_.clear();
  if (receive_handler_) {
    boost::asio::post(io_,
                      [handler = std::move(receive_handler_), reason] { handler(reason, {}); });
    receive_handler_ = nullptr;
  }
  received_.clear();
  timer_.cancel();
  timer_deadline_s_.reset();
  channel_->close();
}

std::string IsoTpTransport::Impl::describe() const {
  const IsoTpConfig& c = engine_.config();
  return fmt::format("isotp:{} tx=0x{:X} rx=0x{:X}{} tx_dl={}", channel_->describe(), c.tx_id,
                     c.rx_id, c.fd ? " fd" : "", c.tx_dl);
}

// ---- the Transport ----------------------------------------------------------------------------

IsoTpTransport::IsoTpTransport(boost::asio::io_context& io, CanChannel& channel, IsoTpConfig config)
    : IsoTpTransport(io, std::shared_ptr<CanChannel>(std::shared_ptr<void>(), &channel),
                     std::move(config)) {}

IsoTpTransport::IsoTpTransport(boost::asio::io_context& io, std::shared_ptr<CanChannel> channel,
                               IsoTpConfig config) {
  if (!channel) throw std::invalid_argument("ISO-TP over no channel");
  if (config.fd && !channel->fd_capable()) {
    throw std::invalid_argument("ISO-TP over " + channel->describe() +
                                ": CAN FD configured on a classic CAN channel");
  }
  impl_ = std::make_shared<Impl>(io, std::move(channel), std::move(config));
  impl_->start();
}

IsoTpTransport::~IsoTpTransport() { close(); }

void IsoTpTransport::async_send(Bytes message, SendHandler handler) {
  impl_->async_send(std::move(message), std::move(handler));
}

void IsoTpTransport::async_receive(ReceiveHandler handler) {
  impl_->async_receive(std::move(handler));
}

void IsoTpTransport::close() { impl_->close(LinkErrc::kClosed); }

TransportStats IsoTpTransport::stats() const { return impl_->stats(); }

IsoTpStats IsoTpTransport::engine_stats() const { return impl_->engine_stats(); }

std::string IsoTpTransport::describe() const { return impl_->describe(); }

}  // namespace qlio::link
