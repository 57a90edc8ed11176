#include "link/parent_lifetime.hpp"

#include <sys/prctl.h>
#include <unistd.h>

#include <csignal>
#include <cstdlib>

namespace qlio::link {

void end_with_parent() {
  const char* value = std::getenv(kParentPidVariable);
  if (value == nullptr || *value == '\0') return;
  const pid_t parent = static_cast<pid_t>(std::strtol(value, nullptr, 10));
  ::unsetenv(kParentPidVariable);  // ours alone: what we start is not tied to our parent
  ::prctl(PR_SET_PDEATHSIG, SIGTERM);
  if (::getppid() != parent) std::raise(SIGTERM);  // it died before prctl took effect
}

}  // namespace qlio::link
