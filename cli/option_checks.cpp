#include "cli/option_checks.hpp"

#include <fmt/format.h>

#include <charconv>
#include <cmath>
#include <optional>
#include <string>
#include <system_error>

namespace qlio::cli {
namespace {

/// The number `text` spells out in full, nullopt if it is not one.
std::optional<double> parse_number(const std::string& text) {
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
        uint64_t value = 0;
        const char* end = text.data() + text.size();
        const auto [ptr, ec] = std::from_chars(text.data(), end, value);
        const bool ok = !text.empty() && ec == std::errc() && ptr == end && value <= max;
        return ok ? std::string() : fmt::format("'{}' is not {}", text, description);
      },
      description);
}

}  // namespace qlio::cli
