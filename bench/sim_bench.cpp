// Simulator generation speed: one LiDAR sweep per iteration, reported as the ratio of simulated
// time to wall time (>= 2 means at least twice as fast as real time).
#include <benchmark/benchmark.h>

#include "dataset/sim_source.hpp"

namespace qlio::dataset {
namespace {

void run_sweeps(benchmark::State& state, SimConfig config) {
  config.duration_s = 60.0;
  SimSource source(config);
  // Pull events until a sweep comes out: IMU samples are included, as in a real run.
  int64_t sweeps = 0, points = 0;
  for (auto _ : state) {
    while (true) {
      auto event = source.next();
      if (!event) {
        state.SkipWithError("sequence ended");
        break;
      }
      if (auto* scan = std::get_if<common::LidarScan>(&*event)) {
        points += static_cast<int64_t>(scan->points.size());
        ++sweeps;
        break;
      }
    }
  }
  const double sweep_s = 0.1;
  state.counters["sim_s_per_wall_s"] =
      benchmark::Counter(static_cast<double>(sweeps) * sweep_s, benchmark::Counter::kIsRate);
  state.counters["points_per_s"] =
      benchmark::Counter(static_cast<double>(points), benchmark::Counter::kIsRate);
}

void BM_OusterSweep(benchmark::State& state) {
  SimConfig config;
  config.lidar = common::LidarKind::kOuster;
  config.ouster.columns = static_cast<int>(state.range(0));
  run_sweeps(state, config);
}
BENCHMARK(BM_OusterSweep)->Arg(512)->Arg(1024)->Arg(2048)->Unit(benchmark::kMillisecond);

void BM_LivoxSweep(benchmark::State& state) {
  SimConfig config;
  config.lidar = common::LidarKind::kLivox;
  run_sweeps(state, config);
}
BENCHMARK(BM_LivoxSweep)->Unit(benchmark::kMillisecond);

}  // namespace
}  // namespace qlio::dataset

BENCHMARK_MAIN();
