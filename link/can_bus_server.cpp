#include "link/can_bus_server.hpp"

#include <fmt/format.h>
#include <sys/stat.h>
#include <unistd.h>

#include <boost/asio/local/stream_protocol.hpp>
#include <boost/asio/read.hpp>
#include <boost/asio/write.hpp>
#include <cerrno>
#include <deque>
#include <map>
#include <system_error>
#include <utility>
#include <vector>

#include "link/can_bus_wire.hpp"
#include "link/errors.hpp"
#include "link/real_time_can_bus.hpp"

namespace qlio::link {
namespace {

using Socket = boost::asio::local::stream_protocol::socket;

[[noreturn]] void throw_listen_error(const std::string& path, const std::string& why) {
  throw std::system_error(make_error_code(LinkErrc::kDeviceError),
                          fmt::format("can bus server '{}': cannot listen: {}", path, why));
}

/// Removes a socket file nobody accepts on (left by a server that died); refuses other files and
/// live sockets.
void remove_stale_socket(boost::asio::io_context& io, const std::string& path) {
  struct stat st {};
  if (::lstat(path.c_str(), &st) != 0) return;  // nothing there
  if (!S_ISSOCK(st.st_mode)) throw_listen_error(path, "the path exists and is not a socket");
  Socket probe(io);
  boost::system::error_code ec;
  probe.connect(boost::asio::local::stream_protocol::endpoint(path), ec);
  if (!ec) throw_listen_error(path, "another server is listening there");
  if (::unlink(path.c_str()) != 0) {
    throw_listen_error(path,
                       "cannot remove the stale socket: " + std::generic_category().message(errno));
  }
}

struct Session {
  Session(std::size_t node, Socket socket) : node(node), socket(std::move(socket)) {}

  std::size_t node;
  Socket socket;
  CanBusFrameRecord read_buffer{};
  std::deque<CanBusDeliveryRecord> outbox;  ///< front: being written
  bool writing = false;
};

}  // namespace

class CanBusServer::Impl : public std::enable_shared_from_this<Impl> {
 public:
  Impl(boost::asio::io_context& io, CanBusServerConfig config)
      : io_(io),
        config_(std::move(config)),
        bus_(io, config_.bus, [this](const RealTimeCanDelivery& d) { deliver(d); }),
        acceptor_(io) {}

  void listen();
  void close();
  double now_s() const { return bus_.now_s(); }

  boost::asio::io_context& io_;
  CanBusServerConfig config_;
  RealTimeCanBus bus_;  ///< the model on the steady clock
  boost::asio::local::stream_protocol::acceptor acceptor_;
  CaptureHook hook_;
  std::map<std::size_t, std::shared_ptr<Session>> sessions_;
  CanBusServerStats stats_;
  std::size_t next_node_ = 0;
  bool listening_ = false;
  bool closed_ = false;

 private:
  void start_accept();
  void start_read(const std::shared_ptr<Session>& session);
  void on_record(const std::shared_ptr<Session>& session);
  void start_write(const std::shared_ptr<Session>& session);
  void drop(const std::shared_ptr<Session>& session);
  void deliver(const RealTimeCanDelivery& delivery);
};

void CanBusServer::Impl::listen() {
  const std::string& path = config_.socket_path;
  if (path.empty()) throw_listen_error(path, "no socket path");
  remove_stale_socket(io_, path);
  boost::system::error_code ec;
  const boost::asio::local::stream_protocol::endpoint endpoint(path);
  if (acceptor_.open(endpoint.protocol(), ec) || acceptor_.bind(endpoint, ec) ||
      acceptor_.listen(boost::asio::socket_base::max_listen_connections, ec)) {
    throw_listen_error(path, ec.message());
  }
  listening_ = true;
  start_accept();
}

void CanBusServer::Impl::close() {
  if (closed_) return;
  closed_ = true;
  boost::system::error_code ignored;
  acceptor_.close(ignored);
  bus_.close();
  for (auto& [node, session] : sessions_) session->socket.close(ignored);
  sessions_.clear();
  if (listening_) ::unlink(config_.socket_path.c_str());
}

void CanBusServer::Impl::start_accept() {
  acceptor_.async_accept([self = shared_from_this()](boost::system::error_code ec, Socket socket) {
    if (self->closed_) return;
    if (!ec) {
      const std::size_t node = self->next_node_++;
      auto session = std::make_shared<Session>(node, std::move(socket));
      self->sessions_.emplace(node, session);
      self->stats_.clients_accepted += 1;
      self->start_read(session);
    }
    self->start_accept();
  });
}

void CanBusServer::Impl::start_read(const std::shared_ptr<Session>& session) {
  boost::asio::async_read(
      session->socket, boost::asio::buffer(session->read_buffer),
      [self = shared_from_this(), session](boost::system::error_code ec, std::size_t) {
        if (self->closed_ || !self->sessions_.contains(session->node)) return;
        if (ec) {
          self->drop(session);
          return;
        }
        self->on_record(session);
      });
}

void CanBusServer::Impl::on_record(const std::shared_ptr<Session>& session) {
  CanFrame frame;
  if (decode_can_bus_record(session->read_buffer, frame) || (frame.fd && !config_.bus.fd)) {
    stats_.records_rejected += 1;
    drop(session);
    return;
  }
  bus_.submit(session->node, frame);
  start_read(session);
}

void CanBusServer::Impl::start_write(const std::shared_ptr<Session>& session) {
  if (session->writing || session->outbox.empty()) return;
  session->writing = true;
  boost::asio::async_write(
      session->socket, boost::asio::buffer(session->outbox.front()),
      [self = shared_from_this(), session](boost::system::error_code ec, std::size_t) {
        session->writing = false;
        if (self->closed_ || !self->sessions_.contains(session->node)) return;
        if (ec) {
          self->drop(session);
          return;
        }
        session->outbox.pop_front();
        self->start_write(session);
      });
}

void CanBusServer::Impl::drop(const std::shared_ptr<Session>& session) {
  if (sessions_.erase(session->node) == 0) return;
  boost::system::error_code ignored;
  session->socket.close(ignored);
  bus_.remove_node(session->node);
  stats_.clients_disconnected += 1;
}

void CanBusServer::Impl::deliver(const RealTimeCanDelivery& d) {
  if (hook_) hook_(d);
  const CanBusDeliveryRecord record = encode_can_bus_delivery(d.frame, d.t_end_ns);
  for (auto& [node, session] : sessions_) {
    if (session->outbox.size() >= config_.max_queued_deliveries) {
      stats_.deliveries_dropped += 1;
      continue;
    }
    // The sender gets its transmit confirmation (its frame crossed the bus, whatever the
    // receivers did with it); the others the frame, unless it was lost at the receivers.
    if (node == d.node) {
      session->outbox.push_back(encode_can_bus_delivery(d.frame, d.t_end_ns, true));
    } else if (!d.lost) {
      session->outbox.push_back(record);
    } else {
      continue;
    }
    start_write(session);
  }
}

CanBusServer::CanBusServer(boost::asio::io_context& io, CanBusServerConfig config)
    : impl_(std::make_shared<Impl>(io, std::move(config))) {
  impl_->listen();
}

CanBusServer::~CanBusServer() { close(); }

void CanBusServer::set_capture_hook(CaptureHook hook) { impl_->hook_ = std::move(hook); }

void CanBusServer::close() { impl_->close(); }

std::size_t CanBusServer::client_count() const { return impl_->sessions_.size(); }

CanBusServerStats CanBusServer::stats() const {
  CanBusServerStats stats = impl_->stats_;
  stats.bus = impl_->bus_.stats();
  return stats;
}

const std::string& CanBusServer::socket_path() const { return impl_->config_.socket_path; }

double CanBusServer::now_s() const { return impl_->now_s(); }

std::string CanBusServer::describe() const {
  return fmt::format("canbus-server:{} {}", impl_->config_.socket_path, impl_->bus_.describe());
}

}  // namespace qlio::link
