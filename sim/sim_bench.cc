// Benchmarks of the simulator: build/bin/driftlab_bench --benchmark_filter=BM_Frenet etc.
#include <benchmark/benchmark.h>

#include <algorithm>
#include <cmath>
#include <memory>
#include <vector>

#include "base/random.h"
#include "base/status.h"
#include "sim/builtin_tracks.h"
#include "sim/env.h"
#include "sim/plant.h"

namespace driftlab {
namespace {

const Track& Senato() {
  static const Track* track = new Track(LoadBuiltinTrack("senato").value());
  return *track;
}

// Frenet projection along a trajectory (hint from the last s): the env's per-step cost. The
// points weave +-1.5 m about the centreline at ~0.7 m per call (14 m/s at 20 Hz).
std::vector<Eigen::Vector2d> Weave(const Path& c, int n) {
  std::vector<Eigen::Vector2d> pts;
  for (int i = 0; i < n; ++i) pts.push_back(c.FromFrenet(0.7 * i, 1.5 * std::sin(0.05 * i)));
  return pts;
}

void BM_FrenetProject(benchmark::State& state) {
  const Path& c = Senato().centreline();
  const std::vector<Eigen::Vector2d> pts = Weave(c, 4096);
  double hint = 0.0;
  size_t i = 0;
  for (auto _ : state) {
    const FrenetPoint f = c.Project(pts[i++ & 4095], hint);
    hint = f.s_m;
    benchmark::DoNotOptimize(f);
  }
  state.SetItemsProcessed(state.iterations());
}
BENCHMARK(BM_FrenetProject);

// Global projection without a hint, for comparison.
void BM_FrenetProjectNoHint(benchmark::State& state) {
  const Path& c = Senato().centreline();
  const std::vector<Eigen::Vector2d> pts = Weave(c, 4096);
  size_t i = 0;
  for (auto _ : state) {
    const FrenetPoint f = c.Project(pts[i++ & 4095]);
    benchmark::DoNotOptimize(f);
  }
  state.SetItemsProcessed(state.iterations());
}
BENCHMARK(BM_FrenetProjectNoHint);

// One plant substep (the default 5 ms), in a sustained drift-like manoeuvre.
void BM_PlantSubstep(benchmark::State& state) {
  PlantParams p;
  Plant plant(p);
  PlantState init;
  init.vx_mps = 12.0;
  init.wheel_speed_radps = 12.0 / p.vehicle.wheel_radius_m;
  plant.Reset(init, 1);
  int k = 0;
  for (auto _ : state) {
    // One Step of exactly one substep; re-centre the car now and then so it stays in range.
    plant.Step({0.3 * std::sin(0.01 * k), 0.8}, p.substep_s);
    if (++k % 2000 == 0) plant.Reset(init, k);
    benchmark::DoNotOptimize(plant.state());
  }
  state.SetItemsProcessed(state.iterations());
}
BENCHMARK(BM_PlantSubstep);

// A full env step at 20 Hz: AAS, 10 plant substeps, track and reference projections, corner
// collision check, observation and reward. Episodes are reset when they end (reset included).
void BM_EnvStep(benchmark::State& state) {
  auto track = std::make_shared<Track>(LoadBuiltinTrack("senato").value());
  auto ref = std::make_shared<Reference>(Reference::Centreline(*track, {}).value());
  std::unique_ptr<DriftEnv> env = DriftEnv::Create(track, ref, EnvConfig()).value();
  std::vector<double> obs;
  env->Reset(0, &obs);
  StepResult r;
  Rng rng(1);
  uint64_t episodes = 0;
  for (auto _ : state) {
    const int n = 10;
    const double x = obs[8 + n + 4], y = obs[8 + n + 5];
    const double a[2] = {std::clamp(std::atan2(y, x), -0.8, 0.8), rng.Uniform(0.6, 0.7)};
    if (!env->Step(a, 2, &r).ok()) state.SkipWithError("step failed");
    obs.swap(r.observation);
    if (env->episode_done()) {
      env->Reset(++episodes, &obs);
    }
  }
  state.SetItemsProcessed(state.iterations());
  state.counters["episodes"] = static_cast<double>(episodes);
}
BENCHMARK(BM_EnvStep);

}  // namespace
}  // namespace driftlab
