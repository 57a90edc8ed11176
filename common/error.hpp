#pragma once

#include <stdexcept>
#include <string>

namespace qlio::common {

/// Bad input at an edge of the system (file, bag, config, command line): the message names the
/// input and what is wrong with it, so it can be shown to the user as it is.
class InputError : public std::runtime_error {
 public:
  explicit InputError(const std::string& what) : std::runtime_error(what) {}
};

}  // namespace qlio::common
