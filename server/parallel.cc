#include "server/parallel.h"

namespace driftlab {

ParallelFor::ParallelFor(int threads) {
  for (int i = 0; i < threads; ++i) threads_.emplace_back([this] { Work(); });
}

ParallelFor::~ParallelFor() {
  {
    std::lock_guard<std::mutex> lock(mu_);
    stop_ = true;
  }
  start_cv_.notify_all();
  for (std::thread& t : threads_) t.join();
}

void ParallelFor::Drain() {
  for (;;) {
    const size_t begin = next_.fetch_add(grain_);
    if (begin >= n_) return;
    const size_t end = std::min(n_, begin + grain_);
    for (size_t i = begin; i < end; ++i) (*fn_)(i);
  }
}

void ParallelFor::Work() {
  unsigned seen = 0;
  for (;;) {
    {
      std::unique_lock<std::mutex> lock(mu_);
      start_cv_.wait(lock, [&] { return stop_ || generation_ != seen; });
      if (stop_) return;
      seen = generation_;
      ++busy_;
    }
    Drain();
    {
      std::lock_guard<std::mutex> lock(mu_);
      --busy_;
    }
    done_cv_.notify_all();
  }
}

void ParallelFor::Run(size_t n, size_t grain, const std::function<void(size_t)>& fn) {
  std::lock_guard<std::mutex> run_lock(run_mu_);
  if (threads_.empty() || n <= grain) {
    for (size_t i = 0; i < n; ++i) fn(i);
    return;
  }
  {
    std::lock_guard<std::mutex> lock(mu_);
    fn_ = &fn;
    n_ = n;
    grain_ = grain;
    next_ = 0;
    ++generation_;
  }
  start_cv_.notify_all();
  Drain();
  // Helpers that woke for this generation finish their chunks; late ones find nothing left.
  std::unique_lock<std::mutex> lock(mu_);
  done_cv_.wait(lock, [&] { return busy_ == 0 && next_.load() >= n_; });
  fn_ = nullptr;
}

}  // namespace driftlab
