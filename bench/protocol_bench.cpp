// The QLIO MEASUREMENTS codec: encode (bit packing) and decode (parsing + dequantization to the
// host's interval residuals) of one scan's grouped stream, at the sizes the runs produce
// (OS1-128 with rQ resampling: ~200 measurements in ~128 groups; without: ~7000).
#include <benchmark/benchmark.h>

#include <random>

#include "host/host_node.hpp"
#include "protocol/codec.hpp"
#include "protocol/quantizer.hpp"

namespace qlio::protocol {
namespace {

/// A MEASUREMENTS message with `measurements` members spread over `groups` random keys.
Message make_measurements(int groups, int measurements, const QuantizerParams& params) {
  std::mt19937 rng(7);
  const Quantizer quantizer(params);
  std::vector<uint32_t> keys(quantizer.key_count());
  for (uint32_t k = 0; k < keys.size(); ++k) keys[k] = k;
  std::shuffle(keys.begin(), keys.end(), rng);
  keys.resize(groups);
  std::sort(keys.begin(), keys.end());
  std::uniform_int_distribution<uint32_t> p_code(0, (1u << params.l_p) - 1);
  std::uniform_int_distribution<uint32_t> z_code(0, (1u << params.l_z) - 1);
  Measurements m;
  m.t_k = common::Stamp::from_sec(100.0);
  for (int g = 0; g < groups; ++g) {
    MeasurementGroup group{keys[g], {}};
    const int n = measurements / groups + (g < measurements % groups ? 1 : 0);
    for (int i = 0; i < n; ++i) {
      group.members.push_back({z_code(rng), {p_code(rng), p_code(rng), p_code(rng)}});
    }
    m.groups.push_back(std::move(group));
  }
  Message message;
  message.header.type = MessageType::kMeasurements;
  message.header.scan_id = 42;
  message.body = std::move(m);
  return message;
}

void BM_EncodeMeasurements(benchmark::State& state) {
  const QuantizerParams params;
  const Message message = make_measurements(state.range(0), state.range(1), params);
  std::size_t bytes = 0;
  for (auto _ : state) {
    auto encoded = encode(message, params);
    bytes = encoded.size();
    benchmark::DoNotOptimize(encoded.data());
  }
  state.counters["bytes"] = static_cast<double>(bytes);
}

void BM_DecodeMeasurements(benchmark::State& state) {
  const QuantizerParams params;
  const auto encoded = encode(make_measurements(state.range(0), state.range(1), params), params);
  for (auto _ : state) {
    const DecodeResult decoded = decode(encoded, params);
    if (!decoded) state.SkipWithError(decoded.error.c_str());
    const auto residuals = host::dequantize_measurements(
        std::get<Measurements>(decoded.message->body), params, Eigen::Isometry3d::Identity(),
        decoded.message->header.scan_id);
    benchmark::DoNotOptimize(residuals.data());
  }
  state.counters["bytes"] = static_cast<double>(encoded.size());
}

BENCHMARK(BM_EncodeMeasurements)
    ->Args({128, 200})
    ->Args({130, 1000})
    ->Args({250, 7000})
    ->Unit(benchmark::kMicrosecond);
BENCHMARK(BM_DecodeMeasurements)
    ->Args({128, 200})
    ->Args({130, 1000})
    ->Args({250, 7000})
    ->Unit(benchmark::kMicrosecond);

}  // namespace
}  // namespace qlio::protocol

BENCHMARK_MAIN();
