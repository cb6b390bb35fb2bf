// A small persistent thread pool for data-parallel loops (stepping the envs of a batch).
#ifndef DRIFTLAB_SERVER_PARALLEL_H_
#define DRIFTLAB_SERVER_PARALLEL_H_

#include <atomic>
#include <condition_variable>
#include <cstddef>
#include <functional>
#include <mutex>
#include <thread>
#include <vector>

namespace driftlab {

class ParallelFor {
 public:
  // `threads` helpers beside the calling thread (0: the loop runs on the caller alone).
  explicit ParallelFor(int threads);
  ~ParallelFor();
  ParallelFor(const ParallelFor&) = delete;
  ParallelFor& operator=(const ParallelFor&) = delete;

  // Calls fn(i) for every i in [0, n), in chunks of `grain`, on the caller and the helpers;
  // returns when all are done. One loop at a time (concurrent callers take turns).
  void Run(size_t n, size_t grain, const std::function<void(size_t)>& fn);
  int helpers() const { return static_cast<int>(threads_.size()); }

 private:
  void Work();
  void Drain();

  std::vector<std::thread> threads_;
  std::mutex run_mu_;  // One loop at a time.
  std::mutex mu_;
  std::condition_variable start_cv_, done_cv_;
  const std::function<void(size_t)>* fn_ = nullptr;
  size_t n_ = 0, grain_ = 1;
  std::atomic<size_t> next_{0};
  int busy_ = 0;
  unsigned generation_ = 0;
  bool stop_ = false;
};

}  // namespace driftlab

#endif  // DRIFTLAB_SERVER_PARALLEL_H_
