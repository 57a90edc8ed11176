#pragma once
// The link tools and the daemons end with the `qlio` that started them (`qlio run --hil`): a
// front command killed by SIGKILL or an unhandled SIGTERM cannot stop its children itself.

namespace qlio::link {

/// The environment variable a parent sets to its pid when its children are to end with it.
inline constexpr const char* kParentPidVariable = "QLIO_PARENT_PID";

/// When QLIO_PARENT_PID is set: SIGTERM to this process when that parent dies (Linux
/// PR_SET_PDEATHSIG; the daemons stop on it as on a user's SIGTERM), and at once if it is gone
/// already. Call first thing in main.
void end_with_parent();

}  // namespace qlio::link
