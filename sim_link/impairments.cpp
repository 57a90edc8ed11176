#include "sim_link/impairments.hpp"

#include <cmath>
#include <stdexcept>
#include <string>
#include <vector>

namespace qlio::sim_link {
namespace {

[[noreturn]] void bad(std::string_view spec, std::string_view part, std::string_view why) {
  throw std::invalid_argument("impairment '" + std::string(spec) + "': '" + std::string(part) +
                              "': " + std::string(why));
}

std::vector<std::string_view> split(std::string_view text, char separator) {
  std::vector<std::string_view> parts;
  std::size_t start = 0;
  while (true) {
    const std::size_t end = text.find(separator, start);
    parts.push_back(text.substr(start, end == std::string_view::npos ? end : end - start));
    if (end == std::string_view::npos) return parts;
    start = end + 1;
  }
}

/// A number with nothing after it; nullopt-like failure as NaN.
double number(std::string_view text) {
  const std::string s(text);
  std::size_t used = 0;
  double value = NAN;
  try {
    value = std::stod(s, &used);
  } catch (const std::exception&) {
    return NAN;
  }
  return used == s.size() && std::isfinite(value) ? value : NAN;
}

double duration_s(std::string_view spec, std::string_view part, std::string_view text) {
  double scale = 1.0;
  std::string_view digits = text;
  if (text.ends_with("us")) {
    scale = 1e-6, digits = text.substr(0, text.size() - 2);
  } else if (text.ends_with("ms")) {
    scale = 1e-3, digits = text.substr(0, text.size() - 2);
  } else if (text.ends_with("s")) {
    digits = text.substr(0, text.size() - 1);
  } else {
    bad(spec, part, "a time needs a unit (s, ms or us)");
  }
  const double value = number(digits);
  if (!(value >= 0.0)) bad(spec, part, "expected a non-negative time");
  return value * scale;
}

double probability(std::string_view spec, std::string_view part, std::string_view text) {
  const double value = number(text);
  if (!(value >= 0.0 && value <= 1.0)) bad(spec, part, "expected a probability in [0, 1]");
  return value;
}

JitterDistribution parse_distribution(std::string_view spec, std::string_view part,
                                      std::string_view name) {
  if (name == "uniform") return JitterDistribution::kUniform;
  if (name == "normal") return JitterDistribution::kNormal;
  if (name == "pareto") return JitterDistribution::kPareto;
  bad(spec, part, "distribution must be uniform, normal or pareto");
}

LossConfig parse_loss(std::string_view spec, std::string_view part, std::string_view value) {
  LossConfig loss;
  const auto fields = split(value, ':');
  if (fields.front() != "ge") {
    if (fields.size() != 1) bad(spec, part, "expected loss=P or loss=ge:P:R[:LOSS_GOOD:LOSS_BAD]");
    loss.model = LossModel::kBernoulli;
    loss.p = probability(spec, part, value);
    return loss;
  }
  if (fields.size() != 3 && fields.size() != 5) {
    bad(spec, part, "expected loss=ge:P:R or loss=ge:P:R:LOSS_GOOD:LOSS_BAD");
  }
  loss.model = LossModel::kGilbertElliott;
  loss.p = probability(spec, part, fields[1]);
  loss.r = probability(spec, part, fields[2]);
  if (fields.size() == 5) {
    loss.loss_good = probability(spec, part, fields[3]);
    loss.loss_bad = probability(spec, part, fields[4]);
  }
  if (loss.p + loss.r <= 0.0) bad(spec, part, "P and R cannot both be 0");
  return loss;
}

std::string format_time(double seconds) {
  char buffer[32];
  std::snprintf(buffer, sizeof buffer, "%gus", seconds * 1e6);
  return buffer;
}

}  // namespace

ImpairmentConfig parse_impairment_spec(std::string_view spec) {
  ImpairmentConfig config;
  if (spec.empty() || spec == "none") return config;
  std::vector<std::string_view> seen;
  for (const std::string_view part : split(spec, ',')) {
    const std::size_t eq = part.find('=');
    if (eq == std::string_view::npos) bad(spec, part, "expected KEY=VALUE");
    const std::string_view key = part.substr(0, eq), value = part.substr(eq + 1);
    for (const auto& k : seen) {
      if (k == key) bad(spec, part, "given twice");
    }
    seen.push_back(key);
    if (key == "delay") {
      config.delay.delay_s = duration_s(spec, part, value);
    } else if (key == "jitter") {
      const auto fields = split(value, ':');
      if (fields.size() > 2) bad(spec, part, "expected jitter=TIME[:DISTRIBUTION]");
      config.delay.jitter_s = duration_s(spec, part, fields[0]);
      if (fields.size() == 2) {
        config.delay.distribution = parse_distribution(spec, part, fields[1]);
      }
    } else if (key == "loss") {
      config.loss = parse_loss(spec, part, value);
    } else if (key == "ber") {
      config.bit_error_rate = probability(spec, part, value);
    } else if (key == "seed") {
      const double seed = number(value);
      if (!(seed >= 0.0) || seed != std::floor(seed)) bad(spec, part, "expected an integer");
      config.seed = static_cast<uint64_t>(seed);
    } else {
      bad(spec, part, "unknown key (delay, jitter, loss, ber, seed)");
    }
  }
  return config;
}

std::string to_string(const ImpairmentConfig& c) {
  std::string out;
  auto add = [&](const std::string& part) { out += (out.empty() ? "" : ",") + part; };
  if (c.delay.delay_s > 0) add("delay=" + format_time(c.delay.delay_s));
  if (c.delay.jitter_s > 0) {
    static constexpr const char* kNames[] = {"uniform", "normal", "pareto"};
    add("jitter=" + format_time(c.delay.jitter_s) + ":" +
        kNames[static_cast<int>(c.delay.distribution)]);
  }
  if (c.loss.model == LossModel::kBernoulli) add("loss=" + std::to_string(c.loss.p));
  if (c.loss.model == LossModel::kGilbertElliott) {
    add("loss=ge:" + std::to_string(c.loss.p) + ":" + std::to_string(c.loss.r) + ":" +
        std::to_string(c.loss.loss_good) + ":" + std::to_string(c.loss.loss_bad));
  }
  if (c.bit_error_rate > 0) {
    char buffer[32];
    std::snprintf(buffer, sizeof buffer, "ber=%g", c.bit_error_rate);
    add(buffer);
  }
  if (out.empty()) return "none";
  add("seed=" + std::to_string(c.seed));
  return out;
}

void require_no_spi_delay(const ImpairmentConfig& config, std::string_view who) {
  if (config.delay.delay_s == 0.0 && config.delay.jitter_s == 0.0) return;
  throw std::invalid_argument(
      std::string(who) +
      ": delay/jitter impairments are not modelled on SPI (the master clocks every transfer; a "
      "synchronous bus has no per-transfer delay): use loss=P or ber=B");
}

double expected_loss_rate(const LossConfig& loss) {
  switch (loss.model) {
    case LossModel::kNone:
      return 0.0;
    case LossModel::kBernoulli:
      return loss.p;
    case LossModel::kGilbertElliott:
      return (loss.r * loss.loss_good + loss.p * loss.loss_bad) / (loss.p + loss.r);
  }
  return 0.0;
}

double frame_error_probability(double bit_error_rate, std::size_t n_bits) {
  return -std::expm1(static_cast<double>(n_bits) * std::log1p(-bit_error_rate));
}

Impairments::Impairments(const ImpairmentConfig& config) : config_(config), rng_(config.seed) {}

bool Impairments::active() const {
  return config_.delay.delay_s > 0 || config_.delay.jitter_s > 0 ||
         config_.loss.model != LossModel::kNone || config_.bit_error_rate > 0;
}

double Impairments::sample_delay_s() {
  const DelayConfig& d = config_.delay;
  if (d.jitter_s <= 0.0) return d.delay_s;
  double extra = 0.0;
  switch (d.distribution) {
    case JitterDistribution::kUniform:
      extra = std::uniform_real_distribution<double>(-d.jitter_s, d.jitter_s)(rng_);
      break;
    case JitterDistribution::kNormal:
      extra = std::normal_distribution<double>(0.0, d.jitter_s)(rng_);
      break;
    case JitterDistribution::kPareto: {
      // Inverse CDF of Pareto(shape 3, scale 1): X = U^(-1/3), U in (0, 1].
      const double u = 1.0 - std::uniform_real_distribution<double>(0.0, 1.0)(rng_);
      extra = d.jitter_s * (std::pow(u, -1.0 / 3.0) - 1.0);
      break;
    }
  }
  return std::max(0.0, d.delay_s + extra);
}

bool Impairments::sample_loss() {
  const LossConfig& l = config_.loss;
  std::uniform_real_distribution<double> u(0.0, 1.0);
  switch (l.model) {
    case LossModel::kNone:
      return false;
    case LossModel::kBernoulli:
      return u(rng_) < l.p;
    case LossModel::kGilbertElliott: {
      // The state moves first, then the frame is lost with that state's probability.
      bad_state_ = bad_state_ ? !(u(rng_) < l.r) : u(rng_) < l.p;
      return u(rng_) < (bad_state_ ? l.loss_bad : l.loss_good);
    }
  }
  return false;
}

template <typename OnBit>
std::size_t Impairments::draw_bit_errors(std::size_t n_bits, OnBit on_bit) {
  const double ber = config_.bit_error_rate;
  if (ber <= 0.0 || n_bits == 0) return 0;
  // The gaps between flipped bits are geometric: draw them instead of one draw per bit.
  std::geometric_distribution<std::size_t> gap(ber);
  std::size_t flipped = 0;
  for (std::size_t bit = gap(rng_); bit < n_bits; bit += 1 + gap(rng_)) {
    on_bit(bit);
    ++flipped;
  }
  return flipped;
}

std::size_t Impairments::corrupt(std::span<uint8_t> bytes) {
  return draw_bit_errors(bytes.size() * 8, [&](std::size_t bit) {
    bytes[bit / 8] ^= static_cast<uint8_t>(0x80u >> (bit % 8));
  });
}

std::size_t Impairments::count_bit_errors(std::size_t n_bits) {
  return draw_bit_errors(n_bits, [](std::size_t) {});
}

template <typename Corrupt>
FrameFate Impairments::pass(bool with_delay, Corrupt corrupt_frame) {
  FrameFate fate;
  fate.lost = sample_loss();
  if (fate.lost) return fate;
  fate.bits_flipped = corrupt_frame();
  if (with_delay) fate.delay_s = sample_delay_s();
  return fate;
}

FrameFate Impairments::pass_frame(std::span<uint8_t> bytes, bool with_delay) {
  return pass(with_delay, [&] { return corrupt(bytes); });
}

FrameFate Impairments::pass_frame(std::size_t n_bytes, bool with_delay) {
  return pass(with_delay, [&] { return count_bit_errors(8 * n_bytes); });
}

bool Impairments::sample_frame_error(std::size_t n_bits) {
  if (config_.bit_error_rate <= 0.0) return false;
  return std::uniform_real_distribution<double>(0.0, 1.0)(rng_) <
         frame_error_probability(config_.bit_error_rate, n_bits);
}

std::optional<std::size_t> Impairments::sample_first_error_bit(std::size_t n_bits) {
  const double ber = config_.bit_error_rate;
  if (ber <= 0.0 || n_bits == 0) return std::nullopt;
  const std::size_t bit = std::geometric_distribution<std::size_t>(ber)(rng_);
  if (bit >= n_bits) return std::nullopt;
  return bit;
}

}  // namespace qlio::sim_link
