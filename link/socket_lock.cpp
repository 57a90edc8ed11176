#include "link/socket_lock.hpp"

#include <fcntl.h>
#include <sys/file.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <system_error>

#include "link/errors.hpp"

namespace qlio::link {
namespace {

[[noreturn]] void fail(const std::string& who, const std::string& path, const std::string& why) {
  throw std::system_error(make_error_code(LinkErrc::kDeviceError),
                          who + ": cannot listen on '" + path + "': " + why);
}

/// Whether fd is still the file at path (a holder that released may have removed it since we
/// opened it: then our lock guards nothing).
bool still_at(int fd, const std::string& path) {
  struct stat held {
  }, named{};
  return ::fstat(fd, &held) == 0 && ::stat(path.c_str(), &named) == 0 &&
         held.st_dev == named.st_dev && held.st_ino == named.st_ino;
}

}  // namespace

SocketPathLock::SocketPathLock(const std::string& who, const std::string& socket_path)
    : lock_path_(lock_path(socket_path)) {
  const std::string& lock = lock_path_;
  for (;;) {
    // Read-only is enough for flock, so a lock file another user left does not refuse us.
    fd_ = ::open(lock.c_str(), O_RDONLY | O_CREAT | O_CLOEXEC | O_NOFOLLOW, 0644);
    if (fd_ < 0) {
      fail(who, socket_path, "cannot open its lock '" + lock + "': " + std::strerror(errno));
    }
    if (::flock(fd_, LOCK_EX | LOCK_NB) != 0) {
      const int error = errno;
      ::close(fd_);
      fd_ = -1;
      fail(who, socket_path,
           error == EWOULDBLOCK ? "another process listens there (it holds '" + lock + "')"
                                : "cannot lock '" + lock + "': " + std::strerror(error));
    }
    if (still_at(fd_, lock)) break;
    ::close(fd_);  // removed by its last holder meanwhile: take the new one
  }
  struct stat st {};
  if (::lstat(socket_path.c_str(), &st) != 0) return;  // nothing there
  if (!S_ISSOCK(st.st_mode)) {
    release();
    fail(who, socket_path, "the path exists and is not a socket");
  }
  if (::unlink(socket_path.c_str()) != 0) {  // left by a listener that died: nobody holds it
    const int error = errno;
    release();
    fail(who, socket_path, std::string("cannot remove the stale socket: ") + std::strerror(error));
  }
}

SocketPathLock::~SocketPathLock() { release(); }

void SocketPathLock::release() {
  if (fd_ < 0) return;
  ::unlink(lock_path_.c_str());  // while held: one that opened it meanwhile sees it gone, retries
  ::close(fd_);
  fd_ = -1;
}

}  // namespace qlio::link
