#include "link/can_bus_client.hpp"

#include <fmt/format.h>

#include <algorithm>
#include <boost/asio/local/stream_protocol.hpp>
#include <boost/asio/post.hpp>
#include <boost/asio/read.hpp>
#include <boost/asio/write.hpp>
#include <deque>
#include <optional>
#include <stdexcept>
#include <system_error>
#include <utility>
#include <vector>

#include "link/can_bus_wire.hpp"
#include "link/errors.hpp"
#include "link/frame_inbox.hpp"

namespace qlio::link {
namespace {

using Socket = boost::asio::local::stream_protocol::socket;

/// Records per socket write at most (36 kB).
constexpr std::size_t kMaxBatchFrames = 512;

struct PendingWrite {
  CanBusFrameRecord record;
  CanChannel::WriteHandler handler;
};

}  // namespace

class CanBusClientChannel::Impl : public std::enable_shared_from_this<Impl> {
 public:
  Impl(boost::asio::io_context& io, CanBusClientConfig config)
      : io_(io), config_(std::move(config)), socket_(io), inbox_(io, config_.max_queued_frames) {}

  void connect();
  void start_read();
  void write(const CanFrame& frame, WriteHandler handler);
  void read(ReadHandler handler);
  void close(std::error_code reason);

  boost::asio::io_context& io_;
  CanBusClientConfig config_;
  Socket socket_;
  std::deque<PendingWrite> writes_;  ///< front: the batch being written
  bool writing_ = false;
  std::vector<uint8_t> batch_;    ///< the records of the batch being written
  std::size_t batch_frames_ = 0;  ///< frames in that batch
  CanBusDeliveryRecord read_buffer_{};
  FrameInbox inbox_;
  TxConfirmHandler tx_confirm_;
  /// Written to the socket, their handlers waiting for the transmit window; with their frame
  /// numbers (frames written to the socket so far, counted from 1).
  std::deque<std::pair<uint64_t, WriteHandler>> windowed_;
  uint64_t frames_written_ = 0;
  uint64_t frames_confirmed_ = 0;
  std::error_code closed_;  ///< set once closed (kClosed)
  uint64_t frames_dropped_ = 0;

 private:
  std::error_code check(const CanFrame& frame) const;
  void start_write();
  void on_written(const boost::system::error_code& ec);
  void on_delivery();
  /// Completes the writes the transmit window admits now.
  void release_window(std::error_code result);
};

void CanBusClientChannel::Impl::connect() {
  boost::system::error_code ec;
  socket_.connect(boost::asio::local::stream_protocol::endpoint(config_.socket_path), ec);
  if (ec) {
    throw std::system_error(
        make_error_code(LinkErrc::kDeviceError),
        fmt::format("can bus '{}': cannot connect: {} (is a CAN bus server listening there?)",
                    config_.socket_path, ec.message()));
  }
}

std::error_code CanBusClientChannel::Impl::check(const CanFrame& frame) const {
  if (closed_) return closed_;
  if (!is_valid(frame)) return LinkErrc::kMalformedFrame;
  if (frame.fd && !config_.fd_capable) return LinkErrc::kDeviceError;
  return {};
}

void CanBusClientChannel::Impl::write(const CanFrame& frame, WriteHandler handler) {
  if (const std::error_code refused = check(frame)) {
    boost::asio::post(io_, [handler = std::move(handler), refused] { handler(refused); });
    return;
  }
  writes_.push_back({encode_can_bus_record(frame), std::move(handler)});
  start_write();
}

void CanBusClientChannel::Impl::start_write() {
  if (writing_ || writes_.empty() || closed_) return;
  // Everything queued goes out in one write, so that the server always has the next frame.
  batch_frames_ = std::min(writes_.size(), kMaxBatchFrames);
  batch_.clear();
  for (std::size_t i = 0; i < batch_frames_; ++i) {
    batch_.insert(batch_.end(), writes_[i].record.begin(), writes_[i].record.end());
  }
  writing_ = true;
  boost::asio::async_write(socket_, boost::asio::buffer(batch_),
                           [self = shared_from_this()](boost::system::error_code ec, std::size_t) {
                             self->on_written(ec);
                           });
}

void CanBusClientChannel::Impl::on_written(const boost::system::error_code& ec) {
  writing_ = false;
  for (std::size_t i = 0; i < batch_frames_ && !writes_.empty(); ++i) {
    windowed_.emplace_back(++frames_written_, std::move(writes_.front().handler));
    writes_.pop_front();
  }
  batch_frames_ = 0;
  if (ec) {
    if (!closed_) close(LinkErrc::kClosed);  // the server went away: fail the rest
    release_window(LinkErrc::kClosed);
    return;
  }
  release_window({});
  start_write();
}

void CanBusClientChannel::Impl::release_window(std::error_code result) {
  std::vector<WriteHandler> handlers;
  while (!windowed_.empty() &&
         (result || windowed_.front().first - frames_confirmed_ < config_.tx_window_frames)) {
    handlers.push_back(std::move(windowed_.front().second));
    windowed_.pop_front();
  }
  for (WriteHandler& handler : handlers) handler(result);
}

void CanBusClientChannel::Impl::start_read() {
  boost::asio::async_read(socket_, boost::asio::buffer(read_buffer_),
                          [self = shared_from_this()](boost::system::error_code ec, std::size_t) {
                            if (self->closed_) return;
                            if (ec) {
                              self->close(LinkErrc::kClosed);
                              return;
                            }
                            self->on_delivery();
                            if (!self->closed_) self->start_read();
                          });
}

void CanBusClientChannel::Impl::on_delivery() {
  CanFrame frame;
  uint64_t t_end_ns = 0;
  bool tx_confirm = false;
  if (decode_can_bus_delivery(read_buffer_, frame, t_end_ns, tx_confirm)) {
    frames_dropped_ += 1;
    return;
  }
  const double t_s = static_cast<double>(t_end_ns) * 1e-9;
  if (tx_confirm) {
    frames_confirmed_ = std::min(frames_confirmed_ + 1, frames_written_);
    if (tx_confirm_) tx_confirm_(frame, t_s);
    if (!closed_) release_window({});
    return;
  }
  if (!inbox_.deliver(frame, t_s)) frames_dropped_ += 1;
}

void CanBusClientChannel::Impl::read(ReadHandler handler) {
  inbox_.read(std::move(handler), closed_);
}

void CanBusClientChannel::Impl::close(std::error_code reason) {
  if (closed_) return;
  closed_ = reason;
  boost::system::error_code ignored;
  socket_.close(ignored);
  // The batch in flight completes (with operation_aborted) through its own handler.
  const std::size_t in_flight = writing_ ? batch_frames_ : 0;
  while (writes_.size() > in_flight) {
    boost::asio::post(io_,
                      [handler = std::move(writes_.back().handler), reason] { handler(reason); });
    writes_.pop_back();
  }
  inbox_.close(reason);
  // Written, waiting for the window: they were handed to the server, which is gone now.
  while (!windowed_.empty()) {
    boost::asio::post(io_,
                      [handler = std::move(windowed_.front().second), reason] { handler(reason); });
    windowed_.pop_front();
  }
}

CanBusClientChannel::CanBusClientChannel(boost::asio::io_context& io, CanBusClientConfig config)
    : impl_(std::make_shared<Impl>(io, std::move(config))) {
  if (impl_->config_.tx_window_frames == 0) {
    throw std::invalid_argument("can bus client: tx_window_frames must be at least 1");
  }
  impl_->connect();
  impl_->start_read();
}

CanBusClientChannel::~CanBusClientChannel() { close(); }

void CanBusClientChannel::async_write(const CanFrame& frame, WriteHandler handler) {
  impl_->write(frame, std::move(handler));
}

void CanBusClientChannel::async_read(ReadHandler handler) { impl_->read(std::move(handler)); }

void CanBusClientChannel::close() { impl_->close(LinkErrc::kClosed); }

bool CanBusClientChannel::set_tx_confirm_handler(TxConfirmHandler handler) {
  impl_->tx_confirm_ = std::move(handler);
  return true;
}

bool CanBusClientChannel::fd_capable() const { return impl_->config_.fd_capable; }

std::string CanBusClientChannel::describe() const { return "canbus:" + impl_->config_.socket_path; }

uint64_t CanBusClientChannel::frames_dropped() const { return impl_->frames_dropped_; }

}  // namespace qlio::link
