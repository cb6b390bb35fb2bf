// NMPC benchmarks: build/bin/driftlab_bench --benchmark_filter=BM_Nmpc
// One closed-loop lap on the plant per iteration (the plan made once, outside the timing); the
// counters are the per-step solve times (median, p99, max) against the 50 ms control step and
// the lap against the plan. Aim (issue 16): p99 well inside 50 ms, i.e. faster than real time.
#include <benchmark/benchmark.h>

#include <algorithm>

#include "planner/nmpc_controller.h"
#include "sim/builtin_tracks.h"

namespace driftlab {
namespace {

// `max_solve_time_s` 0: the options' default wall-clock cap; larger: that cap (1e9: no cap, the
// solve ends after its iterations whatever the machine's load).
void NmpcLap(benchmark::State& state, const char* track_name, const char* surface_name,
             double max_solve_time_s = 0.0) {
  auto track = std::make_shared<const Track>(LoadBuiltinTrack(track_name).value());
  const Surface surface = SurfaceByName(surface_name).value();
  PlannerOptions po;  // As the server plans a tracking reference (PlanReference).
  po.ds_m = 2.0;
  po.boundary_margin_m = 0.5;
  po.vehicle.surface = surface;
  const Plan plan = PlanMinimumLapTime(*track, po).value();
  std::vector<ReferencePoint> pts;
  for (const PlanNode& n : plan.nodes) {
    pts.push_back(
        {n.x_m, n.y_m, n.yaw_rad, n.speed_mps, n.sideslip_rad, n.yaw_rate_radps, n.time_s});
  }
  Reference ref = Reference::FromPoints(pts, plan.closed, plan.lap_time_s, "plan").value();
  ref.set_surface(surface.name, surface.mu);
  EnvConfig config;  // The classical controller's env.
  config.throttle_min = 0.0;
  config.smoothing.enabled = false;
  config.plant.vehicle.surface = surface;
  auto env = DriftEnv::Create(track, std::make_shared<const Reference>(ref), config).value();
  NmpcOptions no;
  if (max_solve_time_s > 0.0) no.max_solve_time_s = max_solve_time_s;
  auto nmpc = NmpcController::Create(plan, *env, no).value();
  std::vector<double> times, cpu;
  double lap_time = 0;
  bool completed = false;
  for (auto _ : state) {
    std::vector<double> obs;
    env->Reset(1, &obs);
    nmpc->Reset(*env);
    StepResult r;
    double action[2];
    while (!env->episode_done()) {
      if (Status s = nmpc->Act(*env, obs, action); !s.ok()) {
        state.SkipWithError(s.ToString().c_str());
        return;
      }
      (void)env->Step(action, 2, &r);
      obs = r.observation;
    }
    completed = r.end_reason == EndReason::kGoal;
    lap_time = r.info.lap_time_s;
    times.insert(times.end(), nmpc->solve_times_s().begin(), nmpc->solve_times_s().end());
    cpu.insert(cpu.end(), nmpc->solve_cpu_times_s().begin(), nmpc->solve_cpu_times_s().end());
  }
  std::sort(times.begin(), times.end());
  std::sort(cpu.begin(), cpu.end());
  // CPU time of the solving thread: what a dedicated core would take (wall clock counts the
  // time other processes held the core).
  state.counters["cpu_median_ms"] = 1e3 * cpu[cpu.size() / 2];
  state.counters["cpu_p99_ms"] = 1e3 * cpu[std::min(cpu.size() - 1, cpu.size() * 99 / 100)];
  state.counters["cpu_max_ms"] = 1e3 * cpu.back();
  state.counters["solve_median_ms"] = 1e3 * times[times.size() / 2];
  state.counters["solve_p99_ms"] = 1e3 * times[std::min(times.size() - 1, times.size() * 99 / 100)];
  state.counters["solve_max_ms"] = 1e3 * times.back();
  state.counters["steps"] = static_cast<double>(times.size());
  // Solves the wall-clock cap cut short (their iterations unfinished): under load these make
  // the lap depend on what else the machine runs.
  state.counters["capped"] = static_cast<double>(std::count_if(
      times.begin(), times.end(), [&](double t) { return t >= no.max_solve_time_s; }));
  state.counters["completed"] = completed ? 1 : 0;
  state.counters["lap_over_plan"] = completed ? lap_time / plan.lap_time_s : 0;
}

BENCHMARK_CAPTURE(NmpcLap, senato_tarmac, "senato", "tarmac")
    ->Name("BM_NmpcLap/senato/tarmac")
    ->Unit(benchmark::kMillisecond)
    ->Iterations(1)
    ->UseRealTime();
BENCHMARK_CAPTURE(NmpcLap, senato_gravel, "senato", "gravel")
    ->Name("BM_NmpcLap/senato/gravel")
    ->Unit(benchmark::kMillisecond)
    ->Iterations(1)
    ->UseRealTime();
BENCHMARK_CAPTURE(NmpcLap, vendrell_tarmac, "vendrell", "tarmac")
    ->Name("BM_NmpcLap/vendrell/tarmac")
    ->Unit(benchmark::kMillisecond)
    ->Iterations(1)
    ->UseRealTime();
BENCHMARK_CAPTURE(NmpcLap, willow_tarmac, "willow_springs_big_willow", "tarmac")
    ->Name("BM_NmpcLap/willow_springs_big_willow/tarmac")
    ->Unit(benchmark::kMillisecond)
    ->Iterations(1)
    ->UseRealTime();
BENCHMARK_CAPTURE(NmpcLap, nelson_tarmac, "nelson_ledges", "tarmac")
    ->Name("BM_NmpcLap/nelson_ledges/tarmac")
    ->Unit(benchmark::kMillisecond)
    ->Iterations(1)
    ->UseRealTime();
BENCHMARK_CAPTURE(NmpcLap, nelson_tarmac_uncapped, "nelson_ledges", "tarmac", 1e9)
    ->Name("BM_NmpcLap/nelson_ledges/tarmac/uncapped")
    ->Unit(benchmark::kMillisecond)
    ->Iterations(1)
    ->UseRealTime();

}  // namespace
}  // namespace driftlab
