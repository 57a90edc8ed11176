#pragma once
// Link impairments in the conventions of Linux netem (docs/links.md): latency with jitter, frame
// loss (Bernoulli, Gilbert-Elliott) and bit errors. Sans-IO and deterministic: every draw comes
// from one seeded generator, so the same seed gives the same impairments on every run.

#include <cstddef>
#include <cstdint>
#include <optional>
#include <random>
#include <span>
#include <string>
#include <string_view>

namespace qlio::sim_link {

enum class JitterDistribution {
  kUniform,  ///< delay + U(-jitter, +jitter)
  kNormal,   ///< delay + N(0, jitter^2)
  kPareto,   ///< delay + jitter * (X - 1), X Pareto with shape 3 and scale 1 (heavy tail; mean
             ///< +jitter/2)
};

struct DelayConfig {
  double delay_s = 0.0;   ///< fixed part [s]
  double jitter_s = 0.0;  ///< spread [s]; 0: no jitter
  JitterDistribution distribution = JitterDistribution::kUniform;
};

enum class LossModel {
  kNone,
  kBernoulli,       ///< each frame lost with probability p
  kGilbertElliott,  ///< two-state Markov chain: good -> bad with p, bad -> good with r
};

struct LossConfig {
  LossModel model = LossModel::kNone;
  double p = 0.0;  ///< Bernoulli: loss probability; Gilbert-Elliott: P(good -> bad) per frame
  double r = 1.0;  ///< Gilbert-Elliott: P(bad -> good) per frame
  double loss_good = 0.0;  ///< Gilbert-Elliott: loss probability in the good state (netem 1-k)
  double loss_bad = 1.0;   ///< Gilbert-Elliott: loss probability in the bad state (netem 1-h)
};

struct ImpairmentConfig {
  DelayConfig delay;
  LossConfig loss;
  double bit_error_rate = 0.0;  ///< independent bit flips on the wire
  uint64_t seed = 1;
};

/// Parses "delay=2ms,jitter=500us:normal,loss=0.01,loss=ge:P:R[:LOSS_GOOD:LOSS_BAD],ber=1e-4,
/// seed=7" (keys in any order, each at most once; times take s, ms or us). "none" or "" is no
/// impairment. Throws std::invalid_argument naming the bad part.
ImpairmentConfig parse_impairment_spec(std::string_view spec);
std::string to_string(const ImpairmentConfig& config);

/// SPI takes loss and bit errors only: throws std::invalid_argument, starting with `who`, when
/// `config` has delay or jitter (the master clocks every transfer; no per-transfer delay).
void require_no_spi_delay(const ImpairmentConfig& config, std::string_view who);

/// Stationary loss rate of the loss model: p (Bernoulli), or
/// (r loss_good + p loss_bad) / (p + r) (Gilbert-Elliott).
double expected_loss_rate(const LossConfig& loss);

/// Probability that a frame of n_bits has at least one bit error: 1 - (1 - ber)^n_bits.
double frame_error_probability(double bit_error_rate, std::size_t n_bits);

/// What the link did to one frame (UART) or one line of a transfer (SPI).
struct FrameFate {
  bool lost = false;             ///< the loss model dropped it
  std::size_t bits_flipped = 0;  ///< not lost: bit errors in it (the receiver's CRC drops it)
  double delay_s = 0.0;          ///< not lost, with_delay: its extra delay [s]
};

/// Draws the impairments of successive frames.
class Impairments {
 public:
  explicit Impairments(const ImpairmentConfig& config);

  /// The extra delay of the next frame [s], never negative.
  double sample_delay_s();
  /// Advances the loss model by one frame: true when this frame is lost.
  bool sample_loss();
  /// Flips each bit of `bytes` with the bit error rate; returns the number of bits flipped.
  std::size_t corrupt(std::span<uint8_t> bytes);
  /// The same draws as corrupt for n_bits whose values do not matter: the number of bit errors.
  std::size_t count_bit_errors(std::size_t n_bits);
  /// One frame through the link, the draws of link::UartBridge (with_delay) and link::SpiBridge
  /// (per transfer and line): the loss model, then, not lost, bit errors flipped in `bytes` and
  /// (with_delay) the delay. VirtualLink makes the same draws for a frame of n_bytes (the
  /// overload), so one seed and one frame sequence give the same fates in both clocks.
  FrameFate pass_frame(std::span<uint8_t> bytes, bool with_delay);
  FrameFate pass_frame(std::size_t n_bytes, bool with_delay);
  /// Whether a frame of n_bits is hit by at least one bit error (when only its length matters,
  /// e.g. a CAN frame that is then destroyed by an error frame).
  bool sample_frame_error(std::size_t n_bits);
  /// The first of n_bits hit by a bit error (0-based), nullopt when none is: one geometric draw
  /// (as corrupt), so a frame is hit with frame_error_probability(ber, n_bits).
  std::optional<std::size_t> sample_first_error_bit(std::size_t n_bits);

  bool active() const;
  const ImpairmentConfig& config() const { return config_; }

 private:
  /// Walks the bit errors among n_bits (geometric gaps), calling on_bit(bit) for each.
  template <typename OnBit>
  std::size_t draw_bit_errors(std::size_t n_bits, OnBit on_bit);
  template <typename Corrupt>
  FrameFate pass(bool with_delay, Corrupt corrupt_frame);

  ImpairmentConfig config_;
  std::mt19937_64 rng_;
  bool bad_state_ = false;
};

}  // namespace qlio::sim_link
