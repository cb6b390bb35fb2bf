// Benchmarks of the simulator: build/bin/driftlab_bench --benchmark_filter=BM_Frenet etc.
#include <cmath>

#include <benchmark/benchmark.h>

#include "sim/builtin_tracks.h"
#include "sim/status.h"

namespace driftlab {
namespace {

const Track& Senato() {
  static const Track* track = new Track(LoadBuiltinTrack("senato").value());
  return *track;
}

// Frenet projection along a trajectory (hint from the last s): the env's per-step cost.
void BM_FrenetProject(benchmark::State& state) {
  const Track& t = Senato();
  const Path& c = t.centreline();
  double s = 0.0, hint = 0.0;
  for (auto _ : state) {
    s += 0.7;  // ~14 m/s at 20 Hz.
    const Eigen::Vector2d p = c.FromFrenet(s, 1.5 * std::sin(0.05 * s));
    const FrenetPoint f = c.Project(p, hint);
    hint = f.s_m;
    benchmark::DoNotOptimize(f);
  }
}
BENCHMARK(BM_FrenetProject);

// Global projection without a hint, for comparison.
void BM_FrenetProjectNoHint(benchmark::State& state) {
  const Path& c = Senato().centreline();
  double s = 0.0;
  for (auto _ : state) {
    s += 0.7;
    const FrenetPoint f = c.Project(c.FromFrenet(s, 1.0));
    benchmark::DoNotOptimize(f);
  }
}
BENCHMARK(BM_FrenetProjectNoHint);

}  // namespace
}  // namespace driftlab
