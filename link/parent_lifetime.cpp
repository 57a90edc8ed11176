#include "link/parent_lifetime.hpp"

#include <sys/prctl.h>
#include <unistd.h>

#include <cerrno>
#include <csignal>
#include <cstdio>
#include <cstdlib>

namespace qlio::link {

void end_with_parent() {
  const char* value = std::getenv(kParentPidVariable);
  if (value == nullptr) return;
  char* end = nullptr;
  const long parent = std::strtol(value, &end, 10);
  ::unsetenv(kParentPidVariable);  // ours alone: what we start is not tied to our parent
  if (end == value || *end != '\0' || parent <= 0) return;  // not a pid: no tie
  // Our parent's death (or that of a wrapper between us, which then is our parent) stops us.
  ::prctl(PR_SET_PDEATHSIG, SIGTERM);
  if (::kill(static_cast<pid_t>(parent), 0) != 0 && errno == ESRCH) {
    std::fprintf(stderr, "the qlio that started this (pid %ld) is gone: stopping\n", parent);
    std::raise(SIGTERM);  // it died before prctl took effect
  }
}

}  // namespace qlio::link
