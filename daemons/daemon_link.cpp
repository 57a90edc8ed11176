#include "daemons/daemon_link.hpp"

#include <chrono>

#include "link/errors.hpp"

namespace qlio::daemons {

DaemonLink::DaemonLink(boost::asio::io_context& io, link::Transport& transport)
    : transport_(transport), drain_timer_(io) {}

DaemonLink::~DaemonLink() { alive_.reset(); }

void DaemonLink::receive(MessageHandler on_message, std::function<void()> on_end) {
  on_message_ = std::move(on_message);
  on_end_ = std::move(on_end);
  receive_next();
}

void DaemonLink::receive_next() {
  std::weak_ptr<bool> alive = alive_;
  transport_.async_receive([this, alive](std::error_code ec, link::Bytes bytes) {
    if (alive.expired() || closed_) return;
    if (ec) {
      ended_ = true;
      if (on_end_) on_end_();  // the peer or the transport closed: nothing more will arrive
      return;
    }
    on_message_(bytes);
    if (!closed_) receive_next();
  });
}

void DaemonLink::send(link::Bytes message, SentHandler on_sent) {
  std::weak_ptr<bool> alive = alive_;
  transport_.async_send(std::move(message),
                        [this, alive, on_sent = std::move(on_sent)](std::error_code ec) {
                          if (alive.expired()) return;
                          // A send the link's end aborted (our close, the peer's, the
                          // transport's failure, which ended the receive too) is not a send
                          // error: the end is reported as such.
                          const bool aborted = closed_ || ended_ || ec == link::LinkErrc::kClosed;
                          // No flow control in time: the link lost the FF or its FC (a loss
                          // the impairment or a real bus causes), not a broken link.
                          if (!aborted && ec == link::LinkErrc::kTimeoutBs) {
                            ++sends_lost_;
                          } else if (!aborted && ec) {
                            ++send_errors_;
                          }
                          if (on_sent && !closed_) on_sent(ec);
                        });
}

void DaemonLink::send_all(std::vector<link::Bytes> messages) {
  for (auto& bytes : messages) send(std::move(bytes));
}

void DaemonLink::drain(double timeout_s, std::function<void()> on_timeout) {
  if (draining_ || closed_) return;
  draining_ = true;
  drain_timer_.expires_after(std::chrono::duration_cast<std::chrono::steady_clock::duration>(
      std::chrono::duration<double>(timeout_s)));
  std::weak_ptr<bool> alive = alive_;
  drain_timer_.async_wait(
      [this, alive, on_timeout = std::move(on_timeout)](const boost::system::error_code& ec) {
        if (!alive.expired() && !ec && !closed_) on_timeout();
      });
}

void DaemonLink::close() {
  if (closed_) return;
  closed_ = true;
  drain_timer_.cancel();
  transport_.close();
}

}  // namespace qlio::daemons
