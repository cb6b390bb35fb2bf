#include "trainer/rate_limiter.h"

#include "base/status.h"

namespace driftlab {

RateLimiter::RateLimiter(int updates_per_insert, int64_t min_inserts, int64_t max_lag,
                         int64_t inserts, int64_t updates)
    : updates_per_insert_(updates_per_insert),
      min_inserts_(min_inserts),
      max_lag_(max_lag),
      inserts_(inserts),
      updates_(updates) {
  DRIFTLAB_CHECK(updates_per_insert >= 0 && min_inserts >= 1 && max_lag >= 1 &&
                 max_lag >= updates_per_insert);
}

int64_t RateLimiter::Target(int64_t n) const {
  return n < min_inserts_ ? 0 : (n - min_inserts_ + 1) * updates_per_insert_;
}

bool RateLimiter::AwaitInsert() {
  std::unique_lock<std::mutex> lock(mu_);
  actor_cv_.wait(lock, [&] { return closed_ || updates_ >= Target(inserts_ + 1) - max_lag_; });
  return !closed_;
}

void RateLimiter::Inserted() {
  {
    std::lock_guard<std::mutex> lock(mu_);
    ++inserts_;
  }
  learner_cv_.notify_one();
}

bool RateLimiter::AwaitDrained() {
  std::unique_lock<std::mutex> lock(mu_);
  actor_cv_.wait(lock, [&] { return closed_ || updates_ >= Target(inserts_); });
  return !closed_;
}

bool RateLimiter::AwaitUpdate() {
  std::unique_lock<std::mutex> lock(mu_);
  learner_cv_.wait(lock, [&] { return closed_ || updates_ < Target(inserts_); });
  return !closed_;
}

void RateLimiter::Updated() {
  {
    std::lock_guard<std::mutex> lock(mu_);
    ++updates_;
  }
  actor_cv_.notify_one();
}

void RateLimiter::Close() {
  {
    std::lock_guard<std::mutex> lock(mu_);
    closed_ = true;
  }
  actor_cv_.notify_all();
  learner_cv_.notify_all();
}

int64_t RateLimiter::inserts() const {
  std::lock_guard<std::mutex> lock(mu_);
  return inserts_;
}

int64_t RateLimiter::updates() const {
  std::lock_guard<std::mutex> lock(mu_);
  return updates_;
}

}  // namespace driftlab
