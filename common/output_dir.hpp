#pragma once

#include <filesystem>

namespace qlio::common {

/// Creates `dir` and its parents if missing; common::InputError "cannot create DIR: why" if it
/// cannot. The drivers call it before a run, so that a bad output path fails before the work.
std::filesystem::path make_output_dir(const std::filesystem::path& dir);

}  // namespace qlio::common
