// SAC benchmarks: build/bin/driftlab_bench --benchmark_filter=BM_SacUpdate
#include <benchmark/benchmark.h>

#include "base/random.h"
#include "trainer/blas.h"
#include "trainer/sac.h"

namespace driftlab {
namespace {

// One SAC update at the paper's sizes: batch 128, observation 38 (the env's), action 2, two
// 256-256 critics and a 256-256 actor; the actor and alpha every 5th update (Table 3's 1:5), so
// the rate is critic updates per second with the actor's share included.
// Args: the update's threads (SacConfig::update_threads), OpenBLAS threads (0 = OpenBLAS's
// default, all cores).
void BM_SacUpdate(benchmark::State& state) {
  SacConfig c;
  c.update_threads = static_cast<int>(state.range(0));
  c.blas_threads = static_cast<int>(state.range(1));
  auto agent = SacAgent::Create(38, {-0.8, 0.6}, {0.8, 1.0}, c).value();
  ReplayBuffer buffer(10000, 38, 2);
  Rng rng(1);
  std::vector<double> obs(38), next(38);
  for (int i = 0; i < 10000; ++i) {
    for (double& v : obs) v = rng.Uniform(-1, 1);
    for (double& v : next) v = rng.Uniform(-1, 1);
    const double a[2] = {rng.Uniform(-0.8, 0.8), rng.Uniform(0.6, 1.0)};
    (void)buffer.Add(obs, a, rng.Uniform(-1, 1), next, i % 100 == 0);
  }
  TransitionBatch batch;
  state.SetLabel("OpenBLAS " + BlasCoreName());
  for (auto _ : state) {
    buffer.Sample(128, &rng, &batch);
    benchmark::DoNotOptimize(agent->Update(batch));
  }
  state.SetItemsProcessed(state.iterations());
}
BENCHMARK(BM_SacUpdate)
    ->ArgNames({"update_threads", "blas_threads"})
    ->Args({1, 1})
    ->Args({2, 1})
    ->Args({1, 0})
    ->UseRealTime()
    ->MinTime(3.0);

// One action for one observation (what the trainer does every env step), sampled or deterministic.
void BM_SacAct(benchmark::State& state) {
  SacConfig c;
  c.update_threads = 1;
  auto agent = SacAgent::Create(38, {-0.8, 0.3}, {0.8, 1.0}, c).value();
  std::vector<double> obs(38, 0.1);
  double action[2];
  for (auto _ : state) {
    agent->Act(obs, /*deterministic=*/state.range(0) == 1, action);
    benchmark::DoNotOptimize(action[0]);
  }
  state.SetItemsProcessed(state.iterations());
}
BENCHMARK(BM_SacAct)->ArgName("deterministic")->Arg(0)->Arg(1);

}  // namespace
}  // namespace driftlab
