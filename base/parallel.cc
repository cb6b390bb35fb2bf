#include "base/parallel.h"

#include <algorithm>
#include <atomic>
#include <condition_variable>
#include <mutex>
#include <thread>
#include <vector>

namespace driftlab {

struct ParallelFor::Impl {
  // Claims chunks until none is left.
  void Drain();
  // A helper's loop: wait for a new generation, drain it, report.
  void Work();

  std::vector<std::thread> threads;
  std::mutex run_mu;  // One loop at a time.
  std::mutex mu;      // Guards everything below but `next`.
  std::condition_variable start_cv, done_cv;
  const std::function<void(size_t)>* fn = nullptr;
  size_t n = 0, grain = 1;
  std::atomic<size_t> next{0};
  int busy = 0;
  unsigned generation = 0;
  bool stop = false;
};

ParallelFor::ParallelFor(int threads) : impl_(std::make_unique<Impl>()) {
  for (int i = 0; i < threads; ++i)
    impl_->threads.emplace_back([impl = impl_.get()] { impl->Work(); });
}

ParallelFor::~ParallelFor() {
  {
    std::lock_guard<std::mutex> lock(impl_->mu);
    impl_->stop = true;
  }
  impl_->start_cv.notify_all();
  for (std::thread& t : impl_->threads) t.join();
}

int ParallelFor::helpers() const { return static_cast<int>(impl_->threads.size()); }

void ParallelFor::Impl::Drain() {
  for (;;) {
    const size_t begin = next.fetch_add(grain);
    if (begin >= n) return;
    const size_t end = std::min(n, begin + grain);
    for (size_t i = begin; i < end; ++i) (*fn)(i);
  }
}

void ParallelFor::Impl::Work() {
  unsigned seen = 0;
  for (;;) {
    {
      std::unique_lock<std::mutex> lock(mu);
      start_cv.wait(lock, [&] { return stop || generation != seen; });
      if (stop) return;
      seen = generation;
      ++busy;
    }
    Drain();
    {
      std::lock_guard<std::mutex> lock(mu);
      --busy;
    }
    done_cv.notify_all();
  }
}

void ParallelFor::Run(size_t n, size_t grain, const std::function<void(size_t)>& fn) {
  Impl& p = *impl_;
  std::lock_guard<std::mutex> run_lock(p.run_mu);
  grain = std::max<size_t>(grain, 1);
  if (p.threads.empty() || n <= grain) {
    for (size_t i = 0; i < n; ++i) fn(i);
    return;
  }
  {
    // A helper that woke late for the previous loop may still be in Drain: let it leave first.
    std::unique_lock<std::mutex> lock(p.mu);
    p.done_cv.wait(lock, [&] { return p.busy == 0; });
    p.fn = &fn;
    p.n = n;
    p.grain = grain;
    p.next = 0;
    ++p.generation;
  }
  p.start_cv.notify_all();
  p.Drain();
  // Helpers that woke for this generation finish their chunks; late ones find nothing left.
  std::unique_lock<std::mutex> lock(p.mu);
  p.done_cv.wait(lock, [&] { return p.busy == 0 && p.next.load() >= p.n; });
  p.fn = nullptr;
}

}  // namespace driftlab
