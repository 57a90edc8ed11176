#pragma once
// The link tools and the daemons end with the `qlio` that started them (`qlio run --hil`): a
// front command killed by SIGKILL or an unhandled SIGTERM cannot stop its children itself.

namespace qlio::link {

/// The environment variable a parent sets to its pid when its children are to end with it.
inline constexpr const char* kParentPidVariable = "QLIO_PARENT_PID";

/// When QLIO_PARENT_PID holds a pid: SIGTERM to this process when its parent dies (Linux
/// PR_SET_PDEATHSIG; the daemons stop on it as on a user's SIGTERM), and at once if that pid is
/// gone already. The variable is then removed, so that what this process starts is not tied.
/// PR_SET_PDEATHSIG fires when the parent's spawning *thread* ends: ChildProcess is used from
/// the thread that waits for the child. Call first thing in main.
void end_with_parent();

}  // namespace qlio::link
