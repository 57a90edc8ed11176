#include "common/output_dir.hpp"

#include <system_error>

#include "common/error.hpp"

namespace qlio::common {

std::filesystem::path make_output_dir(const std::filesystem::path& dir) {
  std::error_code ec;
  std::filesystem::create_directories(dir, ec);
  if (ec) throw InputError("cannot create " + dir.string() + ": " + ec.message());
  return dir;
}

}  // namespace qlio::common
