// Scan codecs of the centralized baselines (protocol/scan_codec.hpp) on one preprocessed simulated
// OS1-128 sweep (day02, 1024 columns, every 2nd return: ~33k points, as bench_coprocessor's
// 33000-point case): encode and decode time and the payload bytes per codec.
#include <benchmark/benchmark.h>

#include <stdexcept>
#include <vector>

#include "coprocessor/preprocess.hpp"
#include "dataset/sim_scene.hpp"
#include "dataset/sim_sensors.hpp"
#include "dataset/sim_trajectory.hpp"
#include "protocol/scan_codec.hpp"

namespace qlio::protocol {
namespace {

/// Sweep 60 of the simulated day02 sequence, preprocessed, as ScanPoints.
const std::vector<ScanPoint>& sweep() {
  static const std::vector<ScanPoint> points = [] {
    const dataset::SequenceSpec spec = dataset::make_sequence_spec("day02");
    const dataset::SimTrajectory trajectory(spec, 30.0);
    const dataset::Scene scene = dataset::generate_scene(trajectory, spec.seed, {});
    dataset::OusterConfig ouster;
    ouster.columns = 1024;
    dataset::OusterSimulator lidar(scene, trajectory, Eigen::Isometry3d::Identity(), 1, ouster);
    coprocessor::PreprocessConfig config;
    config.point_filter_num = 2;
    const coprocessor::TimedCloud cloud = coprocessor::preprocess(lidar.scan(60, {}), config);
    std::vector<ScanPoint> out;
    out.reserve(cloud.size());
    for (const coprocessor::TimedPoint& p : cloud) out.push_back({p.p_lidar, p.t_rel_end_s});
    return out;
  }();
  return points;
}

ScanCodecConfig config_of(const benchmark::State& state) {
  ScanCodecConfig config;
  config.codec = static_cast<ScanCodec>(state.range(0));
  config.draco_quantization_bits = static_cast<int>(state.range(1));
  config.draco_speed = static_cast<int>(state.range(2));
  return config;
}

void set_counters(benchmark::State& state, size_t bytes) {
  const double n = static_cast<double>(sweep().size());
  state.counters["points"] = n;
  state.counters["bytes"] = static_cast<double>(bytes);
  state.counters["bits_per_point"] = 8.0 * static_cast<double>(bytes) / n;
  state.counters["ratio_vs_f32"] = static_cast<double>(bytes) / (4.0 + 16.0 * n);
}

void BM_EncodeScan(benchmark::State& state) {
  const ScanCodecConfig config = config_of(state);
  size_t bytes = 0;
  for (auto _ : state) {
    const std::vector<uint8_t> payload = encode_scan(sweep(), config);
    bytes = payload.size();
    benchmark::DoNotOptimize(payload.data());
  }
  set_counters(state, bytes);
}

void BM_DecodeScan(benchmark::State& state) {
  const ScanCodecConfig config = config_of(state);
  const std::vector<uint8_t> payload = encode_scan(sweep(), config);
  for (auto _ : state) {
    const ScanDecodeResult r = decode_scan(payload, config.codec);
    if (!r.ok()) throw std::runtime_error(r.error);
    benchmark::DoNotOptimize(r.points.data());
  }
  set_counters(state, payload.size());
}

// Args: codec (0 float32, 1 int8, 2 draco), Draco position bits, Draco speed.
void codec_args(benchmark::internal::Benchmark* b) {
  b->ArgNames({"codec", "bits", "speed"});
  b->Args({0, 8, 5})->Args({1, 8, 5});
  for (int speed : {0, 5, 10}) b->Args({2, 8, speed});
  b->Args({2, 11, 5})->Args({2, 14, 5});
  b->Unit(benchmark::kMillisecond);
}

BENCHMARK(BM_EncodeScan)->Apply(codec_args);
BENCHMARK(BM_DecodeScan)->Apply(codec_args);

}  // namespace
}  // namespace qlio::protocol
BENCHMARK_MAIN();
