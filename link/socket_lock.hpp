#pragma once
// Ownership of a Unix socket path that takes a single connection (the SPI slave, the SPI
// bridge's master end). Such a listener closes its acceptor once its peer connected, so a probe
// cannot tell a live one from a file a killed process left: an advisory lock beside the socket
// (PATH.lock, flock) can, since the kernel drops it when its holder dies, however it dies.

#include <string>

namespace qlio::link {

class SocketPathLock {
 public:
  /// Takes PATH.lock (created if missing). Throws std::system_error (LinkErrc::kDeviceError)
  /// naming `who` and the path when another process holds it (a live listener there) or it
  /// cannot be made. Held, a socket file at PATH is stale and is removed; another kind of file
  /// is refused.
  SocketPathLock(const std::string& who, const std::string& socket_path);
  ~SocketPathLock();  ///< removes the lock file and releases the lock
  SocketPathLock(const SocketPathLock&) = delete;
  SocketPathLock& operator=(const SocketPathLock&) = delete;

  /// The lock file's path.
  static std::string lock_path(const std::string& socket_path) { return socket_path + ".lock"; }

 private:
  void release();

  std::string lock_path_;
  int fd_ = -1;
};

}  // namespace qlio::link
