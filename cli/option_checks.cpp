#include "cli/option_checks.hpp"

#include <fmt/format.h>

#include <charconv>
#include <cmath>
#include <optional>
#include <string>
#include <string_view>
#include <system_error>

namespace qlio::cli {
namespace {

/// The number `text` spells out in full, nullopt if it is not one.
std::optional<double> parse_number(std::string_view text) {
  if (text.starts_with('+')) text.remove_prefix(1);  // from_chars takes no sign but '-'
  double value = 0;
  const char* end = text.data() + text.size();
  const auto [ptr, ec] = std::from_chars(text.data(), end, value);
  if (text.empty() || ec != std::errc() || ptr != end) return std::nullopt;
  return value;
}

CLI::Validator number_check(std::string description, double lo, double hi, bool lo_exclusive) {
  return CLI::Validator(
      [=](std::string& text) -> std::string {
        const auto value = parse_number(text);
        const bool ok = value && std::isfinite(*value) &&
                        (lo_exclusive ? *value > lo : *value >= lo) && *value <= hi;
        return ok ? std::string() : fmt::format("'{}' is not {}", text, description);
      },
      description);
}

}  // namespace

CLI::Validator finite_number() {
  return number_check("a finite number", -HUGE_VAL, HUGE_VAL, false);
}

CLI::Validator finite_in(double lo, double hi) {
  return number_check(fmt::format("a finite number in [{}, {}]", lo, hi), lo, hi, false);
}

CLI::Validator finite_at_least(double lo, bool exclusive) {
  return number_check(fmt::format("a finite number {} {}", exclusive ? ">" : ">=", lo), lo,
                      HUGE_VAL, exclusive);
}

CLI::Validator whole_number(uint64_t max) {
  const std::string description = fmt::format("a whole number in [0, {}]", max);
  return CLI::Validator(
      [=](std::string& text) -> std::string {
        const std::string_view digits =
            std::string_view(text).substr(text.starts_with('+') ? 1 : 0);
        uint64_t value = 0;
        const char* end = digits.data() + digits.size();
        const auto [ptr, ec] = std::from_chars(digits.data(), end, value);
        const bool ok = !digits.empty() && ec == std::errc() && ptr == end && value <= max;
        return ok ? std::string() : fmt::format("'{}' is not {}", text, description);
      },
      description);
}

}  // namespace qlio::cli
