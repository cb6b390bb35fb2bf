// Planner benchmarks: build/bin/driftlab_bench --benchmark_filter=BM_PlannerSolve
#include <benchmark/benchmark.h>

#include "planner/planner.h"
#include "sim/builtin_tracks.h"

namespace driftlab {
namespace {

// A full solve (mesh continuation included) of senato at 1 m spacing, on one thread.
void BM_PlannerSolve(benchmark::State& state) {
  const Track track = LoadBuiltinTrack("senato").value();
  PlannerOptions o;
  o.ds_m = 1.0;
  double lap = 0.0;
  for (auto _ : state) {
    StatusOr<Plan> plan = PlanMinimumLapTime(track, o);
    if (!plan.ok()) state.SkipWithError(plan.status().ToString().c_str());
    lap = plan->lap_time_s;
  }
  state.counters["lap_time_s"] = lap;
}
BENCHMARK(BM_PlannerSolve)->Unit(benchmark::kMillisecond)->Iterations(1);

}  // namespace
}  // namespace driftlab
