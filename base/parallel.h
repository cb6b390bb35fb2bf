// ParallelFor: a small persistent thread pool for data-parallel loops, such as stepping the envs
// of a batch (sim/vector_env.h). Its helper threads start once and wait between loops, so a loop
// costs a hand-off (~1 us) rather than a thread start.
#ifndef DRIFTLAB_BASE_PARALLEL_H_
#define DRIFTLAB_BASE_PARALLEL_H_

#include <cstddef>
#include <functional>
#include <memory>

namespace driftlab {

class ParallelFor {
 public:
  // Starts `threads` helpers beside the calling thread (0 or less: every loop runs on the caller
  // alone).
  explicit ParallelFor(int threads);
  // Stops and joins the helpers. No loop may be running.
  ~ParallelFor();
  ParallelFor(const ParallelFor&) = delete;
  ParallelFor& operator=(const ParallelFor&) = delete;

  // Calls fn(i) once for every i in [0, n), in chunks of `grain` consecutive indices, on the
  // caller and the helpers; returns when all calls are done. Which thread runs which chunk is
  // unspecified, so fn(i) must touch only what belongs to i for the loop to be deterministic.
  // A loop of n <= grain runs on the caller. Thread-safe: concurrent callers take turns.
  void Run(size_t n, size_t grain, const std::function<void(size_t)>& fn);
  // The number of helper threads.
  int helpers() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace driftlab

#endif  // DRIFTLAB_BASE_PARALLEL_H_
