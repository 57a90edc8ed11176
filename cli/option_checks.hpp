#pragma once
// Checks for the front command's numeric options. CLI11's Range and NonNegativeNumber let NaN
// through (every comparison with it is false) and print an open bound as DBL_MAX's 309 digits;
// these reject NaN and name the range as a user would write it.

#include <CLI/CLI.hpp>
#include <cstdint>

namespace qlio::cli {

/// Any finite number (the range is the consumer's to check and name).
CLI::Validator finite_number();
/// A finite number in [lo, hi].
CLI::Validator finite_in(double lo, double hi);
/// A finite number >= lo, or > lo when `exclusive`.
CLI::Validator finite_at_least(double lo, bool exclusive = false);
/// A whole number 0..max written in decimal digits (no sign: "-1" is not wrapped to 2^64 - 1).
CLI::Validator whole_number(uint64_t max = UINT64_MAX);

}  // namespace qlio::cli
