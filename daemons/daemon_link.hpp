#pragma once

#include <boost/asio/io_context.hpp>
#include <boost/asio/steady_timer.hpp>
#include <cstdint>
#include <functional>
#include <memory>
#include <system_error>
#include <vector>

#include "link/transport.hpp"

namespace qlio::daemons {

/// The link side both daemons share: the receive loop, sends with their errors counted, the drain
/// timer that ends a run the peer leaves unfinished, and the close. After close() (or once this
/// object is gone) none of its handlers calls back.
class DaemonLink {
 public:
  using MessageHandler = std::function<void(const link::Bytes&)>;
  using SentHandler = std::function<void(std::error_code)>;

  DaemonLink(boost::asio::io_context& io, link::Transport& transport);
  ~DaemonLink();
  DaemonLink(const DaemonLink&) = delete;
  DaemonLink& operator=(const DaemonLink&) = delete;

  /// Hands every received message to on_message until the link ends (then on_end, once: the peer
  /// or the transport closed) or close().
  void receive(MessageHandler on_message, std::function<void()> on_end);
  /// Sends in order; a failed send is counted (send_errors) and, with on_sent, reported.
  void send(link::Bytes message, SentHandler on_sent = {});
  void send_all(std::vector<link::Bytes> messages);
  /// Starts the drain timer unless it runs already: on_timeout after timeout_s.
  void drain(double timeout_s, std::function<void()> on_timeout);
  /// Cancels the drain timer and closes the transport. Idempotent.
  void close();

  bool closed() const { return closed_; }
  /// The peer or the transport ended the link (not our close()).
  bool ended() const { return ended_; }
  bool draining() const { return draining_; }
  /// Failed sends, except those the link lost (ISO-TP N_Bs: sends_lost).
  uint64_t send_errors() const { return send_errors_; }
  uint64_t sends_lost() const { return sends_lost_; }
  const link::Transport& transport() const { return transport_; }

 private:
  void receive_next();

  link::Transport& transport_;
  boost::asio::steady_timer drain_timer_;
  bool draining_ = false, closed_ = false, ended_ = false;
  uint64_t send_errors_ = 0;
  uint64_t sends_lost_ = 0;
  MessageHandler on_message_;
  std::function<void()> on_end_;
  std::shared_ptr<bool> alive_ = std::make_shared<bool>(true);  ///< handlers hold a weak_ptr
};

}  // namespace qlio::daemons
