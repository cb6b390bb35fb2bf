// The "twin critics as one batched ensemble" candidate, measured where it would act: one
// hidden layer of both critics (batch 128, 256 -> 256), forward, as one LibTorch bmm against
// two mm calls on one thread and the two mm calls on two threads (what SacAgent does, with each
// critic on its own thread). build/bin/driftlab_bench --benchmark_filter=BM_TwinCriticLayer
#include <benchmark/benchmark.h>
#include <torch/torch.h>

#include <thread>

#include "base/parallel.h"

namespace driftlab {
namespace {

void BM_TwinCriticLayer(benchmark::State& state) {
  torch::set_num_threads(1);
  const int mode = static_cast<int>(state.range(0));  // 0 bmm, 1 two mm, 2 two mm on 2 threads.
  const torch::Tensor x = torch::randn({2, 128, 256}), w = torch::randn({2, 256, 256});
  torch::Tensor y = torch::empty({2, 128, 256});
  ParallelFor pool(mode == 2 ? 1 : 0);
  for (auto _ : state) {
    if (mode == 0) {
      at::bmm_out(y, x, w);
    } else {
      pool.Run(2, 1, [&](size_t e) {
        torch::Tensor out = y[e];
        at::mm_out(out, x[e], w[e]);
      });
    }
    benchmark::DoNotOptimize(y.data_ptr<float>());
  }
  state.SetItemsProcessed(state.iterations());
}
BENCHMARK(BM_TwinCriticLayer)
    ->ArgName("bmm0_mm1_threads2")
    ->Arg(0)
    ->Arg(1)
    ->Arg(2)
    ->UseRealTime()
    ->MinTime(1.0);

}  // namespace
}  // namespace driftlab
