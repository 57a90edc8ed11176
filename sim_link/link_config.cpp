#include "sim_link/link_config.hpp"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <stdexcept>
#include <string>

namespace qlio::sim_link {
namespace {

constexpr double kMaxRateBps = 1e12;

[[noreturn]] void fail(std::string_view spec, const std::string& what) {
  throw std::invalid_argument("link '" + std::string(spec) + "': " + what);
}

constexpr const char* kNotARate =
    " is not a number (bit/s, with an optional k or M suffix: 500k, 1M, 2.5M, 921600)";

/// ISO 11898-1: classic CAN and CAN FD's arbitration phase run at up to 1 Mbit/s; CAN FD's data
/// phase is at least as fast as its arbitration phase. The problem, empty if none.
std::string can_rate_problem(const LinkConfig& config) {
  constexpr double kMaxArbitrationBps = 1e6;
  if (config.kind != LinkKind::kCan && config.kind != LinkKind::kCanFd) return {};
  const bool fd = config.kind == LinkKind::kCanFd;
  if (config.bitrate_bps > kMaxArbitrationBps) {
    return std::string(fd ? "arbitration bitrate " : "bitrate ") + format_rate(config.bitrate_bps) +
           " exceeds 1 Mbit/s, the most " + (fd ? "CAN FD's arbitration phase" : "classic CAN") +
           " runs at (ISO 11898-1)" + (fd ? "" : "; for a faster link use canfd:ARB/DATA");
  }
  if (fd && config.data_bitrate_bps < config.bitrate_bps) {
    return "data bitrate " + format_rate(config.data_bitrate_bps) +
           " is below the arbitration bitrate " + format_rate(config.bitrate_bps);
  }
  return {};
}

// "500k", "1M", "2.5M", "921600" -> bit/s; `name` names the rate in the error messages.
double parse_rate(std::string_view spec, std::string_view name, std::string_view text) {
  const std::string quoted = std::string(name) + " '" + std::string(text) + "'";
  std::string_view digits = text;
  std::uint64_t multiplier = 1;
  if (!digits.empty() && (digits.back() == 'k' || digits.back() == 'M')) {
    multiplier = digits.back() == 'k' ? 1000 : 1000000;
    digits.remove_suffix(1);
  }
  std::uint64_t whole = 0;
  std::uint64_t fraction = 0;
  std::uint64_t fraction_scale = 1;
  bool seen_digit = false;
  bool seen_point = false;
  for (const char c : digits) {
    if (c == '.' && !seen_point) {
      seen_point = true;
      continue;
    }
    if (c < '0' || c > '9') fail(spec, quoted + kNotARate);
    seen_digit = true;
    const auto digit = static_cast<std::uint64_t>(c - '0');
    if (seen_point) {
      if (fraction_scale >= 1000000000000ULL) fail(spec, quoted + " has too many decimals");
      fraction = fraction * 10 + digit;
      fraction_scale *= 10;
    } else {
      if (whole > 1000000000000ULL) fail(spec, quoted + " is out of range (at most 1e12 bit/s)");
      whole = whole * 10 + digit;
    }
  }
  if (!seen_digit) fail(spec, quoted + kNotARate);
  if (whole > static_cast<std::uint64_t>(kMaxRateBps) / multiplier) {
    fail(spec, quoted + " is out of range (at most 1e12 bit/s)");
  }
  if ((fraction * multiplier) % fraction_scale != 0) {
    fail(spec, quoted + " is not a whole number of bit/s");
  }
  const std::uint64_t rate = whole * multiplier + fraction * multiplier / fraction_scale;
  if (rate == 0) fail(spec, quoted + " must be positive");
  return static_cast<double>(rate);
}

void require_positive_finite(double value, const char* field) {
  if (!(value > 0.0) || !std::isfinite(value)) {
    throw std::invalid_argument(std::string("link config: ") + field + " must be positive");
  }
}

void require_non_negative_finite(double value, const char* field) {
  if (!(value >= 0.0) || !std::isfinite(value)) {
    throw std::invalid_argument(std::string("link config: ") + field + " must be >= 0");
  }
}

bool is_fd_length(std::size_t n) {
  return n <= 8 || n == 12 || n == 16 || n == 20 || n == 24 || n == 32 || n == 48 || n == 64;
}

}  // namespace

std::string_view to_string(LinkKind kind) {
  switch (kind) {
    case LinkKind::kIdeal:
      return "ideal";
    case LinkKind::kCan:
      return "can";
    case LinkKind::kCanFd:
      return "canfd";
    case LinkKind::kUart:
      return "uart";
    case LinkKind::kSpi:
      return "spi";
  }
  return "?";
}

std::size_t effective_tx_dl(const LinkConfig& config) {
  if (config.isotp.tx_dl != 0) return config.isotp.tx_dl;
  return config.kind == LinkKind::kCanFd ? 64 : 8;
}

void validate(const LinkConfig& config) {
  require_non_negative_finite(config.latency_s, "latency_s");
  require_non_negative_finite(config.frame_gap_s, "frame_gap_s");
  const bool can = config.kind == LinkKind::kCan || config.kind == LinkKind::kCanFd;
  if (!can && !config.can_background.empty()) {
    throw std::invalid_argument("link config: background traffic is modelled on CAN and CAN FD " +
                                std::string("links only, not ") +
                                std::string(to_string(config.kind)));
  }
  if (config.kind == LinkKind::kIdeal && Impairments(config.impairments).active()) {
    throw std::invalid_argument(
        "link config: an ideal link has no impairments (use can, canfd, uart or spi)");
  }
  if (config.kind == LinkKind::kSpi) require_no_spi_delay(config.impairments, "link config");
  switch (config.kind) {
    case LinkKind::kIdeal:
      return;
    case LinkKind::kCan:
    case LinkKind::kCanFd: {
      require_positive_finite(config.bitrate_bps, "bitrate_bps");
      if (config.kind == LinkKind::kCanFd) {
        require_positive_finite(config.data_bitrate_bps, "data_bitrate_bps");
      }
      if (const std::string problem = can_rate_problem(config); !problem.empty()) {
        throw std::invalid_argument("link config: " + problem);
      }
      require_non_negative_finite(config.isotp.stmin_s, "isotp.stmin_s");
      require_non_negative_finite(config.isotp.n_bs_timeout_s, "isotp.n_bs_timeout_s");
      if (config.isotp.tx_window_frames == 0) {
        throw std::invalid_argument("link config: isotp.tx_window_frames must be at least 1");
      }
      const std::size_t tx_dl = effective_tx_dl(config);
      const bool ok =
          config.kind == LinkKind::kCan ? tx_dl == 8 : (tx_dl >= 8 && is_fd_length(tx_dl));
      if (!ok) {
        throw std::invalid_argument("link config: isotp.tx_dl " + std::to_string(tx_dl) +
                                    (config.kind == LinkKind::kCan
                                         ? " is not 8 (classic CAN)"
                                         : " is not a CAN FD length of 8, 12, 16, 20, 24, 32, 48 "
                                           "or 64"));
      }
      return;
    }
    case LinkKind::kUart:
      require_positive_finite(config.bitrate_bps, "bitrate_bps");
      if (config.uart.bits_per_byte < 8) {
        throw std::invalid_argument("link config: uart.bits_per_byte must be >= 8");
      }
      return;
    case LinkKind::kSpi:
      require_positive_finite(config.bitrate_bps, "bitrate_bps");
      require_non_negative_finite(config.spi.cs_setup_s, "spi.cs_setup_s");
      require_non_negative_finite(config.spi.cs_hold_s, "spi.cs_hold_s");
      require_non_negative_finite(config.spi.gap_s, "spi.gap_s");
      if (config.spi.transfer_bytes <= config.spi.header_bytes + config.spi.length_header_bytes) {
        throw std::invalid_argument(
            "link config: spi.transfer_bytes must exceed header_bytes + length_header_bytes");
      }
      return;
  }
  throw std::invalid_argument("link config: unknown kind");
}

LinkConfig parse_link_spec(std::string_view spec) {
  const std::size_t colon = spec.find(':');
  const std::string_view kind = spec.substr(0, colon);
  const bool has_rate = colon != std::string_view::npos;
  const std::string_view rate = has_rate ? spec.substr(colon + 1) : std::string_view{};
  LinkConfig config;
  const auto require_rate = [&](std::string_view example) {
    if (!has_rate) {
      fail(spec, "missing rate (e.g. '" + std::string(example) + "')");
    }
  };
  if (kind == "ideal") {
    if (has_rate) fail(spec, "'ideal' takes no rate");
    config.kind = LinkKind::kIdeal;
  } else if (kind == "can") {
    require_rate("can:500k");
    config.kind = LinkKind::kCan;
    config.bitrate_bps = parse_rate(spec, "bitrate", rate);
  } else if (kind == "canfd") {
    require_rate("canfd:1M/5M");
    const std::size_t slash = rate.find('/');
    if (slash == std::string_view::npos) {
      fail(spec, "expected '<arbitration bitrate>/<data bitrate>' (e.g. 'canfd:1M/5M')");
    }
    config.kind = LinkKind::kCanFd;
    config.bitrate_bps = parse_rate(spec, "arbitration bitrate", rate.substr(0, slash));
    config.data_bitrate_bps = parse_rate(spec, "data bitrate", rate.substr(slash + 1));
  } else if (kind == "uart") {
    require_rate("uart:921600");
    config.kind = LinkKind::kUart;
    config.bitrate_bps = parse_rate(spec, "baud rate", rate);
  } else if (kind == "spi") {
    require_rate("spi:10M");
    config.kind = LinkKind::kSpi;
    config.bitrate_bps = parse_rate(spec, "clock rate", rate);
  } else {
    fail(spec,
         "unknown kind '" + std::string(kind) + "' (expected ideal, can, canfd, uart or spi)");
  }
  if (const std::string problem = can_rate_problem(config); !problem.empty()) fail(spec, problem);
  return config;
}

std::string format_rate(double rate_bps) {
  if (rate_bps >= 1.0 && rate_bps <= kMaxRateBps && std::floor(rate_bps) == rate_bps) {
    const auto rate = static_cast<std::uint64_t>(rate_bps);
    if (rate % 1000000 == 0) return std::to_string(rate / 1000000) + "M";
    if (rate % 1000 == 0) return std::to_string(rate / 1000) + "k";
    return std::to_string(rate);
  }
  char buffer[32];
  std::snprintf(buffer, sizeof buffer, "%.17g", rate_bps);
  return buffer;
}

std::string to_string(const LinkConfig& config) {
  switch (config.kind) {
    case LinkKind::kIdeal:
      return "ideal";
    case LinkKind::kCanFd:
      return "canfd:" + format_rate(config.bitrate_bps) + "/" +
             format_rate(config.data_bitrate_bps);
    case LinkKind::kCan:
    case LinkKind::kUart:
    case LinkKind::kSpi:
      return std::string(to_string(config.kind)) + ":" + format_rate(config.bitrate_bps);
  }
  return "?";
}

namespace {

[[noreturn]] void bad_background(std::string_view spec, std::string_view part,
                                 std::string_view why) {
  throw std::invalid_argument("background '" + std::string(spec) + "': '" + std::string(part) +
                              "': " + std::string(why));
}

}  // namespace

std::vector<CanBackgroundStream> parse_can_background_spec(std::string_view spec) {
  std::vector<CanBackgroundStream> streams;
  if (spec.empty() || spec == "none") return streams;
  std::size_t start = 0;
  while (start <= spec.size()) {
    const std::size_t end = std::min(spec.find(',', start), spec.size());
    const std::string part(spec.substr(start, end - start));
    start = end + 1;
    const std::size_t c1 = part.find(':');
    const std::size_t c2 = c1 == std::string::npos ? c1 : part.find(':', c1 + 1);
    if (c2 == std::string::npos || part.find(':', c2 + 1) != std::string::npos) {
      bad_background(spec, part, "expected ID:PERIOD_MS:LEN");
    }
    const std::string id_text = part.substr(0, c1), period_text = part.substr(c1 + 1, c2 - c1 - 1),
                      len_text = part.substr(c2 + 1);
    CanBackgroundStream stream;
    std::size_t used = 0;
    unsigned long long id = 0;
    try {
      id = std::stoull(id_text, &used, 0);
    } catch (const std::exception&) {
      used = 0;
    }
    if (id_text.empty() || used != id_text.size() || id >= (1ULL << 29)) {
      bad_background(spec, part, "the id must be a number below 2^29 (decimal or 0x hex)");
    }
    stream.id = static_cast<std::uint32_t>(id);
    stream.extended = id > 0x7FF;
    double period_ms = NAN;
    try {
      period_ms = std::stod(period_text, &used);
    } catch (const std::exception&) {
      used = 0;
    }
    if (period_text.empty() || used != period_text.size() || !std::isfinite(period_ms) ||
        !(period_ms > 0.0)) {
      bad_background(spec, part, "the period must be a positive number of milliseconds");
    }
    stream.period_s = period_ms * 1e-3;
    unsigned long len = 0;
    try {
      len = std::stoul(len_text, &used, 10);
    } catch (const std::exception&) {
      used = 0;
    }
    if (len_text.empty() || used != len_text.size() || len > 64) {
      bad_background(spec, part, "the length must be 0..64 data bytes");
    }
    stream.len = len;
    streams.push_back(stream);
    if (end == spec.size()) break;
  }
  return streams;
}

std::string to_string(const std::vector<CanBackgroundStream>& streams) {
  if (streams.empty()) return "none";
  std::string out;
  for (const CanBackgroundStream& s : streams) {
    char buffer[64];
    std::snprintf(buffer, sizeof buffer, "%s0x%X:%g:%zu", out.empty() ? "" : ",", s.id,
                  s.period_s * 1e3, s.len);
    out += buffer;
  }
  return out;
}

}  // namespace qlio::sim_link
